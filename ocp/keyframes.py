"""Keyframes: the terms ½ ‖W_n (q_n − q*_n)‖² of the objective φ.

A keyframe sits at one step n ∈ 0..N and carries a ``weight`` w; W_n = w·I on
the quantities it constrains, so its term is ½ w² c_n(q_n) where c_n is the
squared mismatch documented on each class. Targets are *parameters* of the
built CasADi functions, not constants: changing a target never rebuilds.

Each keyframe also reports an error, √(c_n / m) with m the number of agents it
constrains (1 for the centre of mass): an RMS distance [m] (or [m/s]).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import _checks

__all__ = ["Keyframe", "StateKeyframe", "CenterOfMassKeyframe", "ShapeKeyframe"]


class Keyframe:
    """Base class: a keyframe at ``step`` with weight ``weight`` (W_n = w·I).

    Subclasses are frozen dataclasses with fields ``step`` and ``weight``.
    """

    step: int
    weight: float

    def __post_init__(self):
        _checks.integer(f"{type(self).__name__}.step", self.step, minimum=0)
        _checks.real(f"{type(self).__name__}.weight", self.weight, nonnegative=True)

    # -- interface used by ocp.objective ------------------------------------------------
    def target_vector(self, model) -> np.ndarray:
        """Flat numeric target data (the keyframe's parameters)."""
        raise NotImplementedError

    def cost(self, X, V, target, masses, sel):
        """Squared mismatch c_n (MX scalar) from X, V (dim, n_particles), the
        target parameters and the selected particle indices ``sel``."""
        raise NotImplementedError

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


def _particles(name, particles, n):
    if particles is None:
        return np.arange(n)
    arr = np.asarray(particles)
    if arr.ndim != 1 or arr.size == 0 or not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"{name}.particles must be a non-empty 1-D sequence of integer indices, got {particles!r}")
    if arr.min() < 0 or arr.max() >= n:
        bad = arr.min() if arr.min() < 0 else arr.max()
        raise ValueError(f"{name}.particles holds index {int(bad)}, outside 0..{n - 1}")
    if np.unique(arr).size != arr.size:
        raise ValueError(f"{name}.particles holds repeated indices")
    return arr.astype(int)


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
    x: object = None
    v: object = None
    weight: float = 1.0
    particles: object = None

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
        return _particles("StateKeyframe", self.particles, model.n_particles).tolist()

    def validate(self, model, n_steps):
        super().validate(model, n_steps)
        n_sel = len(self.selection(model))
        for part in ("x", "v"):
            val = getattr(self, part)
            if val is not None and val.shape != (n_sel, model.dim):
                raise ValueError(f"StateKeyframe.{part} has shape {val.shape}; expected "
                                 f"({n_sel}, {model.dim}) = (selected particles, dim)")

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
    target: object = None
    weight: float = 1.0
    velocity: object = None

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


def _convex_halfplanes(name, poly) -> np.ndarray:
    """(E, 3) rows (n_x, n_y, c) of the outward unit normals and offsets of a convex polygon."""
    P = _checks.array(name, poly)
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3:
        raise ValueError(f"{name} must be a (k, 2) array of k >= 3 vertices, got shape {P.shape}")
    E = np.roll(P, -1, axis=0) - P
    area2 = np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    if abs(area2) < 1e-12:
        raise ValueError(f"{name} is degenerate (zero area)")
    if area2 < 0:  # make it counter-clockwise
        P = P[::-1]
        E = np.roll(P, -1, axis=0) - P
    cross = E[:, 0] * np.roll(E[:, 1], -1) - E[:, 1] * np.roll(E[:, 0], -1)
    if np.any(cross < -1e-12):
        raise ValueError(f"{name} is not convex; give a non-convex region as a union (list) of "
                         "convex polygons, e.g. a cross as two rectangles")
    L = np.linalg.norm(E, axis=1)
    if np.any(L < 1e-12):
        raise ValueError(f"{name} has repeated vertices")
    normals = np.stack([E[:, 1], -E[:, 0]], axis=1) / L[:, None]
    offsets = np.sum(normals * P, axis=1)
    return np.column_stack([normals, offsets])


