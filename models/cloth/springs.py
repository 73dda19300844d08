"""Damped springs: the force of one spring, its linearisation, and the sparse Jacobian assembly.

Spring s joins particles a and b, with d = x_b − x_a, L = |d|, d̂ = d / L,
stiffness k_s [N/m], damping c_s [N s/m] and rest length L₀_s [m]. The force on a is

    f_a = (k_s (L − L₀_s) + c_s (v_b − v_a)·d̂) d̂          and f_b = −f_a.

It is made safe as L → 0 with r = √(|d|² + ε²), L = r − ε and d̂ = d / r,
ε = :data:`models.kernels.SAFE_NORM_EPS` = 1e-9 m (the softening of
:func:`models.kernels.safe_norm`): f is C^∞ and vanishes at L = 0.

Two levels, as in :mod:`models.kernels`: the kernels below are small SX
Functions of one spring, with the spring's parameters p = [k_s, c_s, L₀_s]
as an input, lifted over all springs with ``Function.map``. The Jacobians
∂F/∂x and ∂F/∂v of the whole system are assembled from per-spring dim × dim
blocks by one constant sparse product (:func:`jacobian_assembly`).

Compression clamp
-----------------
The position block of the spring force is

    G_x = ∂f_a/∂x_b = k_s [d̂ d̂ᵀ + t (I − d̂ d̂ᵀ)] + (damping terms),    t = (L − L₀) / r ≈ 1 − L₀/L.

Under compression (L < L₀) the transverse factor t is negative, so −G_x, and with
light particles and long steps the implicit matrix M − dt D − dt² K, loses
definiteness. With ``compression = "clamped"`` the linearisation (never the
force) uses ρ_ε(t) = ½ (t + √(t² + ε²)) instead of t, ε = :data:`COMPRESSION_SOFTENING`:
a C^∞ version of max(t, 0) (:func:`models.kernels.smooth_ramp`), so the transverse
stiffness is never negative and the step stays smooth at L = L₀ where every
spring of a cloth at rest sits. It is the usual definiteness fix of implicit cloth
(Choi & Ko 2002 drop the compressive transverse term); ρ_ε(t) − max(t, 0) <= ε/2.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np
import scipy.sparse as sps

from ..kernels import SAFE_NORM_EPS, safe_norm, scatter_matrix, smooth_ramp
from .mesh import MIN_SCALE

__all__ = ["COMPRESSION_MODES", "COMPRESSION_SOFTENING", "N_PARAMS", "Assembly", "check_compression", "check_springs",
           "jacobian_assembly", "linearized_spring_forces", "rest_mode_matrices", "spring_force", "spring_kernel",
           "spring_lengths", "spring_linearization_kernel", "spring_params"]

N_PARAMS = 3  # p = [k, c, L₀] per spring
ZERO_REST_LENGTH = 1e-9  # a rest length <= ZERO_REST_LENGTH · extent means coincident end points
_INPUTS = ["x_a", "x_b", "v_a", "v_b", "p"]
#: How the implicit step's Jacobian treats compressed springs (module docstring).
COMPRESSION_MODES = ("exact", "clamped")
#: ε of the clamp ρ_ε(t) of the transverse factor t = (L − L₀)/r: a strain of 1 %.
COMPRESSION_SOFTENING = 0.01


def check_springs(rest_positions: np.ndarray, springs: np.ndarray) -> np.ndarray:
    """The rest lengths L₀ (n_springs,) [m] of springs (n_springs, 2) at ``rest_positions`` (n, dim).

    Raises ValueError if there are no springs, if a spring joins a particle to
    itself, if two springs join the same pair, or if a rest length is zero.
    """
    if springs.shape[0] == 0:
        raise ValueError("the cloth has no springs; give stretch_springs (or use Cloth.grid / "
                         "Cloth.from_mesh)")
    if np.any(springs[:, 0] == springs[:, 1]):
        s = int(np.flatnonzero(springs[:, 0] == springs[:, 1])[0])
        raise ValueError(f"spring {s} joins particle {springs[s, 0]} to itself")
    key = np.sort(springs, axis=1)
    if np.unique(key, axis=0).shape[0] != key.shape[0]:
        raise ValueError("the same pair of particles is joined by two springs; give each pair once")
    L0 = np.linalg.norm(rest_positions[springs[:, 1]] - rest_positions[springs[:, 0]], axis=1)
    scale = max(np.ptp(rest_positions, axis=0).max(), MIN_SCALE)
    if np.any(L0 <= ZERO_REST_LENGTH * scale):
        s = int(np.argmin(L0))
        raise ValueError(f"spring {s} ({springs[s, 0]}–{springs[s, 1]}) has zero rest length: "
                         "its particles coincide in rest_positions")
    return L0


def spring_lengths(x, springs: np.ndarray) -> np.ndarray:
    """(…, n_springs) lengths |x_b − x_a| [m] of springs (n_springs, 2) at positions x (…, n_particles, dim)."""
    x = np.asarray(x, dtype=float)
    return np.linalg.norm(x[..., springs[:, 1], :] - x[..., springs[:, 0], :], axis=-1)


def spring_force(xa, xb, va, vb, p):
    """f_a (dim,) [N] of one spring from its end points x_a, x_b [m], velocities v_a, v_b [m/s]
    and parameters p = [k, c, L₀] (module docstring)."""
    k, c, L0 = p[0], p[1], p[2]
    d = xb - xa
    L = safe_norm(d, SAFE_NORM_EPS)
    dhat = d / (L + SAFE_NORM_EPS)  # d / r: CasADi folds (r − ε) + ε back to r
    return (k * (L - L0) + c * ca.dot(vb - va, dhat)) * dhat


def _symbols(dim: int):
    xa, xb, va, vb = (ca.SX.sym(s, dim) for s in _INPUTS[:4])
    return xa, xb, va, vb, ca.SX.sym("p", N_PARAMS)


def spring_kernel(dim: int) -> ca.Function:
    """SX kernel ``(x_a, x_b, v_a, v_b, p) -> f_a`` of one spring; x, v, f (dim,), p (3,)."""
    xa, xb, va, vb, p = _symbols(dim)
    return ca.Function("cloth_spring", [xa, xb, va, vb, p], [spring_force(xa, xb, va, vb, p)], _INPUTS, ["f_a"])


def check_compression(value) -> str:
    """``value`` if it is one of :data:`COMPRESSION_MODES`, else a TypeError / ValueError naming the fix."""
    if not isinstance(value, str):
        raise TypeError(f"compression must be a string, one of {COMPRESSION_MODES}, got {type(value).__name__} "
                        f"{value!r}")
    if value not in COMPRESSION_MODES:
        raise ValueError(f"compression must be one of {COMPRESSION_MODES}, got {value!r}: 'clamped' keeps the "
                         "implicit step's matrix positive definite under compression")
    return value


def _transverse_clamp(xa, xb, p, dim: int):
    """k (ρ_ε(t) − t)(I − d̂ d̂ᵀ): what the clamp adds to G_x (module docstring), (dim, dim)."""
    k, L0 = p[0], p[2]
    d = xb - xa
    r = ca.sqrt(ca.sumsqr(d) + SAFE_NORM_EPS**2)
    dhat = d / r
    t = (r - SAFE_NORM_EPS - L0) / r
    return k * (smooth_ramp(t, COMPRESSION_SOFTENING) - t) * (ca.DM.eye(dim) - ca.mtimes(dhat, dhat.T))


def spring_linearization_kernel(dim: int, symmetric: bool = False, compression: str = "exact") -> ca.Function:
    """SX kernel ``(x_a, x_b, v_a, v_b, p) -> (f_a, G_x, G_v)`` of one spring.

    G_x = ∂f_a/∂x_b and G_v = ∂f_a/∂v_b, each flattened column-major (dim²,);
    the spring's blocks of ∂F/∂x are −G_x at (a, a) and (b, b), +G_x at
    (a, b) and (b, a) (likewise for ∂F/∂v). ``symmetric`` replaces G_x by ½(G_x + G_xᵀ).
    ``compression`` "clamped" replaces the transverse factor t of G_x by ρ_ε(t) >= 0
    (module docstring); f_a is the exact force either way.
    """
    check_compression(compression)
    xa, xb, va, vb, p = _symbols(dim)
    f = spring_force(xa, xb, va, vb, p)
    gx, gv = ca.jacobian(f, xb), ca.jacobian(f, vb)
    if symmetric:
        gx = 0.5 * (gx + gx.T)
    if compression == "clamped":
        gx = gx + _transverse_clamp(xa, xb, p, dim)
    return ca.Function("cloth_spring_lin", [xa, xb, va, vb, p], [f, ca.vec(gx), ca.vec(gv)],
                       _INPUTS, ["f_a", "G_x", "G_v"])


def spring_params(stiffness: np.ndarray, damping: np.ndarray, rest_lengths: np.ndarray, sel=None) -> ca.DM:
    """(3, n_selected) columns [k_s, c_s, L₀_s] of the springs ``sel`` (index array; all by default)."""
    sel = slice(None) if sel is None else sel
    return ca.DM(np.stack([stiffness[sel], damping[sel], rest_lengths[sel]]))


class Assembly(NamedTuple):
    """Sparsity of ∂F/∂x (and ∂F/∂v) and the constant maps from kernel blocks to its nonzeros.

    nonzeros = springs · vec(G) + particles · vec(J) for spring blocks G
    (dim², n_springs) and per-particle blocks J (dim², n_particles), laid out
    as the kernels return them.
    """

    sparsity: ca.Sparsity  # (dim·n, dim·n): the springs' blocks and the dim × dim diagonal blocks
    springs: ca.DM  # (nnz, dim²·n_springs)
    particles: ca.DM  # (nnz, dim²·n_particles)


def jacobian_assembly(ia: np.ndarray, ib: np.ndarray, n_particles: int, dim: int) -> Assembly:
    """The :class:`Assembly` of springs ``ia[s]``–``ib[s]`` (int arrays (n_springs,)) and n_particles."""
    n = n_particles
    nd = dim * n
    ns = ia.size
    bs = dim * dim  # entries of one block
    e = np.arange(bs)
    r, c = e % dim, e // dim  # column-major entry e of a dim × dim block
    blk_row = np.stack([ia, ia, ib, ib], 1)[:, :, None]
    blk_col = np.stack([ia, ib, ia, ib], 1)[:, :, None]
    sign = np.array([-1.0, 1.0, 1.0, -1.0])[None, :, None]
    rows_s = (dim * blk_row + r).ravel()
    cols_s = (dim * blk_col + c).ravel()
    src_s = np.broadcast_to(bs * np.arange(ns)[:, None, None] + e, (ns, 4, bs)).ravel()
    val_s = np.broadcast_to(sign, (ns, 4, bs)).ravel()
    part = np.arange(n)[:, None]
    rows_p, cols_p = (dim * part + r).ravel(), (dim * part + c).ravel()
    src_p = (bs * part + e).ravel()
    keys = np.unique(np.concatenate([cols_s * nd + rows_s, cols_p * nd + rows_p]))
    col, row = np.divmod(keys, nd)
    colind = np.searchsorted(col, np.arange(nd + 1))
    sp = ca.Sparsity(nd, nd, colind.tolist(), row.tolist())
    nnz = keys.size
    nz_s = np.searchsorted(keys, cols_s * nd + rows_s)
    nz_p = np.searchsorted(keys, cols_p * nd + rows_p)
    T_s = ca.DM(sps.csc_matrix((val_s, (nz_s, src_s)), shape=(nnz, bs * ns)))
    T_p = ca.DM(sps.csc_matrix((np.ones(nz_p.size), (nz_p, src_p)), shape=(nnz, bs * n)))
    return Assembly(sp, T_s, T_p)


def linearized_spring_forces(X, V, ia: np.ndarray, ib: np.ndarray, params: ca.DM, assembly: Assembly,
                             symmetric: bool, compression: str = "exact"):
    """Spring forces and their Jacobian nonzeros on MX.

    X, V : (dim, n_particles) positions [m] and velocities [m/s], one column per particle.
    ia, ib, params : the springs and their (3, n_springs) parameters; ``assembly`` built for them.
    Returns F (dim·n, 1) [N] and the nonzeros of ∂F/∂x [N/m] and ∂F/∂v [N s/m] (nnz, 1) in
    ``assembly.sparsity``. ``symmetric``, ``compression``: as :func:`spring_linearization_kernel`.
    """
    dim, n = X.size1(), X.size2()
    lin = spring_linearization_kernel(dim, symmetric, compression).map(ia.size)
    ia_l, ib_l = ia.tolist(), ib.tolist()
    Fs, Gx, Gv = lin(X[:, ia_l], X[:, ib_l], V[:, ia_l], V[:, ib_l], params)
    F = ca.reshape(ca.mtimes(Fs, scatter_matrix(ia, ib, n)), dim * n, 1)
    return F, ca.mtimes(assembly.springs, ca.vec(Gx)), ca.mtimes(assembly.springs, ca.vec(Gv))


def rest_mode_matrices(rest_positions: np.ndarray, ia: np.ndarray, ib: np.ndarray, rest_lengths: np.ndarray,
                       stiffness: np.ndarray, damping: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-particle Σ_s 2 k_s d̂_s d̂_sᵀ [N/m] and Σ_s 2 c_s d̂_s d̂_sᵀ [N s/m], each (n, dim, dim).

    d̂_s is the rest direction of spring s (from ``rest_positions`` (n, dim)); the
    sums run over the springs ia[s]–ib[s] at each particle. Their largest
    eigenvalues over m_i bound the squared frequency and the damping rate of the
    fastest mode at particle i, for a stability estimate.
    """
    n, dim = rest_positions.shape
    d = rest_positions[ib] - rest_positions[ia]
    dd = np.einsum("si,sj->sij", d, d) / rest_lengths[:, None, None] ** 2
    K, C = np.zeros((n, dim, dim)), np.zeros((n, dim, dim))
    for end in (ia, ib):
        np.add.at(K, end, 2 * stiffness[:, None, None] * dd)
        np.add.at(C, end, 2 * damping[:, None, None] * dd)
    return K, C
