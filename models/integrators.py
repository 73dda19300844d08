"""Time integrators that turn a force law F(x, v) into the step q_{n+1} = f(q_n, u_n).

Symplectic Euler (the default for every model)::

    v_{n+1} = v_n + dt · M⁻¹ (F(x_n, v_n) + u_n)
    x_{n+1} = x_n + dt · v_{n+1}

Pinned particles keep their position: their velocity is set to zero after the
update (the corresponding rows of v_{n+1} are masked).
"""

from __future__ import annotations

from typing import Callable, Sequence

import casadi as ca
import numpy as np

__all__ = ["symplectic_euler", "free_mask"]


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
    masses = np.asarray(masses, dtype=float)
    n = masses.size
    nd = n * dim
    q = ca.MX.sym("q", 2 * nd)
    u = ca.MX.sym("u", nd)
    x, v = q[:nd], q[nd:]
    minv = ca.DM(np.repeat(1.0 / masses, dim))
    v_next = v + dt * minv * (force(x, v) + u)
    if len(pinned):
        v_next = ca.DM(free_mask(n, dim, pinned)) * v_next
    x_next = x + dt * v_next
    f = ca.Function("f", [q, u], [ca.vertcat(x_next, v_next)], ["q", "u"], ["q_next"])
    return f.expand() if expand else f
