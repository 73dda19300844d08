"""Drawing on a matplotlib axis: keyframe targets q*_n (2-D and 3-D) and obstacle surfaces.

Targets are drawn in red from the marks their keyframes give
(:meth:`ocp.Keyframe.target_marks`), by the mark's kind, never the keyframe's:
an "outline" (a shape keyframe's region, the boundary of the union of its
polygons, :func:`ocp.shapes.union_outline`; a cross is one outline, not two
overlapping rectangles) as a line over a light fill of its areas (2-D); a
"point" (a centre of mass) as a cross; "points" (a state keyframe's positions)
as circles. Each function returns ``[(keyframe index, artist)]`` so that an
animation can fade the keyframes that are not the next one.

Obstacles give their surface as grids (``ob.surface_around(lo, hi)`` of
:mod:`models.obstacles`); the drawing style lives here, not in the physics.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection

from ..shapes import union_outline
from .labels import keyframe_number

__all__ = ["FADED", "TARGET_COLOR", "TARGET_FILL", "draw_keyframe_states_2d", "draw_measures_2d", "draw_obstacles",
           "draw_targets_2d", "draw_targets_3d", "measures", "target_extent", "union_outline"]

#: Opacity of the keyframes that are not the active one.
FADED = 0.25
#: Colour of targets, and the (opaque, so overlaps do not darken) fill of shape regions.
TARGET_COLOR, TARGET_FILL = "tab:red", "#fbe3e1"
#: Colour of the particles and of the measures drawn with them (a centre of mass: "+").
STATE_COLOR = "k"


def _alpha(k: int, active: int | None) -> float:
    return FADED if active is not None and k != active else 1.0


def _marks(keyframes, dim: int):
    """[(keyframe index, mark)] of every keyframe's target marks in ``dim`` coordinates, in order."""
    return [(k, mark) for k, kf in enumerate(keyframes) for mark in kf.target_marks(dim)]


def draw_targets_2d(ax, keyframes, active=None, *, fill: bool = True, label: str | None = None) -> list:
    """Keyframe targets in red on a 2-D axis; with ``active`` (a keyframe index) the others are faint.

    fill : shade outlined areas (light, opaque, below everything else).
    label : legend label of the first target artist (None: none).
    """
    artists = []
    for k, mark in _marks(keyframes, 2):
        alpha = _alpha(k, active)
        if mark.kind == "outline":
            if fill:
                for poly in mark.areas:
                    artists += [(k, a) for a in ax.fill(poly[:, 0], poly[:, 1], color=TARGET_FILL, lw=0,
                                                        zorder=0, alpha=alpha)]
            lines = LineCollection(list(mark.segments), colors=TARGET_COLOR, linewidths=2, zorder=3, alpha=alpha)
            ax.add_collection(lines)
            artists.append((k, lines))
        elif mark.kind == "point":
            artists += [(k, a) for a in ax.plot(mark.points[:, 0], mark.points[:, 1], "x", color=TARGET_COLOR,
                                                ms=12, mew=3, zorder=4, alpha=alpha)]
        else:
            artists += [(k, a) for a in ax.plot(mark.points[:, 0], mark.points[:, 1], "o", mfc="none",
                                                color=TARGET_COLOR, ms=6, zorder=4, alpha=alpha)]
    if label and artists:
        artists[-1][1].set_label(label)
    return artists


def draw_targets_3d(ax, keyframes, active=None) -> list:
    """Keyframe targets in red on a 3-D axis; returns [(keyframe index, artist)] like :func:`draw_targets_2d`."""
    artists = []
    for k, mark in _marks(keyframes, 3):
        alpha = _alpha(k, active)
        if mark.kind == "points":
            artists.append((k, ax.scatter(*mark.points.T, color=TARGET_COLOR, s=8, alpha=alpha)))
        elif mark.kind == "point":
            artists.append((k, ax.scatter(*mark.points.T, color=TARGET_COLOR, marker="x", s=80, alpha=alpha)))
        else:
            for seg in mark.segments:
                artists += [(k, a) for a in ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], "-", color=TARGET_COLOR,
                                                    lw=2, alpha=alpha)]
    return artists


def measures(keyframes, dim: int) -> list:
    """The distinct :class:`ocp.keyframes.Measure` s of the keyframes' marks (a centre of mass …), in order."""
    return list(dict.fromkeys(mark.measure for _, mark in _marks(keyframes, dim) if mark.measure is not None))


def draw_measures_2d(ax, keyframes, x) -> None:
    """What the targets are compared with ("+", e.g. the particles' centre of mass) at positions x (n_particles, 2)."""
    for measure in measures(keyframes, 2):
        ax.plot(*measure.at(x), "+", color=STATE_COLOR, ms=12, mew=2, zorder=6)


def target_extent(keyframes, dim: int) -> list:
    """[(M, dim) points] the view must hold: every "point" target and, in 2-D, the outlined areas (target
    positions are left out: they lie among the particles that are steered to them)."""
    return [mark.points for _, mark in _marks(keyframes, dim)
            if mark.kind == "point" or (mark.kind == "outline" and dim == 2)]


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
    """(2,) where a keyframe's number is written: at its first mark, an outline's top (then right) corner or
    the first target position; None for a keyframe without target positions."""
    marks = kf.target_marks(2)
    if not marks:
        return None
    pts = marks[0].points
    if marks[0].kind == "outline":
        return pts[np.argmax(pts[:, 1] + 1e-6 * pts[:, 0])]
    return pts[0, :2]


def draw_obstacles(ax, obstacles, lo, hi) -> None:
    """Every obstacle's surface, grey and translucent, on a 3-D axis.

    lo, hi : (3,) corners of the drawn data's bounding box [m]. Unbounded
    obstacles (planes, the ground) are drawn as a patch centred on the box and
    reaching 0.6 of its largest side beyond the centre in each direction.
    """
    for ob in obstacles or ():
        X, Y, Z = ob.surface_around(lo, hi)
        ax.plot_surface(X, Y, Z, color="0.6", alpha=0.35, linewidth=0)
