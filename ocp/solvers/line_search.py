"""A line search for the strong Wolfe conditions along a descent direction.

Written from J. Nocedal & S. J. Wright, *Numerical Optimization*, 2nd ed.,
Springer 2006 ("N&W"), not from any library's code: the **bracketing** phase
(N&W Alg. 3.5) and its **zoom** (Alg. 3.6) with safeguarded cubic
interpolation (eq. 3.59) return a step t along d from x satisfying the strong
Wolfe conditions (eq. 3.7) on the line function line(t) = φ(x + t d):

    line(t) <= line(0) + c₁ t line'(0)    and    |line'(t)| <= c₂ |line'(0)|,

with c₁ = 1e-4, c₂ = 0.9. A trial whose objective or gradient is NaN or inf
is treated as "too long": the search backs off towards the last good step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from scipy.linalg import blas

from .lbfgs_passes import finite_slope

__all__ = ["C1", "C2", "MAX_LINE_SEARCH", "LineSearch"]

C1 = 1e-4              # sufficient decrease (Armijo) constant, N&W eq. 3.7a
C2 = 0.9               # curvature constant, N&W eq. 3.7b (0.9 is their choice for quasi-Newton)
MAX_LINE_SEARCH = 20   # evaluations per line search
EXTRAPOLATE = (1.1, 4.0)   # the next bracketing trial lies in [t + 1.1 Δ, t + 4 Δ], Δ = t_i − t_{i−1}
SAFEGUARD = 0.01       # zoom: an interpolated step keeps 1 % of the interval away from either end
XTOL = 0.1             # zoom: stop with t_lo once the interval is this narrow relative to t (as
                       # Moré–Thuente's xtol); t_lo has sufficient decrease, the curvature condition
                       # is given up (in sharp nonconvex valleys it can take many evaluations)
COLLAPSED = 1e-14      # zoom: stop once the interval is this narrow relative to t (round-off)
SHRINK = 0.66          # zoom: bisect when two steps shrank the interval by less than this (Moré–Thuente's rule)
BACKOFF = 0.2          # zoom: after a non-finite trial, t = t_lo + 0.2 (t_hi − t_lo)
MAX_STEP = 1e10        # bracketing never tries a step longer than this (times the first trial)
ROUNDOFF = 16 * float(np.finfo(float).eps)   # a predicted change |t line'(0)| below this × |φ(0)| is round-off

_ddot, _daxpy = blas.ddot, blas.daxpy


class Trial(NamedTuple):
    """One point of the line: step t, line(t) = φ(x + t d), line'(t) = gᵀd and g = ∇φ there (None at t = 0)."""

    step: float
    f: float
    slope: float
    g: np.ndarray | None


def _cubic_min(a, fa, da, b, fb, db):
    """Minimiser of the cubic through (a, fa, fa') and (b, fb, fb') (N&W eq. 3.59), or None."""
    if a == b:
        return None
    d1 = da + db - 3.0 * (fa - fb) / (a - b)
    disc = d1 * d1 - da * db
    if not (disc >= 0.0) or not math.isfinite(disc):
        return None
    d2 = math.copysign(math.sqrt(disc), b - a)
    den = db - da + 2.0 * d2
    if den == 0.0 or not math.isfinite(den):
        return None
    t = b - (b - a) * (db + d2 - d1) / den
    return t if math.isfinite(t) else None


