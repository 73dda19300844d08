"""Keyframes: the terms ½ ‖W_n (q_n − q*_n)‖² of the objective φ.

A keyframe sits at one step n ∈ 0..N and carries a ``weight`` w; W_n = w·I on
the quantities it constrains, so its term is ½ w² c_n(q_n) where c_n is the
squared mismatch documented on each class. Targets are *parameters* of the
built CasADi functions, not constants: changing a target never rebuilds.

Each keyframe also reports an error, √(c_n / m) with m the number of agents it
constrains (1 for the centre of mass): an RMS distance [m] (or [m/s]).

This module holds the base class and the state and centre-of-mass keyframes;
the shape keyframe (agents inside a region) is :mod:`ocp.shapes`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from . import _checks

__all__ = ["CenterOfMassKeyframe", "Keyframe", "StateKeyframe", "particle_selection"]


class Keyframe:
    """Base class: a keyframe at ``step`` with weight ``weight`` (W_n = w·I).

    Subclasses are frozen dataclasses with fields ``step`` and ``weight``.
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

    # -- interface used by ocp.objective ------------------------------------------------
    def target_vector(self, model) -> np.ndarray:
        """Flat numeric target data (the keyframe's parameters)."""
        raise NotImplementedError

    def cost(self, X, V, target, masses, sel):
        """Squared mismatch c_n (MX scalar) from X, V (dim, n_particles), the
        target parameters and the selected particle indices ``sel``."""
        raise NotImplementedError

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

