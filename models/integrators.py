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

The sparse system is solved by a CasADi linear solver inside the graph, so
reverse-mode AD differentiates the solve itself: the adjoint of the implicit
step is exact (no "integrator swapping"). Pinned particles are handled inside
the system: their rows and columns are replaced by the identity and their
right-hand side by zero, so Δv = 0 for them and their neighbours see them fixed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import casadi as ca
import numpy as np

__all__ = ["symplectic_euler", "linearized_implicit_euler", "free_mask", "LINEAR_SOLVERS"]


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


#: Sparse linear solvers of casadi 3.8 usable inside the implicit step. All
#: support reverse-mode AD (through a transposed solve); "ldl" needs a
#: symmetric matrix; "ldl" and "qr" are CasADi's own and support code generation.
LINEAR_SOLVERS = ("ldl", "qr", "csparse")


def linearized_implicit_euler(
    linearize: Callable,
    masses: np.ndarray,
    dim: int,
    dt: float,
    pinned: Sequence[int] = (),
    linear_solver: str = "ldl",
) -> ca.Function:
    """Build the linearized implicit Euler step Function ``f(q, u) -> q_next``.

    Parameters
    ----------
    linearize : callable ``(x, v) -> (F, K, D)`` on MX flat vectors
        (n_particles*dim,): the force F [N], and the sparse MX Jacobians
        K = ∂F/∂x [N/m] and D = ∂F/∂v [N s/m], each (n_particles*dim, n_particles*dim).
        Their sparsity patterns should be symmetric (and, for "ldl", their values too).
    masses : (n_particles,) masses M [kg].
    dim : spatial dimension.
    dt : step size [s].
    pinned : indices of pinned particles: identity rows/columns in the system
        (Δv = 0) and velocity held at zero.
    linear_solver : one of :data:`LINEAR_SOLVERS`.
    """
    if linear_solver not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {linear_solver!r}")
    s = _step_symbols(masses, dim)
    nd = s.nd
    F, K, D = linearize(s.x, s.v)
    m = np.repeat(s.masses, dim)
    A = ca.DM(ca.Sparsity.diag(nd), m) - dt * D - dt**2 * K
    rhs = dt * (F + dt * ca.mtimes(K, s.v) + s.u)
    free = free_mask(s.n, dim, pinned)
    if len(pinned):
        # identity rows and columns for pinned coordinates: keep the free–free
        # entries of A (structurally), add 1 on the pinned diagonal
        rows, cols = A.sparsity().get_triplet()
        rows, cols = np.asarray(rows), np.asarray(cols)
        keep = (free[rows] > 0) & (free[cols] > 0)
        mask = ca.DM.triplet(rows[keep].tolist(), cols[keep].tolist(), ca.DM.ones(int(keep.sum())), nd, nd)
        fixed = np.flatnonzero(free == 0).tolist()
        eye = ca.DM.triplet(fixed, fixed, ca.DM.ones(len(fixed)), nd, nd)
        A = A * mask + eye
        rhs = ca.DM(free) * rhs
    dv = ca.solve(A, rhs, linear_solver)
    v_next = s.v + dv
    if len(pinned):
        v_next = ca.DM(free) * v_next
    return _step_function(s, s.x + dt * v_next, v_next)
