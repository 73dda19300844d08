"""What :class:`ocp.KeyframeProblem` checks when it is made: the model, the size, the bounds, dt.

Each function validates one constructor argument (or one optional part of the
model protocol) and raises an actionable ``ValueError`` or ``TypeError``; the
stability check warns instead (:class:`ocp.StabilityWarning`).
"""

from __future__ import annotations

import warnings

import numpy as np

from models import ParticleModel, capabilities

from .. import _checks
from ..errors import StabilityWarning
from ..keyframes import Keyframe

__all__ = ["MAX_BASE", "box_bounds", "check_keyframes", "check_model", "check_size", "exogenous_forces",
           "memory_estimate", "stability_limit", "warn_if_unstable"]

#: Upper bound of ``base``: mapaccum unrolls up to ``base`` steps per loop level, so a large base
#: is a fully unrolled graph (base = 10**9 took 21.7 GB); 1000 is far past any speed-up.
MAX_BASE = 1000

# Copies of the trajectory and of the controls that a solve holds at once (see memory_estimate).
_TRAJECTORY_COPIES = 4
_CONTROL_COPIES = 32


def check_model(model) -> np.ndarray:
    """The masses (n_particles,) of a model meeting :mod:`models.protocol`; TypeError or ValueError if not."""
    if not isinstance(model, ParticleModel):
        missing = [a for a in ("n_particles", "dim", "masses", "n_state", "step_function")
                   if not hasattr(model, a)]
        raise TypeError(f"model must meet the model protocol (models.protocol); it has no {missing[0]!r}")
    n = int(model.n_particles)
    masses = np.asarray(model.masses, dtype=float)
    if masses.shape != (n,) or not np.all(np.isfinite(masses)) or np.any(masses <= 0):
        raise ValueError(f"model.masses must be ({n},) finite and > 0 (a non-positive mass cannot be "
                         "integrated); fix the model's mass")
    return masses


def check_keyframes(keyframes, model, n_steps: int) -> tuple[Keyframe, ...]:
    """``keyframes`` (one keyframe or a non-empty sequence) as a tuple, each validated against the model."""
    if isinstance(keyframes, Keyframe):
        keyframes = [keyframes]
    keyframes = tuple(keyframes or ())
    if not keyframes:
        raise ValueError("keyframes is empty; give at least one keyframe (e.g. ocp.StateKeyframe)")
    for kf in keyframes:
        if not isinstance(kf, Keyframe):
            raise TypeError(f"keyframes must hold ocp keyframes, got {type(kf).__name__}")
        kf.validate(model, n_steps)
    return keyframes


def memory_estimate(n_state: int, n_steps: int, n_controls: int) -> float:
    """Bytes a single-shooting solve of this size holds at once (an estimate, for the size guard).

    The stored trajectory Q (n_state × (N+1) float64) several times (the rollout's output, the
    states the reverse sweep reads, the adjoints q̂_n, a simulated copy) and the controls
    (n_controls float64) about 32 times (u, the gradient, the best iterate, L-BFGS's 2m = 20
    correction vectors and its work vectors).
    """
    return 8.0 * (_TRAJECTORY_COPIES * n_state * (n_steps + 1) + _CONTROL_COPIES * n_controls)


def check_size(n_state: int, n_steps: int, n_controls: int) -> None:
    """Refuse a problem whose :func:`memory_estimate` exceeds the machine (``_checks.check_memory``)."""
    _checks.check_memory(f"this problem (n_steps = {n_steps}, n_state = {n_state}, "
                         f"n_controls = {n_controls})", memory_estimate(n_state, n_steps, n_controls),
                         "use fewer steps (n_steps), fewer particles, or a coarser control map "
                         "(ocp.SplineForces)")


def exogenous_forces(model, n_steps: int, dt: float) -> np.ndarray | None:
    """The model's time-only forces e_n as a (n_particles*dim, n_steps) array, or None."""
    make = capabilities(model).exogenous_forces
    if make is None:
        return None
    n, d = model.n_particles, model.dim
    e = np.asarray(make(n_steps, dt), dtype=float)
    if e.shape != (n_steps, n, d) or not np.all(np.isfinite(e)):
        raise ValueError(f"model.exogenous_forces(n_steps, dt) must return finite values of shape "
                         f"{(n_steps, n, d)}, got {e.shape}")
    return e.reshape(n_steps, n * d).T.copy() if np.any(e) else None


def stability_limit(model) -> float | None:
    """The model's explicit-integration limit on dt [s] (``max_stable_dt``, optional), or None."""
    estimate = capabilities(model).max_stable_dt
    return None if estimate is None else float(estimate())


def warn_if_unstable(model, dt: float) -> None:
    """Warn (:class:`ocp.StabilityWarning`, at the caller of ``KeyframeProblem(...)``) if dt > max_stable_dt."""
    dt_max = stability_limit(model)
    if dt_max is not None and dt > dt_max:
        warnings.warn(StabilityWarning(
            f"dt = {dt:g} s exceeds {type(model).__name__}.max_stable_dt() = {dt_max:.3g} s, "
            "the estimated stability limit of explicit integration for its stiffest force: the "
            f"rollout will likely diverge. Use dt <= {dt_max:.3g} s, softer forces, or an implicit "
            "integrator where the model has one (e.g. models.Cloth(integrator='implicit_euler'))."),
            stacklevel=3)


def box_bounds(u_bounds, u_shape: tuple, n_controls: int):
    """(lower, upper), each flat (n_controls,), from None or a pair of scalars/arrays broadcast to u_shape."""
    if u_bounds is None:
        return None
    if not isinstance(u_bounds, (tuple, list)) or len(u_bounds) != 2:
        raise ValueError("u_bounds must be None or a pair (lower, upper)")
    bounds = []
    for name, b in zip(("lower", "upper"), u_bounds):
        if b is None:
            b = -np.inf if name == "lower" else np.inf
        arr = _checks.numeric(f"u_bounds {name}", b)
        if arr.size == n_controls:
            arr = arr.reshape(u_shape)
        try:
            bounds.append(np.broadcast_to(arr, u_shape).ravel().copy())
        except ValueError:
            raise ValueError(f"u_bounds {name} has shape {arr.shape}; give a scalar or an array "
                             f"that broadcasts to u's shape {u_shape}") from None
    lo, hi = bounds
    for name, b in (("lower", lo), ("upper", hi)):
        if np.any(np.isnan(b)):
            raise ValueError(f"u_bounds {name} contains NaN; use ±inf for no bound")
    if np.any(lo > hi):
        raise ValueError("u_bounds lower exceeds upper somewhere; give lower <= upper")
    if np.any(lo == np.inf) or np.any(hi == -np.inf):
        raise ValueError("u_bounds has lower = inf or upper = -inf somewhere, which no control satisfies; "
                         "use -inf (lower) and inf (upper) for no bound")
    if np.any(lo == hi):
        k = int(np.argmax(lo == hi))
        raise ValueError(f"u_bounds lower = upper = {lo[k]:g} at control {k}: a fixed control cannot be optimised "
                         "(and L-BFGS-B has nothing to do); give lower < upper, or fix forces with a control "
                         "map that leaves them out (ocp.SubsetForces)")
    if np.all(lo == -np.inf) and np.all(hi == np.inf):
        return None  # ±inf everywhere is no bound
    return lo, hi
