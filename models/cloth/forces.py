"""The force law of a :class:`models.Cloth` in CasADi: F(x, v) and its linearisation (F, K, D).

F(x, v) = Σ_s springs + M g + Σ_i f_i(x_i, v_i)  [N], on flat vectors
(n_particles*dim,) laid out as in :mod:`models.protocol`: the damped springs of
:mod:`models.cloth.springs`, gravity, and per particle the air drag −c_air v_i plus
the penalties of the obstacles (:mod:`models.obstacles`).

The linearisation gives the sparse K = ∂F/∂x [N/m] and D = ∂F/∂v [N s/m]
(dim·n, dim·n) of the implicit step: the springs listed in ``implicit`` add
their dim × dim blocks, the others add to F only (they are integrated
explicitly within the implicit step), and the per-particle forces add
diagonal blocks. With ``symmetric`` the position blocks are replaced by their
symmetric parts, as an LDLᵀ solver needs.

Build for scale: the spring kernel is one small SX Function lifted over all
springs with ``Function.map``; the end points are gathered by MX indexing and
the forces scatter-added with one sparse product
(:func:`models.kernels.lift_pairs`). K and D come from the same kernel as
per-spring dim × dim blocks, placed into a sparse matrix by one constant
sparse product (:func:`models.cloth.springs.jacobian_assembly`). The step therefore
stays a small MX graph around mapped SX kernels.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.sparse as sps

from ..kernels import lift_pairs
from . import springs as spr

#: max_stable_dt returns this fraction of the estimated stability limit (a cloth's, a chain's)
STABILITY_SAFETY = 0.9

__all__ = ["ClothForces", "SpringForceLaw"]


@dataclass(frozen=True, eq=False)
class ClothForces:
    """F(x, v), (F, K, D) and the particle kernel of a cloth (module docstring).

    springs : (n_springs, 2) int particle pairs.
    stiffness, damping, rest_lengths : (n_springs,) k_s [N/m], c_s [N s/m], L₀_s [m].
    implicit : int indices of the springs whose blocks enter K and D.
    masses : (n_particles,) [kg].  gravity : (dim,) g [m/s²].  drag : c_air [kg/s].
    obstacles : :mod:`models.obstacles` obstacles.  symmetric : K from symmetric blocks.
    dim : spatial dimension.
    compression : "exact" or "clamped", the springs' transverse stiffness under compression in K
        (:mod:`models.cloth.springs`; F is exact either way).
    """

    springs: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    rest_lengths: np.ndarray
    implicit: np.ndarray
    masses: np.ndarray
    gravity: np.ndarray
    drag: float
    obstacles: tuple
    symmetric: bool
    dim: int
    compression: str = "exact"

    @property
    def n_particles(self) -> int:
        return self.masses.size

    def spring_params(self, sel=None) -> ca.DM:
        """(3, n_selected) columns [k_s, c_s, L₀_s] of the springs ``sel`` (all by default)."""
        return spr.spring_params(self.stiffness, self.damping, self.rest_lengths, sel)

    def particle_kernel(self, linearize: bool = False, symmetric: bool = False) -> ca.Function:
        """SX kernel of the per-particle forces (drag and obstacles, not gravity).

        ``(x, v) -> f`` or, with ``linearize``, ``(x, v) -> (f, J_x, J_v)`` with
        J_x = ∂f/∂x and J_v = ∂f/∂v flattened column-major (dim²,); x, v, f (dim,).
        """
        x, v = ca.SX.sym("x", self.dim), ca.SX.sym("v", self.dim)
        f = -self.drag * v
        for ob in self.obstacles:
            f = f + ob.force(x, v)
        if not linearize:
            return ca.Function("cloth_particle", [x, v], [f], ["x", "v"], ["f"])
        jx, jv = ca.jacobian(f, x), ca.jacobian(f, v)
        if symmetric:
            jx = 0.5 * (jx + jx.T)
        return ca.Function("cloth_particle_lin", [x, v], [f, ca.vec(jx), ca.vec(jv)],
                           ["x", "v"], ["f", "J_x", "J_v"])

    @property
    def _has_particle_forces(self) -> bool:
        return bool(self.obstacles) or self.drag > 0

    def _gravity_force(self) -> ca.DM:
        return ca.DM((self.masses[:, None] * self.gravity[None, :]).ravel())

    def _lifted_springs(self, sel):
        """``(x, v, params) -> F`` of the springs ``sel`` lifted with :func:`models.kernels.lift_pairs`."""
        return lift_pairs(spr.spring_kernel(self.dim), self.springs[sel, 0], self.springs[sel, 1],
                          self.n_particles, self.dim)

    def force(self, x, v):
        """F(x, v) on MX flat vectors (n_particles*dim,) [N]."""
        n, dim = self.n_particles, self.dim
        F = self._gravity_force() + self._lifted_springs(slice(None))(x, v, self.spring_params())
        if self._has_particle_forces:
            mapped = self.particle_kernel().map(n)
            F = F + ca.reshape(mapped(ca.reshape(x, dim, n), ca.reshape(v, dim, n)), dim * n, 1)
        return F

    @cached_property
    def assembly(self) -> spr.Assembly:
        """The sparse assembly of K and D from the implicit springs' and the particles' blocks."""
        imp = self.implicit
        return spr.jacobian_assembly(self.springs[imp, 0], self.springs[imp, 1], self.n_particles, self.dim)

    def linearize(self, x, v):
        """(F, K, D) on MX: force (dim·n,) [N], sparse K = ∂F/∂x and D = ∂F/∂v (dim·n, dim·n)."""
        n, dim = self.n_particles, self.dim
        assembly = self.assembly
        imp = self.implicit
        exp = np.setdiff1d(np.arange(self.springs.shape[0]), imp)
        X, V = ca.reshape(x, dim, n), ca.reshape(v, dim, n)
        F = self._gravity_force()
        k_nz = d_nz = ca.DM.zeros(assembly.sparsity.nnz(), 1)
        if imp.size:
            Fs, k_nz, d_nz = spr.linearized_spring_forces(X, V, self.springs[imp, 0], self.springs[imp, 1],
                                                          self.spring_params(imp), assembly, self.symmetric,
                                                          self.compression)
            F = F + Fs
        if exp.size:
            F = F + self._lifted_springs(exp)(x, v, self.spring_params(exp))
        if self._has_particle_forces:
            Fp, Jx, Jv = self.particle_kernel(linearize=True, symmetric=self.symmetric).map(n)(X, V)
            F = F + ca.reshape(Fp, dim * n, 1)
            k_nz = k_nz + ca.mtimes(assembly.particles, ca.vec(Jx))
            d_nz = d_nz + ca.mtimes(assembly.particles, ca.vec(Jv))
        return F, ca.MX(assembly.sparsity, k_nz), ca.MX(assembly.sparsity, d_nz)

    # ------------------------------------------------------------------ numeric evaluation
    def _flat(self, name: str, value) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.size != self.dim * self.n_particles:
            raise ValueError(f"{name} must have shape ({self.n_particles}, {self.dim}), got {arr.shape}")
        return arr.ravel()

    def _symbols(self):
        nd = self.dim * self.n_particles
        return ca.MX.sym("x", nd), ca.MX.sym("v", nd)

    @cached_property
    def force_function(self) -> ca.Function:
        """``(x, v) -> F``, each flat (n_particles*dim,)."""
        x, v = self._symbols()
        return ca.Function("force", [x, v], [self.force(x, v)], ["x", "v"], ["F"])

    @cached_property
    def jacobians_function(self) -> ca.Function:
        """``(x, v) -> (K, D)`` on flat x, v (n_particles*dim,): the sparse Jacobians of :meth:`linearize`."""
        x, v = self._symbols()
        _, K, D = self.linearize(x, v)
        return ca.Function("jacobians", [x, v], [K, D], ["x", "v"], ["K", "D"])

    def numeric_force(self, x, v) -> np.ndarray:
        """F(x, v) (n_particles, dim) [N] at numeric x, v (n_particles, dim)."""
        F = self.force_function(x=self._flat("x", x), v=self._flat("v", v))["F"]
        return np.asarray(F).reshape(self.n_particles, self.dim)

    def numeric_jacobians(self, x, v) -> tuple[sps.csc_matrix, sps.csc_matrix]:
        """Sparse K [N/m] and D [N s/m] (dim·n, dim·n) at numeric x, v (n_particles, dim)."""
        out = self.jacobians_function(x=self._flat("x", x), v=self._flat("v", v))
        return out["K"].sparse(), out["D"].sparse()

    @cached_property
    def _obstacle_kernels(self) -> list[ca.Function]:
        return [ob.kernel().map(self.n_particles) for ob in self.obstacles]

    def energy(self, x, v) -> float:
        """Total energy [J] of numeric x, v (n_particles, dim).

        E = ½ Σ m_i |v_i|² + ½ Σ_s k_s (L_s − L₀_s)² − Σ m_i g·x_i + Σ ψ_obstacle(x_i):
        kinetic, spring, gravity and obstacle penalty potential (damping and drag dissipate).
        """
        x = self._flat("x", x).reshape(-1, self.dim)
        v = self._flat("v", v).reshape(-1, self.dim)
        kinetic = 0.5 * np.sum(self.masses * np.sum(v**2, axis=1))
        spring = 0.5 * np.sum(self.stiffness * (spr.spring_lengths(x, self.springs) - self.rest_lengths) ** 2)
        gravity = -np.sum(self.masses * (x @ self.gravity))
        penalty = 0.0
        for kernel in self._obstacle_kernels:
            penalty += float(ca.sum2(kernel(x=x.T, v=v.T)["psi"]))
        return float(kinetic + spring + gravity + penalty)

    def load_bounds(self, rest_positions: np.ndarray, stretch_allowance: float) -> tuple[np.ndarray, np.ndarray]:
        """Per particle bounds [N/m], [N s/m] of the largest eigenvalue of its rows of −K and −D, each (n,).

        The implicit springs' rest-direction matrices Σ_s 2 k_s d̂_s d̂_sᵀ (and with c_s) of
        :func:`models.cloth.springs.rest_mode_matrices` at ``rest_positions`` (n, dim), the stiffness
        times ``stretch_allowance`` (≥ 1, room for the transverse stiffness k (1 − L₀/L) of
        stretched springs), plus the stiffest obstacle's penalty k, and the drag and the largest
        obstacle damping + friction (for :func:`models.linear_solve.condition_estimate`).
        """
        imp = self.implicit
        K, C = spr.rest_mode_matrices(rest_positions, self.springs[imp, 0], self.springs[imp, 1],
                                      self.rest_lengths[imp], self.stiffness[imp], self.damping[imp])
        k = stretch_allowance * np.linalg.eigvalsh(K)[:, -1] + max((ob.stiffness for ob in self.obstacles), default=0.0)
        c = np.linalg.eigvalsh(C)[:, -1] + self.drag + max((ob.damping + ob.friction for ob in self.obstacles),
                                                           default=0.0)
        return k, c

    def stable_dt(self, rest_positions: np.ndarray, explicit: np.ndarray, free: np.ndarray, *,
                  particle_forces: bool, safety: float) -> float:
        """``safety`` times an estimate [s] of symplectic Euler's stability limit (inf if none).

        One mode m ẍ = −k x − c ẋ is stable iff ω² dt² + 2 γ dt < 4, with
        ω² = k/m and γ = c/m. ω² and γ are bounded per particle i by the largest
        eigenvalues of :func:`models.cloth.springs.rest_mode_matrices` of the springs
        ``explicit`` (int indices) over m_i, plus, with ``particle_forces``, the
        stiffest obstacle's k / m_i in ω² and drag plus the obstacles' damping
        and friction over m_i in γ; the maxima run over the particles ``free``
        (bool (n_particles,)). The limit is the positive root
        dt = (√(γ² + 4ω²) − γ) / ω² (or 2 / γ without stiffness).
        rest_positions : (n_particles, dim) [m], the rest directions d̂_s.
        """
        contact_k = contact_c = drag = 0.0
        if particle_forces:
            contact_k = max((ob.stiffness for ob in self.obstacles), default=0.0)
            contact_c = max((ob.damping + ob.friction for ob in self.obstacles), default=0.0)
            drag = self.drag
        K, C = spr.rest_mode_matrices(rest_positions, self.springs[explicit, 0], self.springs[explicit, 1],
                                      self.rest_lengths[explicit], self.stiffness[explicit], self.damping[explicit])
        m = self.masses[free]
        omega2 = np.max((np.linalg.eigvalsh(K[free])[:, -1] + contact_k) / m, initial=0.0)
        gamma = np.max((np.linalg.eigvalsh(C[free])[:, -1] + drag + contact_c) / m, initial=0.0)
        if omega2 == 0:
            return safety * 2.0 / gamma if gamma > 0 else float("inf")
        return float(safety * (np.sqrt(gamma**2 + 4 * omega2) - gamma) / omega2)


class SpringForceLaw:
    """The force law of a mass-spring model, as its users see it: F, K and D, energy, spring lengths, kernels.

    A mixin of the mass-spring models (:class:`models.Cloth`, :class:`models.Chain`): the class
    provides ``_forces``, its :class:`ClothForces`. Positions x [m] and velocities v [m/s] are
    (n_particles, dim) when numeric; forces are in N.
    """

    _forces: ClothForces

    @property
    def n_springs(self) -> int:
        return self._forces.springs.shape[0]

    def spring_kernel(self) -> ca.Function:
        """SX kernel ``(x_a, x_b, v_a, v_b, p) -> f_a`` of one spring, p = [k, c, L₀]; each (dim,) [N]."""
        return spr.spring_kernel(self._forces.dim)

    def spring_linearization_kernel(self, symmetric: bool = False) -> ca.Function:
        """SX kernel ``(x_a, x_b, v_a, v_b, p) -> (f_a, G_x, G_v)`` of one spring, with this model's
        ``compression`` (:func:`models.cloth.springs.spring_linearization_kernel`)."""
        return spr.spring_linearization_kernel(self._forces.dim, symmetric, self._forces.compression)

    def particle_kernel(self, linearize: bool = False, symmetric: bool = False) -> ca.Function:
        """SX kernel ``(x, v) -> f`` (or ``-> (f, J_x, J_v)``) of the drag and obstacle forces on one
        particle (:meth:`ClothForces.particle_kernel`)."""
        return self._forces.particle_kernel(linearize, symmetric)

    def force(self, x, v):
        """Total force F(x, v) [N] (springs, gravity, drag, obstacles; no control).

        With numeric x, v (n_particles, dim) [m], [m/s] it returns (n_particles, dim);
        with CasADi MX (or SX) flat vectors (n_particles*dim,) it returns the expression.
        """
        if isinstance(x, (ca.MX, ca.SX)) or isinstance(v, (ca.MX, ca.SX)):
            return self._forces.force(x, v)
        return self._forces.numeric_force(x, v)

    def jacobians(self, x, v) -> tuple[sps.csc_matrix, sps.csc_matrix]:
        """Sparse K = ∂F/∂x [N/m] and D = ∂F/∂v [N s/m], (dim·n, dim·n), at numeric x, v (n, dim).

        These are the matrices the implicit step uses (with "cg" and "ldl",
        K is the symmetric part of ∂F/∂x; with compression "clamped", K has the clamped
        transverse stiffness).
        """
        return self._forces.numeric_jacobians(x, v)

    def spring_lengths(self, x) -> np.ndarray:
        """(…, n_springs) lengths |x_b − x_a| [m] of positions x (…, n_particles, dim)."""
        return spr.spring_lengths(x, self._forces.springs)

    def energy(self, x, v) -> float:
        """Total energy [J] of numeric x, v (n_particles, dim).

        E = ½ Σ m_i |v_i|² + ½ Σ_s k_s (L_s − L₀_s)² − Σ m_i g·x_i + Σ ψ_obstacle(x_i):
        kinetic, spring, gravity and obstacle penalty potential (damping and drag dissipate).
        """
        return self._forces.energy(x, v)
