"""The implicit step of a cloth without an assembled matrix: per-spring blocks for CG and the reverse.

For A = M − dt D − dt² K of :mod:`models.integrators`, every implicit spring s
(a → b) contributes the 3 × 3 block H_s = dt G_v + dt² G_x (G = ∂f_a/∂x_b,
∂f_a/∂v_b of :func:`models.cloth.springs.spring_linearization_kernel`) and every
particle p the block H_p = dt J_v + dt² J_x of its drag and obstacle forces, so

    (A y)_i = m_i y_i − Σ_{s ∋ i} ± H_s (y_b − y_a) − H_p y_p

(+ at a, − at b). :meth:`ClothBlocks.operator` is this product (gathers of the
end points, the mapped block kernel, one scatter product), O(n_springs); the
diagonal blocks m_i I + Σ_{s∋i} H_s − H_p feed the preconditioners.

:meth:`ClothBlocks.sigma_gradient` is the part of the step's reverse that
depends on the state: the gradient of

    σ = dt λᵀ F + dt² λᵀ K (v + Δv) + dt λᵀ D Δv         (λ, Δv held fixed)

= Σ_s [−dt Δλᵀ f_s − dt² Δλᵀ G_x (Δv_s + ΔΔv_s) − dt Δλᵀ G_v ΔΔv_s] + Σ_p [dt λ_pᵀ f_p + …]
(Δ = end b minus end a), one small SX kernel per spring and per particle, so
the reverse never forms second derivatives of the assembled matrix.

Which linear solver
-------------------
``linear_solver`` is the solver of the implicit step's linear system
A Δv = b (:mod:`models.integrators`, :mod:`models.linear_solve`):

* "cg" (default): preconditioned conjugate gradients with a fixed iteration
  count, chosen from an estimate of the condition number (stiffness, damping,
  masses, obstacles, dt) for the relative residual ``cg_tolerance`` (default
  1e-12: the gradient then matches the direct solve to ~1e-11), or given as
  ``cg_iterations``. Needs symmetric positive definite A, so ∂F/∂x is
  replaced by its symmetric part ½(K + Kᵀ), as for "ldl". Cheapest by far
  at dt ≈ 0.01 s, where A is close to the mass matrix; the residual of every
  step of a rollout is checked by :meth:`models.Cloth.linear_residuals`.
* "ldl": sparse LDLᵀ, a direct solve of the same symmetrised system. Exact
  whatever the conditioning, but its factorisation grows fast with size.
* "qr" (and "csparse", VM only): a direct solve with the exact, non-symmetric
  ∂F/∂x. The symmetrisation drops the skew part of the position derivative
  of the damping forces (spring damping, obstacle damping and friction), so
  "cg"/"ldl" and "qr" are slightly different integrators: without damping
  they agree, with damping in contact their trajectories and gradients
  differ (by up to tens of per cent in the gradient). Use "qr" when that
  skew part matters, "ldl" for a stiff symmetric system (CG would need more
  than :data:`models.linear_solve.MAX_CG_ITERATIONS` iterations; the step warns).

The iteration count is fixed when the step is built (a static graph for AD
and code generation); the iteration counts and costs for stiffer cloth are
in benchmarks/implicit.py and benchmarks/results.md.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from .. import _checks, linear_solve
from ..integrators import implicit_system, linearized_implicit_euler
from ..kernels import scatter_matrix
from ..linear_solve import Operator
from . import springs as spr
from .forces import ClothForces

__all__ = ["STRETCH_ALLOWANCE", "ClothBlocks", "ImplicitSolve", "iteration_count", "step_residuals"]

#: Factor on the springs' rest-direction stiffness in the condition estimate: room for the
#: transverse stiffness k (1 − L₀/L) of springs stretched by up to 25 %.
STRETCH_ALLOWANCE = 1.25


def _block_apply(dim: int, n: int) -> ca.Function:
    """``(B (dim², n), y (dim, n)) -> (dim, n)``: every column's dim × dim block (column-major) times y."""
    B, y = ca.SX.sym("B", dim * dim), ca.SX.sym("y", dim)
    return ca.Function("block_times", [B, y], [ca.mtimes(ca.reshape(B, dim, dim), y)]).map(n)


