"""Has a rollout diverged, and from which step: the :class:`ocp.DivergenceError` of a trajectory.

A rollout has diverged when a state is NaN or inf, or when it grows past a
physically absurd bound taken from the scene itself (:func:`scene_scale`).
:meth:`ocp.KeyframeProblem.simulate` asks :func:`surely_calm` first (two passes,
no copies) and :func:`divergence_error` only when that cannot vouch for Q; the
solvers' tracker asks :func:`rollout_divergence` of a failed solve's best iterate.
"""

from __future__ import annotations

import numpy as np

from models import unpack_state

from .._buffers import all_finite
from ..errors import DivergenceError
from .checks import stability_limit

__all__ = ["ABSURD_SCALE", "ONSET_SCALE", "divergence_error", "rollout_divergence", "scene_scale", "surely_calm"]

#: A state farther than this many scene sizes L (or faster than L / T this many times) has diverged.
ABSURD_SCALE = 1e6
#: A diverging rollout is named at the first step of its run of states beyond this many L.
ONSET_SCALE = 10.0


def rollout_divergence(problem, Q: np.ndarray) -> DivergenceError | None:
    """The :class:`ocp.DivergenceError` of the rollout Q (N+1, n_state) of ``problem``, or None
    (see :func:`divergence_error`)."""
    return divergence_error(np.asarray(Q, dtype=float), problem.model, problem.dt)


def scene_scale(Q: np.ndarray, model) -> float:
    """L [m], the scene's size from q_0 = Q[0]: the larger of the initial positions' extent and their
    distance from the origin, and at least 1 m (a single particle at the origin has no extent)."""
    x0, _ = unpack_state(Q[:1], model.n_particles, model.dim)
    x0 = x0[0]
    if not np.all(np.isfinite(x0)):
        return 1.0
    return float(max(np.ptp(x0, axis=0).max(initial=0.0), np.abs(x0).max(initial=0.0), 1.0))


def surely_calm(Q: np.ndarray, model, dt: float) -> bool:
    """True if Q is finite and so small that :func:`divergence_error` cannot find anything (two passes, no copies).

    |x − centroid| <= |x| + L and |v| dt / L <= ABSURD_SCALE follow from max |q| <= the bound below.
    """
    if not all_finite(Q):
        return False
    L = scene_scale(Q, model)
    bound = min((ABSURD_SCALE - 1.0) * L, ABSURD_SCALE * L / dt)
    return max(float(Q.max()), -float(Q.min())) <= bound


def divergence_error(Q: np.ndarray, model, dt: float) -> DivergenceError | None:
    """The error naming where the rollout Q (N+1, n_state) diverged, or None if it did not.

    A rollout has diverged when a state is NaN or inf, or when it grows past a physically
    absurd bound taken from the scene itself: a position farther than ABSURD_SCALE × L from the
    initial centroid, or a speed above ABSURD_SCALE × L / dt (crossing a million scenes in one
    step), L = :func:`scene_scale`. The step reported is where the blow-up started: the first
    step of the run of positions beyond ONSET_SCALE × L from the centroid that leads to
    the breach, so an explicit cloth past its stability limit is named at step ~6, not at the
    step ~90 where floats overflow.
    """
    n, d = model.n_particles, model.dim
    with np.errstate(all="ignore"):
        x, v = unpack_state(Q, n, d)
        L = scene_scale(Q, model)
        centre = x[0].mean(axis=0)
        far = np.abs(x - centre).max(axis=(1, 2)) / L
        fast = np.abs(v).max(axis=(1, 2)) * dt / L
        bad = ~np.all(np.isfinite(Q), axis=1)
        far[bad] = np.inf
        size = np.fmax(far, fast)
        size[bad] = np.inf
    beyond = ~(size <= ABSURD_SCALE)
    if not beyond.any():
        return None
    breach = int(np.argmax(beyond))
    calm = np.flatnonzero(far[:breach] <= ONSET_SCALE)
    onset = int(calm[-1]) + 1 if calm.size else 0
    onset = min(onset, breach)
    dt_max = stability_limit(model)
    hint = f" (the model's stability estimate is dt <= {dt_max:.3g} s)" if dt_max is not None else ""
    what = ("is NaN or inf" if not np.all(np.isfinite(Q[breach])) else
            f"is beyond {ABSURD_SCALE:.0e} × the scene's size (L = {L:.3g} m, or L per step dt)")
    start = (f"from step {onset} (t = {onset * dt:g} s), where it first grows past {ONSET_SCALE:g} L: "
             if onset < breach else f"at step {onset} (t = {onset * dt:g} s): ")
    return DivergenceError(
        f"the rollout diverged {start}state q_{breach} at step {breach} {what}. "
        f"Use a smaller dt than {dt:g} s{hint}, or an implicit integrator "
        "(models.Cloth(integrator='implicit_euler')), or smaller controls.", onset)
