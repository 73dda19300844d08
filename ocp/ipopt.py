"""IPOPT through ``casadi.nlpsol`` on the same single-shooting NLP, for comparison.

    minimise_u φ(u; p)   subject to   u_lo <= u <= u_hi

IPOPT gets φ and its gradient (the adjoint sweep) from CasADi's AD; the Hessian
is approximated by limited-memory BFGS by default, because the exact Hessian of
a long rollout is dense in u and expensive.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np
from threadpoolctl import threadpool_limits

from . import _checks
from ._tracking import StopSolve, Tracker
from .solution import Solution, Status

__all__ = ["Ipopt"]

_STATUS = {
    "Solve_Succeeded": Status.CONVERGED,
    "Solved_To_Acceptable_Level": Status.CONVERGED,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_WallTime_Exceeded": Status.TIME_LIMIT,
    "Maximum_CpuTime_Exceeded": Status.TIME_LIMIT,
    "User_Requested_Stop": Status.INTERRUPTED,
    "Invalid_Number_Detected": Status.NONFINITE,
}


class _Progress(ca.Callback):
    """IPOPT iteration callback: records history and forwards to the tracker."""

    def __init__(self, tracker: Tracker, n_u: int, n_p: int):
        ca.Callback.__init__(self)
        self.tracker, self.n_u, self.n_p = tracker, n_u, n_p
        self.stop = None
        self.construct("ipopt_progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n_u)
        if n in ("lam_p",):
            return ca.Sparsity.dense(self.n_p)
        if n == "f":
            return ca.Sparsity.dense(1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        u = np.asarray(arg[0]).ravel()
        f = float(arg[1])
        t = self.tracker
        if np.isfinite(f) and f < t.best_f:
            t.best_f, t.best_u = f, u.copy()
        try:
            t.record(f, None, u)
        except StopSolve as stop:
            self.stop = stop.status
            return [1]
        except KeyboardInterrupt:
            self.stop = Status.INTERRUPTED
            return [1]
        return [0]


@dataclass(frozen=True)
class Ipopt:
    """Settings of the IPOPT solver (single shooting).

    Attributes
    ----------
    max_iter : iteration limit.
    tol : IPOPT's convergence tolerance.
    hessian : "limited-memory" (default) or "exact".
    history : limited-memory history length.
    time_limit : seconds, or None.
    verbose : print one line per iteration.
    print_level : IPOPT's own output level (0 = silent).
    callback : called with an :class:`ocp.Iterate` after each iteration.
    options : further IPOPT options, e.g. {"mu_strategy": "adaptive"}.
    blas_threads : BLAS threads during the solve.
    codegen : evaluate through generated C, compiled once and cached (default;
        see :class:`ocp.LBFGS`). False: CasADi's VM.
    """

    max_iter: int = 1000
    tol: float = 1e-8
    hessian: str = "limited-memory"
    history: int = 10
    time_limit: float | None = None
    verbose: bool = False
    print_level: int = 0
    callback: Callable | None = None
    options: dict = field(default_factory=dict)
    blas_threads: int | None = 1
    codegen: bool = True

    name = "ipopt"

    def __post_init__(self):
        _checks.integer("Ipopt.max_iter", self.max_iter, minimum=0)
        _checks.real("Ipopt.tol", self.tol, positive=True)
        _checks.integer("Ipopt.history", self.history, minimum=1)
        _checks.integer("Ipopt.print_level", self.print_level, minimum=0, maximum=12)
        if self.hessian not in ("limited-memory", "exact"):
            raise ValueError(f"Ipopt.hessian must be 'limited-memory' or 'exact', got {self.hessian!r}")
        if self.time_limit is not None:
            _checks.real("Ipopt.time_limit", self.time_limit, positive=True)
        if not isinstance(self.options, dict):
            raise TypeError("Ipopt.options must be a dict of IPOPT option names to values")

    def nlp_options(self) -> dict:
        opts = {
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.hessian_approximation": self.hessian,
            "ipopt.limited_memory_max_history": self.history,
            "ipopt.print_level": self.print_level,
            "ipopt.sb": "yes",
            "print_time": False,
        }
        if self.time_limit is not None:
            opts["ipopt.max_wall_time"] = float(self.time_limit)
        for k, v in self.options.items():
            opts[k if "." in k else f"ipopt.{k}"] = v
        return opts

    def run(self, problem, u0: np.ndarray) -> Solution:
        tracker = Tracker(problem, None, self.callback, self.verbose, self.name)
        sym = problem.symbols
        if self.hessian == "exact":
            # compiled code (ocp.codegen) has first derivatives only: the exact
            # Hessian is built from the interpreted graph
            sym = getattr(problem, "interpreted", problem).symbols
        nlp = {"x": sym["u"], "p": sym["p"], "f": sym["phi"]}
        progress = _Progress(tracker, problem.n_controls, problem.layout.size)
        opts = self.nlp_options()
        opts["iteration_callback"] = progress
        if self.time_limit is not None:
            tracker.time_limit = self.time_limit * 1.05 + 0.5  # IPOPT's own limit acts first
        try:
            solver = ca.nlpsol("keyframe_ipopt", "ipopt", nlp, opts)
        except RuntimeError as exc:
            raise ValueError(f"IPOPT rejected its options: {exc}") from None
        args = {"x0": u0, "p": problem.parameters}
        if problem.u_bounds is not None:
            args["lbx"], args["ubx"] = problem.u_bounds
        with threadpool_limits(limits=self.blas_threads):
            try:
                res = solver(**args)
                u_final = np.asarray(res["x"]).ravel()
            except KeyboardInterrupt:
                progress.stop = Status.INTERRUPTED
                u_final = None
            except RuntimeError as exc:  # evaluation errors inside IPOPT
                progress.stop = progress.stop or Status.FAILED
                u_final = None
                tracker.stats_message = str(exc)
        stats = solver.stats()
        ret = stats.get("return_status", "")
        status = progress.stop or _STATUS.get(ret, Status.CONVERGED if stats.get("success") else Status.FAILED)
        t_eval = sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_") and isinstance(v, float))
        n_eval = sum(v for k, v in stats.items() if k.startswith("n_call_nlp_") and isinstance(v, int))
        if u_final is not None:
            f = float(problem.functions["objective"](u_final, problem.parameters))
            if np.isfinite(f) and f <= tracker.best_f:
                tracker.best_f, tracker.best_u = f, u_final
        keep = {"return_status": ret, "message": ret, "iter_count": stats.get("iter_count", 0),
                "time_evaluation": t_eval, "n_evaluations": n_eval,
                "t_wall_total": stats.get("t_wall_total")}
        keep.update({k: v for k, v in stats.items() if k.startswith(("t_wall_nlp_", "n_call_nlp_"))})
        return tracker.solution(status, stats.get("iter_count", len(tracker.history) - 1), u_final, keep)
