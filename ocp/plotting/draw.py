"""Drawing on a matplotlib axis: keyframe targets q*_n (2-D and 3-D) and obstacle surfaces.

Targets are drawn in red: a shape keyframe's region as the outline of the union
of its polygons (:func:`union_outline`; a cross is one outline, not two
overlapping rectangles) over a light fill, in 3-D placed in its plane
(``kf.frame``); a centre-of-mass target as a cross; a state keyframe's positions
as circles. Each function returns ``[(keyframe index, artist)]`` so
that an animation can fade the keyframes that are not the next one.

Obstacles give their surface as grids (``ob.surface_around(lo, hi)`` of
:mod:`models.obstacles`); the drawing style lives here, not in the physics.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection

from ..keyframes import CenterOfMassKeyframe, StateKeyframe
from ..shapes import ShapeKeyframe
from .labels import keyframe_number

__all__ = ["FADED", "TARGET_COLOR", "TARGET_FILL", "draw_keyframe_states_2d", "draw_obstacles", "draw_targets_2d",
           "draw_targets_3d", "union_outline"]

#: Opacity of the keyframes that are not the active one.
FADED = 0.25
#: Colour of targets, and the (opaque, so overlaps do not darken) fill of shape regions.
TARGET_COLOR, TARGET_FILL = "tab:red", "#fbe3e1"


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


def _alpha(k: int, active: int | None) -> float:
    return FADED if active is not None and k != active else 1.0


def draw_targets_2d(ax, keyframes, active=None, *, fill: bool = True, label: str | None = None) -> list:
    """Keyframe targets in red on a 2-D axis; with ``active`` (a keyframe index) the others are faint.

    fill : shade shape regions (light, opaque, below everything else).
    label : legend label of the first target artist (None: none).
    """
    artists = []
    for k, kf in enumerate(keyframes):
        alpha = _alpha(k, active)
        if isinstance(kf, ShapeKeyframe):
            if fill:
                for poly in kf.polygons:
                    artists += [(k, a) for a in ax.fill(poly[:, 0], poly[:, 1], color=TARGET_FILL, lw=0,
                                                        zorder=0, alpha=alpha)]
            lines = LineCollection(union_outline(kf.polygons), colors=TARGET_COLOR, linewidths=2, zorder=3,
                                   alpha=alpha)
            ax.add_collection(lines)
            artists.append((k, lines))
        elif isinstance(kf, CenterOfMassKeyframe):
            artists += [(k, a) for a in ax.plot(*kf.target[:2], "x", color=TARGET_COLOR, ms=12, mew=3,
                                                zorder=4, alpha=alpha)]
        elif isinstance(kf, StateKeyframe) and kf.x is not None:
            artists += [(k, a) for a in ax.plot(kf.x[:, 0], kf.x[:, 1], "o", mfc="none", color=TARGET_COLOR,
                                                ms=6, zorder=4, alpha=alpha)]
    if label and artists:
        artists[-1][1].set_label(label)
    return artists


def draw_targets_3d(ax, keyframes, active=None) -> list:
    """Keyframe targets in red on a 3-D axis; returns [(keyframe index, artist)] like :func:`draw_targets_2d`."""
    artists = []
    for k, kf in enumerate(keyframes):
        alpha = _alpha(k, active)
        if isinstance(kf, StateKeyframe) and kf.x is not None:
            artists.append((k, ax.scatter(kf.x[:, 0], kf.x[:, 1], kf.x[:, 2], color=TARGET_COLOR, s=8,
                                          alpha=alpha)))
        elif isinstance(kf, CenterOfMassKeyframe):
            artists.append((k, ax.scatter(*kf.target, color=TARGET_COLOR, marker="x", s=80, alpha=alpha)))
        elif isinstance(kf, ShapeKeyframe):
            origin, e1, e2 = kf.frame
            for seg in union_outline(kf.polygons):
                pts = origin[None, :] + seg[:, :1] * e1[None, :] + seg[:, 1:2] * e2[None, :]
                artists += [(k, a) for a in ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-", color=TARGET_COLOR,
                                                    lw=2, alpha=alpha)]
    return artists


def draw_keyframe_states_2d(ax, keyframes, x) -> None:
    """The targets, numbered #1, #2, …, and the particles x[kf.step] (n_particles, 2) [m] at each keyframe step."""
    draw_targets_2d(ax, keyframes)
    for k, kf in enumerate(keyframes):
        ax.plot(x[kf.step][:, 0], x[kf.step][:, 1], ".", color="k", ms=4, zorder=5)
        anchor = target_anchor_2d(kf)
        if anchor is not None:
            ax.annotate(keyframe_number(k), anchor, xytext=(6, 6), textcoords="offset points", color=TARGET_COLOR,
                        fontsize=9, fontweight="bold", zorder=6)


def target_anchor_2d(kf):
    """(2,) where a keyframe's number is written: a centre-of-mass target, a region's top-right corner, or
    the first target position; None for a keyframe without target positions."""
    if isinstance(kf, ShapeKeyframe):
        pts = np.vstack(kf.polygons)
        return pts[np.argmax(pts[:, 1] + 1e-6 * pts[:, 0])]
    if isinstance(kf, CenterOfMassKeyframe):
        return np.asarray(kf.target, float)[:2]
    if isinstance(kf, StateKeyframe) and kf.x is not None:
        return np.asarray(kf.x, float)[0, :2]
    return None


def draw_obstacles(ax, obstacles, lo, hi) -> None:
    """Every obstacle's surface, grey and translucent, on a 3-D axis.

    lo, hi : (3,) corners of the drawn data's bounding box [m]. Unbounded
    obstacles (planes, the ground) are drawn as a patch centred on the box and
    reaching 0.6 of its largest side beyond the centre in each direction.
    """
    for ob in obstacles or ():
        X, Y, Z = ob.surface_around(lo, hi)
        ax.plot_surface(X, Y, Z, color="0.6", alpha=0.35, linewidth=0)
