"""Bookkeeping shared by the solvers: counted, timed evaluations that keep the best iterate.

A :class:`Tracker` evaluates φ and dφ/du for a solver, counts and times every
evaluation, remembers the best finite iterate, records the objective history,
hands an :class:`ocp.Iterate` to the progress callbacks once per iteration,
stops the solve at its time limit and finally builds the :class:`ocp.Solution`.
It prints nothing: ``verbose=True`` installs a :class:`ProgressPrinter`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from models import capabilities

from .._buffers import all_finite
from ..problem import rollout_divergence
from ..solution import Iterate, Solution, Status
from .base import StopSolve
from .lbfgs_memory import workspace
from .progress import ProgressPrinter

__all__ = ["Evaluation", "Iterate", "Tracker"]


@dataclass(frozen=True)
class Evaluation:
    """One evaluation: u (n_controls,) (a copy, None before the first), φ(u) and dφ/du (n_controls,)."""

    u: np.ndarray | None
    objective: float
    gradient: np.ndarray | None

    def gradient_at(self, u: np.ndarray) -> np.ndarray | None:
        """The gradient of this evaluation if it was made at exactly ``u``, else None."""
        return self.gradient if self.u is not None and np.array_equal(self.u, u) else None


class Tracker:
    """Counts and times evaluations of φ and dφ/du and remembers the best finite iterate.

    Parameters
    ----------
    problem : the :class:`ocp.KeyframeProblem` (its ``functions`` evaluate).
    time_limit : seconds since construction after which :meth:`record` raises
        ``StopSolve(Status.TIME_LIMIT)``, or None.
    callback : called with an :class:`ocp.Iterate` at every :meth:`record`, or None.
    verbose : also print one line per record (a :class:`ProgressPrinter`, called first).
    solver_name : ``Solution.solver`` and the label of the printed lines.
    keep_last_u : keep a copy of every evaluated u in ``last`` (needed by a solver that
        asks :meth:`Evaluation.gradient_at`, as the scipy path). False: copy u only
        into the best iterate's preallocated buffer when it is the best, and keep it
        in ``last`` only when the evaluation was not finite (for the divergence
        diagnosis) — no allocation of size n per evaluation.

    Attributes
    ----------
    time_evaluation, n_evaluations : wall time [s] in, and number of, :meth:`evaluate` calls.
    best_objective, best_u, best_gradient : the finite evaluation with the lowest φ
        (best_u (n_controls,); without ``keep_last_u`` one buffer, overwritten by the next best,
        or the solver's own array while it is lent: ``evaluate(..., borrowed=True)``, :meth:`release`).
    last : the latest :class:`Evaluation` (its ``u`` None for a finite one without ``keep_last_u``).
    history, history_time : φ and elapsed time [s] of every record.
    n_nonfinite : evaluations that returned NaN or inf.
    """

    def __init__(self, problem, time_limit=None, callback=None, verbose=False, solver_name="",
                 keep_last_u=True):
        self.problem = problem
        self.functions = problem.functions
        self.parameters = problem.parameters
        # the problem's own zero-copy callers: their buffers and work vectors are made once
        # per problem, not once per solve (at cloth-50 a work vector is ~100 MB to zero-fill)
        self._objective_gradient = problem._call("objective_gradient")
        self._objective = problem._call("objective")
        self.keep_last_u = keep_last_u
        self._best_buffer = None        # (n_controls,) preallocated home of best_u (keep_last_u False)
        self._best_evaluated = None     # the best_u that evaluate() set (a solver may set its own)
        self._f_out = np.empty(1)       # φ's output buffer when evaluate() is given ``out``
        self.time_limit = time_limit
        self.callbacks = ([ProgressPrinter(solver_name)] if verbose else []) + \
            ([callback] if callback is not None else [])
        self.solver_name = solver_name
        self.t0 = time.perf_counter()
        self.time_evaluation = 0.0
        self.n_evaluations = 0
        self.best_objective = np.inf
        self.best_u = None
        self.best_gradient = None
        self.last = Evaluation(None, math.nan, None)
        self.history = []
        self.history_time = []
        self.n_nonfinite = 0

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def objective(self, u) -> float:
        """φ(u), not counted or timed (for reporting, not for the optimiser)."""
        return float(self._objective(u, self.parameters)[0][0])

    def evaluate(self, u, out=None, check=None, borrowed=False):
        """(φ(u), dφ/du, finite): one counted, timed evaluation through the buffered Function.

        u is read in place (zero-copy); dφ/du is written straight into ``out`` ((n_controls,)
        float64, contiguous) if given, else into a fresh array. ``check(dφ/du) -> bool``, if
        given, replaces the finite test of the gradient (a solver whose own pass over it
        proves it: :func:`ocp.solvers.lbfgs_passes.finite_slope`); it is called only when φ
        is finite. With ``keep_last_u`` u is copied once, for ``last`` and ``best_u`` alike;
        without, only a new best is copied (into one reused buffer) and a non-finite trial
        (for ``last``). ``borrowed``: the caller keeps u unchanged until it calls
        :meth:`release` on it, so a new best is kept by reference, not copied.
        """
        t = time.perf_counter()
        f, g = self._objective_gradient(u, self.parameters, out=None if out is None else (self._f_out, out))
        f, g = float(f[0]), g if out is None else out      # ``out`` itself, not a view of it
        self.time_evaluation += time.perf_counter() - t
        self.n_evaluations += 1
        finite = math.isfinite(f) and (all_finite(g) if check is None else bool(check(g)))
        best = finite and f < self.best_objective
        if self.keep_last_u or not finite:
            u = np.array(u, float)
            if best:
                self.best_u = u
            self.last = Evaluation(u, f, g)
        else:
            if best:
                self.best_u = u if borrowed else self._keep_best(u)
            self.last = Evaluation(None, f, g)
        if best:
            self.best_objective, self.best_gradient = f, g
            self._best_evaluated = self.best_u          # φ(best_u) = best_objective, from this evaluation
        if not finite:
            self.n_nonfinite += 1
        return f, g, finite

    def release(self, u) -> None:
        """The caller is about to overwrite ``u``, evaluated with ``borrowed=True``: if the best
        iterate is kept there, copy it into the tracker's own buffer first."""
        if self.best_u is u:
            self.best_u = self._keep_best(u)
            if self._best_evaluated is u:
                self._best_evaluated = self.best_u

    def _keep_best(self, u) -> np.ndarray:
        """u copied into the reused best-iterate buffer (allocated at the first best)."""
        if self._best_buffer is None:
            self._best_buffer = workspace(self.problem.n_controls)
        np.copyto(self._best_buffer, np.reshape(u, -1))
        return self._best_buffer

    def record(self, f, g=None, u=None, grad_norm=None):
        """One history entry (call once at the start and once per iteration).

        grad_norm : ‖g‖∞ if the solver has it already (saves two passes over g), else None.
        """
        self.history.append(float(f))
        self.history_time.append(self.elapsed())
        if self.callbacks:
            if grad_norm is not None:
                gnorm = float(grad_norm)
            else:
                g = None if g is None else np.asarray(g)
                gnorm = float(max(g.max(), -g.min())) if g is not None and len(g) else float("nan")
            iterate = Iterate(len(self.history) - 1, float(f), gnorm, self.elapsed(),
                              self.time_evaluation / max(self.n_evaluations, 1),
                              None if u is None else np.array(u, float),
                              time_evaluation=self.time_evaluation, n_evaluations=self.n_evaluations)
            for callback in self.callbacks:
                callback(iterate)
        if self.time_limit is not None and self.elapsed() > self.time_limit:
            raise StopSolve(Status.TIME_LIMIT)

    def solution(self, status: Status, iterations: int, u_final=None, stats=None) -> Solution:
        """The :class:`ocp.Solution` of the best iterate (else ``u_final``, else zeros)."""
        problem = self.problem
        u = self.best_u if self.best_u is not None else u_final
        if u is None:
            u = np.zeros(problem.n_controls)
        wall = self.elapsed()
        traj = problem.simulate(u, check=False)
        # φ of the best iterate is known from its evaluation (the objective and the
        # objective-gradient Functions compute φ by the same operations: the tests check
        # they agree bit for bit); a point the solver set itself is evaluated
        f = self.best_objective if u is not None and u is self._best_evaluated else self.objective(u)
        stats = dict(stats or {})
        if self.n_nonfinite and self.last.u is not None:
            self._explain_divergence(stats)
        diverged = rollout_divergence(problem, traj.q)
        if diverged is not None:
            # Finite but absurd (|x| ~ 1e99 m) is divergence too, never CONVERGED.
            status = Status.NONFINITE
            stats["first_nonfinite_step"] = diverged.step
            stats["message"] = f"{diverged} (the rollout of the returned controls)"
        if diverged is None:
            self._check_linear_solves(u, traj, stats)
        stats.setdefault("time_evaluation", self.time_evaluation)
        stats["time_optimizer"] = max(wall - stats["time_evaluation"], 0.0)
        stats["optimizer_share"] = stats["time_optimizer"] / wall if wall > 0 else 0.0
        stats["n_nonfinite"] = self.n_nonfinite
        return Solution(
            u=problem.shaped_u(u), x=traj.x, v=traj.v, objective=f,
            keyframe_errors=problem.keyframe_errors(trajectory=traj), iterations=int(iterations),
            n_evaluations=int(stats.get("n_evaluations", self.n_evaluations)), wall_time=wall,
            status=status, history=np.array(self.history), history_time=np.array(self.history_time),
            solver=self.solver_name, stats=stats)

    def _check_linear_solves(self, u, traj, stats: dict) -> None:
        """For a model whose step solves a linear system iteratively (an implicit cloth with CG):
        the worst relative residual of the returned rollout in ``stats["linear_residual_max"]``;
        the model warns, naming the step and the fix, where a step missed its tolerance."""
        model, problem = self.problem.model, self.problem
        caps = capabilities(model)
        if not caps.iterative_linear_solve:
            return
        n, d = model.n_particles, model.dim
        forces = problem.controls.apply(problem.shaped_u(u), problem.n_steps, n, d).reshape(problem.n_steps, n * d)
        if problem.exogenous is not None:
            forces = forces + problem.exogenous.T
        stats["linear_residual_max"] = float(np.max(caps.linear_residuals(traj.q, forces, problem.dt), initial=0.0))

    def _explain_divergence(self, stats: dict) -> None:
        """Name the step at which the last (non-finite) trial rollout diverged, in ``stats``."""
        problem = self.problem
        step = problem.first_nonfinite_step(self.last.u)
        if step is not None:
            stats["first_nonfinite_step"] = step
            stats["message"] = (f"{stats.get('message', '')}; a trial rollout diverged at step {step} "
                                f"(t = {step * problem.dt:g} s): a smaller dt or an implicit "
                                "integrator avoids this").lstrip("; ")

