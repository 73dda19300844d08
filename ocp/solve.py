"""The single entry point: ``ocp.solve(problem, solver, u0=None) -> Solution``."""

from __future__ import annotations

from .solvers import Ipopt
from .solvers import LBFGS
from .problem import KeyframeProblem
from .solution import Solution

__all__ = ["solve"]


def solve(problem: KeyframeProblem, solver=None, u0=None) -> Solution:
    """Find argmin_u φ(u) for ``problem`` with ``solver``.

    Parameters
    ----------
    problem : an :class:`ocp.KeyframeProblem`.
    solver : :class:`ocp.LBFGS` (default) or :class:`ocp.Ipopt`.
    u0 : initial controls, shaped ``problem.u_shape`` or flat; zeros by default
        (a warm start: pass a previous ``Solution.u``).

    The inputs are validated before any work. The result holds the best
    iterate found, whatever the reason the solver stopped (see ``status``).
    """
    if not isinstance(problem, KeyframeProblem):
        raise TypeError(f"problem must be an ocp.KeyframeProblem, got {type(problem).__name__}")
    solver = LBFGS() if solver is None else solver
    if not hasattr(solver, "run"):
        raise TypeError(f"solver must be an ocp solver such as ocp.LBFGS() or ocp.Ipopt(), "
                        f"got {type(solver).__name__}")
    u0 = problem.flat_u(u0)
    if getattr(solver, "codegen", False):
        problem = problem.compile()
    return solver.run(problem, u0)
