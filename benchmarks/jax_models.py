"""The benchmark cloth and flock written in JAX, as a yardstick for the CasADi code.

Each builder takes the library's own model object (``models.Cloth`` or
``models.Flock``) and reads every constant from it, so both sides simulate the
same system; :mod:`benchmarks.run` checks that they give the same objective and
gradient. The objective is the benchmark's

    φ(u) = ½ w² ‖x_N − x*‖² + ½ α ‖u‖²

(one StateKeyframe on positions at the last step), with u shaped
(n_steps, n_particles, dim) as in :mod:`ocp`. ``value_and_grad`` of φ through a
``lax.scan`` over the steps is jit-compiled: the reverse pass stores the
per-step states (the same forward-store, backward-sweep adjoint as CasADi's).

Float64 and CPU are set on import (``jax_enable_x64``); set ``XLA_FLAGS``
before importing this module to pin XLA's threads.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_platforms", "cpu")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["JaxProblem", "cloth_problem", "flock_problem"]


@dataclass(frozen=True)
class JaxProblem:
    """Jitted functions of one benchmark problem.

    simulate(u) -> (x, v), each (n_steps, n_particles, dim): the states q_1 … q_N;
    value_and_grad(u) -> (φ, dφ/du); u (n_steps, n_particles, dim) [N] = ``u_shape``.
    """

    simulate: Callable
    value_and_grad: Callable
    u_shape: tuple


def _problem(force: Callable, masses, pinned, dim, dt, n_steps, x0, v0, target, weight, alpha,
             exogenous=None) -> JaxProblem:
    """``exogenous``: None or (n_steps, n, dim) time-only forces e_n added to u_n (no effort)."""
    n = masses.size
    e = None if exogenous is None or not np.any(exogenous) else jnp.asarray(exogenous)
    minv = jnp.asarray(np.repeat(1.0 / masses, dim).reshape(n, dim))
    free = np.ones((n, dim))
    if len(pinned):
        free[np.asarray(pinned, dtype=int)] = 0.0
    free = jnp.asarray(free)
    x0, v0, target = (jnp.asarray(a, dtype=jnp.float64) for a in (x0, v0, target))

    def step(q, u_n):
        x, v = q
        v = free * (v + dt * minv * (force(x, v) + u_n))   # symplectic Euler, pins held
        x = x + dt * v
        return (x, v), None

    def step_stored(q, u_n):
        q, _ = step(q, u_n)
        return q, q

    def applied(u):
        return u if e is None else u + e

    def simulate(u):
        _, states = jax.lax.scan(step_stored, (x0, v0), applied(u))
        return states

    def final_x(u):
        (x, _), _ = jax.lax.scan(step, (x0, v0), applied(u))
        return x

    def phi(u):
        x = final_x(u)
        return 0.5 * weight**2 * jnp.sum((x - target) ** 2) + 0.5 * alpha * jnp.sum(u**2)

    return JaxProblem(jax.jit(simulate), jax.jit(jax.value_and_grad(phi)), (n_steps, n, dim))


def cloth_problem(cloth, n_steps: int, dt: float, x0, v0, target, weight: float, alpha: float) -> JaxProblem:
    """The mass-spring cloth of :class:`models.Cloth` (symplectic Euler, no drag or obstacles)."""
    if cloth.integrator != "symplectic_euler" or cloth.drag or cloth.obstacles:
        raise ValueError("the JAX cloth covers symplectic Euler without drag or obstacles")
    ia = jnp.asarray(cloth.springs[:, 0])
    ib = jnp.asarray(cloth.springs[:, 1])
    k = jnp.asarray(cloth.stiffness)[:, None]
    c = jnp.asarray(cloth.damping)[:, None]
    L0 = jnp.asarray(cloth.rest_lengths)[:, None]
    eps = 1e-9  # the safe-norm softening of models.kernels.SAFE_NORM_EPS
    gravity = jnp.asarray(cloth.masses[:, None] * np.asarray(cloth._g)[None, :])

    def force(x, v):
        d = x[ib] - x[ia]
        r = jnp.sqrt(jnp.sum(d * d, axis=1, keepdims=True) + eps**2)
        dhat = d / r
        fa = (k * (r - eps - L0) + c * jnp.sum((v[ib] - v[ia]) * dhat, axis=1, keepdims=True)) * dhat
        return gravity + jnp.zeros_like(x).at[ia].add(fa).at[ib].add(-fa)

    return _problem(force, cloth.masses, cloth.pinned, 3, dt, n_steps, x0, v0, target, weight, alpha)


def flock_problem(flock, n_steps: int, dt: float, x0, v0, target, weight: float, alpha: float) -> JaxProblem:
    """The flock of :class:`models.Flock`: all pairs, drag, and its wander.

    The wander is the model's: ``wander="time"`` adds ``flock.exogenous_forces``
    to the controls at every step (as :class:`ocp.KeyframeProblem` does);
    ``wander="space"`` evaluates the fixed spatial field inside the force.
    """
    n, dim = flock.n_agents, flock.dim
    ia_np, ib_np = flock.pairs[:, 0], flock.pairs[:, 1]
    ia, ib = jnp.asarray(ia_np), jnp.asarray(ib_np)
    a, w, ph = (jnp.asarray(z) for z in flock._wander)  # (K, dim, n), (K, dim, n), (K, 1, n)
    amp = flock.wander_strength / np.sqrt(flock.wander_modes)

    def bump(s, radius):
        return jnp.maximum(0.0, 1.0 - s / radius**2) ** 3

    def force(x, v):
        d = x[ib] - x[ia]
        s = jnp.sum(d * d, axis=1, keepdims=True)
        f = (-flock.separation_strength * bump(s, flock.separation_radius) * d
             / (s + flock.separation_softening**2)
             + flock.alignment_strength / n * bump(s, flock.alignment_radius) * (v[ib] - v[ia])
             + flock.cohesion_strength / n * bump(s, flock.cohesion_radius) * d)
        pairs = jnp.zeros_like(x).at[ia].add(f).at[ib].add(-f)
        if space:
            phase = jnp.sum(w * x.T[None], axis=1, keepdims=True) + ph          # (K, 1, n)
            wander = amp * jnp.sum(a * jnp.sin(phase), axis=0).T                # (n, dim)
            return wander - flock.drag * v + pairs
        return -flock.drag * v + pairs

    space = getattr(flock, "wander", "space") == "space"
    exogenous = None
    if not space and hasattr(flock, "exogenous_forces"):
        exogenous = flock.exogenous_forces(n_steps, dt)
    return _problem(force, flock.masses, (), dim, dt, n_steps, x0, v0, target, weight, alpha, exogenous)
