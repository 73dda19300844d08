"""Drawing on a matplotlib axis: keyframe targets q*_n (2-D and 3-D) and obstacle surfaces.

Targets are drawn in red: a shape keyframe's polygons (in 3-D placed in its
plane, ``kf.frame``), a centre-of-mass target as a cross, a state keyframe's
positions as circles. Each function returns ``[(keyframe index, artist)]`` so
that an animation can fade the keyframes that are not the next one.

Obstacles give their surface as grids (``ob.surface(extent, center)`` of
:mod:`models.obstacles`); the drawing style lives here, not in the physics.
"""

from __future__ import annotations

import numpy as np

from ..keyframes import CenterOfMassKeyframe, StateKeyframe
from ..shapes import ShapeKeyframe

__all__ = ["FADED", "draw_keyframe_states_2d", "draw_obstacles", "draw_targets_2d", "draw_targets_3d"]

#: Opacity of the keyframes that are not the active one.
FADED = 0.25


def _alpha(k: int, active: int | None) -> float:
    return FADED if active is not None and k != active else 1.0


def draw_targets_2d(ax, keyframes, active=None) -> list:
    """Keyframe targets in red on a 2-D axis; with ``active`` (a keyframe index) the others are faint."""
    artists = []
    for k, kf in enumerate(keyframes):
        alpha = _alpha(k, active)
        if isinstance(kf, ShapeKeyframe):
            for poly in kf.polygons:
                closed = np.vstack([poly, poly[:1]])
                artists += [(k, a) for a in ax.plot(closed[:, 0], closed[:, 1], "-", color="tab:red",
                                                    lw=2, zorder=3, alpha=alpha)]
        elif isinstance(kf, CenterOfMassKeyframe):
            artists += [(k, a) for a in ax.plot(*kf.target[:2], "x", color="tab:red", ms=12, mew=3,
                                                zorder=4, alpha=alpha)]
        elif isinstance(kf, StateKeyframe) and kf.x is not None:
            artists += [(k, a) for a in ax.plot(kf.x[:, 0], kf.x[:, 1], "o", mfc="none", color="tab:red",
                                                ms=6, zorder=4, alpha=alpha)]
    return artists


def draw_targets_3d(ax, keyframes, active=None) -> list:
    """Keyframe targets in red on a 3-D axis; returns [(keyframe index, artist)] like :func:`draw_targets_2d`."""
    artists = []
    for k, kf in enumerate(keyframes):
        alpha = _alpha(k, active)
        if isinstance(kf, StateKeyframe) and kf.x is not None:
            artists.append((k, ax.scatter(kf.x[:, 0], kf.x[:, 1], kf.x[:, 2], color="tab:red", s=8,
                                          alpha=alpha)))
        elif isinstance(kf, CenterOfMassKeyframe):
            artists.append((k, ax.scatter(*kf.target, color="tab:red", marker="x", s=80, alpha=alpha)))
        elif isinstance(kf, ShapeKeyframe):
            origin, e1, e2 = kf.frame
            for poly in kf.polygons:
                closed = np.vstack([poly, poly[:1]])
                pts = origin[None, :] + closed[:, :1] * e1[None, :] + closed[:, 1:2] * e2[None, :]
                artists += [(k, a) for a in ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-", color="tab:red",
                                                    lw=2, alpha=alpha)]
    return artists


def draw_keyframe_states_2d(ax, keyframes, x) -> None:
    """The targets, and the particles x[kf.step] (n_particles, 2) [m] at each keyframe step in black."""
    draw_targets_2d(ax, keyframes)
    for kf in keyframes:
        ax.plot(x[kf.step][:, 0], x[kf.step][:, 1], ".", color="k", ms=4, zorder=5)


def draw_obstacles(ax, obstacles, lo, hi) -> None:
    """Every obstacle's surface, grey and translucent, on a 3-D axis.

    lo, hi : (3,) corners of the drawn data's bounding box [m]. Unbounded
    obstacles (planes, the ground) are drawn as a patch centred on the box and
    reaching 0.6 of its largest side beyond the centre in each direction.
    """
    lo, hi = np.asarray(lo), np.asarray(hi)
    center = 0.5 * (lo + hi)
    extent = 0.6 * float(np.max(hi - lo)) + 1e-9
    for ob in obstacles or ():
        X, Y, Z = ob.surface(extent=extent, center=center)
        ax.plot_surface(X, Y, Z, color="0.6", alpha=0.35, linewidth=0)
