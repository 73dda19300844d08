"""A motion: states q_0 … q_N split into positions and velocities, at step size dt.

:class:`Motion` is the one interface of everything that holds a motion: a
:class:`Trajectory` (a rollout), an :class:`ocp.Solution` (a solve) and an
:class:`ocp.Result` (a saved solve or simulation) all are Motions, natively, so
pictures and exports take any of them and never need dt again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Motion", "Trajectory", "positions"]


class Motion:
    """What every motion has: the base of :class:`Trajectory`, :class:`ocp.Solution` and :class:`ocp.Result`.

    x : (n_steps+1, n_particles, dim) positions x_n [m].
    v : (n_steps+1, n_particles, dim) velocities v_n [m/s].
    dt : step size [s]; step n is at time t_n = n·dt. (None only for an
        :class:`ocp.Solution` made by hand rather than by :func:`ocp.solve`.)
    n_steps : N, the number of steps (x has N+1 rows).
    times : (n_steps+1,) times t_n = n·dt [s].

    A subclass (normally a frozen dataclass) holds x, v and dt and inherits ``n_steps``,
    ``times`` and :meth:`trajectory`; pictures and exports accept any subclass.
    """

    x: np.ndarray
    v: np.ndarray
    dt: float | None

    @property
    def n_steps(self) -> int:
        return self.x.shape[0] - 1

    @property
    def times(self) -> np.ndarray:
        """(n_steps+1,) times t_n = n·dt [s]."""
        return np.arange(self.x.shape[0]) * self._step()

    def trajectory(self) -> Trajectory:
        """The motion as a :class:`Trajectory` (x, v, dt)."""
        return Trajectory(np.asarray(self.x), np.asarray(self.v), self._step())

    def _step(self) -> float:
        if self.dt is None:
            raise ValueError(f"this {type(self).__name__} has no dt (it was not made by ocp.solve): "
                             "dataclasses.replace(solution, dt=problem.dt) gives it one")
        return float(self.dt)


@dataclass(frozen=True, eq=False)
class Trajectory(Motion):
    """States of one rollout.

    Attributes
    ----------
    x : (n_steps+1, n_particles, dim) positions x_n [m].
    v : (n_steps+1, n_particles, dim) velocities v_n [m/s].
    dt : step size [s]; step n is at time n·dt.
    """

    x: np.ndarray
    v: np.ndarray
    dt: float

    @property
    def q(self) -> np.ndarray:
        """(n_steps+1, n_state) flat states q_n = [x_n.ravel(); v_n.ravel()]."""
        n = self.x.shape[0]
        return np.concatenate([self.x.reshape(n, -1), self.v.reshape(n, -1)], axis=1)

    def trajectory(self) -> Trajectory:
        """This trajectory itself."""
        return self

    def center_of_mass(self, masses) -> np.ndarray:
        """(n_steps+1, dim) mass-weighted centre x^cm_n."""
        m = np.asarray(masses, float)
        return np.einsum("nid,i->nd", self.x, m / m.sum())


def positions(value) -> np.ndarray:
    """(n_steps+1, n_particles, dim) positions [m] of a :class:`Motion`, or of such an array itself."""
    x = np.asarray(value.x if isinstance(value, Motion) else value)
    if x.ndim != 3:
        raise ValueError("expected a Trajectory, Solution, Result or an (n_steps+1, n_particles, dim) "
                         f"position array, got {type(value).__name__} of shape {x.shape}")
    return x
