"""Bookkeeping shared by the solvers: counted, timed evaluations that keep the best iterate."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..solution import Solution, Status


@dataclass(frozen=True)
class Iterate:
    """What a progress callback receives once per iteration.

    iteration : count so far.  objective : φ.  grad_norm : ‖dφ/du‖∞ (NaN if unknown).
    time : seconds since the solve started.  time_per_evaluation : mean seconds per evaluation.
    u : flat controls of this iterate (a copy).
    """

    iteration: int
    objective: float
    grad_norm: float
    time: float
    time_per_evaluation: float
    u: np.ndarray


class StopSolve(Exception):
    """Raised inside a solver's callback to stop with a status."""

    def __init__(self, status: Status):
        super().__init__(status.message)
        self.status = status


class BufferedCall:
    """Call a CasADi Function (u, p) -> outputs through preallocated numpy buffers.

    Passing numpy arrays to a Function converts every entry (measured ~100 ns per
    double in and ~45 ns out, more than the compiled gradient of a 50×50 cloth);
    ``Function.buffer`` reads and writes the arrays in place instead.
    Returns the outputs as new arrays.
    """

    def __init__(self, fn, p):
        self.fn = fn
        self.u = np.zeros(fn.nnz_in(0))
        self.p = np.array(p, dtype=float)
        self.out = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        try:
            self.buf, self.trigger = fn.buffer()
            self.buf.set_arg(0, memoryview(self.u))
            self.buf.set_arg(1, memoryview(self.p))
            for i, o in enumerate(self.out):
                self.buf.set_res(i, memoryview(o))
        except (AttributeError, RuntimeError, NotImplementedError):
            self.trigger = None

    def __call__(self, u):
        if self.trigger is None:
            res = self.fn(u, self.p)
            res = res if isinstance(res, (list, tuple)) else [res]
            return [np.asarray(r, dtype=float).ravel() for r in res]
        self.u[:] = u
        self.trigger()
        return [o.copy() for o in self.out]


class Tracker:
    """Counts and times evaluations of φ and dφ/du and remembers the best finite iterate."""

    def __init__(self, problem, time_limit=None, callback=None, verbose=False, solver_name=""):
        self.problem = problem
        self.fg_fn = problem.functions.objective_gradient
        self.fg_call = BufferedCall(self.fg_fn, problem.parameters)
        self.f_fn = problem.functions.objective
        self.p = problem.parameters
        self.time_limit = time_limit
        self.callback = callback
        self.verbose = verbose
        self.solver_name = solver_name
        self.t0 = time.perf_counter()
        self.t_eval = 0.0
        self.n_eval = 0
        self.best_f = np.inf
        self.best_u = None
        self.best_g = None
        self.last = (None, np.nan, None)
        self.history = []
        self.history_time = []
        self.n_nonfinite = 0

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def fg(self, u):
        t = time.perf_counter()
        f, g = self.fg_call(u)
        f = float(f[0])
        self.t_eval += time.perf_counter() - t
        self.n_eval += 1
        finite = np.isfinite(f) and np.all(np.isfinite(g))
        if finite and f < self.best_f:
            self.best_f, self.best_u, self.best_g = f, np.array(u, float), g
        if not finite:
            self.n_nonfinite += 1
        self.last = (np.array(u, float), f, g)
        return f, g, finite

    def f(self, u):
        t = time.perf_counter()
        f = float(self.f_fn(u, self.p))
        self.t_eval += time.perf_counter() - t
        self.n_eval += 1
        if np.isfinite(f) and f < self.best_f:
            self.best_f, self.best_u = f, np.array(u, float)
        return f

    def record(self, f, g=None, u=None):
        """One history entry (call once at the start and once per iteration)."""
        self.history.append(float(f))
        self.history_time.append(self.elapsed())
        it = len(self.history) - 1
        gnorm = float(np.max(np.abs(g))) if g is not None and len(g) else float("nan")
        tpe = self.t_eval / max(self.n_eval, 1)
        if self.verbose:
            if it == 0:
                print(f"{self.solver_name:>6} {'iter':>5} {'objective':>13} {'|grad|inf':>10} "
                      f"{'time [s]':>9} {'s/eval':>9}")
            print(f"{'':>6} {it:5d} {f:13.6e} {gnorm:10.3e} {self.elapsed():9.2f} {tpe:9.2e}",
                  flush=True)
        if self.callback is not None:
            self.callback(Iterate(it, float(f), gnorm, self.elapsed(), tpe,
                                  None if u is None else np.array(u, float)))
        if self.time_limit is not None and self.elapsed() > self.time_limit:
            raise StopSolve(Status.TIME_LIMIT)

    def solution(self, status: Status, iterations: int, u_final=None, stats=None) -> Solution:
        problem = self.problem
        u = self.best_u if self.best_u is not None else u_final
        if u is None:
            u = np.zeros(problem.n_controls)
        wall = self.elapsed()
        traj = problem.simulate(u, check=False)
        f = float(self.f_fn(u, self.p))
        stats = dict(stats or {})
        if self.n_nonfinite and self.last[0] is not None:
            step = problem.first_nonfinite_step(self.last[0])
            if step is not None:
                stats["first_nonfinite_step"] = step
                stats["message"] = (f"{stats.get('message', '')}; a trial rollout diverged at step {step} "
                                    f"(t = {step * problem.dt:g} s): a smaller dt or an implicit "
                                    "integrator avoids this").lstrip("; ")
        stats.setdefault("time_evaluation", self.t_eval)
        stats["time_optimizer"] = max(wall - stats["time_evaluation"], 0.0)
        stats["optimizer_share"] = stats["time_optimizer"] / wall if wall > 0 else 0.0
        stats["n_nonfinite"] = self.n_nonfinite
        return Solution(
            u=problem.shaped_u(u), x=traj.x, v=traj.v, objective=f,
            keyframe_errors=problem.keyframe_errors(trajectory=traj), iterations=int(iterations),
            n_evaluations=int(stats.get("n_evaluations", self.n_eval)), wall_time=wall,
            status=status, history=np.array(self.history), history_time=np.array(self.history_time),
            solver=self.solver_name, stats=stats)