class LineSearch:
    """line(t) = φ(x + t d) along a descent direction d from x.

    evaluate : ``evaluate(u, out=None, check=None) -> (φ, ∇φ, finite)``, one evaluation
        (:meth:`ocp.solvers.tracking.Tracker.evaluate`): ∇φ written into ``out`` if given,
        ``check(∇φ) -> bool`` its finite test if given.
    x, d : (n,) the start and the direction; f0 = φ(x), slope0 = ∇φ(x)ᵀd < 0.
    budget : evaluations this search may make.
    trial : (n,) preallocated buffer for x + t d.
    trial_step : the t whose point ``trial`` already holds (the direction's pass wrote it), or None.
    g0 : (n,) ∇φ(x), kept out of ``gradients``' reuse.
    gradients : a :class:`ocp.solvers.lbfgs_passes.GradientPool` that gives each
        evaluation its output buffer (none of g0, the best and the lowest trial's
        gradients, nor any array ``in_use()`` returns), or None for fresh arrays.
    in_use : ``in_use() -> arrays`` the caller still holds (e.g. the tracker's best gradient).
    release : ``release(trial)``, called before the trial buffer is overwritten; given, the
        evaluations lend the buffer (``borrowed=True``: the tracker keeps a best point by
        reference until it is released, instead of copying it). None: no lending.
    slope_tests_gradient : the slope line'(t) = ∇φᵀd is also the gradient's finite test, in
        place of the tracker's own pass (a NaN/inf entry makes it non-finite:
        :func:`ocp.solvers.lbfgs_passes.finite_slope`). False: the tracker tests the gradient.

    Keeps the trial point in that one buffer; each evaluation's gradient is kept by
    reference (no copy).
    """

    def __init__(self, evaluate: Callable, x, d, f0, slope0, budget, trial, *, trial_step=None, g0=None,
                 gradients=None, slope_tests_gradient: bool = False, in_use: Callable = tuple,
                 release: Callable | None = None):
        self.evaluate, self.x, self.d = evaluate, x, d
        self.f0, self.slope0 = f0, slope0
        self.budget = budget            # evaluations this line search may still make
        self.trial = trial              # preallocated buffer for x + t d
        self.evaluations = 0
        self.nonfinite = 0
        self.trial_step = trial_step    # the t whose point is in self.trial
        self.lowest = None              # the finite Trial with the lowest φ <= φ(0), if any
        self.g0, self.gradients, self.in_use = g0, gradients, in_use
        self.slope_tests_gradient = slope_tests_gradient
        self.release = release          # release(trial) before the trial buffer is overwritten; then the
                                        # evaluations lend it (borrowed=True) instead of having it copied

    def point(self, t):
        """x + t d, in the trial buffer."""
        if self.trial_step != t:
            if self.release is not None:
                self.release(self.trial)
            np.copyto(self.trial, self.x)
            _daxpy(self.d, self.trial, a=t)           # x + t d
            self.trial_step = t
        return self.trial

    def line(self, t, best: Trial | None = None):
        """(f, line'(t) = gᵀd, g, finite) at x + t d; ``best``: the search's best trial (its g is kept)."""
        out = None
        if self.gradients is not None:
            out = self.gradients.take(self.g0, None if best is None else best.g,
                                      None if self.lowest is None else self.lowest.g, *self.in_use())
        slope = math.nan

        def check(g):
            nonlocal slope
            slope = finite_slope(g, self.d)
            return math.isfinite(slope)

        kwargs = {} if self.release is None else {"borrowed": True}
        f, g, finite = self.evaluate(self.point(t), out=out, check=check if self.slope_tests_gradient else None,
                                     **kwargs)
        self.evaluations += 1
        if not finite:
            self.nonfinite += 1
            return math.inf, math.nan, None, False
        if not self.slope_tests_gradient:
            slope = _ddot(g, self.d)
        if f <= self.f0 and (self.lowest is None or f < self.lowest.f):
            self.lowest = Trial(t, f, slope, g)
        return f, slope, g, True

    def armijo(self, t, f):
        return f <= self.f0 + C1 * t * self.slope0

    def curvature(self, slope):
        return abs(slope) <= -C2 * self.slope0

    def at_roundoff(self, t, f):
        """The first trial did not decrease φ, and could not have been seen to: the predicted
        change |t line'(0)| of the full step is below φ's round-off (converged to round-off)."""
        return f >= self.f0 and -t * self.slope0 <= ROUNDOFF * abs(self.f0)

    def search(self, t1):
        """A step satisfying the strong Wolfe conditions, from the first trial t1: N&W Alg. 3.5.

        Returns (t, f, g, kind) with kind "wolfe" (both conditions), "armijo"
        (sufficient decrease only: the evaluation budget ran out or the interval
        collapsed), "flat" (no sufficient decrease, but a finite trial with φ no
        larger than φ(0)), "roundoff" (the first trial's predicted change of φ is
        below φ's round-off and φ did not decrease; t is None) or "failed"
        (t is None).
        """
        prev = Trial(0.0, self.f0, self.slope0, None)   # t_{i−1}
        best = prev                                       # lowest φ with sufficient decrease
        t, t_max = t1, MAX_STEP * t1
        first = True
        while self.evaluations < self.budget:
            f, slope, g, finite = self.line(t, best)
            cur = Trial(t, f, slope, g)
            if first and finite and self.at_roundoff(t, f):
                return None, self.f0, None, "roundoff"
            if not finite or not self.armijo(t, f) or (not first and f >= prev.f):
                return self.zoom(prev, cur, best)
            best = cur if f < best.f else best
            if self.curvature(slope):
                return t, f, g, "wolfe"
            if slope >= 0.0:
                return self.zoom(cur, prev, best)
            # φ still decreasing at t: extrapolate (cubic, clamped to [t + 1.1Δ, t + 4Δ])
            delta = t - prev.step
            lo, hi = t + EXTRAPOLATE[0] * delta, t + EXTRAPOLATE[1] * delta
            t_cubic = _cubic_min(prev.step, prev.f, prev.slope, t, f, slope)
            nxt = hi if t_cubic is None or not (lo <= t_cubic <= hi) else t_cubic
            if t >= t_max:
                return t, f, g, "armijo"
            prev, t, first = cur, min(nxt, t_max), False
        return self.give_up(best)

    def zoom(self, lo: Trial, hi: Trial, best: Trial):
        """Shrink [t_lo, t_hi] to a strong-Wolfe step: N&W Alg. 3.6.

        lo is the step with the lowest φ found that satisfies sufficient decrease;
        hi (possibly non-finite) lies on the other side of an acceptable step.
        """
        widths = [math.inf, math.inf]                 # the interval's width one and two steps ago
        while self.evaluations < self.budget:
            width = abs(hi.step - lo.step)
            if width <= XTOL * max(abs(lo.step), abs(hi.step)) and lo.step > 0.0:
                break                                  # t_lo is known to within XTOL: take it
            if width <= COLLAPSED * max(abs(lo.step), abs(hi.step)):
                break                                  # the interval collapsed to round-off
            t = self._zoom_trial(lo, hi, width, widths[1])
            widths = [width, widths[0]]
            f, slope, g, finite = self.line(t, best)
            cur = Trial(t, f, slope, g)
            if not finite or not self.armijo(t, f) or f >= lo.f:
                hi = cur
                continue
            best = cur if f < best.f else best
            if self.curvature(slope):
                return t, f, g, "wolfe"
            if slope * (hi.step - lo.step) >= 0.0:
                hi = lo
            lo = cur
        return self.give_up(best)

    @staticmethod
    def _zoom_trial(lo: Trial, hi: Trial, width: float, width_before: float) -> float:
        """The next trial inside [t_lo, t_hi]; ``width_before``: the interval's width two steps ago."""
        if not math.isfinite(hi.f):
            return lo.step + BACKOFF * (hi.step - lo.step)   # back off from the non-finite trial
        if width > SHRINK * width_before:
            return 0.5 * (lo.step + hi.step)                 # two steps did not shrink it enough: bisect
        # the cubic's minimiser, kept a little inside the interval (it may lie far
        # below t_hi: from a much too long first trial it is the way back in one step)
        t = _cubic_min(lo.step, lo.f, lo.slope, hi.step, hi.f, hi.slope)
        guard = SAFEGUARD * width
        left, right = min(lo.step, hi.step), max(lo.step, hi.step)
        return 0.5 * (lo.step + hi.step) if t is None else min(max(t, left + guard), right - guard)

    def give_up(self, best: Trial):
        """No strong-Wolfe step within the budget: the best step with sufficient decrease,
        else the trial with the lowest φ <= φ(0) ("flat": at round-off φ no longer changes;
        the ftol test then ends the solve, as it does for L-BFGS-B), else failure."""
        if best.step > 0.0 and best.f < self.f0:
            return best.step, best.f, best.g, "armijo"
        if self.lowest is not None:
            return self.lowest.step, self.lowest.f, self.lowest.g, "flat"
        return None, self.f0, None, "failed"
