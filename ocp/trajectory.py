"""A simulated trajectory: states q_0 … q_N split into positions and velocities."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Trajectory"]


@dataclass(frozen=True, eq=False)
class Trajectory:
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
    def n_steps(self) -> int:
        return self.x.shape[0] - 1

    @property
    def times(self) -> np.ndarray:
        """(n_steps+1,) times t_n = n·dt [s]."""
        return np.arange(self.x.shape[0]) * self.dt

    @property
    def q(self) -> np.ndarray:
        """(n_steps+1, n_state) flat states q_n = [x_n.ravel(); v_n.ravel()]."""
        n = self.x.shape[0]
        return np.concatenate([self.x.reshape(n, -1), self.v.reshape(n, -1)], axis=1)

    def center_of_mass(self, masses) -> np.ndarray:
        """(n_steps+1, dim) mass-weighted centre x^cm_n."""
        m = np.asarray(masses, float)
        return np.einsum("nid,i->nd", self.x, m / m.sum())
