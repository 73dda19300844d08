"""L-BFGS: scipy's L-BFGS-B (Zhu, Byrd, Lu & Nocedal), the original paper's optimiser,
or, for problems without bounds, a lean two-loop L-BFGS (``ocp/_lbfgs_two_loop.py``).

Single shooting: each evaluation is one forward rollout storing q_0 … q_N and
one reverse sweep (the adjoint q̂_n) giving dφ/du.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.optimize
from threadpoolctl import threadpool_limits

from .. import _checks
from . import lbfgs_memory as _lbfgs_two_loop
from .tracking import StopSolve, Tracker
from ..solution import Solution, Status

__all__ = ["LBFGS"]

METHODS = ("auto", "scipy", "two-loop")


@dataclass(frozen=True)
class LBFGS:
    """Settings of the L-BFGS solver.

    Attributes
    ----------
    method : "auto" (default): the lean two-loop L-BFGS when the problem has no
        bounds (``problem.u_bounds is None``), scipy's L-BFGS-B when it has.
        "scipy": always L-BFGS-B (the paper's optimiser). "two-loop": always the
        two-loop recursion with a strong-Wolfe line search (Nocedal & Wright
        Alg. 7.4 in its compact form, 3.5/3.6), for problems without bounds
        only (ValueError otherwise). Both stop on the same tests (gtol, ftol,
        max_iter, max_evaluations) and reach the same optima; per iteration the
        two-loop path costs 0.3–0.4× L-BFGS-B's own time (measured 4.7 vs 11.3 ms
        at 120 000 controls, 32 vs 102 ms at 750 000: benchmarks/README.md).
        ``stats["method"]`` says which one ran; the two-loop path also reports
        ``n_skipped_updates`` and ``n_restarts``.
    max_iter : iteration limit.
    history : number of correction pairs m kept (scipy's ``maxcor``).
    gtol : stop when the projected gradient's largest entry is below this.
    ftol : stop when the relative decrease of φ is below this.
    max_evaluations : limit on evaluations of φ and dφ/du.
    time_limit : seconds, or None; the best iterate so far is returned.
    verbose : print one line per iteration.
    callback : called with an :class:`ocp.Iterate` after each iteration.
    blas_threads : BLAS threads during the solve (1 is much faster for L-BFGS-B's
        small dense products on a shared machine).
    codegen : evaluate φ and dφ/du through generated C, compiled once and cached
        (default; about 9× faster than CasADi's VM on a 100-agent flock, and the
        ~1 s compile is paid back in a few evaluations). Without a C compiler it
        warns once and uses the VM. False: always the VM.
    """

    max_iter: int = 500
    history: int = 10
    gtol: float = 1e-9
    ftol: float = 1e-12
    max_evaluations: int | None = None
    time_limit: float | None = None
    verbose: bool = False
    callback: Callable | None = None
    blas_threads: int | None = 1
    codegen: bool = True
    method: str = "auto"

    name = "lbfgs"

    def __post_init__(self):
        _checks.integer("LBFGS.max_iter", self.max_iter, minimum=0)
        _checks.integer("LBFGS.history", self.history, minimum=1)
        _checks.real("LBFGS.gtol", self.gtol, nonnegative=True)
        _checks.real("LBFGS.ftol", self.ftol, nonnegative=True)
        if self.max_evaluations is not None:
            _checks.integer("LBFGS.max_evaluations", self.max_evaluations, minimum=1)
        if self.time_limit is not None:
            _checks.real("LBFGS.time_limit", self.time_limit, positive=True)
        if self.callback is not None and not callable(self.callback):
            raise TypeError("LBFGS.callback must be callable or None")
        if not isinstance(self.method, str):
            raise TypeError(f"LBFGS.method must be a string, one of {', '.join(map(repr, METHODS))}; "
                            f"got {type(self.method).__name__} {self.method!r}")
        if self.method not in METHODS:
            raise ValueError(f"unknown LBFGS.method {self.method!r}{_checks.suggest(self.method, METHODS)}")

    def method_for(self, problem) -> str:
        """The method that runs on ``problem``: "scipy" or "two-loop"."""
        bounded = problem.u_bounds is not None
        if self.method == "two-loop" and bounded:
            raise ValueError("LBFGS(method='two-loop') handles problems without bounds only, and this "
                             "problem has u_bounds. Use LBFGS(method='auto') or LBFGS(method='scipy') "
                             "(L-BFGS-B, which imposes the bounds), or drop the bounds with "
                             "problem.replace(u_bounds=None)")
        if self.method == "auto":
            return "scipy" if bounded else "two-loop"
        return self.method

    def run(self, problem, u0: np.ndarray) -> Solution:
        if getattr(problem, "force_limit", None) is not None:
            raise ValueError(f"L-BFGS-B handles box bounds only and cannot impose the force limit "
                             f"‖(C_n u)_i‖ <= {problem.force_limit} (problem.force_limit). Solve with "
                             "ocp.Ipopt() (either transcription), or replace the limit by box bounds: "
                             "problem.replace(force_limit=None, u_bounds=(-F, F)) with "
                             "F = force_limit / sqrt(dim) keeps every force inside the ball")
        method = self.method_for(problem)
        tracker = Tracker(problem, self.time_limit, self.callback, self.verbose, self.name)

        def fun(u):
            f, g, finite = tracker.fg(u)
            if not finite:
                # Make the line search back off: a value above every finite one seen,
                # and the last good gradient so the direction stays sane.
                big = (abs(tracker.best_f) + 1.0) * 1e6 if np.isfinite(tracker.best_f) else 1e300
                g = tracker.best_g if tracker.best_g is not None else np.zeros_like(u)
                return big, g
            return f, g

        f0, g0, finite0 = tracker.fg(u0)
        if not finite0:
            return tracker.solution(Status.NONFINITE, 0, u0, {"message": "non-finite objective at u0",
                                                              "method": method})
        max_evaluations = self.max_evaluations or max(10 * self.max_iter, 100)
        if method == "two-loop":
            return self._run_two_loop(tracker, u0, f0, g0, max_evaluations)
        tracker.record(f0, g0, u0)

        def callback(intermediate_result):
            f = float(intermediate_result.fun)
            u = intermediate_result.x
            g = tracker.last[2] if tracker.last[0] is not None and np.array_equal(tracker.last[0], u) else None
            tracker.record(f, g, u)

        bounds = None
        if problem.u_bounds is not None:
            bounds = scipy.optimize.Bounds(*problem.u_bounds)
        options = {"maxiter": self.max_iter, "maxcor": self.history, "gtol": self.gtol,
                   "ftol": self.ftol, "maxfun": max_evaluations}
        status, message, iterations = Status.FAILED, "", 0
        with threadpool_limits(limits=self.blas_threads):
            try:
                res = scipy.optimize.minimize(fun, u0, jac=True, method="L-BFGS-B", bounds=bounds,
                                              callback=callback, options=options)
                iterations, message = int(res.nit), str(res.message)
                if res.status == 0:
                    status = Status.CONVERGED
                elif res.status == 1:
                    status = Status.MAX_ITERATIONS
                elif tracker.n_nonfinite:
                    status = Status.NONFINITE
                elif "ABNORMAL" in message.upper():
                    status = Status.LINE_SEARCH_FAILED
            except StopSolve as stop:
                status, message = stop.status, stop.status.message
                iterations = len(tracker.history) - 1
            except KeyboardInterrupt:
                status, message = Status.INTERRUPTED, Status.INTERRUPTED.message
                iterations = len(tracker.history) - 1
        return tracker.solution(status, iterations, stats={"message": message, "method": method})

    def _run_two_loop(self, tracker, u0, f0, g0, max_evaluations) -> Solution:
        stats = {"method": "two-loop"}
        status, message, iterations = Status.FAILED, "", 0
        with threadpool_limits(limits=self.blas_threads):
            try:
                tracker.record(f0, g0, u0)
                status, message, iterations = _lbfgs_two_loop.minimize(
                    tracker, u0, f0, g0, history=self.history, gtol=self.gtol, ftol=self.ftol,
                    max_iter=self.max_iter, max_evaluations=max_evaluations, stats=stats)
            except StopSolve as stop:
                status, message = stop.status, stop.status.message
                iterations = len(tracker.history) - 1
            except KeyboardInterrupt:
                status, message = Status.INTERRUPTED, Status.INTERRUPTED.message
                iterations = len(tracker.history) - 1
            except SystemError as exc:
                # Ctrl-C landing inside a CasADi call (e.g. in a progress callback) surfaces as
                # "… returned a result with an exception set", the KeyboardInterrupt as its cause
                if not isinstance(exc.__cause__, KeyboardInterrupt):
                    raise
                status, message = Status.INTERRUPTED, Status.INTERRUPTED.message
                iterations = len(tracker.history) - 1
        return tracker.solution(status, iterations, stats=stats | {"message": message})
