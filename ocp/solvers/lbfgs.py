"""L-BFGS: scipy's L-BFGS-B (Zhu, Byrd, Lu & Nocedal), the original paper's optimiser,
or, for problems without bounds, a lean L-BFGS.

Single shooting: each evaluation is one forward rollout storing q_0 … q_N and
one reverse sweep (the adjoint q̂_n) giving dφ/du.

The lean method (``method="lean"``) is an L-BFGS for problems without bounds,
written from the textbook: the direction d = −H_k g_k of the L-BFGS matrix
through its compact representation (:mod:`ocp.solvers.lbfgs_memory`), and a
step satisfying the strong Wolfe conditions (:mod:`ocp.solvers.line_search`).
Without bounds, L-BFGS-B's generalised Cauchy point and subspace minimisation
are wasted work; here an iteration is two passes over the 2m stored vectors
(the second also writing the first trial point x + d and gᵀd), one ``ddot``
per evaluation (the line search's slope, which is also the gradient's finite
test) and one fused pass over the accepted trial that gives the memory its
pair (s, y, sᵀy, yᵀy, sᵀs, ‖g‖∞) (:mod:`ocp.solvers.lbfgs_passes`). Everything is
in place on preallocated arrays: the evaluations write their gradients into
a reused pool, and the tracker borrows the trial buffer instead of copying a
new best point, so nothing of size n is allocated per iteration after the
first few (timings: benchmarks/README.md). The blocked passes add the partial
sums of the dot products in another order than whole-vector BLAS calls, so
the iterates agree with an unfused implementation to round-off, not bit for
bit (tests/test_lbfgs_fused.py).

Its stopping tests are those of the scipy path (L-BFGS-B's): the largest
gradient entry <= gtol (the projected gradient is the gradient without
bounds); the relative decrease (f_k − f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <=
ftol (also met when the full step cannot change f beyond its round-off); the
iteration limit; the evaluation limit. A trial step whose objective or
gradient is NaN or inf is never accepted. If the line search fails along a
quasi-Newton direction the pairs are dropped and the iteration is retried
along −γ g (as L-BFGS-B restarts); a failure along it ends the solve with
LINE_SEARCH_FAILED (NONFINITE if every trial was non-finite).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import blas
from threadpoolctl import threadpool_limits

from .. import _checks
from ..solution import Solution, Status
from .base import AbstractSolver, renamed_field, stopping_status
from .lbfgs_memory import Memory, workspace
from .lbfgs_passes import GradientPool
from .line_search import MAX_LINE_SEARCH, LineSearch
from .tracking import Tracker

__all__ = ["LBFGS"]

METHODS = ("auto", "scipy", "two-loop", "lean")   # "two-loop": the former name of "lean"
# stats["method"] of each method that runs ("two-loop" for the lean one, as results have always said)
_STATS_METHOD = {"scipy": "scipy", "lean": "two-loop"}

# The value handed to L-BFGS-B for a non-finite evaluation, so that its line search
# backs off: above every finite objective seen, (|best φ| + 1) × BACKOFF_SCALE, or
# BACKOFF_WITHOUT_FINITE while none has been seen.
BACKOFF_SCALE = 1e6
BACKOFF_WITHOUT_FINITE = 1e300

# The default evaluation budget: max(EVALUATIONS_PER_ITERATION × max_iter, MIN_EVALUATIONS).
EVALUATIONS_PER_ITERATION = 10
MIN_EVALUATIONS = 100

_GTOL_MESSAGE = "converged: the largest gradient entry is below gtol"
_FTOL_MESSAGE = "converged: the relative decrease of the objective is below ftol"
_ROUNDOFF_MESSAGE = ("converged: the full step cannot decrease the objective beyond its round-off "
                     "(relative decrease below ftol)")
_MAX_ITER_MESSAGE = "stopped: the iteration limit (max_iter) was reached"
_MAX_EVALUATIONS_MESSAGE = "stopped: the evaluation limit (max_evaluations) was reached"

_ddot, _idamax = blas.ddot, blas.idamax


@renamed_field("history", "history_length")
@dataclass(frozen=True)
class LBFGS(AbstractSolver):
    """Settings of the L-BFGS solver.

    Attributes
    ----------
    max_iter : iteration limit.
    history_length : number of correction pairs m kept (scipy's ``maxcor``).
        ``history=`` is its deprecated name.
    gtol : stop when the projected gradient's largest entry is below this.
    ftol : stop when the relative decrease of φ is below this.
    max_evaluations : limit on evaluations of φ and dφ/du; None (default) for
        max(10 × max_iter, 100) (:attr:`evaluation_budget`).
    time_limit : seconds, or None; the best iterate so far is returned.
    verbose : print one line per iteration (:class:`ocp.solvers.progress.ProgressPrinter`).
    callback : called with an :class:`ocp.Iterate` after each iteration.
    blas_threads : BLAS threads during the solve (1 is much faster for L-BFGS-B's
        small dense products on a shared machine).
    codegen : evaluate φ and dφ/du through generated C, compiled once and cached
        (default; much faster than CasADi's VM, and the compile is paid back in
        a few evaluations: benchmarks/README.md). Without a C compiler it warns
        once and uses the VM. False: always the VM.
    method : "auto" (default): the lean L-BFGS when the problem has no bounds
        (``problem.u_bounds is None``), scipy's L-BFGS-B when it has.
        "scipy": always L-BFGS-B (the paper's optimiser). "lean": always the
        lean L-BFGS, the compact representation of the L-BFGS matrix (Byrd,
        Nocedal & Schnabel Thm 2.2, the matrix of N&W's two-loop recursion,
        Alg. 7.4) with a strong-Wolfe line search (N&W Alg. 3.5/3.6), for
        problems without bounds only (ValueError otherwise); "two-loop" is
        another name for it. Both methods stop on the same tests (gtol, ftol,
        max_iter, max_evaluations) and reach the same optima; the lean one
        costs less per iteration (benchmarks/README.md).
        ``stats["method"]`` says which one ran ("scipy" or "two-loop"); the
        lean method also reports ``n_skipped_updates`` and ``n_restarts``.
    """

    max_iter: int = 500
    history_length: int = 10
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
        _checks.boolean("LBFGS.codegen", self.codegen)
        _checks.boolean("LBFGS.verbose", self.verbose)
        _checks.integer("LBFGS.history_length", self.history_length, minimum=1)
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
            close = difflib.get_close_matches(self.method, METHODS, n=1)
            hint = (_checks.suggest(self.method, METHODS) if close else
                    f"; valid names: {', '.join(METHODS)} ('two-loop' is another name for 'lean')")
            raise ValueError(f"unknown LBFGS.method {self.method!r}{hint}")

    @property
    def evaluation_budget(self) -> int:
        """The evaluation limit in force: ``max_evaluations``, or max(10 × max_iter, 100)."""
        return self.max_evaluations or max(EVALUATIONS_PER_ITERATION * self.max_iter, MIN_EVALUATIONS)

    def method_for(self, problem) -> str:
        """The method that runs on ``problem``: "scipy" or "lean"."""
        bounded = problem.u_bounds is not None
        if self.method in ("lean", "two-loop") and bounded:
            raise ValueError(f"LBFGS(method={self.method!r}) handles problems without bounds only, and this "
                             "problem has u_bounds. Use LBFGS(method='auto') or LBFGS(method='scipy') "
                             "(L-BFGS-B, which imposes the bounds), or drop the bounds with "
                             "problem.replace(u_bounds=None)")
        if self.method == "auto":
            return "scipy" if bounded else "lean"
        return "lean" if self.method == "two-loop" else self.method

    def run(self, problem, u0: np.ndarray) -> Solution:
        if problem.force_limit is not None:
            raise ValueError(f"L-BFGS-B handles box bounds only and cannot impose the force limit "
                             f"‖(C_n u)_i‖ <= {problem.force_limit} (problem.force_limit). Solve with "
                             "ocp.Ipopt() (either transcription), or replace the limit by box bounds: "
                             "problem.replace(force_limit=None, u_bounds=(-F, F)) with "
                             "F = force_limit / sqrt(dim) keeps every force inside the ball")
        method = self.method_for(problem)
        stats = {"method": _STATS_METHOD[method]}
        # the scipy path asks the tracker for the gradient at L-BFGS-B's point (last.u);
        # the lean path keeps its own iterate, so only the best u is copied
        tracker = Tracker(problem, self.time_limit, self.callback, self.verbose, self.name,
                          keep_last_u=method == "scipy")
        f0, g0, finite0 = tracker.evaluate(u0)
        if not finite0:
            return tracker.solution(Status.NONFINITE, 0, u0, {"message": "non-finite objective at u0"} | stats)
        run = self._run_lean if method == "lean" else self._run_scipy
        with threadpool_limits(limits=self.blas_threads), stopping_status() as stop:
            tracker.record(f0, g0, u0)
            status, message, iterations = run(tracker, u0, f0, g0, stats)
        if stop.status is not None:
            status, message, iterations = stop.status, stop.status.message, len(tracker.history) - 1
        return tracker.solution(status, iterations, stats=stats | {"message": message})

    def _run_scipy(self, tracker: Tracker, u0: np.ndarray, f0: float, g0: np.ndarray,
                   stats: dict) -> tuple[Status, str, int]:
        """scipy's L-BFGS-B from u0 (recorded; L-BFGS-B evaluates it again): (status, message, iterations)."""
        import scipy.optimize  # here, not at the top: ~0.3 s that import ocp need not pay

        problem = tracker.problem

        def fun(u):
            f, g, finite = tracker.evaluate(u)
            if not finite:
                # Make the line search back off: a value above every finite one seen,
                # and the last good gradient so the direction stays sane.
                best = tracker.best_objective
                big = (abs(best) + 1.0) * BACKOFF_SCALE if np.isfinite(best) else BACKOFF_WITHOUT_FINITE
                g = tracker.best_gradient if tracker.best_gradient is not None else np.zeros_like(u)
                return big, g
            return f, g

        def callback(intermediate_result):
            u = intermediate_result.x
            tracker.record(float(intermediate_result.fun), tracker.last.gradient_at(u), u)

        bounds = None if problem.u_bounds is None else scipy.optimize.Bounds(*problem.u_bounds)
        options = {"maxiter": self.max_iter, "maxcor": self.history_length, "gtol": self.gtol,
                   "ftol": self.ftol, "maxfun": self.evaluation_budget}
        res = scipy.optimize.minimize(fun, u0, jac=True, method="L-BFGS-B", bounds=bounds,
                                      callback=callback, options=options)
        message = str(res.message)
        if res.status == 0:
            status = Status.CONVERGED
        elif res.status == 1:
            status = Status.MAX_ITERATIONS
        elif tracker.n_nonfinite:
            status = Status.NONFINITE
        elif "ABNORMAL" in message.upper():
            status = Status.LINE_SEARCH_FAILED
        else:
            status = Status.FAILED
        return status, message, int(res.nit)

    def _run_lean(self, tracker: Tracker, u0: np.ndarray, f0: float, g0: np.ndarray,
                  stats: dict) -> tuple[Status, str, int]:
        """The lean L-BFGS from u0 (φ = f0, ∇φ = g0, recorded): (status, message, iterations)."""
        return minimise_lean(tracker, u0, f0, g0, history_length=self.history_length,
                             gtol=self.gtol, ftol=self.ftol, max_iter=self.max_iter,
                             max_evaluations=self.evaluation_budget, stats=stats)


# ---------------------------------------------------------------------------- the lean method
def minimise_lean(tracker, u0: np.ndarray, f0: float, g0: np.ndarray, *, history_length: int, gtol: float,
                  ftol: float, max_iter: int, max_evaluations: int, stats: dict | None = None):
    """Minimise φ from u0 (where φ = f0, ∇φ = g0, already recorded) without bounds.

    Calls ``tracker.evaluate`` for every evaluation and ``tracker.record`` once
    per iteration (which may raise StopSolve; the caller handles it and
    KeyboardInterrupt). ``stats``, if given, is kept up to date as the solve
    runs (so it is complete even when it is stopped): n_skipped_updates (pairs
    that failed the curvature test), n_restarts (times the pairs were dropped).
    Returns (status, message, iterations).
    """
    n = u0.size
    memory = Memory(history_length, n)
    x = workspace(n)                              # the iterate x_k
    x[:] = u0
    x_next = workspace(n)                         # trial buffer; becomes x_{k+1} on acceptance
    d = workspace(n)
    gradients = GradientPool(n, workspace)        # the evaluations' gradients: reused, never allocated per iteration
    f, g = float(f0), g0
    iterations = 0
    stats = {} if stats is None else stats
    stats.update(n_skipped_updates=0, n_restarts=0)

    def in_use():                                 # the tracker's best gradient must survive the reuse
        return (getattr(tracker, "best_gradient", None),)

    if _max_abs(g) <= gtol:
        return Status.CONVERGED, _GTOL_MESSAGE, 0
    while True:
        if iterations >= max_iter:
            return Status.MAX_ITERATIONS, _MAX_ITER_MESSAGE, iterations
        budget = min(MAX_LINE_SEARCH, max_evaluations - tracker.n_evaluations)
        if budget <= 0:
            return Status.MAX_ITERATIONS, _MAX_EVALUATIONS_MESSAGE, iterations
        # the very first step, along −g, has unit length (as L-BFGS-B's); a step along
        # −H g (H⁰ = γ I once a pair has been seen, even after the pairs were dropped) has
        # t = 1, and then the direction's second pass also writes the first trial x + d
        slope0, trial_step = _descent_direction(memory, g, d, x, x_next, stats, tracker.release)
        t1 = 1.0 if memory.gamma is not None else 1.0 / math.sqrt(-slope0)
        search = LineSearch(tracker.evaluate, x, d, f, slope0, budget, x_next, trial_step=trial_step,
                            g0=g, gradients=gradients, in_use=in_use, release=tracker.release,
                            slope_tests_gradient=True)
        step, f_new, g_new, kind = search.search(t1)
        if kind == "roundoff":
            return Status.CONVERGED, _ROUNDOFF_MESSAGE, iterations
        if kind == "failed":
            end = _after_failed_search(tracker, memory, search, max_evaluations, stats)
            if end is None:
                continue                              # retry along −γ g with no pairs
            return (*end, iterations)
        x_new = search.point(step)                    # x_next holds x + t d
        if not memory.push(step, d, g_new, g):        # s, y, their products and ‖g_new‖∞ in one pass
            stats["n_skipped_updates"] += 1
        x, x_next = x_new, x                          # swap buffers: no copy
        f_old, f, g = f, f_new, g_new
        iterations += 1
        grad_norm = memory.gradient_norm              # ‖g‖∞, from the same pass
        tracker.record(f, g, x, grad_norm=grad_norm)
        if grad_norm <= gtol:
            return Status.CONVERGED, _GTOL_MESSAGE, iterations
        if (f_old - f) <= ftol * max(abs(f_old), abs(f), 1.0):
            return Status.CONVERGED, _FTOL_MESSAGE, iterations


def _max_abs(g: np.ndarray) -> float:
    """‖g‖∞ in one pass, no temporary."""
    return abs(float(g[_idamax(g)])) if g.size else 0.0


def _descent_direction(memory: Memory, g: np.ndarray, d: np.ndarray, x: np.ndarray, trial: np.ndarray,
                       stats: dict, release) -> tuple[float, float | None]:
    """d = −H g, or −g after dropping the pairs if that is no descent direction.

    Returns (gᵀd < 0, the step whose point x + t d the trial buffer holds, or None):
    with H⁰ = γ I known the first trial is t = 1, written by the direction's own pass
    (after ``release(trial)``: the tracker's best point may be kept there).
    """
    t1 = 1.0 if memory.gamma is not None else None
    if t1 is not None:
        release(trial)                            # the tracker may keep its best point there
        slope0 = memory.direction(g, d, x, trial, t1)
    else:
        slope0 = memory.direction(g, d)
    if not (slope0 < 0.0) or not math.isfinite(slope0):
        # not a descent direction (round-off in a badly conditioned memory): steepest descent
        memory.clear()
        memory.gamma = None
        stats["n_restarts"] += 1
        np.negative(g, out=d)
        return _ddot(g, d), None
    return slope0, t1


def _after_failed_search(tracker, memory: Memory, search: LineSearch, max_evaluations: int,
                         stats: dict) -> tuple[Status, str] | None:
    """After a line search found no step: None to retry along −γ g (the pairs dropped), else (status, message)."""
    if tracker.n_evaluations >= max_evaluations:
        return Status.MAX_ITERATIONS, f"{_MAX_EVALUATIONS_MESSAGE} in a line search"
    if memory.count:
        memory.clear()
        stats["n_restarts"] += 1
        return None
    all_nonfinite = search.nonfinite == search.evaluations
    message = ("the line search found no decrease along the steepest-descent direction"
               + (" (every trial was non-finite)" if all_nonfinite else ""))
    status = Status.NONFINITE if search.nonfinite and all_nonfinite else Status.LINE_SEARCH_FAILED
    return status, message
