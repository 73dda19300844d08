"""Smooth building blocks shared by the models, and the lift of a pair kernel.

Two levels, as in JAX-MD: a kernel for one pair (or spring) is a small SX
Function; :func:`lift_pairs` maps it over an edge list with ``Function.map``
and scatter-adds the result into per-particle forces with one sparse product.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["SAFE_NORM_EPS", "safe_norm", "smooth_bump", "smooth_ramp", "smooth_ramp_and_slope", "lift_pairs",
           "scatter_matrix"]

#: [m] the default softening ε of :func:`safe_norm`.
SAFE_NORM_EPS = 1e-9


def safe_norm(d, eps: float = SAFE_NORM_EPS):
    """|d| made smooth at d = 0: sqrt(|d|² + eps²) − eps (C^∞, value 0 at 0)."""
    return ca.sqrt(ca.sumsqr(d) + eps**2) - eps


def smooth_ramp(delta, eps: float):
    """ρ_ε(δ) = ½ (δ + √(δ² + ε²)): a C^∞ version of max(δ, 0), with ρ_ε(0) = ε/2."""
    return smooth_ramp_and_slope(delta, eps)[0]


def smooth_ramp_and_slope(delta, eps: float):
    """(ρ_ε(δ), ρ_ε'(δ)) of :func:`smooth_ramp`, sharing one square root.

    The slope ρ_ε'(δ) = ½ (1 + δ / √(δ² + ε²)) ∈ (0, 1) is a smooth step. Both
    come from one square-root node, so a force built from the two has one
    root in its expression graph (and in its derivatives).
    """
    root = ca.sqrt(delta**2 + eps**2)
    return 0.5 * (delta + root), 0.5 * (1 + delta / root)


def smooth_bump(s, radius: float):
    """Compact-support weight in the squared distance s = r².

    w(s) = (1 − s/R²)³ for s < R², 0 beyond. It is C² in s (so C² in x, with
    no square root anywhere), equals 1 at s = 0 and vanishes smoothly at R.
    """
    return ca.fmax(0.0, 1.0 - s / radius**2) ** 3


def scatter_matrix(ia: np.ndarray, ib: np.ndarray, n_particles: int) -> ca.DM:
    """Sparse S (n_pairs, n_particles) with +1 at (p, a_p) and −1 at (p, b_p).

    For pair forces F_pair (dim, n_pairs), where column p is the force on a_p
    and −column p the force on b_p, ``F_pair @ S`` is the (dim, n_particles)
    per-particle sum: the scatter-add written as one sparse product.
    """
    n_pairs = len(ia)
    rows = np.concatenate([np.arange(n_pairs), np.arange(n_pairs)]).tolist()
    cols = np.concatenate([ia, ib]).tolist()
    vals = np.concatenate([np.ones(n_pairs), -np.ones(n_pairs)])
    return ca.DM.triplet(rows, cols, ca.DM(vals), n_pairs, n_particles)


def lift_pairs(kernel: ca.Function, ia, ib, n_particles: int, dim: int, *, parallel: str = "serial"):
    """Lift an antisymmetric pair kernel to all pairs of an edge list.

    Parameters
    ----------
    kernel : Function ``(x_a, x_b, v_a, v_b, *params) -> f_a``, each (dim,);
        f_a is the force on a, and b receives −f_a (Newton's third law).
    ia, ib : int arrays (n_pairs,), the pair end points.
    n_particles, dim : system size.

    Returns
    -------
    A function ``force(x, v, *params) -> f`` of MX flat vectors (n_particles*dim,)
    that gathers end points, evaluates ``kernel.map(n_pairs)`` and scatters.
    Extra params are per-pair matrices (k, n_pairs).
    """
    ia = np.asarray(ia, dtype=int)
    ib = np.asarray(ib, dtype=int)
    n_pairs = len(ia)
    mapped = kernel.map(n_pairs, parallel)
    S = scatter_matrix(ia, ib, n_particles)
    ia_l, ib_l = ia.tolist(), ib.tolist()

    def force(x, v, *params):
        X = ca.reshape(x, dim, n_particles)
        V = ca.reshape(v, dim, n_particles)
        Fp = mapped(X[:, ia_l], X[:, ib_l], V[:, ia_l], V[:, ib_l], *params)
        return ca.reshape(ca.mtimes(Fp, S), n_particles * dim, 1)

    return force
