"""A mass-spring cloth: particles joined by stretch, shear and bend springs.

Force law
---------
Every spring s pulls its particles a, b with the damped spring force of
:mod:`models.cloth.springs`,

    f_a = (k_s (L − L₀_s) + c_s (v_b − v_a)·d̂) d̂          and f_b = −f_a,

with L = |x_b − x_a| (a safe norm), d̂ the unit direction a → b, stiffness
k_s [N/m], damping c_s [N s/m] and rest length L₀_s [m] (the distance of a and
b in ``rest_positions``). On top of the springs every particle i feels

* gravity m_i g (``gravity`` g [m/s²], default 9.81 m/s² along −z);
* air drag −c_air v_i (``drag`` c_air [kg/s], off by default; isotropic, linear);
* the smooth penalty forces of ``obstacles`` (:mod:`models.obstacles`).

The total is F(x, v) = Σ springs + Σ per-particle forces [N], built as one
small MX graph around mapped SX kernels (:mod:`models.cloth.forces`); the
control u_n adds per-particle forces in the integrator. The springs of a grid
(:meth:`Cloth.grid`) and of a triangle mesh (:meth:`Cloth.from_mesh`) are
described in :mod:`models.cloth.mesh`.

Pinned particles keep their position: their velocity is zero after every
update (inside the linear system for the implicit integrator, see
:mod:`models.integrators`).

Implicit integration
--------------------
``linear_solver`` solves the step's system A Δv = b: "cg" (default;
conjugate gradients, a fixed iteration count from a condition estimate),
"ldl" (direct, the same symmetrised system) or "qr" (direct, the exact
non-symmetric ∂F/∂x). When to use which, and what the symmetrisation means:
:mod:`models.cloth.implicit`.

``compression = "clamped"`` keeps the implicit step's matrix positive definite
when springs are compressed: its Jacobian (never the force) replaces the
springs' transverse factor 1 − L₀/L by a smooth clamp >= 0
(:mod:`models.cloth.springs`). Light particles and long steps (k dt² / m of ~10 and
more) need it, otherwise CG diverges on a compressed cloth; the default
"exact" is the exact linearisation.

``implicit_families`` are the spring families whose Jacobians enter the
implicit system (default all three). A family left out is integrated
explicitly within the implicit step (its force stays in F, its blocks leave
∂F/∂x and ∂F/∂v): e.g. ``("stretch", "shear")`` keeps the stiff springs
implicit and makes the factorization much cheaper, because bend springs widen
the matrix's stencil (see benchmarks/README.md).

Self-collision is not modelled.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .. import _checks
from .._checks import set_field
from ..integrators import SYMMETRIC_SOLVERS, symplectic_euler
from . import checks as cloth_checks
from . import mesh
from .checks import INTEGRATORS, SPRING_FAMILIES
from .forces import STABILITY_SAFETY, ClothForces, SpringForceLaw
from .implicit import ImplicitSolve

__all__ = ["Cloth", "INTEGRATORS", "SPRING_FAMILIES"]

# Memory of building a cloth and its step Function per particle (~40 KB measured on a 40 × 40
# grid with either integrator: springs, their linearisation and the CasADi graph).
_BYTES_PER_PARTICLE = 40_000



@dataclass(frozen=True, eq=False, kw_only=True)
class Cloth(SpringForceLaw):
    """A mass-spring cloth in 3-D (see the module docstring for the force law).

    Build one with :meth:`grid` or :meth:`from_mesh`; the constructor takes
    the springs explicitly. All arguments are keywords.

    Parameters (lengths in m, masses in kg, time in s)
    ----------
    rest_positions : (n_particles, 3) rest positions; they define the rest lengths.
    faces : (n_faces, 3) int triangles (for drawing and exports).
    stretch_springs, shear_springs, bend_springs : (k, 2) int particle pairs.
    mass : scalar or (n_particles,) masses m_i > 0 [kg].
    stretch_stiffness, shear_stiffness, bend_stiffness : k >= 0 [N/m], a scalar
        or one value per spring of the family.
    stretch_damping, shear_damping, bend_damping : c >= 0 [N s/m], likewise.
    gravity : (3,) g [m/s²], or None for none.
    pinned : indices of pinned particles (velocity held at zero).
    drag : c_air >= 0 [kg/s], linear air drag −c_air v on every particle.
    obstacles : sequence of :mod:`models.obstacles` obstacles.
    integrator : "symplectic_euler" (default) or "implicit_euler" (linearized
        backward Euler, Baraff & Witkin 1998; :mod:`models.integrators`).
    linear_solver : "cg" (default), "ldl", "qr" or "csparse", the solver of
        the implicit step (module docstring).
    cg_tolerance : relative residual ‖b − A Δv‖/‖b‖ the "cg" iteration count aims at.
    cg_iterations : None (chosen from the condition estimate) or a fixed count >= 1.
    preconditioner : "jacobi" (default) or "block_jacobi" (3 × 3 blocks), for "cg".
    compression : "exact" (default) or "clamped": the compressed springs' transverse
        stiffness in the implicit step's Jacobian, exact or clamped to >= 0 (module docstring).
    implicit_families : the spring families integrated implicitly by
        "implicit_euler" (default all three; module docstring).
    grid_shape : (rows, cols) for a grid cloth (set by :meth:`grid`), else None.

    Attributes
    ----------
    n_particles, dim (= 3), masses (n_particles,), n_state.
    springs : (n_springs, 2) all springs, stretch then shear then bend.
    family : (n_springs,) int, 0 stretch, 1 shear, 2 bend.
    stiffness, damping, rest_lengths : (n_springs,) per spring.
    The force law as users see it (force, jacobians, energy, spring_lengths, the kernels,
    n_springs) is :class:`models.cloth.forces.SpringForceLaw`.
    """

    rest_positions: ArrayLike
    faces: ArrayLike | None = None
    stretch_springs: ArrayLike | None = None
    shear_springs: ArrayLike | None = None
    bend_springs: ArrayLike | None = None
    mass: ArrayLike = 0.1
    stretch_stiffness: ArrayLike = 50.0
    shear_stiffness: ArrayLike = 50.0
    bend_stiffness: ArrayLike = 50.0
    stretch_damping: ArrayLike = 0.5
    shear_damping: ArrayLike = 0.5
    bend_damping: ArrayLike = 0.5
    gravity: ArrayLike | None = (0.0, 0.0, -9.81)
    pinned: ArrayLike = ()
    drag: float = 0.0
    obstacles: tuple = ()
    integrator: str = "symplectic_euler"
    linear_solver: str = "cg"
    cg_tolerance: float = 1e-12
    cg_iterations: int | None = None
    preconditioner: str = "jacobi"
    compression: str = "exact"
    implicit_families: tuple = SPRING_FAMILIES
    grid_shape: tuple | None = None
    masses: np.ndarray = field(init=False, repr=False)
    springs: np.ndarray = field(init=False, repr=False)
    family: np.ndarray = field(init=False, repr=False)
    stiffness: np.ndarray = field(init=False, repr=False)
    damping: np.ndarray = field(init=False, repr=False)
    rest_lengths: np.ndarray = field(init=False, repr=False)
    _g: np.ndarray = field(init=False, repr=False)

    dim: ClassVar[int] = 3

    # ------------------------------------------------------------------ validation
    def __post_init__(self):
        X = _checks.float_array("rest_positions", self.rest_positions, np.shape(self.rest_positions))
        if X.ndim != 2 or X.shape[1] != self.dim or X.shape[0] < 2:
            raise ValueError(f"rest_positions must have shape (n_particles, {self.dim}) with n_particles >= 2, "
                             f"got {X.shape}")
        set_field(self, "rest_positions", X)
        set_field(self, "faces", mesh.index_rows("faces", self.faces, X.shape[0], 3))
        cloth_checks.validate_springs(self, X)
        cloth_checks.validate_params(self, X.shape[0])
        cloth_checks.validate_options(self, X.shape[0])

    # ------------------------------------------------------------------ constructors
    @classmethod
    def grid(cls, rows: int, cols: int, *, spacing: float | None = None, origin=(0.0, 0.0, 1.0),
             plane: str = "xz", pinned=None, **params) -> Cloth:
        """A rows × cols grid of particles (positions, springs and faces as in :mod:`models.cloth.mesh`).

        rows, cols : grid size, each >= 2; particle (i, j) has index i·cols + j.
        spacing : h [m] > 0, or None for 1/(cols − 1) (the sheet is 1 m wide).
        origin : (3,) position of particle (0, 0) [m].
        plane : "xz" (a hanging sheet, origin + (j·h, 0, −i·h)) or "xy" (a
            horizontal one, origin + (j·h, −i·h, 0)).
        pinned : None for the two top corners (0, 0) and (0, cols−1), or indices.
        **params : any other :class:`Cloth` argument (mass, stiffness, obstacles, ...).

        With every default, ``Cloth.grid(n, n)`` is the benchmark cloth: mass
        0.1 kg per particle, 50 N/m and 0.5 N s/m on every spring, gravity
        9.81 m/s² along −z, the top corners pinned, symplectic Euler.
        """
        rows = _checks.integer("rows", rows, minimum=2)
        cols = _checks.integer("cols", cols, minimum=2)
        _checks.check_memory(f"Cloth.grid(rows={rows}, cols={cols})", rows * cols * _BYTES_PER_PARTICLE,
                             "use fewer rows and cols")
        h = 1.0 / (cols - 1) if spacing is None else _checks.real("spacing", spacing, positive=True)
        origin = _checks.vector("origin", origin, cls.dim)
        if plane not in ("xz", "xy"):
            raise ValueError(f"plane must be 'xz' or 'xy', got {plane!r}")
        stretch, shear, bend = mesh.grid_springs(rows, cols)
        return cls(rest_positions=mesh.grid_positions(rows, cols, h, origin, plane),
                   faces=mesh.grid_faces(rows, cols), stretch_springs=stretch, shear_springs=shear,
                   bend_springs=bend, pinned=[0, cols - 1] if pinned is None else pinned,
                   grid_shape=(rows, cols), **params)

    @classmethod
    def from_mesh(cls, vertices, triangles, *, mass=0.1, density: float | None = None, **params) -> Cloth:
        """A cloth on a triangle mesh (springs as in :mod:`models.cloth.mesh`).

        vertices : (n_particles, 3) rest positions [m].  triangles : (n_faces, 3) int vertex indices.
        mass : scalar or (n_particles,) masses [kg] (ignored if ``density`` is given).
        density : None, or an areal density ρ [kg/m²]: each vertex then gets a
            third of the area of its triangles times ρ (lumped mass).
        **params : any other :class:`Cloth` argument.

        Raises ValueError for a degenerate mesh (see :func:`models.cloth.mesh.mesh_topology`).
        """
        top = mesh.mesh_topology(vertices, triangles)
        if density is not None:
            rho = _checks.real("density", density, positive=True)
            mass = mesh.lumped_masses(top.vertices.shape[0], top.triangles, top.areas, rho)
        return cls(rest_positions=top.vertices, faces=top.triangles, stretch_springs=top.stretch,
                   shear_springs=top.shear, bend_springs=top.bend, mass=mass, **params)

    # ------------------------------------------------------------------ protocol
    @property
    def n_particles(self) -> int:
        return self.rest_positions.shape[0]

    @property
    def n_state(self) -> int:
        return 2 * self.n_particles * self.dim

    def step_function(self, dt: float) -> ca.Function:
        """The step f(q, u) -> q_next of ``self.integrator`` (see :mod:`models.integrators`)."""
        dt = _checks.real("dt", dt, positive=True)
        if self.integrator == "symplectic_euler":
            return symplectic_euler(self._forces.force, self.masses, self.dim, dt, self.pinned)
        return self._implicit.step_function(dt)

    def condition_estimate(self, dt: float) -> float:
        """Estimate of κ of the implicit system after Jacobi scaling (:class:`models.cloth.implicit.ImplicitSolve`)."""
        return self._implicit.condition_estimate(dt)

    def cg_iteration_count(self, dt: float) -> int:
        """CG iterations per solve: ``cg_iterations``, or enough for ``cg_tolerance`` at :meth:`condition_estimate`."""
        return self._implicit.iteration_count(dt)

    def linear_residuals(self, q, forces, dt: float, warn: bool = True) -> np.ndarray:
        """(n_steps,) residuals ‖b − A Δv‖/‖b‖ of a rollout's implicit steps, q (n_steps+1, n_state)
        the states (``Trajectory.q``), forces (n_steps, n_particles·3) the applied u_n [N]
        (:meth:`models.cloth.implicit.ImplicitSolve.residuals`; warns with "cg" above ``cg_tolerance``)."""
        if self.integrator != "implicit_euler":
            raise ValueError("linear_residuals needs integrator='implicit_euler'")
        return self._implicit.residuals(q, forces, dt, warn)

    def max_stable_dt(self) -> float:
        """Estimate [s] of the largest dt the integrator keeps stable (inf if it needs none).

        Symplectic Euler's limit for the fastest mode at any free particle, from
        the springs' rest directions, the obstacles and drag
        (:meth:`models.cloth.forces.ClothForces.stable_dt`; exact for a chain of
        springs), times :data:`models.cloth.forces.STABILITY_SAFETY`, which keeps it below the true
        limit (see benchmarks/README.md). For the implicit integrator only the
        springs left out of ``implicit_families`` count (inf if none).
        """
        implicit = self.integrator == "implicit_euler"
        explicit = np.arange(self.n_springs)
        if implicit:
            explicit = np.setdiff1d(explicit, self._implicit_springs)
        free = np.ones(self.n_particles, bool)
        free[self.pinned] = False
        return self._forces.stable_dt(self.rest_positions, explicit, free, particle_forces=not implicit,
                                      safety=STABILITY_SAFETY)

    # ------------------------------------------------------------------ helpers
    def index(self, i, j):
        """Particle index i·cols + j of grid node (i, j) (ints or integer arrays; −1 is the last row,
        the free bottom edge of ``Cloth.grid``, or column), as :func:`models.cloth.mesh.grid_index`."""
        if self.grid_shape is None:
            raise ValueError("index(i, j) needs a grid cloth (Cloth.grid)")
        return mesh.grid_index(self.grid_shape, i, j)

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """x0 = rest_positions (copy) and v0 = 0, each (n_particles, 3)."""
        return self.rest_positions.copy(), np.zeros_like(self.rest_positions)

    # ------------------------------------------------------------------ forces
    @property
    def _implicit_springs(self) -> np.ndarray:
        """Indices of the springs whose Jacobian blocks enter the implicit system."""
        codes = [SPRING_FAMILIES.index(f) for f in self.implicit_families]
        return np.flatnonzero(np.isin(self.family, codes))

    @cached_property
    def _forces(self) -> ClothForces:
        """The force law F(x, v) and its linearisation (:mod:`models.cloth.forces`)."""
        return ClothForces(springs=self.springs, stiffness=self.stiffness, damping=self.damping,
                           rest_lengths=self.rest_lengths, implicit=self._implicit_springs, masses=self.masses,
                           gravity=self._g, drag=self.drag, obstacles=self.obstacles,
                           symmetric=self.linear_solver in SYMMETRIC_SOLVERS, dim=self.dim,
                           compression=self.compression)

    @cached_property
    def _implicit(self) -> ImplicitSolve:
        """The implicit step's linear solve (:mod:`models.cloth.implicit`)."""
        return ImplicitSolve(forces=self._forces, masses=self.masses, pinned=self.pinned,
                             rest_positions=self.rest_positions, linear_solver=self.linear_solver,
                             cg_tolerance=self.cg_tolerance, cg_iterations=self.cg_iterations,
                             preconditioner=self.preconditioner, compression=self.compression)
