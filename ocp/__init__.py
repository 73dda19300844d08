"""Keyframe control of particle systems by the adjoint method, posed in CasADi.

Wojtan, Mucha & Turk, "Keyframe Control of Complex Particle Systems Using the
Adjoint Method" (SCA 2006): find the smallest control forces u that make a
simulated particle system q_{n+1} = f(q_n, u_n) hit keyframes q*_n,

    argmin_u φ(u, Q) = ½ Σ_n ‖W_n (q_n − q*_n)‖² + ½ α Σ_n ‖C_n u‖².

Every public name is re-exported here. The public submodules are
:mod:`ocp.codegen` (generated C), :mod:`ocp.export` (results and animation files),
:mod:`ocp.plotting` (pictures), :mod:`ocp.scenario` (TOML scenario files) and
:mod:`ocp.solvers` (the solver contract: :class:`AbstractSolver`, ``RUN_SETTINGS``, ``StopSolve``);
everything else is internal even where its name has no underscore. The map of
the package is docs/architecture.md.

``ocp.plotting`` is imported at its first use (``ocp.plotting.…`` or
``from ocp import plotting``), so that ``import ocp`` does not import matplotlib;
heavy optional packages (dask, usd-core) are imported only where they are used.
"""


def _check_models_package() -> None:
    """Refuse, in one line, a ``models`` module that is not this project's (a local models.py shadowing it)."""
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.find_spec("models")
    expected = Path(__file__).resolve().parents[1] / "models"
    found = None if spec is None or spec.origin is None else Path(spec.origin).resolve()
    if found is not None and found.parent == expected:
        return
    message = (f"'import models' finds {found or 'nothing'}, not keyframe-ocp's models package ({expected}): "
               "a local models.py or models/ folder shadows it; rename it or run from another folder")
    if sys.argv and (sys.argv[0] == "-m" or Path(sys.argv[0]).name in ("keyframe", "__main__.py")):
        print(f"keyframe: error: {message}", file=sys.stderr)  # the command line: one line, no traceback
        raise SystemExit(1)
    raise ImportError(message)


_check_models_package()

from . import codegen, export, scenario  # noqa: E402
from .adjoint import adjoint_gradient  # noqa: E402
from .coarse_to_fine import CoarseToFine, solve_coarse_to_fine, transfer_controls  # noqa: E402
from .controls import ControlMap, PerParticleForces, SharedForce, SplineForces, SubsetForces  # noqa: E402
from .errors import CodegenWarning, CompileError, DivergenceError, SizeWarning, StabilityWarning  # noqa: E402
from .export import Result, export_result, load_result, save_result  # noqa: E402
from .keyframes import CenterOfMassKeyframe, Keyframe, Measure, StateKeyframe, TargetMark  # noqa: E402
from .problem import KeyframeProblem, ProblemFunctions  # noqa: E402
from .scaling import CONTROL_SCALES, ScaledControls  # noqa: E402
from .scenario import Scenario, load_scenario, register_model, register_solver  # noqa: E402
from .shapes import ShapeKeyframe  # noqa: E402
from .solution import Iterate, Solution, Status  # noqa: E402
from .solve import solve  # noqa: E402
from .solvers import LBFGS, AbstractSolver, Ipopt  # noqa: E402
from .trajectory import Motion, Trajectory  # noqa: E402

__all__ = [
    "CONTROL_SCALES",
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
    "Measure",
    "Motion",
    "PerParticleForces",
    "ProblemFunctions",
    "Result",
    "Scenario",
    "ShapeKeyframe",
    "ScaledControls",
    "SharedForce",
    "SizeWarning",
    "Solution",
    "SplineForces",
    "StabilityWarning",
    "StateKeyframe",
    "Status",
    "SubsetForces",
    "TargetMark",
    "Trajectory",
    "adjoint_gradient",
    "codegen",
    "export",
    "export_result",
    "load_result",
    "load_scenario",
    "plotting",
    "register_model",
    "register_solver",
    "save_result",
    "scenario",
    "solve",
    "solve_coarse_to_fine",
    "transfer_controls",
]

#: Public submodules imported at their first use (module __getattr__, PEP 562): their
#: dependencies are heavy (matplotlib) and not needed to pose or solve a problem.
_LAZY_SUBMODULES = ("plotting",)


def __getattr__(name: str):
    if name in _LAZY_SUBMODULES:
        import importlib

        return importlib.import_module(f"{__name__}.{name}")  # also binds ocp.<name>, so this runs once
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
