"""Control maps: how the decision variables u become the forces C_n u on the particles.

The objective's effort term is ½ α Σ_{n=0}^{N−1} ‖C_n u‖². A control map turns the
flat decision vector u (length ``n_controls``) into the per-step force matrix

    F = [C_0 u, …, C_{N−1} u]        (n_particles*dim, n_steps)   [N]

column n being the force on every particle during step n (layout of
:mod:`models.protocol`), and computes Σ_n ‖C_n u‖². Every map here is linear, and
stacked over the steps it is one sparse matrix C (:meth:`ControlMap.matrix`):

    F.ravel(order="F") = C @ u        C: (n_steps*n_particles*dim, n_controls)

so ``(C @ u).reshape(n_steps, n_particles, dim)`` is the force array.

The maps shipped here all factor as F = P · U · Bᵀ, with

* U (m*dim, T): the controls, the C-order ravel of u shaped (T, m, dim);
* Bᵀ (T, n_steps): the time basis, the identity (one value per step, T = N) or
  a clamped uniform B-spline with T = K knots (:func:`bspline_basis`);
* P (n_particles*dim, m*dim): the particle map, the identity (m = n_particles),
  a selection of m particles (the others get no force), or m = 1 column block
  copied to every particle (one shared force).

================================  ===========================  ==============================
map                               u shape                      force on particle i, step n
================================  ===========================  ==============================
``PerParticleForces()``           (n_steps, n_particles, dim)  u[n, i]
``SplineForces(K)``               (K, n_particles, dim)        Σ_k B_k(s_n) u[k, i]
``SharedForce()``                 (n_steps, dim)               u[n] (the same for every i)
``SharedForce(n_knots=K)``        (K, dim)                     Σ_k B_k(s_n) u[k]
``SubsetForces(P)``               (n_steps, len(P), dim)       u[n, j] if i = P[j], else 0
``SubsetForces(P, n_knots=K)``    (K, len(P), dim)             Σ_k B_k(s_n) u[k, j] if i = P[j]
================================  ===========================  ==============================

Box bounds (``KeyframeProblem(u_bounds=...)``) apply to the entries of u. For a
spline the basis functions are non-negative and sum to one, so the forces stay
inside the box of the knot values: a box bound on the knots bounds the forces.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla

from . import _checks

__all__ = ["ControlMap", "PerParticleForces", "SharedForce", "SplineForces", "SubsetForces",
           "bspline_basis"]

#: Tolerances and iteration budget (× the number of controls) of the minimum-norm fit
#: used when CᵀC is singular (a rank-deficient control map).
_LSQR_TOL = 1e-14
_LSQR_ITERATIONS = 10


def bspline_basis(n_steps: int, n_knots: int, degree: int = 3) -> np.ndarray:
    """(n_steps, n_knots) matrix B of a clamped uniform B-spline sampled at the steps.

    Entry B[n, k] = B_k(s_n) is basis function k at the normalised time
    s_n = n / (N − 1) of step n (s_0 = 0 for N = 1). The knot vector is clamped
    (degree + 1 repeated knots at 0 and at 1) and uniform inside, so the first
    and last steps take the first and last knot values exactly. Rows are ≥ 0 and
    sum to 1; each row has at most degree + 1 non-zeros. With degree 1 and
    n_knots = n_steps, B is the identity.
    """
    from scipy.interpolate import BSpline

    N = _checks.integer("n_steps", n_steps, minimum=1)
    K = _checks.integer("n_knots", n_knots, minimum=1)
    p = _checks.integer("degree", degree, minimum=0)
    if K < p + 1:
        raise ValueError(f"a degree-{p} B-spline needs n_knots >= {p + 1}, got {K}; raise n_knots "
                         "or lower degree")
    if K == 1:
        return np.ones((N, 1))
    knots = np.r_[np.zeros(p), np.linspace(0.0, 1.0, K - p + 1), np.ones(p)]
    s = np.linspace(0.0, 1.0, N) if N > 1 else np.zeros(1)
    return BSpline.design_matrix(s, knots, p).toarray()


class ControlMap:
    """Interface of a control map (see the module docstring).

    A subclass defines :meth:`shape` and :meth:`forces` (a linear function of u);
    the effort, the matrix C, :meth:`apply` and :meth:`fit` then follow.
    """

    def shape(self, n_steps: int, n_particles: int, dim: int) -> tuple[int, ...]:
        """Shape of the control array u the user sees."""
        raise NotImplementedError

    def n_controls(self, n_steps: int, n_particles: int, dim: int) -> int:
        size = 1
        for s in self.shape(n_steps, n_particles, dim):
            size *= s
        return size

    def forces(self, u, n_steps: int, n_particles: int, dim: int):
        """Forces F (n_particles*dim, n_steps) [N] from the flat MX u (n_controls,)."""
        raise NotImplementedError

    def effort(self, u, n_steps: int, n_particles: int, dim: int):
        """Σ_n ‖C_n u‖² [N²] (MX scalar)."""
        return ca.sumsqr(self.forces(u, n_steps, n_particles, dim))

    def force_vectors(self, u, n_steps: int, n_particles: int, dim: int):
        """(dim, M) MX: the distinct per-particle force vectors f_{n,i} = (C_n u)_i.

        A force limit ‖f_{n,i}‖ ≤ F_max is imposed on each column. By default
        every particle at every step (M = n_steps·n_particles); maps that give
        fewer distinct forces (a shared force, a subset) return only those.
        """
        return ca.reshape(self.forces(u, n_steps, n_particles, dim), dim, n_particles * n_steps)

    def matrix(self, n_steps: int, n_particles: int, dim: int) -> sps.csr_matrix:
        """C = [C_0; …; C_{N−1}] (n_steps*n_particles*dim, n_controls), sparse.

        By default the Jacobian of :meth:`forces` (exact for a linear map).
        """
        u = ca.MX.sym("u", self.n_controls(n_steps, n_particles, dim))
        J = ca.Function("C", [u], [ca.jacobian(ca.vec(self.forces(u, n_steps, n_particles, dim)), u)])
        return sps.csr_matrix(J(np.zeros(u.numel())).sparse())

    def apply(self, u, n_steps: int, n_particles: int, dim: int) -> np.ndarray:
        """Numeric forces (n_steps, n_particles, dim) [N] of the controls u (any shape of n_controls)."""
        C = self.matrix(n_steps, n_particles, dim)
        u = np.asarray(u, dtype=float).ravel()
        if u.size != C.shape[1]:
            raise ValueError(f"u has {u.size} entries; this map takes {C.shape[1]} "
                             f"(shape {self.shape(n_steps, n_particles, dim)})")
        return (C @ u).reshape(n_steps, n_particles, dim)

    def fit(self, forces, n_steps: int, n_particles: int, dim: int) -> np.ndarray:
        """Least-squares controls u = argmin ‖C u − F‖² for forces F (n_steps, n_particles, dim).

        Returns u shaped :meth:`shape`. Exact (F = C u) whenever F is in the
        range of C; for :class:`PerParticleForces` it is F itself.
        """
        F = np.asarray(forces, dtype=float)
        if F.shape != (n_steps, n_particles, dim):
            raise ValueError(f"forces have shape {F.shape}; expected (n_steps, n_particles, dim) = "
                             f"{(n_steps, n_particles, dim)}")
        C = self.matrix(n_steps, n_particles, dim).tocsc()
        CtC = (C.T @ C).tocsc()
        rhs = C.T @ F.ravel()
        try:
            u = spla.spsolve(CtC, rhs) if CtC.shape[0] > 1 else rhs / CtC.toarray().ravel()
        except RuntimeError:
            u = None
        if u is None or not np.all(np.isfinite(u)):  # rank-deficient map: minimum-norm solution
            u = spla.lsqr(C, F.ravel(), atol=_LSQR_TOL, btol=_LSQR_TOL, iter_lim=_LSQR_ITERATIONS * C.shape[1])[0]
        return np.asarray(u, dtype=float).reshape(self.shape(n_steps, n_particles, dim))


def _knots(name: str, n_knots, degree) -> tuple[int | None, int]:
    deg = _checks.integer(f"{name}.degree", degree, minimum=0, maximum=5)
    if n_knots is None:
        return None, deg
    K = _checks.integer(f"{name}.n_knots", n_knots, minimum=1)
    if K < deg + 1:
        raise ValueError(f"{name}.n_knots = {K} is too few for a degree-{deg} spline; give "
                         f"n_knots >= {deg + 1} (or a lower degree)")
    return K, deg


class _Factored(ControlMap):
    """F = P · U · Bᵀ (module docstring). Subclasses define _columns and _particle_matrix."""

    n_knots: int | None
    degree: int
    #: True if one block of U drives every particle (P = 1 ⊗ I); then U has no particle axis.
    shared: ClassVar[bool] = False

    # -- the pieces ----------------------------------------------------------------------
    def _columns(self, n_particles: int) -> int:
        """m, the number of particle blocks of U (1 for a shared force)."""
        raise NotImplementedError

    def _particle_matrix(self, n_particles: int, dim: int) -> sps.csr_matrix | None:
        """P (n_particles*dim, m*dim), or None for the identity."""
        raise NotImplementedError

    def _reach(self, n_particles: int) -> int:
        """How many particles each block of U drives."""
        return n_particles if self.shared else 1

    def _time_steps(self, n_steps: int) -> int:
        if self.n_knots is None:
            return n_steps
        if self.n_knots > n_steps:
            raise ValueError(f"{type(self).__name__}.n_knots = {self.n_knots} exceeds n_steps = {n_steps}; "
                             "a spline with more knots than steps has redundant controls. Use at most "
                             "n_steps knots (or PerParticleForces for one force per step)")
        return self.n_knots

    def _basis(self, n_steps: int) -> np.ndarray | None:
        """B (n_steps, T), or None for the identity (one control per step)."""
        if self.n_knots is None:
            return None
        return bspline_basis(n_steps, self._time_steps(n_steps), self.degree)

    # -- ControlMap ----------------------------------------------------------------------
    def shape(self, n_steps, n_particles, dim):
        T = self._time_steps(n_steps)
        return (T, dim) if self.shared else (T, self._columns(n_particles), dim)

    def _in_time(self, u, n_steps, n_particles, dim):
        """G = U · Bᵀ (m*dim, n_steps): the distinct forces at every step."""
        T = self._time_steps(n_steps)
        U = ca.reshape(u, self._columns(n_particles) * dim, T)
        B = self._basis(n_steps)
        return U if B is None else ca.mtimes(U, ca.DM(sps.csc_matrix(B.T)))

    def forces(self, u, n_steps, n_particles, dim):
        G = self._in_time(u, n_steps, n_particles, dim)
        if self.shared:  # one block for every particle
            return ca.repmat(G, n_particles, 1)
        P = self._particle_matrix(n_particles, dim)
        return G if P is None else ca.mtimes(ca.DM(P.tocsc()), G)

    def effort(self, u, n_steps, n_particles, dim):
        G = self._in_time(u, n_steps, n_particles, dim)
        return self._reach(n_particles) * ca.sumsqr(G)

    def force_vectors(self, u, n_steps, n_particles, dim):
        G = self._in_time(u, n_steps, n_particles, dim)
        return ca.reshape(G, dim, G.numel() // dim)

    def matrix(self, n_steps, n_particles, dim):
        T = self._time_steps(n_steps)
        B = self._basis(n_steps)
        B = sps.identity(T, format="csr") if B is None else sps.csr_matrix(B)
        if self.shared:
            P = sps.kron(np.ones((n_particles, 1)), sps.identity(dim))
        else:
            P = self._particle_matrix(n_particles, dim)
            P = sps.identity(n_particles * dim) if P is None else P
        # vec(P U Bᵀ) = (B ⊗ P) vec(U), column-major vec
        return sps.csr_matrix(sps.kron(B, P))


@dataclass(frozen=True)
class PerParticleForces(ControlMap):
    """One force per particle per step: u has shape (n_steps, n_particles, dim) and C_n u = u_n."""

    def shape(self, n_steps, n_particles, dim):
        return (n_steps, n_particles, dim)

    def forces(self, u, n_steps, n_particles, dim):
        # C-order (n_steps, n_particles, dim) ravel == column-major (n_particles*dim, n_steps)
        return ca.reshape(u, n_particles * dim, n_steps)

    def effort(self, u, n_steps, n_particles, dim):
        return ca.sumsqr(u)

    def force_vectors(self, u, n_steps, n_particles, dim):
        return ca.reshape(u, dim, n_particles * n_steps)

    def matrix(self, n_steps, n_particles, dim):
        return sps.identity(n_steps * n_particles * dim, format="csr")

    def fit(self, forces, n_steps, n_particles, dim):
        F = np.asarray(forces, dtype=float)
        if F.shape != (n_steps, n_particles, dim):
            raise ValueError(f"forces have shape {F.shape}; expected (n_steps, n_particles, dim) = "
                             f"{(n_steps, n_particles, dim)}")
        return F.copy()


@dataclass(frozen=True)
class SplineForces(_Factored):
    """A force per particle that is a B-spline in time with K knots (the seed's spline forces).

    u has shape (n_knots, n_particles, dim): u[k, i] is knot value k of particle
    i [N]. The force during step n is f_{n,i} = Σ_k B_k(s_n) u[k, i] with the
    clamped uniform B-spline basis of :func:`bspline_basis` (s_n = n/(N−1)), so
    C_n = (row n of B) ⊗ I. It cuts the number of controls by N / K.

    Parameters
    ----------
    n_knots : K, 1 <= K <= n_steps, and K >= degree + 1.
    degree : spline degree (default 3, cubic; 0 holds each knot's value piecewise,
        1 interpolates linearly).
    """

    n_knots: int
    degree: int = 3

    def __post_init__(self):
        if self.n_knots is None:
            raise ValueError("SplineForces.n_knots is required (the number of knots K per particle)")
        _knots("SplineForces", self.n_knots, self.degree)

    def _columns(self, n_particles):
        return n_particles

    def _particle_matrix(self, n_particles, dim):
        return None


@dataclass(frozen=True)
class SharedForce(_Factored):
    """One force for every particle, such as wind: C_n u = 1 ⊗ u_n (the same f_n on each particle).

    u has shape (n_steps, dim) (one force per step) or, with ``n_knots`` K,
    (K, dim) (a B-spline in time as in :class:`SplineForces`). The effort is
    Σ_n ‖C_n u‖² = n_particles Σ_n ‖f_n‖², the total force effort over particles.
    A force limit applies to f_n (once per step).

    Parameters
    ----------
    n_knots : None (one force per step) or K knots of a spline.
    degree : spline degree (default 3; used only with n_knots).
    """

    n_knots: int | None = None
    degree: int = 3

    def __post_init__(self):
        _knots("SharedForce", self.n_knots, self.degree)

    shared: ClassVar[bool] = True

    def _columns(self, n_particles):
        return 1

    def _particle_matrix(self, n_particles, dim):
        return None


@dataclass(frozen=True)
class SubsetForces(_Factored):
    """Forces on the chosen ``particles`` only; every other particle gets none.

    u has shape (n_steps, len(particles), dim) or, with ``n_knots`` K,
    (K, len(particles), dim): u[·, j] drives particle ``particles[j]``, per step
    or as a B-spline in time. C_n u puts those forces in the rows of the chosen
    particles and zeros elsewhere.

    Parameters
    ----------
    particles : 1-D sequence of distinct particle indices (checked against the
        model when the problem is built).
    n_knots : None (one force per step) or K knots of a spline.
    degree : spline degree (default 3; used only with n_knots).
    """

    particles: tuple
    n_knots: int | None = None
    degree: int = 3

    def __post_init__(self):
        arr = _checks.indices("SubsetForces.particles", self.particles, None, nonempty=True)
        object.__setattr__(self, "particles", tuple(int(i) for i in arr))
        _knots("SubsetForces", self.n_knots, self.degree)

    def _columns(self, n_particles):
        _checks.indices("SubsetForces.particles", self.particles, n_particles)
        return len(self.particles)

    def _particle_matrix(self, n_particles, dim):
        m = self._columns(n_particles)
        rows = (np.asarray(self.particles)[:, None] * dim + np.arange(dim)[None, :]).ravel()
        return sps.csr_matrix((np.ones(m * dim), (rows, np.arange(m * dim))), shape=(n_particles * dim, m * dim))