@dataclass(frozen=True, eq=False)
class ClothBlocks:
    """Matrix-free implicit system of a cloth (module docstring).

    forces : the cloth's :class:`models.cloth.forces.ClothForces`.
    pinned : (k,) int pinned particles (identity rows and columns, zero right-hand side).
    dt : step size [s].
    """

    forces: ClothForces
    pinned: np.ndarray
    dt: float

    @property
    def _n(self) -> int:
        return self.forces.n_particles

    @cached_property
    def _ends(self):
        cf = self.forces
        imp = cf.implicit
        exp = np.setdiff1d(np.arange(cf.springs.shape[0]), imp)
        return imp, exp, cf.springs[imp, 0], cf.springs[imp, 1]

    def _spring_difference(self, Y, ia, ib):
        return Y[:, ib.tolist()] - Y[:, ia.tolist()]

    def operator_data(self, x, v):
        """(F (nd,), K v (nd,), data): the force, the product K v and the operator data
        [vec(H_s) (dim²·n_implicit); vec(H_p) (dim²·n)] at MX x, v (nd,)."""
        cf, dim, n, dt = self.forces, self.forces.dim, self._n, self.dt
        imp, exp, ia, ib = self._ends
        X, V = ca.reshape(x, dim, n), ca.reshape(v, dim, n)
        F = cf._gravity_force()
        Kv = ca.MX.zeros(dim * n, 1)
        Hs = ca.MX.zeros(dim * dim, 0)
        if imp.size:
            lin = spr.spring_linearization_kernel(dim, cf.symmetric, cf.compression).map(imp.size)
            Fs, Gx, Gv = lin(X[:, ia.tolist()], X[:, ib.tolist()], V[:, ia.tolist()], V[:, ib.tolist()],
                             cf.spring_params(imp))
            S = scatter_matrix(ia, ib, n)
            F = F + ca.reshape(ca.mtimes(Fs, S), dim * n, 1)
            dV = self._spring_difference(V, ia, ib)
            Kv = Kv + ca.reshape(ca.mtimes(_block_apply(dim, imp.size)(Gx, dV), S), dim * n, 1)
            Hs = dt * Gv + dt**2 * Gx
        if exp.size:
            F = F + cf._lifted_springs(exp)(x, v, cf.spring_params(exp))
        Hp = ca.MX.zeros(dim * dim, n)
        if cf._has_particle_forces:
            Fp, Jx, Jv = cf.particle_kernel(linearize=True, symmetric=cf.symmetric).map(n)(X, V)
            F = F + ca.reshape(Fp, dim * n, 1)
            Kv = Kv + ca.reshape(_block_apply(dim, n)(Jx, V), dim * n, 1)
            Hp = dt * Jv + dt**2 * Jx
        return F, Kv, ca.vertcat(ca.vec(Hs), ca.vec(Hp))

    @cached_property
    def operator(self) -> Operator:
        """The :class:`models.linear_solve.Operator` of A (pinned rows and columns the identity)."""
        cf, dim, n = self.forces, self.forces.dim, self._n
        imp, _, ia, ib = self._ends
        ns = imp.size
        data, y = ca.MX.sym("data", dim * dim * (ns + n)), ca.MX.sym("y", dim * n)
        Hs, Hp = ca.reshape(data[:dim * dim * ns], dim * dim, ns), ca.reshape(data[dim * dim * ns:], dim * dim, n)
        free = np.ones((dim, n))
        free[:, self.pinned] = 0.0
        P = ca.DM(free.ravel(order="F"))
        m = ca.DM(np.repeat(cf.masses, dim))
        yp = P * y
        Y = ca.reshape(yp, dim, n)
        Hy = ca.reshape(_block_apply(dim, n)(Hp, Y), dim * n, 1)
        diag = ca.DM(np.outer(np.eye(dim).ravel(), cf.masses)) - Hp
        if ns:
            S = scatter_matrix(ia, ib, n)
            h = _block_apply(dim, ns)(Hs, self._spring_difference(Y, ia, ib))
            Hy = Hy + ca.reshape(ca.mtimes(h, S), dim * n, 1)
            diag = diag + ca.mtimes(Hs, ca.fabs(S))
        Ay = P * (m * yp - Hy) + (1 - P) * y
        keep = np.ones(n)
        keep[self.pinned] = 0.0
        blocks = diag * ca.DM(np.tile(keep, (dim * dim, 1))) + ca.DM(np.outer(np.eye(dim).ravel(), 1 - keep))
        return Operator(ca.Function("cloth_matvec", [data, y], [Ay], ["data", "y"], ["Ay"]),
                        ca.Function("cloth_blocks", [data], [blocks], ["data"], ["blocks"]))

    @cached_property
    def _sigma_kernels(self):
        """SX kernels of σ's gradient: per implicit spring, per explicit spring, per particle."""
        cf, dim, dt = self.forces, self.forces.dim, self.dt
        xa, xb, va, vb = (ca.SX.sym(s, dim) for s in ("x_a", "x_b", "v_a", "v_b"))
        p, dl, ddv = ca.SX.sym("p", spr.N_PARAMS), ca.SX.sym("dlam", dim), ca.SX.sym("ddv", dim)
        f, gx, gv = spr.spring_linearization_kernel(dim, cf.symmetric, cf.compression)(xa, xb, va, vb, p)
        gx, gv = ca.reshape(gx, dim, dim), ca.reshape(gv, dim, dim)
        s_imp = -dt * ca.dot(dl, f + dt * ca.mtimes(gx, vb - va + ddv) + ca.mtimes(gv, ddv))
        s_exp = -dt * ca.dot(dl, spr.spring_force(xa, xb, va, vb, p))
        args = [xa, xb, va, vb, p, dl, ddv]
        kernels = [ca.Function(name, args, [ca.gradient(s, xb), ca.gradient(s, vb)])
                   for name, s in (("sigma_spring", s_imp), ("sigma_spring_explicit", s_exp))]
        x, v, lam, dv = (ca.SX.sym(s, dim) for s in ("x", "v", "lam", "dv"))
        fp, jx, jv = cf.particle_kernel(linearize=True, symmetric=cf.symmetric)(x, v)
        jx, jv = ca.reshape(jx, dim, dim), ca.reshape(jv, dim, dim)
        s_p = dt * ca.dot(lam, fp + dt * ca.mtimes(jx, v + dv) + ca.mtimes(jv, dv))
        kernels.append(ca.Function("sigma_particle", [x, v, lam, dv], [ca.gradient(s_p, x), ca.gradient(s_p, v)]))
        return kernels

    def sigma_gradient(self, x, v, lam, dv):
        """(∂σ/∂x, ∂σ/∂v), each (nd,), at MX x, v (nd,) for fixed λ, Δv (nd,) (module docstring)."""
        cf, dim, n = self.forces, self.forces.dim, self._n
        imp, exp, _, _ = self._ends
        X, V, L, DV = (ca.reshape(a, dim, n) for a in (x, v, lam, dv))
        gx, gv = ca.MX.zeros(dim * n, 1), ca.MX.zeros(dim * n, 1)
        for sel, kernel in ((imp, self._sigma_kernels[0]), (exp, self._sigma_kernels[1])):
            if not sel.size:
                continue
            ia, ib = cf.springs[sel, 0], cf.springs[sel, 1]
            ends = [M[:, e.tolist()] for M in (X, V) for e in (ia, ib)]
            gxb, gvb = kernel.map(sel.size)(ends[0], ends[1], ends[2], ends[3], cf.spring_params(sel),
                                            self._spring_difference(L, ia, ib), self._spring_difference(DV, ia, ib))
            S = scatter_matrix(ia, ib, n)  # the gradient is +g at b and −g at a
            gx = gx - ca.reshape(ca.mtimes(gxb, S), dim * n, 1)
            gv = gv - ca.reshape(ca.mtimes(gvb, S), dim * n, 1)
        if cf._has_particle_forces:
            px, pv = self._sigma_kernels[2].map(n)(X, V, L, DV)
            gx, gv = gx + ca.reshape(px, dim * n, 1), gv + ca.reshape(pv, dim * n, 1)
        return gx, gv


