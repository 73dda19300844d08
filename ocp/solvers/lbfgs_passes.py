"""Fused passes over the lean L-BFGS's n-vectors, and the pool of its gradient buffers.

Every operation of an L-BFGS iteration on an n-vector (n = ``n_controls``) is
memory-bound: at cloth-50 (n = 750 000, 6 MB a vector) one BLAS pass moves a
vector at ~14 GB/s, ~0.4 ms, while the arithmetic is free. Several such
operations on the same vectors therefore cost one pass if they run block by
block: a block of ``BLOCK`` doubles (128 KiB) of each of the five vectors
involved stays in the 2 MiB L2 cache while every operation reads it. The
functions here do that with the same BLAS kernels (``ddot``, ``daxpy``,
``idamax``) and numpy ufuncs on block views, so the only change against one
whole-vector call per operation is the order in which a dot product's partial
sums are added (the results agree to round-off; benchmarks/README.md).

:func:`pair_pass`  after the line search accepted x + t d (gradient g₊): the
    pair s = t d, y = g₊ − g written into its memory slot, g₊ᵀd, sᵀy, yᵀy, sᵀs
    and ‖g₊‖∞ — one pass instead of seven.
:func:`direction_pass`  the end of the compact representation's second
    product, d = −γ g + Zᵀc, with gᵀd and the line search's first trial
    x + t₁ d — one blocked pass instead of four.
:class:`GradientPool`  the few n-vectors the evaluations write their gradients
    into, reused, so that an iteration allocates nothing of size n.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import blas

__all__ = ["BLOCK", "GradientPool", "blocks", "direction_pass", "finite_slope", "pair_pass"]

BLOCK = 16384     # doubles per block: 128 KiB a vector, ~0.8 MiB for the six of direction_pass

_ddot, _daxpy, _idamax, _dgemv = blas.ddot, blas.daxpy, blas.idamax, blas.dgemv


def blocks(n: int) -> list[slice]:
    """The slices of an n-vector's blocks of ``BLOCK`` entries (the last one shorter)."""
    return [slice(i, min(i + BLOCK, n)) for i in range(0, n, BLOCK)]


def finite_slope(g: np.ndarray, d: np.ndarray) -> float:
    """gᵀd by one ``ddot``, which is also the finite test of g: it is finite exactly when
    every entry of g is (a NaN or inf entry makes its product NaN or ±inf whatever d_i;
    finite entries could only overflow the sum beyond 1e308, which then counts as
    non-finite). The line search needs the slope anyway, so the test costs no pass."""
    return _ddot(g, d)


def pair_pass(parts: list[slice], g_new: np.ndarray, g: np.ndarray, d: np.ndarray, t: float,
              s: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float, float]:
    """One pass: s = t d, y = g_new − g (written in place) and (g_newᵀd, sᵀy, yᵀy, sᵀs, ‖g_new‖∞).

    parts : :func:`blocks` of n.  g_new, g, d : (n,) the accepted trial's gradient,
    the iterate's gradient, the direction.  t : the step.  s, y : (n,) outputs
    (rows of the memory's spare slot). A non-finite g_new gives a non-finite
    g_newᵀd (:func:`finite_slope`).
    """
    slope = sy = yy = ss = 0.0
    gmax = 0.0
    for b in parts:
        gb, db, sb, yb = g_new[b], d[b], s[b], y[b]
        slope += _ddot(gb, db)
        np.multiply(db, t, out=sb)
        np.subtract(gb, g[b], out=yb)
        sy += _ddot(sb, yb)
        yy += _ddot(yb, yb)
        ss += _ddot(sb, sb)
        a = abs(float(gb[_idamax(gb)]))
        if a > gmax:
            gmax = a
    return slope, sy, yy, ss, gmax


def direction_pass(parts: list[slice], Z: np.ndarray, coef: np.ndarray | None, g: np.ndarray, gamma: float,
                   out: np.ndarray, x: np.ndarray | None = None, trial: np.ndarray | None = None,
                   t: float = 1.0) -> float:
    """out = −γ g + Zᵀcoef (in place), and trial = x + t out if x is given; returns gᵀout.

    parts : :func:`blocks` of n.  Z : (k, n) the stored vectors read (rows).
    coef : (k,) their coefficients, or None for out = −γ g.  g, out : (n,).
    x, trial : (n,) the iterate and the line search's trial buffer, or None.

    Zᵀcoef is one whole ``dgemv`` (reading Z dominates; blocking it measured no faster),
    then one blocked pass adds −γ g and forms gᵀout and the trial point. A row with
    coefficient 0 still enters the product: every row of Z must be finite.
    """
    if coef is not None:
        _dgemv(1.0, Z.T, coef, beta=0.0, y=out, overwrite_y=1)
    slope = 0.0
    for b in parts:
        ob, gb = out[b], g[b]
        if coef is None:
            np.multiply(gb, -gamma, out=ob)
        else:
            _daxpy(gb, ob, a=-gamma)
        slope += _ddot(gb, ob)
        if x is not None:
            tb = trial[b]
            np.copyto(tb, x[b])
            _daxpy(ob, tb, a=t)
    return slope


class GradientPool:
    """The n-vectors the evaluations write their gradients into, reused across iterations.

    :meth:`take` returns a buffer that is none of the arrays still in use (the
    caller names them); a new one is allocated only when every buffer made so far
    is in use. A solve needs two to four (the iterate's gradient, the line
    search's best and lowest trials, the tracker's best gradient, the next
    evaluation's), all made in the first iterations.
    """

    def __init__(self, n: int, allocate):
        self.n, self.allocate = n, allocate
        self.buffers: list[np.ndarray] = []

    def take(self, *in_use) -> np.ndarray:
        """A buffer of n doubles that is neither one of ``in_use`` (arrays or None) nor their base."""
        busy = {id(a) for a in in_use if a is not None} | {id(a.base) for a in in_use if a is not None}
        for buf in self.buffers:
            if id(buf) not in busy:
                return buf
        buf = self.allocate(self.n)
        self.buffers.append(buf)
        return buf
