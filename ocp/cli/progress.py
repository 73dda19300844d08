"""Live progress of a solve on the command line: one line per iteration, and periodic saves.

:class:`Progress` is a solver ``callback`` (it receives an :class:`ocp.Iterate`
per iteration), built on :class:`ocp.solvers.progress.ProgressPrinter` with
its own columns. Before the first line it prints what the columns mean
(:data:`LEGEND`) and how long the set-up took (building, compiling, IPOPT's
problem set-up: everything before the first iterate). Each line shows the
iteration, the objective φ, the gradient's largest entry ‖dφ/du‖∞ (IPOPT does
not report it: "-"), the largest keyframe error (in m, or m/s for velocity
keyframes), the wall time of the last iteration and the elapsed time::

    [lbfgs] columns: iter = iteration/limit; objective = φ; |grad|inf = largest |dφ/du| ...
    [lbfgs]  iter     objective  |grad|inf    kf error    s/iter   elapsed
    [lbfgs]  0/40  6.996953e+02   2.00e+00   7.996e+00  2.49e-04      0.0s

The keyframe error needs one extra forward simulation. It is computed only
while that extra work stays below ``error_budget`` (10 %) of the elapsed time,
so a long solve is never slowed by more than that; otherwise the last value is
shown, marked with "~".

It also remembers the best iterate seen and, every ``save_every`` seconds,
hands it to ``on_save`` so that a long solve is saved while it runs.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np

from ..solvers.progress import Column, ProgressPrinter

__all__ = ["LEGEND", "Progress"]

#: The header line that explains the columns.
LEGEND = ("columns: iter = iteration/limit; objective = φ; |grad|inf = largest |dφ/du| ('-': the solver does "
          "not report it); kf error = largest keyframe error [m, or m/s for velocity keyframes] ('~': not "
          "recomputed, the last value, to keep the extra simulation under 10 % of the time); s/iter = wall "
          "time of the last iteration [s]; elapsed since the solve started")


class Progress(ProgressPrinter):
    """Solver callback printing a line per iteration and saving the best iterate periodically.

    Parameters
    ----------
    problem : the :class:`ocp.KeyframeProblem` being solved (for keyframe errors).
    label : shown as "[label] " at the start of every line (e.g. the solver name).
    quiet : print nothing (saving still happens).
    stream : where lines go (default ``sys.stderr``).
    max_iter : shown as "iteration/max_iter" when given.
    save_every : seconds between calls of ``on_save``; None for never.
    on_save : ``on_save(progress)`` with this object (``best_u``, ``history`` …).
    error_budget : largest share of the elapsed time spent on keyframe errors.

    Attributes
    ----------
    best_u : flat controls (n_controls,) of the lowest objective seen, or None.
    best_objective : its φ.
    history, history_time : objective and elapsed time [s] of every iteration seen.
    n_saves : periodic saves made.
    """

    def __init__(self, problem, *, label: str = "", quiet: bool = False, stream: TextIO | None = None,
                 max_iter: int | None = None, save_every: float | None = None,
                 on_save: Callable | None = None, error_budget: float = 0.1):
        self.problem = problem
        self.quiet = quiet
        self.max_iter = max_iter
        self.save_every = save_every
        self.on_save = on_save
        self.error_budget = error_budget
        self.best_u = None
        self.best_objective = math.inf
        self.history: list[float] = []
        self.history_time: list[float] = []
        self.n_saves = 0
        self.last_error = math.nan
        self._t_error = 0.0
        self._last_cost = math.inf
        self._t0 = time.perf_counter()
        self._last_save = self._t0
        self._header = False
        self._last_time = None
        super().__init__(label, sys.stderr if stream is None else stream, columns=self._columns(),
                         separator="  ")

    # ------------------------------------------------------------------ callback
    def __call__(self, it) -> None:
        self.history.append(float(it.objective))
        self.history_time.append(float(it.time))
        if it.u is not None and np.isfinite(it.objective) and it.objective < self.best_objective:
            self.best_objective, self.best_u = float(it.objective), np.array(it.u, float)
        if not self.quiet:
            if not self._header:
                self._header = True
                prefix = self.prefix(False)
                self.write(f"{prefix}first iterate after {it.time:.1f} s (solver set-up and first evaluation)")
                self.write(prefix + LEGEND)
                self.write(self.header())
            self.write(self.line(it))
        self._last_time = float(it.time)
        now = time.perf_counter()
        if self.save_every is not None and self.on_save is not None and self.best_u is not None \
                and now - self._last_save >= self.save_every:
            self._last_save = now
            try:
                self.on_save(self)
                self.n_saves += 1
            except Exception as exc:  # a failed save must not end the solve
                self.write(f"{self.prefix(False)}warning: periodic save failed: {exc}")

    # ------------------------------------------------------------------ keyframe errors
    def keyframe_error(self, it) -> tuple[float, bool]:
        """(largest keyframe error [m], fresh?) for this iterate, within the time budget."""
        elapsed = time.perf_counter() - self._t0
        if it.u is None:
            return self.last_error, False
        cheap = self._last_cost < 2e-3  # [s]: always worth it
        if not cheap and self._t_error > self.error_budget * elapsed and not math.isnan(self.last_error):
            return self.last_error, False
        t = time.perf_counter()
        # check=False: a diverging iterate shows its (huge or NaN) error; the solver reports the divergence
        errors = self.problem.keyframe_errors(trajectory=self.problem.simulate(it.u, check=False))
        self._last_cost = time.perf_counter() - t
        self._t_error += self._last_cost
        self.last_error = float(np.max(errors)) if errors.size else math.nan
        return self.last_error, True

    # ------------------------------------------------------------------ lines
    def prefix(self, header: bool) -> str:
        """The start of the header and of every line: "[label] ", or nothing without a label."""
        return f"[{self.label}] " if self.label else ""

    def _columns(self) -> tuple[Column, ...]:
        width = max(len(str(self.max_iter)) * 2 + 1 if self.max_iter else 5, 4)  # fits "max_iter/max_iter"
        return (Column("iter", width, self._count),
                Column("objective", 12, lambda it: f"{it.objective:12.6e}"),
                Column("|grad|inf", 9, lambda it: f"{it.grad_norm:9.2e}" if np.isfinite(it.grad_norm)
                       else f"{'-':>9}"),
                Column("kf error", 10, self._error_cell),
                Column("s/iter", 8, self._iteration_time),
                Column("elapsed", 8, lambda it: f"{it.time:7.1f}s"))

    def _iteration_time(self, it) -> str:
        """Wall time since the previous iterate [s] ("-" for the first one, which is the start)."""
        if self._last_time is None:
            return f"{'-':>8}"
        return f"{max(float(it.time) - self._last_time, 0.0):8.2e}"

    def _count(self, it) -> str:
        return f"{it.iteration}/{self.max_iter}" if self.max_iter else f"{it.iteration}"

    def _error_cell(self, it) -> str:
        err, fresh = self.keyframe_error(it)
        return f"{'~' if not fresh else '':>1}{err:9.3e}" if np.isfinite(err) else f"{'-':>10}"