@dataclass(frozen=True)
class ShapeKeyframe(Keyframe):
    """Agents inside a 2-D region (a union of convex polygons) at ``step``.

    For one convex polygon with outward unit normals n_e and offsets c_e, the
    penalty of a point y is p(y) = Σ_e max(0, n_e·y − c_e)²: zero inside, the
    squared distance outside along an edge (and at right-angled corners), C¹.
    For a union of polygons the per-polygon penalties are combined like
    parallel resistors, P = Π_k p_k / (Σ_j Π_{k≠j} p_k + ε) with ε = 1e-12: zero
    as soon as y is inside any polygon, ≈ min_k p_k outside, and C¹.
    c_n = Σ_i P(y_i) sums over agents (the seed's "sum all distances of agents
    outside the shape").

    In 3-D the region lies in the plane through ``plane[0]`` spanned by the
    (orthonormalised) axes ``plane[1]`` and ``plane[2]``; y_i are the in-plane
    coordinates and the squared out-of-plane distance is added to P.

    Being inside does not mean *forming* the shape: a flock may crowd into one
    arm of a cross. With ``fill`` = f > 0 the agents' in-plane mean ȳ and
    covariance Σ_y are also drawn to those of the region (μ_R, Σ_R of the
    uniform distribution over it):

        c_n += f · m · (‖ȳ − μ_R‖² + ‖Σ_y − Σ_R‖²_F / tr Σ_R)      [m²]

    with m the number of agents; smooth, and zero for a flock spread like the
    region. μ_R and Σ_R are parameters too (computed on a 400×400 grid).

    Parameters
    ----------
    step : n.
    polygon : (k, 2) vertices of one convex polygon, or a list of such arrays.
    weight : w.
    plane : 3-D only: (origin, axis_1, axis_2), each (3,); default the z = 0 plane.
    particles : None (all) or 1-D integer indices of the agents to constrain.
    fill : f >= 0, weight of the moment-matching term that spreads the agents
        over the region (0, the default, is the seed's pure outside-distance term).
    """

    step: int
    polygon: object = None
    weight: float = 1.0
    plane: object = None
    particles: object = None
    fill: float = 0.0
    halfplanes: tuple = field(init=False, repr=False)
    polygons: tuple = field(init=False, repr=False)

    def __post_init__(self):
        super().__post_init__()
        if self.polygon is None:
            raise ValueError("ShapeKeyframe.polygon is required: a (k, 2) array or a list of them")
        polys = self.polygon
        first = np.asarray(polys[0], dtype=object) if len(polys) else None
        if first is not None and first.ndim == 1 and np.ndim(polys[0]) == 1:
            polys = [polys]  # a single polygon given as a list of vertices
        hp = tuple(_convex_halfplanes(f"ShapeKeyframe.polygon[{k}]", p) for k, p in enumerate(polys))
        object.__setattr__(self, "halfplanes", hp)
        object.__setattr__(self, "polygons", tuple(np.asarray(p, float) for p in polys))
        _checks.real("ShapeKeyframe.fill", self.fill, nonnegative=True)
        if self.plane is not None:
            o, a1, a2 = (_checks.array("ShapeKeyframe.plane", p, (3,)) for p in self.plane)
            e1 = a1 / np.linalg.norm(a1)
            a2 = a2 - e1 * (e1 @ a2)
            if np.linalg.norm(a2) < 1e-12:
                raise ValueError("ShapeKeyframe.plane axes are parallel; give two independent axes")
            object.__setattr__(self, "plane", (o, e1, a2 / np.linalg.norm(a2)))

    def validate(self, model, n_steps):
        super().validate(model, n_steps)
        if model.dim not in (2, 3):
            raise ValueError(f"ShapeKeyframe needs a 2-D or 3-D model, got dim = {model.dim}")
        if model.dim == 2 and self.plane is not None:
            raise ValueError("ShapeKeyframe.plane is for 3-D models only; leave it None in 2-D")
        _particles("ShapeKeyframe", self.particles, model.n_particles)

    def selection(self, model):
        return _particles("ShapeKeyframe", self.particles, model.n_particles).tolist()

    def _plane(self):
        if self.plane is None:
            return np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
        return self.plane

    def region_moments(self) -> tuple[np.ndarray, np.ndarray]:
        """(μ_R (2,), Σ_R (2, 2)): mean and covariance of the uniform distribution on the region."""
        allv = np.vstack(self.polygons)
        lo, hi = allv.min(0), allv.max(0)
        g = (np.arange(400) + 0.5) / 400
        Y = np.stack(np.meshgrid(lo[0] + g * (hi[0] - lo[0]), lo[1] + g * (hi[1] - lo[1])), -1).reshape(-1, 2)
        inside = np.zeros(len(Y), bool)
        for h in self.halfplanes:
            inside |= np.all(Y @ h[:, :2].T - h[:, 2] <= 0, axis=1)
        Y = Y[inside]
        return Y.mean(0), np.cov(Y.T, bias=True)

    def target_vector(self, model):
        parts = [h.ravel() for h in self.halfplanes]
        if model.dim == 3:
            parts += list(self._plane())
        if self.fill > 0:
            mu, cov = self.region_moments()
            parts += [mu, cov.ravel()]
        return np.concatenate(parts)

    def cost(self, X, V, target, masses, sel):
        Y = X[:, sel]
        n_sel = len(sel)
        mats, off = [], 0
        for h in self.halfplanes:
            mats.append(ca.reshape(target[off:off + h.size], 3, h.shape[0]).T)  # (E, 3)
            off += h.size
        if X.shape[0] == 3:
            o, e1, e2 = target[off:off + 3], target[off + 3:off + 6], target[off + 6:off + 9]
            R = Y - ca.repmat(o, 1, n_sel)
            Y2 = ca.vertcat(ca.mtimes(e1.T, R), ca.mtimes(e2.T, R))
            out_of_plane = ca.mtimes(ca.cross(e1, e2).T, R) ** 2
            off += 9
        else:
            Y2, out_of_plane = Y, 0
        p = []
        for H in mats:
            dist = ca.mtimes(H[:, :2], Y2) - ca.repmat(H[:, 2], 1, n_sel)  # (E, n_sel)
            p.append(ca.sum1(ca.fmax(0, dist) ** 2))
        if len(p) == 1:
            P = p[0]
        else:
            num = p[0]
            for pk in p[1:]:
                num = num * pk
            den = 0
            for j in range(len(p)):
                term = 1
                for k, pk in enumerate(p):
                    if k != j:
                        term = term * pk
                den = den + term
            P = num / (den + 1e-12)
        c = ca.sum2(P + out_of_plane)
        if self.fill > 0:
            mu, cov = target[off:off + 2], ca.reshape(target[off + 2:off + 6], 2, 2)
            mean = ca.sum2(Y2) / n_sel
            D = Y2 - ca.repmat(mean, 1, n_sel)
            cov_y = ca.mtimes(D, D.T) / n_sel
            c = c + self.fill * n_sel * (ca.sumsqr(mean - mu) + ca.sumsqr(cov_y - cov) / ca.trace(cov))
        return c
