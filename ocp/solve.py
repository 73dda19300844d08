"""The single entry point: ``ocp.solve(problem, solver, u0=None) -> Solution``."""

from __future__ import annotations

import dataclasses

from .problem import KeyframeProblem
from .solution import Solution
from .solvers.base import AbstractSolver
from .solvers.lbfgs import LBFGS

__all__ = ["solve"]


def solve(problem: KeyframeProblem, solver: AbstractSolver | None = None, u0=None) -> Solution:
    """Find argmin_u φ(u) for ``problem`` with ``solver``.

    Parameters
    ----------
    problem : an :class:`ocp.KeyframeProblem`.
    solver : :class:`ocp.LBFGS` (default), :class:`ocp.Ipopt`, or any
        :class:`ocp.solvers.AbstractSolver`.
    u0 : initial controls, shaped ``problem.u_shape`` or flat; zeros by default
        (a warm start: pass a previous ``Solution.u``).

    The inputs are validated before any work. The result holds the best
    iterate found, whatever the reason the solver stopped (see ``status``).
    With ``problem.control_scale`` the solver runs on ``problem.scaled()`` (ũ = u / s)
    and everything it returns or calls back with is mapped to u [N]. The Solution's
    ``dt`` is ``problem.dt`` (a solver may leave it None), so it is a complete motion.
    """
    if not isinstance(problem, KeyframeProblem):
        raise TypeError(f"problem must be an ocp.KeyframeProblem, got {type(problem).__name__}")
    solver = LBFGS() if solver is None else solver
    if not isinstance(solver, AbstractSolver):
        raise TypeError(f"solver must be an ocp solver such as ocp.LBFGS() or ocp.Ipopt() (an "
                        f"ocp.solvers.AbstractSolver), got {type(solver).__name__}")
    u0 = problem.flat_u(u0)
    if solver.codegen:
        problem = problem.compile()
    if problem.scale is None:
        solution = solver.run(problem, u0)
    else:
        if solver.callback is not None:
            solver = solver.replace(callback=problem.physical_callback(solver.callback))
        solution = problem.physical_solution(solver.run(problem.scaled(), problem.to_scaled(u0)))
    if not isinstance(solution, Solution):
        raise TypeError(f"{type(solver).__name__}.run returned a {type(solution).__name__}, not an ocp.Solution")
    return solution if solution.dt == problem.dt else dataclasses.replace(solution, dt=problem.dt)
