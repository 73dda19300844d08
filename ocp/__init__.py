"""Keyframe control of particle systems by the adjoint method, posed in CasADi.

Wojtan, Mucha & Turk, "Keyframe Control of Complex Particle Systems Using the
Adjoint Method" (SCA 2006): find the smallest control forces u that make a
simulated particle system q_{n+1} = f(q_n, u_n) hit keyframes q*_n,

    argmin_u φ(u, Q) = ½ Σ_n ‖W_n (q_n − q*_n)‖² + ½ α Σ_n ‖C_n u‖².

The whole public API is re-exported here.
"""

from . import codegen, export, plotting
from .solvers.tracking import Iterate
from .adjoint import adjoint_gradient
from .coarse_to_fine import CoarseToFine, solve_coarse_to_fine, transfer_controls
from .controls import ControlMap, PerParticleForces, SharedForce, SplineForces, SubsetForces
from .errors import DivergenceError, StabilityWarning
from .export import export_result
from .solvers import Ipopt
from .keyframes import CenterOfMassKeyframe, Keyframe, ShapeKeyframe, StateKeyframe
from .solvers import LBFGS
from .problem import KeyframeProblem
from .results import Result, load_result, save_result
from .scenario import Scenario, load_scenario
from .solution import Solution, Status
from .solve import solve
from .trajectory import Trajectory

__all__ = [
    "CenterOfMassKeyframe",
    "CoarseToFine",
    "ControlMap",
    "DivergenceError",
    "Ipopt",
    "Iterate",
    "Keyframe",
    "KeyframeProblem",
    "LBFGS",
    "PerParticleForces",
    "Result",
    "Scenario",
    "SharedForce",
    "ShapeKeyframe",
    "Solution",
    "SplineForces",
    "StateKeyframe",
    "StabilityWarning",
    "Status",
    "SubsetForces",
    "Trajectory",
    "adjoint_gradient",
    "export",
    "export_result",
    "load_result",
    "load_scenario",
    "codegen",
    "plotting",
    "save_result",
    "solve",
    "solve_coarse_to_fine",
    "transfer_controls",
]