def iteration_count(kappa: float, rtol: float, dt: float, clamped: bool = False) -> int:
    """CG iterations for relative residual ``rtol`` at condition estimate κ
    (:func:`models.linear_solve.cg_iterations`); a RuntimeWarning above
    :data:`models.linear_solve.MAX_CG_ITERATIONS`, where a direct solve may be cheaper
    (``clamped``: the cloth already has compression="clamped", so the warning does not advise it)."""
    n = linear_solve.cg_iterations(kappa, rtol)
    if n > linear_solve.MAX_CG_ITERATIONS:
        advice = "" if clamped else \
            " (and compression='clamped' if springs are compressed: the exact matrix may be indefinite)"
        warnings.warn(f"the implicit system is stiff (condition estimate {kappa:.3g} at dt={dt:g} s): CG needs "
                      f"{n} iterations per solve for cg_tolerance={rtol:g}, where a direct solve may be cheaper "
                      "(for cloth up to about 30×30). Use linear_solver='ldl', a smaller dt, or set cg_iterations"
                      + advice, RuntimeWarning, stacklevel=5)
    return n


def step_residuals(system, q, forces, tol: float | None, clamped: bool = False) -> np.ndarray:
    """(N,) ‖b − A Δv‖/‖b‖ of every step (:attr:`models.integrators.ImplicitSystem.residual`).

    q : (N+1, n_state) states.  forces : (N, nd) applied forces u_n [N].
    tol : None, or the tolerance above which one RuntimeWarning names the worst step.
    Δv = P(v_{n+1} − v_n) is read from the stored states and A, b are assembled
    anew (not the CG's operator): nothing is re-solved.
    """
    q, u = np.asarray(q, dtype=float), np.asarray(forces, dtype=float)
    nd = system.free.size
    if q.ndim != 2 or q.shape[1] != 2 * nd or u.shape != (q.shape[0] - 1, nd):
        raise ValueError(f"q must be (n_steps+1, {2 * nd}) and forces (n_steps, {nd}), got {q.shape} and {u.shape}")
    r = np.asarray(system.residual.map(u.shape[0])(q[:-1].T, u.T, q[1:].T)).ravel()
    if tol is not None and r.size and r.max() > tol:
        worst = int(np.argmax(r))
        advice = "" if clamped else ("; if CG diverges on compressed springs (light particles, long steps), "
                                     "compression='clamped' keeps the matrix positive definite")
        warnings.warn(f"the CG solve of step {worst} reached a relative residual {r[worst]:.2e} > "
                      f"cg_tolerance={tol:g} ({int(np.sum(r > tol))} of {r.size} steps miss it). Raise "
                      "cg_iterations, use a smaller dt, preconditioner='block_jacobi' or linear_solver='ldl'"
                      + advice, RuntimeWarning, stacklevel=4)
    return r


