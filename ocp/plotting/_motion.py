"""What the plotting functions read from their input, whatever its type.

A :class:`ocp.Trajectory`, an :class:`ocp.Solution`, an :class:`ocp.Result`
and a bare position array all describe a motion, but they share no interface
(a Solution has no dt, a Trajectory no controls or history). :func:`motion`
turns each into one :class:`Motion`, so the figures never probe attributes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..export import Result
from ..solution import Solution
from ..trajectory import Trajectory


@dataclass(frozen=True, eq=False)
class Motion:
    """A motion and what is known about how it was found.

    x : (n_steps+1, n_particles, dim) positions x_n [m].
    v : (n_steps+1, n_particles, dim) velocities v_n [m/s], or None (a bare array).
    u : the controls [N] (shape ``problem.u_shape``), or None when unknown.
    dt : step size [s], or None when unknown (a Solution or an array without ``dt``).
    history, history_time : (n_history,) objective φ per iteration and wall time [s]; empty if none.
    solver : the solver's name, "" when none.
    stats : the solver's statistics (``stats["method"]`` names the L-BFGS method), {} when none.
    """

    x: np.ndarray
    v: np.ndarray | None = None
    u: np.ndarray | None = None
    dt: float | None = None
    history: np.ndarray = field(default_factory=lambda: np.zeros(0))
    history_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    solver: str = ""
    stats: dict = field(default_factory=dict)

    def trajectory(self) -> Trajectory:
        """The motion as a :class:`ocp.Trajectory` (needs v and dt)."""
        if self.v is None or self.dt is None:
            raise ValueError("this needs velocities and dt: pass a Trajectory, Solution or Result, not an array")
        return Trajectory(self.x, self.v, self.dt)


def motion(value, dt: float | None = None) -> Motion:
    """``value`` (Trajectory, Solution, Result, or an (n_steps+1, n_particles, dim) array) as a Motion.

    dt : the step size [s] to use when ``value`` does not carry one (a Solution, an array).
    """
    if isinstance(value, Motion):
        return value
    if isinstance(value, Trajectory):
        return Motion(np.asarray(value.x), np.asarray(value.v), dt=float(value.dt))
    if isinstance(value, (Solution, Result)):
        own_dt = value.dt if isinstance(value, Result) else dt
        return Motion(np.asarray(value.x), np.asarray(value.v), np.asarray(value.u),
                      None if own_dt is None else float(own_dt), np.asarray(value.history),
                      np.asarray(value.history_time), value.solver, dict(value.stats or {}))
    x = np.asarray(value)
    if x.ndim != 3:
        raise ValueError("expected a Trajectory, Solution, Result or an (n_steps+1, n_particles, dim) "
                         f"position array, got {type(value).__name__} of shape {x.shape}")
    return Motion(x, dt=None if dt is None else float(dt))
