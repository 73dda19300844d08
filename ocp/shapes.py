"""Shape keyframes: agents inside a 2-D region, the seed's "form a square, then a cross".

A region is a union of convex polygons, each stored as half-planes n_e·y <= c_e.
The penalty of a point is zero inside and a smooth squared distance outside,
measured from a small margin inside the edges; a union combines its polygons'
penalties so that being inside any one of them is enough, and a fill term spreads
the agents over the region (see :class:`ShapeKeyframe`). In 3-D the region lies in a plane, its
``frame``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from . import _checks
from .keyframes import Keyframe, TargetMark, particle_selection

__all__ = ["ShapeKeyframe", "union_outline"]

#: Below this (in m or m²) a polygon's area, an edge or a turn counts as degenerate.
GEOMETRY_TOL = 1e-12
#: ε of the union penalty P = Π p_k / (Σ_j Π_{k≠j} p_k + ε) [m²…]: keeps it finite where all p_k = 0.
UNION_EPS = 1e-12
#: Cells per side of the grid on which the region's mean and covariance are computed.
REGION_GRID = 400
#: Default ``fill`` f: the weight of the moment-matching term (benchmarks/flock_shapes.py).
DEFAULT_FILL = 1.0
#: Default ``margin`` δ [m], how far inside the edges the penalty starts ...
DEFAULT_MARGIN = 0.05
#: ... but at most this share of the smallest polygon's inradius (so small shapes keep most of their area).
MARGIN_SHARE = 0.25


def _unit_axis(name: str, axis: np.ndarray) -> np.ndarray:
    """``axis`` (3,) scaled to length 1 (scaled first by its largest entry, so 1e-200 does not underflow)."""
    scale = float(np.max(np.abs(axis)))
    if scale == 0.0:
        raise ValueError(f"{name} is the zero vector; a plane axis must be a nonzero direction")
    axis = axis / scale
    return axis / np.linalg.norm(axis)


def _convex_halfplanes(name, poly) -> np.ndarray:
    """(E, 3) rows (n_x, n_y, c) of the outward unit normals and offsets of a convex polygon."""
    P = _checks.array(name, poly)
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3:
        raise ValueError(f"{name} must be a (k, 2) array of k >= 3 vertices, got shape {P.shape}")
    E = np.roll(P, -1, axis=0) - P
    area2 = np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    if abs(area2) < GEOMETRY_TOL:
        raise ValueError(f"{name} is degenerate (zero area)")
    if area2 < 0:  # make it counter-clockwise
        P = P[::-1]
        E = np.roll(P, -1, axis=0) - P
    cross = E[:, 0] * np.roll(E[:, 1], -1) - E[:, 1] * np.roll(E[:, 0], -1)
    if np.any(cross < -GEOMETRY_TOL):
        raise ValueError(f"{name} is not convex; give a non-convex region as a union (list) of "
                         "convex polygons, e.g. a cross as two rectangles")
    L = np.linalg.norm(E, axis=1)
    if np.any(L < GEOMETRY_TOL):
        raise ValueError(f"{name} has repeated vertices")
    normals = np.stack([E[:, 1], -E[:, 0]], axis=1) / L[:, None]
    offsets = np.sum(normals * P, axis=1)
    return np.column_stack([normals, offsets])


@dataclass(frozen=True)
class ShapeKeyframe(Keyframe):
    """Agents inside a 2-D region (a union of convex polygons) at ``step``.

    For one convex polygon with outward unit normals n_e and offsets c_e, the
    penalty of a point y is p(y) = Σ_e max(0, n_e·y − c_e + δ)²: zero inside the
    polygon shrunk by the margin δ, the squared distance to that shrunk polygon
    outside it (along an edge, and at right-angled corners), C¹. Across the true
    edge its slope is 2δ, not 0, so an agent pressed outwards by its neighbours is
    still pulled in where it matters (δ = 0 is the seed's pure outside distance).
    For a union of polygons the per-polygon penalties are combined like
    parallel resistors, P = Π_k p_k / (Σ_j Π_{k≠j} p_k + ε) with ε = ``UNION_EPS``: zero
    as soon as y is inside any (shrunk) polygon, ≈ min_k p_k outside, and C¹.
    c_n = Σ_i P(y_i) sums over agents (the seed's "sum all distances of agents
    outside the shape"). Each polygon is shrunk on its own, so the pieces of a
    union must overlap by more than 2δ where they meet (a T's stem through its bar,
    not merely touching it), or the margin opens a seam between them.

    In 3-D the region lies in the plane through ``plane[0]`` spanned by the
    (orthonormalised) axes ``plane[1]`` and ``plane[2]``; y_i are the in-plane
    coordinates and the squared out-of-plane distance is added to P.

    Being inside does not mean *forming* the shape: a flock may crowd into one
    corner of a square and leave the rest empty, the agents that do not fit parked
    outside the nearest edge. With ``fill`` = f > 0 the agents' in-plane mean ȳ and
    covariance Σ_y are also drawn to those of the region (μ_R, Σ_R of the
    uniform distribution over it):

        c_n += f · m · (‖ȳ − μ_R‖² + ‖Σ_y − Σ_R‖²_F / tr Σ_R)      [m²]

    with m the number of agents; smooth, and zero for a flock spread like the
    region. μ_R and Σ_R are parameters too (computed on a ``REGION_GRID``² grid).

    The defaults (f = ``DEFAULT_FILL``, δ = ``DEFAULT_MARGIN`` capped at
    ``MARGIN_SHARE`` of the smallest polygon's inradius) are the measured best of
    benchmarks/flock_shapes.py: a 100-agent flock forms a square, a cross, a T and a
    ring within 250 L-BFGS iterations from every start tried (README, "Keyframes").

    Parameters
    ----------
    step : n.
    polygon : (k, 2) vertices of one convex polygon, or a list of such arrays [m].
    weight : w.
    plane : 3-D only: (origin, axis_1, axis_2), each (3,); default the z = 0 plane.
    particles : None (all) or 1-D integer indices of the agents to constrain.
    fill : f >= 0, weight of the moment-matching term that spreads the agents
        over the region (0 is the seed's pure outside-distance term).
    margin : δ >= 0 [m], how far inside every edge the penalty starts; below the
        smallest polygon's inradius. None (default): the automatic margin above.
    """

    step: int
    polygon: ArrayLike | None = None
    weight: float = 1.0
    plane: tuple | None = None
    particles: ArrayLike | None = None
    fill: float = DEFAULT_FILL
    margin: float | None = None
    halfplanes: tuple = field(init=False, repr=False)
    polygons: tuple = field(init=False, repr=False)
    inset: float = field(init=False, repr=False)

    def __post_init__(self):
        super().__post_init__()
        if self.polygon is None:
            raise ValueError("ShapeKeyframe.polygon is required: a (k, 2) array or a list of them")
        polys = _as_polygon_list(self.polygon)
        hp = tuple(_convex_halfplanes(f"ShapeKeyframe.polygon[{k}]", p) for k, p in enumerate(polys))
        object.__setattr__(self, "halfplanes", hp)
        object.__setattr__(self, "polygons", tuple(np.asarray(p, float) for p in polys))
        _checks.real("ShapeKeyframe.fill", self.fill, nonnegative=True)
        object.__setattr__(self, "inset", _resolve_margin(self.margin, hp))
        if self.plane is not None:
            if isinstance(self.plane, (str, bytes)) or len(self.plane) != 3:
                raise ValueError("ShapeKeyframe.plane must be (origin, axis_1, axis_2), each (3,)")
            o, a1, a2 = (_checks.array(f"ShapeKeyframe.plane[{k}]", p, (3,)) for k, p in enumerate(self.plane))
            a1, a2 = (_unit_axis(f"ShapeKeyframe.plane[{k}]", a) for k, a in ((1, a1), (2, a2)))
            e1 = a1
            a2 = a2 - e1 * (e1 @ a2)
            if np.linalg.norm(a2) < GEOMETRY_TOL:
                raise ValueError("ShapeKeyframe.plane axes are parallel; give two independent axes")
            object.__setattr__(self, "plane", (o, e1, a2 / np.linalg.norm(a2)))

    def validate(self, model, n_steps):
        super().validate(model, n_steps)
        if model.dim not in (2, 3):
            raise ValueError(f"ShapeKeyframe needs a 2-D or 3-D model, got dim = {model.dim}")
        if model.dim == 2 and self.plane is not None:
            raise ValueError("ShapeKeyframe.plane is for 3-D models only; leave it None in 2-D")
        particle_selection("ShapeKeyframe", self.particles, model.n_particles)

    def selection(self, model):
        return particle_selection("ShapeKeyframe", self.particles, model.n_particles).tolist()

    @property
    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(origin, e_1, e_2), each (3,) [m]: the region's plane in 3-D (z = 0 unless ``plane`` is given)."""
        if self.plane is None:
            return np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
        return self.plane

    def region_moments(self, inset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(μ_R (2,), Σ_R (2, 2)): mean and covariance of the uniform distribution on the region
        (on the union of its polygons each shrunk by ``inset`` [m])."""
        allv = np.vstack(self.polygons)
        lo, hi = allv.min(0), allv.max(0)
        g = (np.arange(REGION_GRID) + 0.5) / REGION_GRID
        Y = np.stack(np.meshgrid(lo[0] + g * (hi[0] - lo[0]), lo[1] + g * (hi[1] - lo[1])), -1).reshape(-1, 2)
        inside = np.zeros(len(Y), bool)
        for h in self.halfplanes:
            inside |= np.all(Y @ h[:, :2].T - h[:, 2] + inset <= 0, axis=1)
        Y = Y[inside]
        return Y.mean(0), np.cov(Y.T, bias=True)

    def distance(self, x: ArrayLike) -> np.ndarray:
        """(m,) Euclidean distance [m] of the points ``x`` (m, 2) or (m, 3) to the region, 0 inside.

        The distance to the union of the polygons as given (not shrunk by a margin);
        in 3-D the in-plane distance and the distance to the plane combine as √(d² + h²).
        """
        x = np.atleast_2d(np.asarray(x, float))
        if x.shape[1] == 3:
            o, e1, e2 = self.frame
            r = x - o
            y, h = np.stack([r @ e1, r @ e2], axis=1), r @ np.cross(e1, e2)
        elif x.shape[1] == 2:
            y, h = x, np.zeros(len(x))
        else:
            raise ValueError(f"ShapeKeyframe.distance needs points (m, 2) or (m, 3), got shape {x.shape}")
        d = np.min([_polygon_distance(P, y) for P in self.polygons], axis=0)
        return np.sqrt(d**2 + h**2)

    def curvatures(self, masses, model):
        a = np.zeros(len(masses))
        a[self.selection(model)] = 1.0
        return a, np.zeros(len(masses))

    @property
    def error_unit(self):
        return "m"

    def target_marks(self, dim):
        """The region's outline (the boundary of the union, :func:`union_outline`) over its polygons, placed in
        its plane (``frame``) in 3-D."""
        segments = np.asarray(union_outline(self.polygons))  # (M, 2, 2) in the region's plane
        areas = self.polygons
        if dim == 3:
            origin, e1, e2 = self.frame
            segments = origin + segments[..., :1] * e1 + segments[..., 1:2] * e2
            areas = tuple(origin + p[:, :1] * e1 + p[:, 1:2] * e2 for p in areas)
        return (TargetMark("outline", np.vstack(areas), "target region", segments=segments, areas=areas),)

    def pack_key(self, model):
        # the half-planes, frame and moments are parameters; the polygons' edge counts, the
        # selection and the fill weight (a constant in the cost) are structure
        return ("shape", tuple(h.shape for h in self.halfplanes), float(self.fill), tuple(self.selection(model)))

    def target_vector(self, model):
        """[half-planes (n_e, c_e) of every polygon, δ, (3-D: origin, e_1, e_2), (fill: μ_R, Σ_R)]."""
        parts = [h.ravel() for h in self.halfplanes] + [[self.inset]]
        if model.dim == 3:
            parts += list(self.frame)
        if self.fill > 0:
            mu, cov = self.region_moments()
            parts += [mu, cov.ravel()]
        return np.concatenate(parts)

    def cost(self, X, V, target, masses, sel):
        return self._cost(X, target, sel, exact=False)

    def error_cost(self, X, V, target, masses, sel):
        """Σ_i P(y_i) with δ = 0 and no fill term: the squared distances outside the region as drawn."""
        return self._cost(X, target, sel, exact=True)

    def _cost(self, X, target, sel, exact: bool):
        """c_n (MX scalar); ``exact``: the outside distance to the region itself (δ = 0, no fill)."""
        Y = X[:, sel]
        n_sel = len(sel)
        mats, off = [], 0
        for h in self.halfplanes:
            mats.append(ca.reshape(target[off:off + h.size], 3, h.shape[0]).T)  # (E, 3)
            off += h.size
        delta = 0 if exact else target[off]
        off += 1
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
            dist = ca.mtimes(H[:, :2], Y2) - ca.repmat(H[:, 2] - delta, 1, n_sel)  # (E, n_sel): n_e·y − c_e + δ
            p.append(ca.sum1(ca.fmax(0, dist) ** 2))
        c = ca.sum2(_union_penalty(p) + out_of_plane)
        if self.fill > 0 and not exact:
            mu, cov = target[off:off + 2], ca.reshape(target[off + 2:off + 6], 2, 2)
            mean = ca.sum2(Y2) / n_sel
            D = Y2 - ca.repmat(mean, 1, n_sel)
            cov_y = ca.mtimes(D, D.T) / n_sel
            c = c + self.fill * n_sel * (ca.sumsqr(mean - mu) + ca.sumsqr(cov_y - cov) / ca.trace(cov))
        return c


def _strictly_inside(points: np.ndarray, poly: np.ndarray, tol: float) -> np.ndarray:
    """(M,) True where points (M, 2) lie inside the convex polygon poly (V, 2) by more than tol [m]."""
    a, b = poly, np.roll(poly, -1, axis=0)
    edge = b - a
    length = np.maximum(np.linalg.norm(edge, axis=1), 1e-300)
    rel = points[:, None, :] - a[None, :, :]
    side = (edge[None, :, 0] * rel[:, :, 1] - edge[None, :, 1] * rel[:, :, 0]) / length[None, :]
    return np.all(side > tol, axis=1) | np.all(side < -tol, axis=1)


def union_outline(polygons) -> list[np.ndarray]:
    """The boundary of the union of convex polygons, as (2, 2) segments [[x0, y0], [x1, y1]].

    Every polygon edge is cut where it crosses another polygon's edges; a piece
    is kept unless its midpoint lies strictly inside another polygon. A single
    polygon gives its own edges.
    """
    polys = [np.asarray(p, float) for p in polygons]
    scale = max(float(np.ptp(np.vstack(polys), axis=0).max()), 1e-12)
    tol = 1e-9 * scale
    segments = []
    for i, poly in enumerate(polys):
        others = [q for j, q in enumerate(polys) if j != i]
        for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            cuts = [0.0, 1.0]
            d = b - a
            for q in others:
                for c, e in zip(q, np.roll(q, -1, axis=0), strict=True):
                    f = e - c
                    den = d[0] * f[1] - d[1] * f[0]
                    if abs(den) < 1e-15 * scale * scale:
                        continue  # parallel edges never cut
                    w = c - a
                    t = (w[0] * f[1] - w[1] * f[0]) / den
                    s = (w[0] * d[1] - w[1] * d[0]) / den
                    if 0.0 < t < 1.0 and -1e-12 <= s <= 1.0 + 1e-12:
                        cuts.append(t)
            cuts = np.unique(cuts)
            pieces = np.stack([a + cuts[:-1, None] * d, a + cuts[1:, None] * d], axis=1)  # (n, 2, 2)
            mids = pieces.mean(axis=1)
            keep = np.ones(len(pieces), bool)
            for q in others:
                keep &= ~_strictly_inside(mids, q, tol)
            segments += list(pieces[keep])
    return segments


def _resolve_margin(margin, halfplanes) -> float:
    """δ [m]: ``margin`` checked against every polygon's inradius, or the automatic one if None."""
    smallest = min(_inradius(h) for h in halfplanes)
    if margin is None:
        return min(DEFAULT_MARGIN, MARGIN_SHARE * smallest)
    margin = _checks.real("ShapeKeyframe.margin", margin, nonnegative=True)
    if margin >= smallest:
        raise ValueError(f"ShapeKeyframe.margin = {margin:g} m leaves nothing of the smallest polygon "
                         f"(its inradius is {smallest:.4g} m); give a margin below {smallest:.4g} m, "
                         "or None for the automatic one")
    return float(margin)


def _inradius(h: np.ndarray) -> float:
    """Radius [m] of the largest disc inside the convex polygon {y : n_e·y <= c_e} (rows of h (E, 3))."""
    from scipy.optimize import linprog

    # max r  s.t.  n_e·y + r <= c_e  (the normals are unit vectors)
    res = linprog([0.0, 0.0, -1.0], A_ub=np.column_stack([h[:, :2], np.ones(len(h))]), b_ub=h[:, 2],
                  bounds=[(None, None), (None, None), (0, None)], method="highs")
    return float(res.x[2]) if res.status == 0 else 0.0


def _polygon_distance(P: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(m,) distance of the points y (m, 2) to the convex polygon of vertices P (k, 2), 0 inside."""
    A, B = P, np.roll(P, -1, axis=0)                                     # edges A_e -> B_e
    AB = B - A
    t = np.clip(np.einsum("mke,ke->mk", y[:, None, :] - A[None], AB) / np.sum(AB**2, axis=1), 0.0, 1.0)
    nearest = A[None] + t[..., None] * AB[None]                           # (m, k, 2)
    d = np.min(np.linalg.norm(y[:, None, :] - nearest, axis=2), axis=1)
    cross = AB[None, :, 0] * (y[:, None, 1] - A[None, :, 1]) - AB[None, :, 1] * (y[:, None, 0] - A[None, :, 0])
    inside = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
    return np.where(inside, 0.0, d)


def _as_polygon_list(polygon) -> list:
    """A list of polygons from one polygon ((k, 2) vertices) or a list of them."""
    first = polygon[0] if len(polygon) else None
    if first is not None and np.ndim(first) == 1:
        return [polygon]  # a single polygon given as a list of vertices
    return list(polygon)


def _union_penalty(p: list):
    """P = Π_k p_k / (Σ_j Π_{k≠j} p_k + ε) of per-polygon penalties p_k (each MX (1, n)); p_0 if alone."""
    if len(p) == 1:
        return p[0]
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
    return num / (den + UNION_EPS)