@dataclass(frozen=True, eq=False, kw_only=True)
class ImplicitSolve:
    """The linear solve of a cloth's implicit step: its Function, the CG iteration count, the residual check.

    forces : the cloth's :class:`models.cloth.forces.ClothForces`.  masses : (n_particles,) [kg].
    pinned : (k,) int pinned particles.  rest_positions : (n_particles, dim) [m] (condition estimate).
    linear_solver, cg_tolerance, cg_iterations, preconditioner, compression : as for :class:`models.Cloth`.
    """

    forces: ClothForces
    masses: np.ndarray
    pinned: np.ndarray
    rest_positions: np.ndarray
    linear_solver: str
    cg_tolerance: float
    cg_iterations: int | None
    preconditioner: str
    compression: str

    def step_function(self, dt: float) -> ca.Function:
        """The step f(q, u) -> q_next: :func:`models.integrators.linearized_implicit_euler` of this system."""
        iterations = self.iteration_count(dt) if self.linear_solver == "cg" else 1
        return linearized_implicit_euler(self.forces.linearize, self.masses, self.forces.dim, dt, self.pinned,
                                         self.linear_solver, iterations, self.preconditioner,
                                         ClothBlocks(self.forces, self.pinned, dt))

    def condition_estimate(self, dt: float) -> float:
        """κ of the system after Jacobi scaling, from the springs' rest directions
        (:func:`models.linear_solve.condition_estimate`, :meth:`ClothForces.load_bounds`)."""
        k, c = self.forces.load_bounds(self.rest_positions, STRETCH_ALLOWANCE)
        return linear_solve.condition_estimate(self.masses, k, c, _checks.real("dt", dt, positive=True))

    def iteration_count(self, dt: float) -> int:
        """``cg_iterations``, or enough for ``cg_tolerance`` at :meth:`condition_estimate` (:func:`iteration_count`)."""
        if self.cg_iterations is not None:
            return self.cg_iterations
        return iteration_count(self.condition_estimate(dt), self.cg_tolerance, dt,
                               clamped=self.compression == "clamped")

    def residuals(self, q, forces, dt: float, warn: bool = True) -> np.ndarray:
        """(n_steps,) ‖b − A Δv‖/‖b‖ of a rollout's steps (:func:`step_residuals`; warns, with "cg",
        above ``cg_tolerance``). The system is built once per dt: every solve checks its rollout."""
        dt = _checks.real("dt", dt, positive=True)
        sys = self._systems.get(dt)
        if sys is None:
            sys = self._systems[dt] = implicit_system(self.forces.linearize, self.masses, self.forces.dim, dt,
                                                      self.pinned)
        tol = self.cg_tolerance if warn and self.linear_solver == "cg" else None
        return step_residuals(sys, q, forces, tol, clamped=self.compression == "clamped")

    @cached_property
    def _systems(self) -> dict:
        """dt -> the :class:`models.integrators.ImplicitSystem` that :meth:`residuals` evaluates."""
        return {}
