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

Optional capabilities
---------------------
A model may also have any of the attributes below; :mod:`ocp` reads them only
through :func:`capabilities`, which gives each its default when it is missing
(the same default as a model without the capability). Shapes and units:

* ``exogenous_forces(n_steps, dt) -> array`` (n_steps, n_particles, dim) [N]:
  forces that depend on time only (such as a flock's wander), which :mod:`ocp`
  adds to the controls at every step, so that q_{n+1} = f(q_n, C_n u + e_n).
  They are fixed, not optimised, and carry no effort. Default: none.
* ``max_stable_dt() -> float`` [s]: a cheap estimate of the largest step its
  integrator keeps stable (``inf`` if unconditionally stable);
  :class:`ocp.KeyframeProblem` warns before solving when dt exceeds it. Default: no estimate.
* ``gravity``: (dim,) acceleration g [m/s²] every particle feels, or None. The
  effort plot compares the controls with the weight m·g. Default: None.
* ``obstacles``: a tuple of :mod:`models.obstacles` obstacles the particles
  collide with; pictures and exports draw their surfaces. Default: ().
* ``faces``: (n_faces, 3) int triangles of particle indices (a cloth's mesh);
  pictures draw a surface and exports write a mesh. Default: None.
* ``edges``: (n_edges, 2) int pairs of particle indices, the links of a
  line-linked system (a chain, a rope, hair); pictures draw them as lines and
  exports write them (OBJ ``l`` lines, USD curves, Blender mesh edges). Default: None.
* ``grid_shape``: (rows, cols) of a grid model whose particle (i, j) has index
  i·cols + j (``models.Cloth.grid``): scenario selections by rows and columns and
  the grid transfer of coarse-to-fine use it. Default: None.
* ``pinned``: (k,) int indices of particles whose velocity the step holds at
  zero; a scenario's initial velocity leaves them at rest. Default: ().
* ``integrator`` and ``linear_solver``: names (str) of the step's integrator
  and, for an implicit step, of its linear solver. Default: None.
* ``linear_residuals(q, forces, dt) -> array`` (n_steps,): the relative
  residuals ‖b − A Δv‖/‖b‖ of the linear solves of a rollout's implicit steps,
  q (n_steps+1, n_state) the states, forces (n_steps, n_particles*dim) the
  applied forces [N] (the model warns where a step missed its tolerance). A
  solve checks its rollout with it when the step solves iteratively
  (:attr:`Capabilities.iterative_linear_solve`). Default: none.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from . import _checks

__all__ = ["Capabilities", "ParticleModel", "capabilities", "pack_state", "unpack_state"]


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


@dataclass(frozen=True, eq=False)
class Capabilities:
    """The optional capabilities of one model, each with its default (see the module docstring).

    gravity : (dim,) g [m/s²] or None.  obstacles : tuple of obstacles.
    faces : (n_faces, 3) int64 triangles or None.  edges : (n_edges, 2) int64 links or None.
    grid_shape : (rows, cols) or None.  pinned : (k,) int64 indices.
    integrator, linear_solver : str or None.
    exogenous_forces, max_stable_dt, linear_residuals : the model's bound methods, or None.
    """

    gravity: np.ndarray | None = None
    obstacles: tuple = ()
    faces: np.ndarray | None = None
    edges: np.ndarray | None = None
    grid_shape: tuple[int, int] | None = None
    pinned: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    integrator: str | None = None
    linear_solver: str | None = None
    exogenous_forces: Callable | None = field(default=None, repr=False)
    max_stable_dt: Callable | None = field(default=None, repr=False)
    linear_residuals: Callable | None = field(default=None, repr=False)

    @property
    def iterative_linear_solve(self) -> bool:
        """True when the step solves a linear system iteratively (implicit Euler with CG) and the
        model can report the residuals of those solves: a solve then checks its rollout."""
        return (self.linear_residuals is not None and self.integrator == "implicit_euler"
                and self.linear_solver == "cg")


def capabilities(model) -> Capabilities:
    """The optional capabilities of ``model`` (module docstring): the one place they are read.

    A missing attribute (or None) gives the default; arrays come back as numpy arrays of the
    documented dtype. ``edges`` are checked: (n_edges, 2) integers in 0..n_particles−1.
    """
    def method(name):
        found = getattr(model, name, None)
        return found if callable(found) else None

    gravity = getattr(model, "gravity", None)
    faces = getattr(model, "faces", None)
    grid = getattr(model, "grid_shape", None)
    pinned = getattr(model, "pinned", None)
    return Capabilities(
        gravity=None if gravity is None else np.asarray(gravity, dtype=float),
        obstacles=tuple(getattr(model, "obstacles", None) or ()),
        faces=None if faces is None else np.asarray(faces, dtype=np.int64),
        edges=_edges(model),
        grid_shape=None if grid is None else tuple(int(k) for k in grid),
        pinned=np.zeros(0, dtype=np.int64) if pinned is None else np.asarray(pinned, dtype=np.int64).ravel(),
        integrator=getattr(model, "integrator", None),
        linear_solver=getattr(model, "linear_solver", None),
        exogenous_forces=method("exogenous_forces"),
        max_stable_dt=method("max_stable_dt"),
        linear_residuals=method("linear_residuals"))


def _edges(model) -> np.ndarray | None:
    """The model's ``edges`` as (n_edges, 2) int64, or None; a ValueError names a malformed one."""
    edges = getattr(model, "edges", None)
    if edges is None:
        return None
    e = np.asarray(edges)
    if e.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if e.ndim != 2 or e.shape[1] != 2:
        raise ValueError(f"{type(model).__name__}.edges must have shape (n_edges, 2), got {e.shape}")
    return _checks.indices("edges", e, int(model.n_particles), unique=False).reshape(e.shape).astype(np.int64)
