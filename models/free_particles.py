"""Free particles: no interaction, optional gravity and linear drag.

Force law: F_i(x, v) = m_i g − c v_i, with gravity g (dim,) [m/s²] and drag
coefficient c [kg/s] (both off by default). With both off the dynamics are
linear and the keyframe problem is linear–quadratic, so its optimum has a
closed form (the tests use it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from . import _checks
from .integrators import symplectic_euler

__all__ = ["FreeParticles"]

# Memory of building the model's step Function and a problem on it, per coordinate of a particle
# (~10 KB: 197 MB for 10,000 particles in 2-D, measured).
_BYTES_PER_COORDINATE = 10_000


@dataclass(frozen=True, eq=False)
class FreeParticles:
    """``n_particles`` non-interacting particles in ``dim`` dimensions.

    Parameters
    ----------
    n_particles : number of particles (>= 1).
    dim : spatial dimension (1, 2 or 3).
    mass : scalar or (n_particles,) masses M [kg], > 0.
    gravity : None, or (dim,) acceleration g [m/s²] (e.g. (0, -9.81)).
    drag : linear drag coefficient c >= 0 [kg/s]; force −c v.
    """

    n_particles: int
    dim: int = 2
    mass: ArrayLike = 1.0
    gravity: ArrayLike | None = None
    drag: float = 0.0
    masses: np.ndarray = field(init=False, repr=False)
    _g: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        n = _checks.integer("n_particles", self.n_particles, minimum=1)
        d = _checks.integer("dim", self.dim, minimum=1)
        if d > 3:
            raise ValueError(f"dim must be 1, 2 or 3, got {d}")
        _checks.check_memory(f"FreeParticles(n_particles={n}, dim={d})", n * d * _BYTES_PER_COORDINATE,
                             "use fewer particles")
        object.__setattr__(self, "masses", _checks.float_array("mass", self.mass, (n,), positive=True))
        g = np.zeros(d) if self.gravity is None else _checks.vector("gravity", self.gravity, d)
        object.__setattr__(self, "_g", g)
        object.__setattr__(self, "drag", _checks.real("drag", self.drag, nonnegative=True))

    @property
    def n_state(self) -> int:
        return 2 * self.n_particles * self.dim

    def force(self, x, v):
        """F(x, v) = M g − c v on flat vectors (n_particles*dim,) [N]."""
        mg = ca.DM((self.masses[:, None] * self._g[None, :]).ravel())
        return mg - self.drag * v

    def max_stable_dt(self) -> float:
        """Largest dt [s] for which explicit drag does not overshoot: dt < 2 m_min / c."""
        with np.errstate(over="ignore", divide="ignore"):
            return float(np.float64(2 * np.min(self.masses)) / self.drag) if self.drag > 0 else float("inf")

    def step_function(self, dt: float) -> ca.Function:
        """Symplectic-Euler step f(q, u) -> q_next (see :mod:`models.integrators`)."""
        dt = _checks.real("dt", dt, positive=True)
        return symplectic_euler(self.force, self.masses, self.dim, dt, expand=True)
