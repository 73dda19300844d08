"""The model protocol: what :mod:`ocp` needs from a particle system.

State layout (the one place it is defined)
------------------------------------------
A system of ``n_particles`` particles in ``dim`` dimensions has positions
``x`` and velocities ``v``, each an array ``(n_particles, dim)``. The state
vector of step n is the flat column

    q_n = [x_n.ravel(); v_n.ravel()]        length n_state = 2 * n_particles * dim

with particle-major (C-order) ravelling, so coordinate k of particle i sits at
``q[i*dim + k]`` (position) and ``q[n_particles*dim + i*dim + k]`` (velocity).
Control forces u_n are laid out like ``x_n.ravel()``: length ``n_particles*dim``.

Inside CasADi, ``reshape(x, dim, n_particles)`` (column-major) therefore gives
one column per particle, which is how the pair and spring kernels gather.
:func:`pack_state` and :func:`unpack_state` are the one implementation of this
layout in NumPy; code that needs it calls them.

The protocol
------------
A model is any object with

* ``n_particles: int`` and ``dim: int``;
* ``masses``: array ``(n_particles,)`` of masses M [kg], all > 0;
* ``n_state``: ``2 * n_particles * dim``;
* ``step_function(dt) -> casadi.Function`` returning the one-step map
  q_{n+1} = f(q_n, u_n), with dt [s] > 0.

The step contract: the Function has exactly two inputs, ``q`` (n_state, 1) and
``u`` (n_particles*dim, 1) in that order, and no free variables. Its first output is
``q_next`` (n_state, 1), the state q_{n+1}. Any further outputs (diagnostics,
say) are ignored by :mod:`ocp`; the models of this package have ``q_next`` only.

:mod:`ocp` calls the step from MX, chains it with ``Function.mapaccum`` and
differentiates it in reverse mode; it never looks inside.

Optionally a model may define ``exogenous_forces(n_steps, dt) -> array``
(n_steps, n_particles, dim) [N]: forces that depend on time only (such as a
flock's wander), which :mod:`ocp` adds to the controls at every step, so that
q_{n+1} = f(q_n, C_n u + e_n). They are fixed, not optimised, and carry no effort.

Optionally a model may define ``max_stable_dt() -> float``, a cheap estimate of
the largest step its integrator keeps stable (``inf`` if unconditionally
stable); :class:`ocp.KeyframeProblem` warns before solving when dt exceeds it.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

__all__ = ["ParticleModel", "pack_state", "unpack_state"]


@runtime_checkable
class ParticleModel(Protocol):
    """Structural type of a particle model (see the module docstring)."""

    n_particles: int
    dim: int

    @property
    def masses(self) -> np.ndarray: ...

    @property
    def n_state(self) -> int: ...

    def step_function(self, dt: float) -> ca.Function: ...


def pack_state(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """q = [x.ravel(); v.ravel()] from x, v each ``(n_particles, dim)``."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    return np.concatenate([x.ravel(), v.ravel()])


def unpack_state(q: np.ndarray, n_particles: int, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Split q (..., n_state) into x, v each ``(..., n_particles, dim)``."""
    q = np.asarray(q, dtype=float)
    nd = n_particles * dim
    lead = q.shape[:-1]
    return (q[..., :nd].reshape(lead + (n_particles, dim)),
            q[..., nd:].reshape(lead + (n_particles, dim)))
