"""A chain of damped springs: a rope, a hair strand, a pendulum of beads.

Particles 0 … n−1 lie at rest on a line, origin + i h d̂ with spacing
h = length / (n − 1) [m] along the unit direction d̂, and spring i joins
particles i and i + 1 (rest length h). The force law is the cloth's
(:mod:`models.cloth.forces`), with one spring family: every spring pulls its ends with

    f_a = (k (L − h) + c (v_b − v_a)·d̂) d̂          and f_b = −f_a,

plus gravity m_i g, linear air drag −c_air v_i and the penalties of ``obstacles``.
Pinned particles (by default particle 0, where the rope hangs) keep their
position. The step is symplectic Euler (:mod:`models.integrators`).

The springs are the model's ``edges`` (:mod:`models.protocol`), so pictures and
exports draw the chain as a line, not as loose points.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from . import _checks
from ._checks import nonnegative_array, set_field
from .cloth.forces import STABILITY_SAFETY, ClothForces, SpringForceLaw
from .integrators import symplectic_euler
from .obstacles import as_obstacles

__all__ = ["Chain"]

# Memory of building a chain and its step Function per particle (far below a cloth's ~40 KB).
_BYTES_PER_PARTICLE = 20_000


@dataclass(frozen=True, eq=False, kw_only=True)
class Chain(SpringForceLaw):
    """``n_particles`` particles in 3-D joined in a line by damped springs (module docstring).

    Parameters (lengths in m, masses in kg, time in s); all are keywords
    ----------
    n_particles : number of particles n >= 2 (n − 1 springs).
    length : rest length of the whole chain [m] > 0.
    origin : (3,) rest position of particle 0 [m].
    direction : (3,) direction of the rest chain from particle 0 (normalised; default +x).
    mass : scalar or (n_particles,) masses m_i > 0 [kg].
    stiffness : k >= 0 [N/m], a scalar or one value per spring.
    damping : c >= 0 [N s/m], likewise.
    gravity : (3,) g [m/s²], or None for none (default 9.81 m/s² along −z).
    pinned : indices of pinned particles (velocity held at zero); default (0,).
    drag : c_air >= 0 [kg/s], linear air drag −c_air v on every particle.
    obstacles : sequence of :mod:`models.obstacles` obstacles.

    Attributes
    ----------
    n_particles, dim (= 3), masses (n_particles,), n_state.
    rest_positions : (n_particles, 3) [m].
    edges : (n_particles − 1, 2) int, spring i joining particles i and i + 1.
    The force law (force, jacobians, energy, spring_lengths, the kernels, n_springs) is
    :class:`models.cloth.forces.SpringForceLaw`.
    """

    n_particles: int = 10
    length: float = 1.0
    origin: ArrayLike = (0.0, 0.0, 1.0)
    direction: ArrayLike = (1.0, 0.0, 0.0)
    mass: ArrayLike = 0.05
    stiffness: ArrayLike = 100.0
    damping: ArrayLike = 0.2
    gravity: ArrayLike | None = (0.0, 0.0, -9.81)
    pinned: ArrayLike = (0,)
    drag: float = 0.0
    obstacles: tuple = ()
    masses: np.ndarray = field(init=False, repr=False)
    rest_positions: np.ndarray = field(init=False, repr=False)
    edges: np.ndarray = field(init=False, repr=False)
    _g: np.ndarray = field(init=False, repr=False)

    dim: ClassVar[int] = 3

    def __post_init__(self):
        n = _checks.integer("n_particles", self.n_particles, minimum=2)
        _checks.check_memory(f"Chain(n_particles={n})", n * _BYTES_PER_PARTICLE, "use fewer particles")
        length = _checks.real("length", self.length, positive=True)
        d = _checks.vector("direction", self.direction, self.dim)
        if not np.linalg.norm(d) > 0:
            raise ValueError("direction must be a non-zero (3,) vector, the way the rest chain runs")
        origin = _checks.vector("origin", self.origin, self.dim)
        h = length / (n - 1)
        set_field(self, "n_particles", n)
        set_field(self, "length", length)
        set_field(self, "rest_positions", origin + h * np.arange(n)[:, None] * (d / np.linalg.norm(d)))
        set_field(self, "edges", np.stack([np.arange(n - 1), np.arange(1, n)], axis=1))
        set_field(self, "masses", _checks.float_array("mass", self.mass, (n,), positive=True))
        set_field(self, "stiffness", nonnegative_array("stiffness", self.stiffness, (n - 1,)))
        set_field(self, "damping", nonnegative_array("damping", self.damping, (n - 1,)))
        set_field(self, "_g", np.zeros(self.dim) if self.gravity is None else
             _checks.vector("gravity", self.gravity, self.dim))
        set_field(self, "pinned", _checks.indices("pinned", self.pinned, n))
        set_field(self, "drag", _checks.real("drag", self.drag, nonnegative=True))
        set_field(self, "obstacles", as_obstacles(self.obstacles))

    @property
    def n_state(self) -> int:
        return 2 * self.n_particles * self.dim

    def step_function(self, dt: float) -> ca.Function:
        """Symplectic-Euler step f(q, u) -> q_next (see :mod:`models.integrators`)."""
        dt = _checks.real("dt", dt, positive=True)
        return symplectic_euler(self._forces.force, self.masses, self.dim, dt, self.pinned)

    def max_stable_dt(self) -> float:
        """Estimate [s] of symplectic Euler's stability limit, times :data:`models.cloth.forces.STABILITY_SAFETY`
        (:meth:`models.cloth.forces.ClothForces.stable_dt`, exact for a chain of springs)."""
        free = np.ones(self.n_particles, bool)
        free[self.pinned] = False
        return self._forces.stable_dt(self.rest_positions, np.arange(self.n_particles - 1), free,
                                      particle_forces=True, safety=STABILITY_SAFETY)

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """x0 = rest_positions (copy) and v0 = 0, each (n_particles, 3)."""
        return self.rest_positions.copy(), np.zeros_like(self.rest_positions)

    @cached_property
    def _forces(self) -> ClothForces:
        """The force law F(x, v) (:mod:`models.cloth.forces`; no implicit springs)."""
        return ClothForces(springs=self.edges, stiffness=self.stiffness, damping=self.damping,
                           rest_lengths=np.full(self.n_particles - 1, self.length / (self.n_particles - 1)),
                           implicit=np.zeros(0, dtype=int), masses=self.masses, gravity=self._g, drag=self.drag,
                           obstacles=self.obstacles, symmetric=False, dim=self.dim)
