"""Keyframes: the terms ½ ‖W_n (q_n − q*_n)‖² of the objective φ.

A keyframe sits at one step n ∈ 0..N and carries a ``weight`` w; W_n = w·I on
the quantities it constrains, so its term is ½ w² c_n(q_n) where c_n is the
squared mismatch documented on each class. Targets are *parameters* of the
built CasADi functions, not constants: changing a target never rebuilds.

Each keyframe also reports an error, √(c_n / m) with m the number of agents it
constrains (1 for the centre of mass): an RMS distance [m] (or [m/s]).

A keyframe kind is one class: besides its cost c_n it says how curved c_n is in
each particle's position and velocity (:meth:`Keyframe.curvatures`, read by the
Jacobi control scaling of :mod:`ocp.scaling`), the unit of its error
(:attr:`Keyframe.error_unit`) and what its target looks like
(:meth:`Keyframe.target_marks`: :class:`TargetMark` points, a point or an outline,
which the pictures and the Blender scene draw without knowing the kind). A kind
that leaves one out cannot be instantiated.

This module holds the base class and the state and centre-of-mass keyframes;
the shape keyframe (agents inside a region) is :mod:`ocp.shapes`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from . import _checks

__all__ = ["CENTRE_OF_MASS", "MARK_KINDS", "CenterOfMassKeyframe", "Keyframe", "Measure", "StateKeyframe",
           "TargetMark", "particle_selection"]

#: The kinds of :class:`TargetMark`, in the order a legend lists them.
MARK_KINDS = ("outline", "point", "points")


@dataclass(frozen=True)
class Measure:
    """What a target is compared with, computed from the particles' positions and drawn with them ("+").

    label : the legend's words; at : x (..., n_particles, dim) [m] -> (..., dim) [m].
    """

    label: str
    at: Callable


#: The particles' mean position, drawn with a centre-of-mass target (unweighted, as the pictures always did).
CENTRE_OF_MASS = Measure("centre of mass", lambda x: np.mean(x, axis=-2))


@dataclass(frozen=True)
class TargetMark:
    """One drawable piece of a keyframe's target q*_n at its step, in the model's coordinates [m].

    What matplotlib (2-D and 3-D axes) and the Blender scene draw, without knowing the keyframe's kind:

    kind : "points" (target positions of particles: open circles, a point cloud),
        "point" (one target position such as a centre of mass: a cross, an empty) or
        "outline" (a region's boundary: a red line over its shaded area, a curve).
    points : (M, dim) the positions; for an outline the vertices of its ``areas``.
    label : the legend's words ("target positions", "target centre of mass", "target region").
    segments : (M, 2, dim) the outline's straight pieces (kind "outline" only).
    areas : polygons (k, dim) shaded under an outline (2-D pictures); () for none.
    measure : None or the :class:`Measure` the target is compared with.
    """

    kind: str
    points: np.ndarray
    label: str
    segments: np.ndarray | None = None
    areas: tuple = ()
    measure: Measure | None = None

    def __post_init__(self):
        if self.kind not in MARK_KINDS:
            raise ValueError(f"TargetMark.kind = {self.kind!r} is unknown; use one of {', '.join(MARK_KINDS)}")
        points = np.asarray(self.points, float)
        if points.ndim != 2:
            raise ValueError(f"TargetMark.points must be (M, dim), got shape {points.shape}")
        object.__setattr__(self, "points", points)
        if self.kind == "outline":
            segments = np.asarray(self.segments, float)
            if segments.ndim != 3 or segments.shape[1:] != (2, points.shape[1]):
                raise ValueError(f"TargetMark.segments of an outline must be (M, 2, {points.shape[1]}), "
                                 f"got shape {segments.shape}")
            object.__setattr__(self, "segments", segments)


class Keyframe(ABC):
    """Base class: a keyframe at ``step`` with weight ``weight`` (W_n = w·I).

    Subclasses are frozen dataclasses with fields ``step`` and ``weight``. A kind
    defines ``target_vector``, ``cost``, ``curvatures``, ``error_unit`` and
    ``target_marks``; the rest has defaults.
    """

    step: int
    weight: float

    def __post_init__(self):
        name = type(self).__name__
        if isinstance(self.step, (int, np.integer)) and not isinstance(self.step, bool) and self.step < 0:
            raise ValueError(f"{name}.step must be >= 0, got {self.step}: a keyframe's step is n in 0..n_steps; "
                             "for the last "
                             "step give n_steps itself (only scenario files count step = -1 from the end, "
                             "since they know n_steps when they read it)")
        _checks.integer(f"{name}.step", self.step, minimum=0)
        _checks.real(f"{type(self).__name__}.weight", self.weight, nonnegative=True)

    # -- what a kind defines ----------------------------------------------------------------
    @abstractmethod
    def target_vector(self, model) -> np.ndarray:
        """Flat numeric target data (the keyframe's parameters)."""

    @abstractmethod
    def cost(self, X, V, target, masses, sel):
        """Squared mismatch c_n (MX scalar) from X, V (dim, n_particles), the
        target parameters and the selected particle indices ``sel``."""

    @abstractmethod
    def curvatures(self, masses: np.ndarray, model) -> tuple[np.ndarray, np.ndarray]:
        """(a, b), each (n_particles,): the curvatures of c_n in each particle's position and velocity.

        With c_n = ‖r‖² near the target, √a_i = |∂r/∂x_i| and √b_i = |∂r/∂v_i| per axis
        (1 for a particle whose position a state keyframe sets, m_i / Σm for a centre of
        mass, 0 for a particle the keyframe ignores). The Jacobi control scaling
        (:mod:`ocp.scaling`) reads them. masses : (n_particles,) [kg]; model : at least
        its ``n_particles``.
        """

    @property
    @abstractmethod
    def error_unit(self) -> str:
        """The unit of the RMS error √(c_n / m): "m", "m/s" or "m, m/s" (both summed)."""

    @abstractmethod
    def target_marks(self, dim: int) -> tuple[TargetMark, ...]:
        """What the target q*_n looks like, as :class:`TargetMark` s in ``dim`` (2 or 3) coordinates [m];
        () for a target without positions (velocities only)."""

    # -- interface used by ocp.objective ------------------------------------------------

    def error_cost(self, X, V, target, masses, sel):
        """The squared mismatch whose RMS √(c/m) is the keyframe's reported error; ``cost`` by default
        (a shape keyframe leaves out its margin and fill terms, so that its error is a distance)."""
        return self.cost(X, V, target, masses, sel)

    def pack_key(self, model):
        """A hashable key: keyframes with equal keys have the same cost structure ``cost(X, V, t, ...)``
        (only the target t differs), so :func:`ocp.objective.keyframe_costs` evaluates them as one
        mapped term. None (the default) never packs."""
        return None

    def selection(self, model) -> list[int]:
        """Indices of the particles this keyframe constrains (all by default)."""
        return list(range(model.n_particles))

    def count(self, model) -> int:
        """Number m of agents whose mismatch c_n sums (for the RMS error √(c_n/m))."""
        return len(self.selection(model))

    def validate(self, model, n_steps: int) -> None:
        name = type(self).__name__
        if self.step > n_steps:
            raise ValueError(f"{name}.step = {self.step} lies outside 0..n_steps = 0..{n_steps}; "
                             "choose a step within the horizon or raise n_steps")


def particle_selection(name, particles, n) -> np.ndarray:
    """The particle indices (1-D int array) a keyframe constrains: all if ``particles`` is None."""
    if particles is None:
        return np.arange(n)
    return _checks.indices(f"{name}.particles", particles, n, nonempty=True)


def in_dim(points, dim: int) -> np.ndarray:
    """points (..., d) [m] as (..., dim): cut, or padded with zeros (a 2-D target in the z = 0 plane)."""
    points = np.asarray(points, float)
    if points.shape[-1] >= dim:
        return points[..., :dim]
    return np.concatenate([points, np.zeros(points.shape[:-1] + (dim - points.shape[-1],))], axis=-1)


@dataclass(frozen=True)
class StateKeyframe(Keyframe):
    """Positions and/or velocities of all particles or a subset at ``step``.

    c_n = Σ_{i∈P} ‖x_{n,i} − x*_i‖² + ‖v_{n,i} − v*_i‖² over the given parts.

    Parameters
    ----------
    step : n, in 0..n_steps.
    x : None or (len(P), dim) target positions x* [m].
    v : None or (len(P), dim) target velocities v* [m/s].
    weight : w >= 0.
    particles : None (all) or 1-D integer indices P.
    """

    step: int
    x: ArrayLike | None = None
    v: ArrayLike | None = None
    weight: float = 1.0
    particles: ArrayLike | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.x is None and self.v is None:
            raise ValueError("StateKeyframe needs a target: give x (positions), v (velocities) or both")
        for part in ("x", "v"):
            val = getattr(self, part)
            if val is not None:
                arr = _checks.array(f"StateKeyframe.{part}", val)
                if arr.ndim != 2:
                    raise ValueError(f"StateKeyframe.{part} must be 2-D (n_selected, dim), got shape {arr.shape}")
                object.__setattr__(self, part, arr)

    def selection(self, model):
        return particle_selection("StateKeyframe", self.particles, model.n_particles).tolist()

    def validate(self, model, n_steps):
        super().validate(model, n_steps)
        n_sel = len(self.selection(model))
        for part in ("x", "v"):
            val = getattr(self, part)
            if val is not None and val.shape != (n_sel, model.dim):
                raise ValueError(f"StateKeyframe.{part} has shape {val.shape}; expected "
                                 f"({n_sel}, {model.dim}) = (selected particles, dim)")

    def pack_key(self, model):
        return ("state", self.x is not None, self.v is not None, tuple(self.selection(model)))

    def curvatures(self, masses, model):
        a, b = np.zeros(len(masses)), np.zeros(len(masses))
        sel = self.selection(model)
        a[sel] = 1.0 if self.x is not None else 0.0
        b[sel] = 1.0 if self.v is not None else 0.0
        return a, b

    @property
    def error_unit(self):
        return {(True, True): "m, m/s", (True, False): "m", (False, True): "m/s"}[
            (self.x is not None, self.v is not None)]

    def target_marks(self, dim):
        if self.x is None:
            return ()
        return (TargetMark("points", in_dim(self.x, dim), "target positions"),)

    def target_vector(self, model):
        parts = [getattr(self, p).ravel() for p in ("x", "v") if getattr(self, p) is not None]
        return np.concatenate(parts)

    def cost(self, X, V, target, masses, sel):
        m = len(sel) * X.shape[0]
        c, off = 0, 0
        for part, Z in (("x", X), ("v", V)):
            if getattr(self, part) is not None:
                Zt = ca.reshape(target[off:off + m], X.shape[0], len(sel))
                c = c + ca.sumsqr(Z[:, sel] - Zt)
                off += m
        return c


@dataclass(frozen=True)
class CenterOfMassKeyframe(Keyframe):
    """Centre of mass x^cm = Σ m_i x_i / Σ m_i (and optionally its velocity) at ``step``.

    c_n = ‖x^cm_n − x^cm*‖² (+ ‖v^cm_n − v^cm*‖²): the seed's ‖W_n (q^cm_n − q^cm*_n)‖².

    Parameters
    ----------
    step : n.  target : (dim,) x^cm* [m].  weight : w.
    velocity : None or (dim,) v^cm* [m/s].
    """

    step: int
    target: ArrayLike | None = None
    weight: float = 1.0
    velocity: ArrayLike | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.target is None:
            raise ValueError("CenterOfMassKeyframe.target is required: a (dim,) position")
        object.__setattr__(self, "target", _checks.array("CenterOfMassKeyframe.target", self.target))
        if self.target.ndim != 1:
            raise ValueError(f"CenterOfMassKeyframe.target must be 1-D (dim,), got shape {self.target.shape}")
        if self.velocity is not None:
            object.__setattr__(self, "velocity", _checks.array("CenterOfMassKeyframe.velocity", self.velocity))

    def validate(self, model, n_steps):
        super().validate(model, n_steps)
        for part in ("target", "velocity"):
            val = getattr(self, part)
            if val is not None and val.shape != (model.dim,):
                raise ValueError(f"CenterOfMassKeyframe.{part} has shape {val.shape}; expected ({model.dim},)")

    def count(self, model):
        return 1

    def pack_key(self, model):
        return ("center_of_mass", self.velocity is not None)

    def curvatures(self, masses, model):
        share = (masses / masses.sum()) ** 2
        return share.copy(), share.copy() if self.velocity is not None else np.zeros(len(masses))

    @property
    def error_unit(self):
        return "m" if self.velocity is None else "m, m/s"

    def target_marks(self, dim):
        return (TargetMark("point", in_dim(self.target[None, :], dim), "target centre of mass",
                           measure=CENTRE_OF_MASS),)

    def target_vector(self, model):
        parts = [self.target] + ([self.velocity] if self.velocity is not None else [])
        return np.concatenate(parts)

    def cost(self, X, V, target, masses, sel):
        d = X.shape[0]
        w = ca.DM(masses / masses.sum())
        c = ca.sumsqr(ca.mtimes(X, w) - target[:d])
        if self.velocity is not None:
            c = c + ca.sumsqr(ca.mtimes(V, w) - target[d:2 * d])
        return c

