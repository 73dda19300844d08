"""The solvers: L-BFGS (the paper's optimiser) and IPOPT, behind one interface and one registry."""

from .base import SOLVERS, AbstractSolver, SolverEntry, StopSolve, available_solvers, dataclass_options, register_solver
from .ipopt import Ipopt
from .lbfgs import LBFGS

__all__ = ["SOLVERS", "LBFGS", "AbstractSolver", "Ipopt", "SolverEntry", "StopSolve", "available_solvers",
           "register_solver"]


def _ipopt_multiple_shooting(**options) -> Ipopt:
    return Ipopt(transcription="multiple_shooting", **options)


register_solver("lbfgs", LBFGS, description="L-BFGS single shooting: scipy's L-BFGS-B (the paper's optimiser) "
                "with bounds, a lean two-loop L-BFGS without")
register_solver("ipopt", Ipopt, description="IPOPT, single shooting, limited-memory Hessian")
register_solver("ipopt-ms", _ipopt_multiple_shooting, dataclass_options(Ipopt, drop=("transcription",)),
                description="IPOPT, multiple shooting")
