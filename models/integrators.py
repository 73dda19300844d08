"""Time integrators that turn a force law F(x, v) into the step q_{n+1} = f(q_n, u_n).

Symplectic Euler (the default for every model)::

    v_{n+1} = v_n + dt · M⁻¹ (F(x_n, v_n) + u_n)
    x_{n+1} = x_n + dt · v_{n+1}

Pinned particles keep their position: their velocity is set to zero after the
update (the corresponding rows of v_{n+1} are masked).

Linearized implicit (backward) Euler, Baraff & Witkin 1998: one Newton step of
v_{n+1} = v_n + dt M⁻¹ (F(x_n + dt v_{n+1}, v_{n+1}) + u_n) linearized at (x_n, v_n)::

    (M − dt ∂F/∂v − dt² ∂F/∂x) Δv = dt (F + dt (∂F/∂x) v_n + u_n)
    v_{n+1} = v_n + Δv
    x_{n+1} = x_n + dt · v_{n+1}

The system A Δv = b is solved inside the graph (:mod:`models.linear_solve`):
by a fixed number of preconditioned conjugate-gradient iterations ("cg", the
default) or by CasADi's sparse "ldl" / "qr" / "csparse". Pinned particles are
handled inside the system: their rows and columns are replaced by the identity
and their right-hand side by zero, so Δv = 0 for them and their neighbours see
them fixed.

The step's reverse derivative is written out (:func:`_implicit_reverse`) and
registered on the step Function as ``adj1_f`` (CasADi's ``cache`` option), so
the adjoint sweep never re-runs the forward solve. For seeds x̄', v̄' of
q_{n+1} = [x'; v'], with w = v̄' + dt x̄', P the mask of free coordinates and
Δv = P(v' − v) read from the stored output:

    A(q)ᵀ λ = P w                                   (one transposed solve)
    σ(q, u) = λᵀ b(q, u) − λᵀ A(q) Δv               (λ, Δv held fixed)
    q̄ = [x̄'; P w] + ∂σ/∂q,      ū = ∂σ/∂u = dt P λ

This is the exact adjoint of the linear solve; with "cg" it is exact up to
the CG tolerance (λ is itself a CG solve on Aᵀ = A). With ``blocks`` (a cloth's
:class:`models.cloth.implicit.ClothBlocks`) A y and ∂σ/∂q are per-spring
kernels; without, A y and λᵀ A Δv are gathers over the assembled nonzeros.
Either way the reverse costs O(nnz), never O(nd²). Its own derivatives (for
exact Hessians) are CasADi's AD of this reverse.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import casadi as ca
import numpy as np

from .linear_solve import Pattern, cg_function, direct_solve, gather_operator

__all__ = ["symplectic_euler", "linearized_implicit_euler", "implicit_system", "free_mask", "LINEAR_SOLVERS",
           "ImplicitSystem"]


class _StepSymbols(NamedTuple):
    """The symbols of one step: q = [x; v] (2·nd,) and u (nd,), nd = n_particles·dim."""

    masses: np.ndarray  # (n_particles,) [kg]
    n: int  # n_particles
    nd: int  # n_particles * dim
    q: ca.MX
    u: ca.MX
    x: ca.MX  # q[:nd]
    v: ca.MX  # q[nd:]


def _step_symbols(masses, dim: int) -> _StepSymbols:
    """The prologue shared by the integrators: masses as floats and the MX symbols q, u, x, v."""
    masses = np.asarray(masses, dtype=float)
    n = masses.size
    nd = n * dim
    q = ca.MX.sym("q", 2 * nd)
    u = ca.MX.sym("u", nd)
    return _StepSymbols(masses, n, nd, q, u, q[:nd], q[nd:])


def _step_function(s: _StepSymbols, x_next, v_next) -> ca.Function:
    """``f(q, u) -> q_next = [x_next; v_next]``."""
    return ca.Function("f", [s.q, s.u], [ca.vertcat(x_next, v_next)], ["q", "u"], ["q_next"])


def free_mask(n_particles: int, dim: int, pinned: Sequence[int] = ()) -> np.ndarray:
    """(n_particles*dim,) array: 1 for free coordinates, 0 for pinned particles."""
    mask = np.ones((n_particles, dim))
    if len(pinned):
        mask[np.asarray(pinned, dtype=int)] = 0.0
    return mask.ravel()


def symplectic_euler(
    force: Callable,
    masses: np.ndarray,
    dim: int,
    dt: float,
    pinned: Sequence[int] = (),
    expand: bool = False,
) -> ca.Function:
    """Build the symplectic-Euler step Function ``f(q, u) -> q_next``.

    Parameters
    ----------
    force : callable ``(x, v) -> F`` on MX flat vectors (n_particles*dim,) [N].
    masses : (n_particles,) masses M [kg].
    dim : spatial dimension.
    dt : step size [s].
    pinned : indices of pinned particles (velocity held at zero).
    expand : expand the step into one SX Function (good for small systems;
        large pair/spring systems stay MX around their mapped SX kernels).
    """
    s = _step_symbols(masses, dim)
    minv = ca.DM(np.repeat(1.0 / s.masses, dim))
    v_next = s.v + dt * minv * (force(s.x, s.v) + s.u)
    if len(pinned):
        v_next = ca.DM(free_mask(s.n, dim, pinned)) * v_next
    f = _step_function(s, s.x + dt * v_next, v_next)
    return f.expand() if expand else f


#: Linear solvers of the implicit step. "cg": preconditioned conjugate gradients
#: with a fixed iteration count (symmetric K; the default). "ldl": CasADi's sparse
#: LDLᵀ (symmetric K). "qr": sparse QR, the exact non-symmetric ∂F/∂x.
#: "csparse": LU (no code generation). All but "csparse" generate C.
LINEAR_SOLVERS = ("cg", "ldl", "qr", "csparse")
SYMMETRIC_SOLVERS = ("cg", "ldl")


class ImplicitSystem(NamedTuple):
    """The linear system A(q) Δv = b(q, u) of the implicit step, nonzeros in a fixed pattern.

    pattern : :class:`models.linear_solve.Pattern` of A (nd × nd).
    system : Function ``(q, u) -> (a (nnz,), b (nd,))``.
    residual : Function ``(q, u, q_next) -> r``, ‖b − A Δv‖ / ‖b‖ with Δv = P(v' − v)
        from the stored states (‖b − A Δv‖ if b = 0).
    free : (nd,) mask P, 1 for free coordinates.
    """

    pattern: Pattern
    system: ca.Function
    residual: ca.Function
    free: np.ndarray


def implicit_system(linearize: Callable, masses: np.ndarray, dim: int, dt: float,
                    pinned: Sequence[int] = ()) -> ImplicitSystem:
    """The :class:`ImplicitSystem` of :func:`linearized_implicit_euler` (same arguments)."""
    s = _step_symbols(masses, dim)
    F, K, D = linearize(s.x, s.v)
    sp = K.sparsity()
    if D.sparsity() != sp:
        raise ValueError("linearize must return K and D in the same sparsity pattern")
    pattern = Pattern.of(sp, dim)
    m_nz = np.zeros(sp.nnz())
    m_nz[pattern.diag] = np.repeat(s.masses, dim)
    k_nz, d_nz = K.nz[:], D.nz[:]
    a = ca.DM(m_nz) - dt * d_nz - dt**2 * k_nz
    b = dt * (F + dt * pattern.matvec(k_nz, s.v) + s.u)
    free = free_mask(s.n, dim, pinned)
    if len(pinned):
        # identity rows and columns for pinned coordinates, zero right-hand side
        keep = (free[pattern.rows] > 0) & (free[pattern.cols] > 0)
        eye = np.zeros(sp.nnz())
        eye[pattern.diag[free == 0]] = 1.0
        a = ca.DM(keep.astype(float)) * a + ca.DM(eye)
        b = ca.DM(free) * b
    system = ca.Function("implicit_system", [s.q, s.u], [a, b], ["q", "u"], ["a", "b"])
    q_next = ca.MX.sym("q_next", 2 * s.nd)
    a_s, b_s = system(s.q, s.u)
    dv = ca.DM(free) * (q_next[s.nd:] - s.v)
    res = ca.norm_2(b_s - pattern.matvec(a_s, dv))
    nb = ca.norm_2(b_s)
    residual = ca.Function("implicit_residual", [s.q, s.u, q_next], [res / (nb + (nb == 0))],
                           ["q", "u", "q_next"], ["r"])
    return ImplicitSystem(pattern, system, residual, free)


def _implicit_reverse(s: _StepSymbols, free: np.ndarray, dt: float, solve_t: Callable, sigma: Callable) -> ca.Function:
    """``adj1_f(q, u, out_q_next, adj_q_next) -> (adj_q, adj_u)`` (module docstring).

    solve_t : ``(q, u, rhs) -> A(q)⁻ᵀ rhs`` on MX.
    sigma : ``(q, u, λ, Δv) -> ∂σ/∂q (2·nd,)`` for fixed λ, Δv.
    """
    nd = s.nd
    q_next, seed = ca.MX.sym("out_q_next", 2 * nd), ca.MX.sym("adj_q_next", 2 * nd)
    P = ca.DM(free)
    w = P * (seed[nd:] + dt * seed[:nd])
    lam = solve_t(s.q, s.u, w)
    dv = P * (q_next[nd:] - s.v)
    adj_q = sigma(s.q, s.u, lam, dv) + ca.vertcat(seed[:nd], w)
    adj_u = dt * P * lam  # b = P dt (… + u)
    return ca.Function("adj1_f", [s.q, s.u, q_next, seed], [adj_q, adj_u],
                       ["q", "u", "out_q_next", "adj_q_next"], ["adj_q", "adj_u"])


def _assembled_sigma(sys: ImplicitSystem) -> Callable:
    """∇_q σ for σ = λᵀ b − λᵀ A Δv by one reverse sweep of the assembled (a, b), seeds
    (−λ[rows] ∘ Δv[cols], λ): products as gathers, no outer product."""
    pat = sys.pattern

    def sigma(q, u, lam, dv):
        a, b = sys.system(q, u)
        seed = ca.vertcat(-lam[pat.rows.tolist()] * dv[pat.cols.tolist()], lam)
        return ca.jtimes(ca.vertcat(a, b), q, seed, True)
    return sigma


def linearized_implicit_euler(
    linearize: Callable,
    masses: np.ndarray,
    dim: int,
    dt: float,
    pinned: Sequence[int] = (),
    linear_solver: str = "cg",
    cg_iterations: int = 30,
    preconditioner: str = "jacobi",
    blocks=None,
) -> ca.Function:
    """Build the linearized implicit Euler step Function ``f(q, u) -> q_next``.

    Parameters
    ----------
    linearize : callable ``(x, v) -> (F, K, D)`` on MX flat vectors
        (n_particles*dim,): the force F [N], and the sparse MX Jacobians
        K = ∂F/∂x [N/m] and D = ∂F/∂v [N s/m], each (n_particles*dim, n_particles*dim)
        in one sparsity pattern that holds the diagonal. Their patterns should be
        symmetric (and, for "cg" and "ldl", their values too).
    masses : (n_particles,) masses M [kg].
    dim : spatial dimension.
    dt : step size [s].
    pinned : indices of pinned particles: identity rows/columns in the system
        (Δv = 0) and velocity held at zero.
    linear_solver : one of :data:`LINEAR_SOLVERS`.
    cg_iterations : CG iterations per solve (forward and reverse), "cg" only.
    preconditioner : "jacobi" or "block_jacobi" (dim × dim blocks), "cg" only.
    blocks : None, or a matrix-free form of the same system (as
        :class:`models.cloth.implicit.ClothBlocks`: ``operator_data(x, v) -> (F, K v, data)``,
        ``operator``, ``sigma_gradient(x, v, λ, Δv)``), used by "cg" for A y and by
        every solver for the reverse. Without it, products are gathers over the
        assembled nonzeros.

    The step's reverse derivative is the explicit one of the module docstring.
    """
    if linear_solver not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {linear_solver!r}")
    s = _step_symbols(masses, dim)
    free = free_mask(s.n, dim, pinned)
    P = ca.DM(free)
    if linear_solver == "cg" and blocks is not None:
        cg = cg_function(blocks.operator, int(cg_iterations), preconditioner, dim)
        data_fn = ca.Function("implicit_blocks", [s.q, s.u], list(_block_system(blocks, s, dt, P)))

        def solve(q, u):
            data, b = data_fn(q, u)
            return cg(data, b)

        def solve_t(q, u, rhs):  # A is symmetric: Aᵀ = A
            return cg(data_fn(q, u)[0], rhs)
    else:
        sys = implicit_system(linearize, masses, dim, dt, pinned)
        if linear_solver == "cg":
            cg = cg_function(gather_operator(sys.pattern), int(cg_iterations), preconditioner, dim)

            def direct(a, rhs, transpose=False):
                return cg(a, rhs)
        else:
            def direct(a, rhs, transpose=False):
                return direct_solve(sys.pattern, a, rhs, linear_solver, transpose and linear_solver != "ldl")

        def solve(q, u):
            a, b = sys.system(q, u)
            return direct(a, b)

        def solve_t(q, u, rhs):
            return direct(sys.system(q, u)[0], rhs, transpose=True)
    if blocks is not None:
        def sigma(q, u, lam, dv):
            return ca.vertcat(*blocks.sigma_gradient(q[:s.nd], q[s.nd:], lam, dv))
    else:
        sigma = _assembled_sigma(implicit_system(linearize, masses, dim, dt, pinned))
    v_next = P * (s.v + solve(s.q, s.u))
    adj = _implicit_reverse(s, free, dt, solve_t, sigma)
    return ca.Function("f", [s.q, s.u], [ca.vertcat(s.x + dt * v_next, v_next)], ["q", "u"], ["q_next"],
                       {"cache": {"adj1_f": adj}})


def _block_system(blocks, s: _StepSymbols, dt: float, P: ca.DM):
    """(data, b): the matrix-free operator's data and b = P dt (F + dt K v + u) at the step's symbols."""
    F, Kv, data = blocks.operator_data(s.x, s.v)
    return data, P * (dt * (F + dt * Kv + s.u))
