"""A lean L-BFGS for problems without bounds: the L-BFGS direction and a strong-Wolfe line search.

Written from the literature (J. Nocedal & S. J. Wright, *Numerical Optimization*,
2nd ed., Springer 2006, "N&W"; R. H. Byrd, J. Nocedal & R. B. Schnabel,
"Representations of quasi-Newton matrices and their use in limited memory
methods", Math. Programming 63, 1994, "BNS"), not from any library's code:

* the search direction d = −H_k g_k with the L-BFGS matrix H_k of the last m
  correction pairs s_i = x_{i+1} − x_i, y_i = g_{i+1} − g_i and the initial
  matrix H_k⁰ = γ_k I, γ_k = sᵀy / yᵀy of the newest pair (N&W eq. 7.20). It is
  the matrix of the **two-loop recursion** (N&W Alg. 7.4), kept here as
  ``_Memory.two_loop``; the solver evaluates the same product through its
  **compact representation** (BNS Thm 2.2), ``_Memory.direction``, which
  agrees with the recursion to round-off (tests/test_lbfgs_two_loop.py) and
  reads the stored pairs in two matrix–vector passes instead of 4m vector
  operations on an n-vector (see ``_Memory``);
* the step length by the **bracketing line search** (N&W Alg. 3.5) and its
  **zoom** (Alg. 3.6) with safeguarded cubic interpolation (eq. 3.59), which
  return a step satisfying the strong Wolfe conditions (eq. 3.7) with
  c₁ = 1e-4, c₂ = 0.9;
* a pair is stored only when sᵀy > ε‖s‖‖y‖ (ε = machine epsilon), which keeps
  H_k positive definite (N&W sec. 7.2: with a strong-Wolfe step sᵀy > 0 always
  holds; the test matters only for a fallback step with sufficient decrease alone).

Why not scipy's L-BFGS-B here: without bounds its generalised Cauchy point and
subspace minimisation are wasted work, ~13 ms (CPU) per iteration at
n = 120 000 and growing linearly with n, about one compiled gradient of the
benchmark cloth. Here an iteration is two passes over the 2m stored vectors
(2 × 2m × 8 bytes per control, memory-bound) and about ten passes over single
n-vectors (trial point, new pair, dot products), all in place on preallocated
arrays through BLAS (ddot, daxpy, dgemv): nothing of size n is allocated per
iteration except what the evaluations themselves return.

Stopping tests are those of the scipy path (L-BFGS-B's): the largest gradient
entry <= gtol (the projected gradient is the gradient without bounds); the
relative decrease (f_k − f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <= ftol (also met
when the full step cannot change f beyond its round-off); the iteration limit;
the evaluation limit.

A trial step whose objective or gradient is NaN or inf is never accepted: the
line search treats it as "too long" and backs off towards the last good step.
If the line search fails along a quasi-Newton direction the history is dropped
and the iteration is retried along −γ g (as L-BFGS-B restarts); a failure
along it ends the solve with LINE_SEARCH_FAILED (NONFINITE if every trial was).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import blas, solve_triangular

from ..solution import Status

__all__ = ["minimize"]

C1 = 1e-4              # sufficient decrease (Armijo) constant, N&W eq. 3.7a
C2 = 0.9               # curvature constant, N&W eq. 3.7b (0.9 is their choice for quasi-Newton)
CURVATURE_EPS = float(np.finfo(float).eps)   # skip a pair when sᵀy <= ε ‖s‖ ‖y‖
MAX_LINE_SEARCH = 20   # evaluations per line search
EXTRAPOLATE = (1.1, 4.0)   # the next bracketing trial lies in [α + 1.1 Δ, α + 4 Δ], Δ = α_i − α_{i−1}
SAFEGUARD = 0.01       # zoom: an interpolated step keeps 1 % of the interval away from either end
XTOL = 0.1             # zoom: stop with α_lo once the interval is this narrow relative to α (as
                       # Moré–Thuente's xtol); α_lo has sufficient decrease, the curvature condition
                       # is given up (in sharp nonconvex valleys it can take many evaluations)
SHRINK = 0.66          # zoom: bisect when two steps shrank the interval by less than this (Moré–Thuente's rule)
BACKOFF = 0.2          # zoom: after a non-finite trial, α = α_lo + 0.2 (α_hi − α_lo)
MAX_STEP = 1e10        # bracketing never tries a step longer than this (times the first trial)
ROUNDOFF = 16 * CURVATURE_EPS   # a predicted change |α φ'(0)| below this × |φ(0)| is round-off

_ddot, _daxpy, _dscal, _dgemv, _idamax = blas.ddot, blas.daxpy, blas.dscal, blas.dgemv, blas.idamax


def _workspace(*shape) -> np.ndarray:
    """np.empty for the solver's large buffers, without transparent huge pages.

    numpy asks the kernel for huge pages (madvise) on large arrays; with the
    kernel's default "defrag = madvise" the first write to such memory may wait
    for memory compaction: measured 17–21 ms per 6 MB row on the benchmark
    machine against ~2 ms with 4 KiB pages, which over 25 iterations of cloth-50
    was 40 % of the optimiser's time. The buffers are written once per iteration
    and streamed; huge pages buy nothing measurable there.
    """
    try:
        from numpy._core.multiarray import _set_madvise_hugepage
    except ImportError:                               # numpy < 2 or a build without it
        try:
            from numpy.core.multiarray import _set_madvise_hugepage
        except ImportError:
            return np.empty(shape)
    previous = _set_madvise_hugepage(False)
    try:
        return np.empty(shape)
    finally:
        _set_madvise_hugepage(previous)


def _max_abs(g: np.ndarray) -> float:
    """‖g‖∞ in one pass, no temporary."""
    return abs(float(g[_idamax(g)])) if g.size else 0.0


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


class _Memory:
    """The last m pairs (s_i, y_i), stored as rows of one preallocated (2(m+1), n) array.

    Z holds m + 1 slots of pairs, slot i in rows 2i (s) and 2i + 1 (y): the m
    kept (``order``, oldest first) and a spare that receives the next candidate
    pair, so a pair that fails the curvature test overwrites nothing that is
    kept. Slots are taken in order and only the ``used`` ones are ever read, so
    no page of Z is touched before the pair it holds is written (a first touch
    costs a page fault: ~15 ms per 6 MB row on this benchmark machine). The
    small matrices SY[i, j] = s_iᵀy_j (i not newer than j) and
    YY[i, j] = y_iᵀy_j are kept up to date for the compact product below.

    Two ways to the same −H g:

    * ``direction`` (used by the solver): the compact representation of the
      L-BFGS inverse Hessian (Byrd, Nocedal & Schnabel, Math. Prog. 63, 1994,
      Thm 2.2; N&W sec. 7.2), with H⁰ = γ I:

          H g = γ g + S u − γ Y w,  w = R⁻¹ Sᵀg,  u = R⁻ᵀ((D + γ YᵀY) w − γ Yᵀg),

      R = upper triangle of SᵀY (chronological), D its diagonal. One pass over Z
      gives Sᵀg and Yᵀg (a matrix–vector product), one more forms d (another);
      everything else is m×m. The new column of SᵀY and YᵀY needs s_iᵀy_k and
      y_iᵀy_k for the older pairs: y_k = g_{k+1} − g_k, so these are differences of
      the products with g_{k+1} (this pass) and g_k (kept from the previous one)
      and cost no pass of their own; s_kᵀy_k and y_kᵀy_k are computed directly.
      That is 2 passes over the 2m stored vectors per iteration, where the
      two-loop recursion also makes 2 but re-reads and rewrites its n-vector q
      4m times (which no longer stays in cache at n = 750 000).
    * ``two_loop``: the two-loop recursion itself (N&W Alg. 7.4), kept as the
      reference the tests compare the compact product with.
    """

    def __init__(self, m: int, n: int):
        self.m, self.slots = m, m + 1
        self.Z = _workspace(2 * self.slots, n)        # row 2i: s of slot i, row 2i + 1: its y
        self.S, self.Y = self.Z[0::2], self.Z[1::2]
        self.used = 0                                 # slots 0 … used−1 have been written
        self.SY = np.zeros((self.slots, self.slots))
        self.YY = np.zeros((self.slots, self.slots))
        self.order = []                               # slots of the kept pairs, oldest first
        self.spare = 0
        self.gamma = None               # sᵀy / yᵀy of the newest pair (kept when the pairs are dropped)
        self.pending = None             # slot of a new pair whose SY / YY column is still to fill
        self.Zg_prev = None             # Zᵀg of the previous iteration (used slots)
        self.coef = np.zeros(2 * self.slots)

    @property
    def count(self) -> int:
        return len(self.order)

    def clear(self):
        self.order, self.pending = [], None

    def push(self, alpha, d, g_new, g) -> bool:
        """Store s = α d, y = g_new − g unless sᵀy <= ε‖s‖‖y‖; True if stored."""
        r = self.spare
        s, y = self.S[r], self.Y[r]
        np.multiply(d, alpha, out=s)
        np.subtract(g_new, g, out=y)
        self.used = max(self.used, r + 1)
        sy, yy, ss = _ddot(s, y), _ddot(y, y), _ddot(s, s)
        if not (sy > CURVATURE_EPS * math.sqrt(ss * yy)) or not math.isfinite(sy):
            return False
        self.SY[r, r], self.YY[r, r] = sy, yy
        self.gamma = sy / yy
        self.order.append(r)
        self.pending = r
        if len(self.order) > self.m:
            self.spare = self.order.pop(0)
        else:
            self.spare = min(set(range(self.slots)) - set(self.order))
        return True

    def direction(self, g: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out = −H g by the compact representation, in place (two passes over Z)."""
        Zu = self.Z[:2 * self.used]
        Zg = Zu @ g                                   # s_iᵀg, y_iᵀg of every used slot, interleaved
        if self.pending is not None and self.Zg_prev is not None:
            r = self.pending                          # fill the new column: s_iᵀy_r, y_iᵀy_r
            for i in self.order[:-1]:
                self.SY[i, r] = Zg[2 * i] - self.Zg_prev[2 * i]
                self.YY[i, r] = self.YY[r, i] = Zg[2 * i + 1] - self.Zg_prev[2 * i + 1]
        self.pending, self.Zg_prev = None, Zg
        gamma = 1.0 if self.gamma is None else self.gamma
        np.multiply(g, -gamma, out=out)               # d = −H⁰ g …
        if not self.order:
            return out
        idx = np.array(self.order)
        R = np.triu(self.SY[np.ix_(idx, idx)])
        a, b = Zg[2 * idx], Zg[2 * idx + 1]
        w = solve_triangular(R, a, lower=False, check_finite=False)
        u = solve_triangular(R, np.diag(R) * w + gamma * (self.YY[np.ix_(idx, idx)] @ w) - gamma * b,
                             trans="T", lower=False, check_finite=False)
        coef = self.coef[:2 * self.used]
        coef[:] = 0.0
        coef[2 * idx], coef[2 * idx + 1] = -u, gamma * w
        _dgemv(1.0, Zu.T, coef, beta=1.0, y=out, overwrite_y=1)      # … − S u + γ Y w
        return out

    def two_loop(self, g: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out = −H g by the two-loop recursion (N&W Alg. 7.4), in place."""
        np.negative(g, out=out)                       # q = −g; the recursion is linear in q
        gamma = 1.0 if self.gamma is None else self.gamma
        S, Y = self.S, self.Y
        alpha = {}
        for i in reversed(self.order):                # newest to oldest
            a = _ddot(S[i], out) / self.SY[i, i]      # α_i = ρ_i s_iᵀ q
            alpha[i] = a
            _daxpy(Y[i], out, a=-a)                   # q ← q − α_i y_i
        _dscal(gamma, out)                            # r = H⁰ q = γ q
        for i in self.order:                          # oldest to newest
            b = _ddot(Y[i], out) / self.SY[i, i]      # β = ρ_i y_iᵀ r
            _daxpy(S[i], out, a=alpha[i] - b)         # r ← r + s_i (α_i − β)
        return out


class _LineSearch:
    """φ(α) = f(x + α d) along a descent direction, evaluated through the tracker.

    Keeps the trial point in one preallocated buffer; each evaluation returns a
    fresh gradient array, which is kept by reference (no copy).
    """

    def __init__(self, tracker, x, d, f0, dg0, budget, trial):
        self.tracker, self.x, self.d = tracker, x, d
        self.f0, self.dg0 = f0, dg0
        self.budget = budget            # evaluations this line search may still make
        self.trial = trial              # preallocated buffer for x + α d
        self.evaluations = 0
        self.nonfinite = 0
        self.trial_alpha = None         # the α whose point is in self.trial
        self.lowest = None              # the finite trial with the lowest φ <= φ(0), if any

    def point(self, alpha):
        if self.trial_alpha != alpha:
            np.copyto(self.trial, self.x)
            _daxpy(self.d, self.trial, a=alpha)       # x + α d
            self.trial_alpha = alpha
        return self.trial

    def phi(self, alpha):
        """(f, φ'(α) = gᵀd, g, finite) at x + α d."""
        f, g, finite = self.tracker.fg(self.point(alpha))
        self.evaluations += 1
        if not finite:
            self.nonfinite += 1
            return math.inf, math.nan, None, False
        dg = _ddot(g, self.d)
        if f <= self.f0 and (self.lowest is None or f < self.lowest[1]):
            self.lowest = (alpha, f, dg, g)
        return f, dg, g, True

    def armijo(self, alpha, f):
        return f <= self.f0 + C1 * alpha * self.dg0

    def curvature(self, dg):
        return abs(dg) <= -C2 * self.dg0

    def at_roundoff(self, alpha, f):
        """The first trial did not decrease φ, and could not have been seen to: the predicted
        change |α φ'(0)| of the full step is below φ's round-off (converged to round-off)."""
        return f >= self.f0 and -alpha * self.dg0 <= ROUNDOFF * abs(self.f0)

    def search(self, alpha1):
        """A step satisfying the strong Wolfe conditions: bracketing phase, N&W Alg. 3.5.

        Returns (alpha, f, g, kind) with kind "wolfe" (both conditions), "armijo"
        (sufficient decrease only: the evaluation budget ran out or the interval
        collapsed), "flat" (no sufficient decrease, but a finite trial with φ no
        larger than φ(0)), "roundoff" (the first trial's predicted change of φ is
        below φ's round-off and φ did not decrease; alpha is None) or "failed"
        (alpha is None).
        """
        prev = (0.0, self.f0, self.dg0, None)        # α_{i−1} with its φ, φ', g
        best = prev                                   # lowest φ with sufficient decrease
        alpha, alpha_max = alpha1, MAX_STEP * alpha1
        first = True
        while self.evaluations < self.budget:
            f, dg, g, finite = self.phi(alpha)
            cur = (alpha, f, dg, g)
            if first and finite and self.at_roundoff(alpha, f):
                return None, self.f0, None, "roundoff"
            if not finite or not self.armijo(alpha, f) or (not first and f >= prev[1]):
                return self.zoom(prev, cur, best)
            best = cur if f < best[1] else best
            if self.curvature(dg):
                return alpha, f, g, "wolfe"
            if dg >= 0.0:
                return self.zoom(cur, prev, best)
            # φ still decreasing at α: extrapolate (cubic, clamped to [α + 1.1Δ, α + 4Δ])
            delta = alpha - prev[0]
            lo, hi = alpha + EXTRAPOLATE[0] * delta, alpha + EXTRAPOLATE[1] * delta
            t = _cubic_min(prev[0], prev[1], prev[2], alpha, f, dg)
            nxt = hi if t is None or not (lo <= t <= hi) else t
            if alpha >= alpha_max:
                return alpha, f, g, "armijo"
            prev, alpha, first = cur, min(nxt, alpha_max), False
        return self.give_up(best)

    def zoom(self, lo, hi, best):
        """Shrink [α_lo, α_hi] to a strong-Wolfe step: N&W Alg. 3.6.

        lo is the step with the lowest φ found that satisfies sufficient decrease;
        hi (possibly non-finite) lies on the other side of an acceptable step.
        """
        widths = [math.inf, math.inf]                 # the interval's width one and two steps ago
        while self.evaluations < self.budget:
            a_lo, f_lo, dg_lo, _ = lo
            a_hi, f_hi, dg_hi, _ = hi
            width = abs(a_hi - a_lo)
            if width <= XTOL * max(abs(a_lo), abs(a_hi)) and a_lo > 0.0:
                break                                  # α_lo is known to within XTOL: take it
            if width <= 1e-14 * max(abs(a_lo), abs(a_hi)):
                break                                  # the interval collapsed to round-off
            left, right = min(a_lo, a_hi), max(a_lo, a_hi)
            if not math.isfinite(f_hi):
                alpha = a_lo + BACKOFF * (a_hi - a_lo)  # back off from the non-finite trial
            elif width > SHRINK * widths[1]:
                alpha = 0.5 * (a_lo + a_hi)             # two steps did not shrink it enough: bisect
            else:
                # the cubic's minimiser, kept a little inside the interval (it may lie far
                # below α_hi: from a much too long first trial it is the way back in one step)
                t = _cubic_min(a_lo, f_lo, dg_lo, a_hi, f_hi, dg_hi)
                guard = SAFEGUARD * width
                alpha = 0.5 * (a_lo + a_hi) if t is None else min(max(t, left + guard), right - guard)
            widths = [width, widths[0]]
            f, dg, g, finite = self.phi(alpha)
            cur = (alpha, f, dg, g)
            if not finite or not self.armijo(alpha, f) or f >= f_lo:
                hi = cur
                continue
            best = cur if f < best[1] else best
            if self.curvature(dg):
                return alpha, f, g, "wolfe"
            if dg * (a_hi - a_lo) >= 0.0:
                hi = lo
            lo = cur
        return self.give_up(best)

    def give_up(self, best):
        """No strong-Wolfe step within the budget: the best step with sufficient decrease,
        else the trial with the lowest φ <= φ(0) ("flat": at round-off φ no longer changes;
        the ftol test then ends the solve, as it does for L-BFGS-B), else failure."""
        alpha, f, _, g = best
        if alpha > 0.0 and f < self.f0:
            return alpha, f, g, "armijo"
        if self.lowest is not None:
            alpha, f, _, g = self.lowest
            return alpha, f, g, "flat"
        return None, self.f0, None, "failed"


def minimize(tracker, u0: np.ndarray, f0: float, g0: np.ndarray, *, history: int, gtol: float,
             ftol: float, max_iter: int, max_evaluations: int, stats: dict | None = None):
    """Minimise φ from u0 (where φ = f0, ∇φ = g0, already recorded) without bounds.

    Calls ``tracker.fg`` for every evaluation and ``tracker.record`` once per
    iteration (which may raise StopSolve; the caller handles it and
    KeyboardInterrupt). ``stats``, if given, is kept up to date as the solve
    runs (so it is complete even when it is stopped): n_skipped_updates (pairs
    that failed the curvature test), n_restarts (times the history was dropped).
    Returns (status, message, iterations).
    """
    n = u0.size
    mem = _Memory(history, n)
    x = _workspace(n)                             # the iterate x_k
    x[:] = u0
    x_next = _workspace(n)                        # trial buffer; becomes x_{k+1} on acceptance
    d = _workspace(n)
    f, g = float(f0), g0
    iterations = 0
    stats = {} if stats is None else stats
    stats.update(n_skipped_updates=0, n_restarts=0)

    if _max_abs(g) <= gtol:
        msg = "converged: the largest gradient entry is below gtol"
        return Status.CONVERGED, msg, 0
    while True:
        if iterations >= max_iter:
            msg = "stopped: the iteration limit (max_iter) was reached"
            return Status.MAX_ITERATIONS, msg, iterations
        budget = min(MAX_LINE_SEARCH, max_evaluations - tracker.n_eval)
        if budget <= 0:
            msg = "stopped: the evaluation limit (max_evaluations) was reached"
            return Status.MAX_ITERATIONS, msg, iterations
        mem.direction(g, out=d)
        dg0 = _ddot(g, d)
        if not (dg0 < 0.0) or not math.isfinite(dg0):
            # not a descent direction (round-off in a badly conditioned history): steepest descent
            mem.clear()
            mem.gamma = None
            stats["n_restarts"] += 1
            np.negative(g, out=d)
            dg0 = _ddot(g, d)
        # the very first step, along −g, has unit length (as L-BFGS-B's); a step along
        # −H g (H⁰ = γ I once a pair has been seen, even after the pairs were dropped) has α = 1
        alpha1 = 1.0 if mem.gamma is not None else 1.0 / math.sqrt(-dg0)
        ls = _LineSearch(tracker, x, d, f, dg0, budget, x_next)
        alpha, f_new, g_new, kind = ls.search(alpha1)
        if kind == "roundoff":
            msg = ("converged: the full step cannot decrease the objective beyond its round-off "
                   "(relative decrease below ftol)")
            return Status.CONVERGED, msg, iterations
        if kind == "failed":
            if tracker.n_eval >= max_evaluations:
                msg = "stopped: the evaluation limit (max_evaluations) was reached in a line search"
                return Status.MAX_ITERATIONS, msg, iterations
            if mem.count:                              # retry along −γ g with an empty history
                mem.clear()
                stats["n_restarts"] += 1
                continue
            msg = ("the line search found no decrease along the steepest-descent direction"
                   + (" (every trial was non-finite)" if ls.nonfinite == ls.evaluations else ""))
            status = Status.NONFINITE if ls.nonfinite and ls.nonfinite == ls.evaluations else \
                Status.LINE_SEARCH_FAILED
            return status, msg, iterations
        x_new = ls.point(alpha)                        # x_next holds x + α d
        if not mem.push(alpha, d, g_new, g):
            stats["n_skipped_updates"] += 1
        x, x_next = x_new, x                           # swap buffers: no copy
        f_old, f, g = f, f_new, g_new
        iterations += 1
        tracker.record(f, g, x)
        if _max_abs(g) <= gtol:
            msg = "converged: the largest gradient entry is below gtol"
            return Status.CONVERGED, msg, iterations
        if (f_old - f) <= ftol * max(abs(f_old), abs(f), 1.0):
            msg = "converged: the relative decrease of the objective is below ftol"
            return Status.CONVERGED, msg, iterations
