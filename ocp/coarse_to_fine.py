"""Coarse-to-fine: optimise a low-resolution problem, then warm-start the full one.

The seed's "low resolution for the optimisation, then high resolution": solve a
coarse version of a keyframe problem (a coarser cloth grid, fewer agents, fewer
steps), carry its control forces over to the fine problem, interpolated in
space and time, and start the fine optimisation there:

    u_c = argmin φ_c          (coarse)
    u_0 = T(u_c)              (:func:`transfer_controls`)
    u_f = argmin φ_f from u_0 (``ocp.solve(fine, solver, u0=u_0)``)

The transfer T works on forces, so it applies to any pair of control maps:

1. coarse forces F_c = C^c u_c, (N_c, n_c, dim) [N];
2. per unit mass (by default): a_c = F_c / m_c [m/s²], so a finer cloth whose
   particles are lighter gets proportionally smaller forces;
3. in space, a_s[n, i] = Σ_j S[i, j] a_c[n, j] with weights S (n_f, n_c):
   bilinear on the grid parameters for two grid cloths, inverse-distance
   weights over the nearest initial positions x_0 otherwise, the identity for
   the same particles;
4. in time, linear interpolation at the midpoints of the fine steps, in time
   normalised by each problem's horizon N·dt (so the two problems should span
   the same horizon), holding the end values;
5. back to forces F_f = m_f a, then the fine controls u_0 = argmin ‖C^f u − F_f‖²
   (:meth:`ocp.ControlMap.fit`), clipped to the fine box bounds.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from models import capabilities

from .problem import KeyframeProblem
from .solution import Solution
from .solve import solve

#: Smallest length scale [m] (avoids 0/0 when all particles coincide).
_TINY = 1e-300
#: Relative distance below which a fine particle sits on a coarse one and copies its force.
_COINCIDENT = 1e-12

__all__ = ["CoarseToFine", "solve_coarse_to_fine", "space_weights", "time_weights", "transfer_controls"]

SPACE_METHODS = ("auto", "identity", "grid", "nearest")


def _grid_weights(coarse_shape, fine_shape) -> np.ndarray:
    """(n_f, n_c) bilinear weights from a coarse to a fine rows × cols grid (row-major indices)."""
    (rc, cc), (rf, cf) = coarse_shape, fine_shape

    def axis(n_c, n_f):
        """(n_f, n_c) linear interpolation weights along one grid axis."""
        W = np.zeros((n_f, n_c))
        s = np.linspace(0.0, n_c - 1.0, n_f) if n_f > 1 else np.zeros(1)
        lo = np.clip(np.floor(s).astype(int), 0, max(n_c - 2, 0))
        t = s - lo
        W[np.arange(n_f), lo] += 1.0 - t
        if n_c > 1:
            W[np.arange(n_f), lo + 1] += t
        return W

    return np.kron(axis(rc, rf), axis(cc, cf))


def _nearest_weights(x_c: np.ndarray, x_f: np.ndarray, k: int) -> np.ndarray:
    """(n_f, n_c) inverse-distance weights over the k nearest coarse points (1 on a coincident one)."""
    k = min(k, x_c.shape[0])
    d = np.linalg.norm(x_f[:, None, :] - x_c[None, :, :], axis=-1)          # (n_f, n_c)
    idx = np.argsort(d, axis=1)[:, :k]
    dk = np.take_along_axis(d, idx, axis=1)
    scale = max(float(np.max(d)), _TINY)
    w = 1.0 / np.maximum(dk / scale, _COINCIDENT) ** 2
    exact = dk[:, 0] <= _COINCIDENT * scale
    w[exact] = 0.0
    w[exact, 0] = 1.0
    W = np.zeros_like(d)
    np.put_along_axis(W, idx, w / w.sum(axis=1, keepdims=True), axis=1)
    return W


def space_weights(coarse: KeyframeProblem, fine: KeyframeProblem, method: str = "auto",
                  neighbours: int = 4) -> np.ndarray:
    """(n_f, n_c) weights S of the spatial interpolation (rows sum to 1).

    method : "identity" (same particles), "grid" (bilinear between two grid
        cloths, on the grid parameters (i/(rows−1), j/(cols−1))), "nearest"
        (inverse-distance weights over the ``neighbours`` nearest initial
        positions x_0), or "auto": identity if both have the same number of
        particles, else grid if both models have a ``grid_shape``, else nearest.
    """
    if method not in SPACE_METHODS:
        raise ValueError(f"space must be one of {SPACE_METHODS} or an (n_fine, n_coarse) array, got {method!r}")
    n_c, n_f = coarse.model.n_particles, fine.model.n_particles
    g_c, g_f = capabilities(coarse.model).grid_shape, capabilities(fine.model).grid_shape
    if method == "auto":
        method = "identity" if n_c == n_f else ("grid" if g_c is not None and g_f is not None else "nearest")
    if method == "identity":
        if n_c != n_f:
            raise ValueError(f"space='identity' needs the same particles; the coarse problem has {n_c} "
                             f"and the fine one {n_f}. Use 'grid', 'nearest' or 'auto'")
        return np.eye(n_f)
    if method == "grid":
        if g_c is None or g_f is None:
            raise ValueError("space='grid' needs two grid cloths (models.Cloth.grid); use 'nearest'")
        return _grid_weights(tuple(g_c), tuple(g_f))
    if int(neighbours) < 1:
        raise ValueError(f"neighbours must be >= 1, got {neighbours}")
    return _nearest_weights(coarse.x0, fine.x0, int(neighbours))


def time_weights(n_coarse: int, n_fine: int) -> np.ndarray:
    """(n_fine, n_coarse) weights of linear interpolation between step midpoints.

    Step n of N spans the normalised time [n/N, (n+1)/N); its value sits at the
    midpoint (n + ½)/N. Fine midpoints outside the coarse ones hold the end values.
    Rows sum to 1; for n_fine = n_coarse it is the identity.
    """
    s_c = (np.arange(n_coarse) + 0.5) / n_coarse
    s_f = (np.arange(n_fine) + 0.5) / n_fine
    W = np.zeros((n_fine, n_coarse))
    for j in range(n_coarse):
        e = np.zeros(n_coarse)
        e[j] = 1.0
        W[:, j] = np.interp(s_f, s_c, e)
    return W


def transfer_controls(coarse: KeyframeProblem, u, fine: KeyframeProblem, *, space="auto",
                      per_mass: bool = True, neighbours: int = 4) -> np.ndarray:
    """Controls for ``fine`` (shaped ``fine.u_shape``) interpolated from controls u of ``coarse``.

    Parameters
    ----------
    coarse, fine : :class:`ocp.KeyframeProblem` of the same dimension; the fine
        one may have more particles, more steps and any control map.
    u : controls of the coarse problem (``coarse.u_shape`` or flat), e.g. a
        coarse ``Solution.u``.
    space : a method of :func:`space_weights` ("auto" by default) or an explicit
        (n_fine, n_coarse) weight array.
    per_mass : interpolate the forces per unit mass (default; forces then scale
        with the fine particles' masses) rather than the forces themselves.
    neighbours : number of coarse particles of the "nearest" method.

    See the module docstring for the five steps. The result lies within the
    fine ``u_bounds``.
    """
    for name, pb in (("coarse", coarse), ("fine", fine)):
        if not isinstance(pb, KeyframeProblem):
            raise TypeError(f"{name} must be an ocp.KeyframeProblem, got {type(pb).__name__}")
    d = coarse.model.dim
    if fine.model.dim != d:
        raise ValueError(f"the coarse problem is {d}-D and the fine one {fine.model.dim}-D; "
                         "give problems of the same dimension")
    n_c, n_f = coarse.model.n_particles, fine.model.n_particles
    N_c, N_f = coarse.n_steps, fine.n_steps
    F_c = coarse.controls.apply(coarse.flat_u(u), N_c, n_c, d)              # (N_c, n_c, d) [N]
    m_c = np.asarray(coarse.model.masses, float)
    m_f = np.asarray(fine.model.masses, float)
    A = F_c / m_c[None, :, None] if per_mass else F_c
    if isinstance(space, str):
        S = space_weights(coarse, fine, space, neighbours)
    else:
        S = np.asarray(space, dtype=float)
        if S.shape != (n_f, n_c):
            raise ValueError(f"space weights have shape {S.shape}; expected (n_fine, n_coarse) = {(n_f, n_c)}")
    A = np.einsum("ij,njd->nid", S, A)                                     # (N_c, n_f, d)
    A = np.einsum("mn,nid->mid", time_weights(N_c, N_f), A)                # (N_f, n_f, d)
    F_f = A * m_f[None, :, None] if per_mass else A
    u_f = fine.controls.fit(F_f, N_f, n_f, d).ravel()
    if fine.u_bounds is not None:
        u_f = np.clip(u_f, *fine.u_bounds)
    return u_f.reshape(fine.u_shape)


@dataclass(frozen=True, eq=False)
class CoarseToFine:
    """The result of :func:`solve_coarse_to_fine`.

    Attributes
    ----------
    solutions : one :class:`ocp.Solution` per level, coarsest first.
    warm_starts : the controls each level started from (zeros for the first).
    transfer_time : seconds spent transferring controls between levels.
    wall_time : seconds in all, solves and transfers.
    """

    solutions: tuple
    warm_starts: tuple
    transfer_time: float
    wall_time: float

    @property
    def solution(self) -> Solution:
        """The finest level's solution."""
        return self.solutions[-1]

    def summary(self) -> str:
        lines = [f"level {k}: {s.summary()}" for k, s in enumerate(self.solutions)]
        lines.append(f"total {self.wall_time:.2f} s (transfers {self.transfer_time:.3f} s)")
        return "\n".join(lines)


def solve_coarse_to_fine(problems: Sequence[KeyframeProblem], solver=None, *, solvers=None,
                         space="auto", per_mass: bool = True, u0=None) -> CoarseToFine:
    """Solve ``problems`` from coarsest to finest, each warm-started by the last.

    Parameters
    ----------
    problems : two or more :class:`ocp.KeyframeProblem`, coarsest first.
    solver : the solver for every level (default :class:`ocp.LBFGS`).
    solvers : optional sequence with one solver per level (overrides ``solver``),
        e.g. a loose tolerance on the coarse levels.
    space, per_mass : passed to :func:`transfer_controls`.
    u0 : initial controls of the coarsest level (zeros by default).
    """
    problems = tuple(problems)
    if len(problems) < 2:
        raise ValueError("solve_coarse_to_fine needs at least two problems, coarsest first")
    if solvers is None:
        solvers = [solver] * len(problems)
    solvers = list(solvers)
    if len(solvers) != len(problems):
        raise ValueError(f"solvers has {len(solvers)} entries for {len(problems)} problems; give one per level")
    t0 = time.perf_counter()
    transfer = 0.0
    sols, starts = [], []
    start = problems[0].shaped_u(u0) if u0 is not None else np.zeros(problems[0].u_shape)
    for k, (problem, slv) in enumerate(zip(problems, solvers)):
        if k:
            t = time.perf_counter()
            start = transfer_controls(problems[k - 1], sols[-1].u, problem, space=space, per_mass=per_mass)
            transfer += time.perf_counter() - t
        starts.append(start)
        sols.append(solve(problem, slv, u0=start))
    return CoarseToFine(tuple(sols), tuple(starts), transfer, time.perf_counter() - t0)
