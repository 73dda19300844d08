"""The solvers: L-BFGS (the paper's optimiser) and IPOPT, behind one interface and one registry."""

from .base import (
    RUN_SETTINGS,
    SOLVERS,
    AbstractSolver,
    SolverEntry,
    StopSolve,
    available_solvers,
    dataclass_options,
    register_solver,
    stopping_status,
)
from .ipopt import Ipopt
from .lbfgs import LBFGS
from .progress import Column, ProgressPrinter

__all__ = ["RUN_SETTINGS", "SOLVERS", "LBFGS", "AbstractSolver", "Column", "Ipopt", "ProgressPrinter", "SolverEntry",
           "StopSolve", "available_solvers", "register_solver", "stopping_status"]

# Deprecated option names a scenario may still set (LBFGS/Ipopt accept them with a DeprecationWarning).
_DEPRECATED_OPTIONS = frozenset({"history"})


def _ipopt_multiple_shooting(**options) -> Ipopt:
    return Ipopt(transcription="multiple_shooting", **options)


register_solver("lbfgs", LBFGS, dataclass_options(LBFGS) | _DEPRECATED_OPTIONS,
                description="L-BFGS single shooting: scipy's L-BFGS-B (the paper's optimiser) "
                "with bounds, a lean L-BFGS (compact representation) without")
register_solver("ipopt", Ipopt, dataclass_options(Ipopt) | _DEPRECATED_OPTIONS,
                description="IPOPT, single shooting, limited-memory Hessian")
register_solver("ipopt-ms", _ipopt_multiple_shooting,
                dataclass_options(Ipopt, drop=("transcription",)) | _DEPRECATED_OPTIONS,
                description="IPOPT, multiple shooting")
