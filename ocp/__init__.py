"""Keyframe control of particle systems by the adjoint method, posed in CasADi.

Wojtan, Mucha & Turk, "Keyframe Control of Complex Particle Systems Using the
Adjoint Method" (SCA 2006): find the smallest control forces u that make a
simulated particle system q_{n+1} = f(q_n, u_n) hit keyframes q*_n,

    argmin_u φ(u, Q) = ½ Σ_n ‖W_n (q_n − q*_n)‖² + ½ α Σ_n ‖C_n u‖².

Every public name is re-exported here. The public submodules are
:mod:`ocp.codegen` (generated C), :mod:`ocp.export` (animation files),
:mod:`ocp.plotting` (pictures) and :mod:`ocp.scenario` (TOML scenario files);
everything else is internal even where its name has no underscore. The map of
the package is docs/architecture.md.
"""

from . import codegen, export, plotting, scenario
from .adjoint import adjoint_gradient
from .coarse_to_fine import CoarseToFine, solve_coarse_to_fine, transfer_controls
from .controls import ControlMap, PerParticleForces, SharedForce, SplineForces, SubsetForces
from .errors import CodegenWarning, CompileError, DivergenceError, SizeWarning, StabilityWarning
from .export import export_result
from .keyframes import CenterOfMassKeyframe, Keyframe, StateKeyframe
from .problem import KeyframeProblem, ProblemFunctions
from .results import Result, load_result, save_result
from .scenario import Scenario, load_scenario
from .shapes import ShapeKeyframe
from .solution import Iterate, Solution, Status
from .solve import solve
from .solvers import LBFGS, AbstractSolver, Ipopt
from .trajectory import Trajectory

__all__ = [
    "LBFGS",
    "AbstractSolver",
    "CenterOfMassKeyframe",
    "CoarseToFine",
    "CodegenWarning",
    "CompileError",
    "ControlMap",
    "DivergenceError",
    "Ipopt",
    "Iterate",
    "Keyframe",
    "KeyframeProblem",
    "PerParticleForces",
    "ProblemFunctions",
    "Result",
    "Scenario",
    "ShapeKeyframe",
    "SharedForce",
    "SizeWarning",
    "Solution",
    "SplineForces",
    "StabilityWarning",
    "StateKeyframe",
    "Status",
    "SubsetForces",
    "Trajectory",
    "adjoint_gradient",
    "codegen",
    "export",
    "export_result",
    "load_result",
    "load_scenario",
    "plotting",
    "save_result",
    "scenario",
    "solve",
    "solve_coarse_to_fine",
    "transfer_controls",
]
