"""The L-BFGS memory: the last m correction pairs and the product −H g they define.

Written from the literature (J. Nocedal & S. J. Wright, *Numerical Optimization*,
2nd ed., Springer 2006, "N&W"; R. H. Byrd, J. Nocedal & R. B. Schnabel,
"Representations of quasi-Newton matrices and their use in limited memory
methods", Math. Programming 63, 1994, "BNS"), not from any library's code.

The search direction is d = −H_k g_k with the L-BFGS matrix H_k of the last m
correction pairs s_i = x_{i+1} − x_i, y_i = g_{i+1} − g_i and the initial
matrix H_k⁰ = γ_k I, γ_k = sᵀy / yᵀy of the newest pair (N&W eq. 7.20). It is
the matrix of the **two-loop recursion** (N&W Alg. 7.4), kept here as
:meth:`Memory.two_loop`; the solver evaluates the same product through its
**compact representation** (BNS Thm 2.2), :meth:`Memory.direction`, which
agrees with the recursion to round-off (tests/test_lbfgs_two_loop.py) and
reads the stored pairs in two matrix–vector passes instead of 4m vector
operations on an n-vector.

A pair is stored only when sᵀy > ε‖s‖‖y‖ (ε = machine epsilon), which keeps
H_k positive definite (N&W sec. 7.2: with a strong-Wolfe step sᵀy > 0 always
holds; the test matters only for a fallback step with sufficient decrease alone).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import blas, lapack

from .lbfgs_passes import blocks, direction_pass, pair_pass

# numpy's private switch _set_madvise_hugepage(bool) -> previous bool, used by workspace() alone.
# It is private numpy API (numpy._core.multiarray; numpy.core before numpy 2) and may move in a
# numpy release: tests/test_lbfgs_two_loop.py checks that it is still found.
try:
    from numpy._core.multiarray import _set_madvise_hugepage as _SET_MADVISE_HUGEPAGE
except ImportError:
    try:
        from numpy.core.multiarray import _set_madvise_hugepage as _SET_MADVISE_HUGEPAGE
    except ImportError:
        _SET_MADVISE_HUGEPAGE = None

__all__ = ["CURVATURE_EPS", "Memory", "workspace"]

CURVATURE_EPS = float(np.finfo(float).eps)   # skip a pair when sᵀy <= ε ‖s‖ ‖y‖

_ddot, _daxpy, _dscal = blas.ddot, blas.daxpy, blas.dscal
_dtrtrs = lapack.dtrtrs


def _solve_r(M: np.ndarray, rhs: np.ndarray, transposed: bool) -> np.ndarray:
    """R⁻¹ rhs (R⁻ᵀ rhs if ``transposed``), R the upper triangle of the (k, k) C-ordered M.

    LAPACK's ``dtrtrs`` called as ``scipy.linalg.solve_triangular`` calls it (the same
    numbers), without its checks and wrappers, which cost more than the k×k solve:
    a C-ordered M is the Fortran-ordered Mᵀ, whose lower triangle is R.
    """
    if M.flags.f_contiguous:                          # k = 1
        x, info = _dtrtrs(M, rhs, lower=0, trans=int(transposed))
    else:
        x, info = _dtrtrs(M.T, rhs, lower=1, trans=int(not transposed))
    if info != 0:
        raise np.linalg.LinAlgError(f"the L-BFGS memory's R is singular (dtrtrs info {info})")
    return x


def workspace(*shape) -> np.ndarray:
    """np.empty(shape) for the solver's large buffers, without transparent huge pages.

    numpy asks the kernel for huge pages (madvise) on large arrays; with the
    kernel's default "defrag = madvise" the first write to such memory may
    wait for memory compaction, a stall far longer than the 4 KiB page faults
    it saves (see benchmarks/README.md). These buffers are written once per
    iteration and streamed, so huge pages buy nothing there.
    """
    if _SET_MADVISE_HUGEPAGE is None:
        return np.empty(shape)
    previous = _SET_MADVISE_HUGEPAGE(False)
    try:
        return np.empty(shape)
    finally:
        _SET_MADVISE_HUGEPAGE(previous)


class Memory:
    """The last m pairs (s_i, y_i), stored as rows of one preallocated (2(m+1), n) array.

    Z holds m + 1 slots of pairs, slot i in rows 2i (s) and 2i + 1 (y): the m
    kept (``order``, oldest first) and a spare that receives the next candidate
    pair, so a pair that fails the curvature test overwrites nothing that is
    kept. Slots are taken in order and only the ``used`` ones are ever read, so
    no page of Z is touched before the pair it holds is written (a first touch
    costs a page fault). The small matrices SY[i, j] = s_iᵀy_j (i not newer
    than j) and YY[i, j] = y_iᵀy_j are kept up to date for the compact product.

    Two ways to the same −H g:

    * :meth:`direction` (used by the solver): the compact representation of the
      L-BFGS inverse Hessian (BNS Thm 2.2; N&W sec. 7.2), with H⁰ = γ I:

          H g = γ g + S u − γ Y w,  w = R⁻¹ Sᵀg,  u = R⁻ᵀ((D + γ YᵀY) w − γ Yᵀg),

      R = upper triangle of SᵀY (chronological), D its diagonal. One pass over Z
      gives Sᵀg and Yᵀg (a matrix–vector product), one more forms d (another);
      everything else is m×m. The new column of SᵀY and YᵀY needs s_iᵀy_k and
      y_iᵀy_k for the older pairs: y_k = g_{k+1} − g_k, so these are differences of
      the products with g_{k+1} (this pass) and g_k (kept from the previous one)
      and cost no pass of their own; s_kᵀy_k and y_kᵀy_k come from the one fused
      pass of :meth:`push`, which also writes s_k and y_k into the spare slot.
      That is 2 passes over the 2m stored vectors per iteration, where the
      two-loop recursion also makes 2 but re-reads and rewrites its n-vector q
      4m times (which drops out of cache for large n); the second pass also
      writes the line search's first trial x + d
      (:func:`ocp.solvers.lbfgs_passes.direction_pass`).
    * :meth:`two_loop`: the two-loop recursion itself (N&W Alg. 7.4), kept as the
      reference the tests compare the compact product with.

    m : pairs kept (``history_length``).  n : controls.
    """

    def __init__(self, m: int, n: int):
        self.m, self.slots = m, m + 1
        self.Z = workspace(2 * self.slots, n)         # row 2i: s of slot i, row 2i + 1: its y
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
        self.parts = blocks(n)          # the blocks of the fused passes
        self.gradient_norm = None       # ‖g_new‖∞ of the last pair pushed (or refused)

    @property
    def count(self) -> int:
        return len(self.order)

    def clear(self):
        """Drop the pairs (γ is kept)."""
        self.order, self.pending = [], None

    def push(self, step, d, g_new, g) -> bool:
        """Store s = t d (t = ``step``), y = g_new − g unless sᵀy <= ε‖s‖‖y‖; True if stored.

        One pass (:func:`ocp.solvers.lbfgs_passes.pair_pass`) writes s and y into the
        spare slot and gives sᵀy, yᵀy, sᵀs and ‖g_new‖∞ (then :attr:`gradient_norm`). A
        g_new that is not finite (its slope g_newᵀd is not) is refused and the slot's rows
        zeroed again: every used row must stay finite for :meth:`direction`.
        """
        r = self.spare
        s, y = self.S[r], self.Y[r]
        slope, sy, yy, ss, self.gradient_norm = pair_pass(self.parts, g_new, g, d, step, s, y)
        self.used = max(self.used, r + 1)
        if not math.isfinite(slope):
            s.fill(0.0)
            y.fill(0.0)
            return False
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

    def direction(self, g: np.ndarray, out: np.ndarray, x: np.ndarray | None = None,
                  trial: np.ndarray | None = None, step: float = 1.0) -> float:
        """out = −H g by the compact representation, in place (two passes over Z); returns gᵀout.

        x, trial : (n,) if given, the second pass also writes the line search's first
        trial point trial = x + t out (t = ``step``), so that it costs no pass of its own
        (:func:`ocp.solvers.lbfgs_passes.direction_pass`).
        """
        Zu = self.Z[:2 * self.used]
        Zg = Zu @ g                                   # s_iᵀg, y_iᵀg of every used slot, interleaved
        if self.pending is not None and self.Zg_prev is not None:
            r = self.pending                          # fill the new column: s_iᵀy_r, y_iᵀy_r
            for i in self.order[:-1]:
                self.SY[i, r] = Zg[2 * i] - self.Zg_prev[2 * i]
                self.YY[i, r] = self.YY[r, i] = Zg[2 * i + 1] - self.Zg_prev[2 * i + 1]
        self.pending, self.Zg_prev = None, Zg
        gamma = 1.0 if self.gamma is None else self.gamma
        if not self.order:                            # d = −H⁰ g
            return direction_pass(self.parts, Zu, None, g, gamma, out, x, trial, step)
        idx = np.array(self.order)
        M = self.SY[np.ix_(idx, idx)]                 # R is its upper triangle (the rest is never read)
        a, b = Zg[2 * idx], Zg[2 * idx + 1]
        w = _solve_r(M, a, transposed=False)
        u = _solve_r(M, M.diagonal() * w + gamma * (self.YY[np.ix_(idx, idx)] @ w) - gamma * b, transposed=True)
        coef = self.coef[:2 * self.used]
        coef[:] = 0.0
        coef[2 * idx], coef[2 * idx + 1] = -u, gamma * w
        return direction_pass(self.parts, Zu, coef, g, gamma, out, x, trial, step)   # −γ g − S u + γ Y w

    def two_loop(self, g: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out = −H g by the two-loop recursion (N&W Alg. 7.4), in place."""
        np.negative(g, out=out)                       # q = −g; the recursion is linear in q
        gamma = 1.0 if self.gamma is None else self.gamma
        S, Y = self.S, self.Y
        rho_s = {}                                    # N&W's α_i = ρ_i s_iᵀq of each pair
        for i in reversed(self.order):                # newest to oldest
            a = _ddot(S[i], out) / self.SY[i, i]      # ρ_i s_iᵀ q
            rho_s[i] = a
            _daxpy(Y[i], out, a=-a)                   # q ← q − ρ_i s_iᵀq y_i
        _dscal(gamma, out)                            # r = H⁰ q = γ q
        for i in self.order:                          # oldest to newest
            b = _ddot(Y[i], out) / self.SY[i, i]      # β = ρ_i y_iᵀ r
            _daxpy(S[i], out, a=rho_s[i] - b)         # r ← r + s_i (ρ_i s_iᵀq − β)
        return out
