"""The links of a line-linked model (a chain, a rope, hair) drawn as line segments on an axis.

``edges`` (n_edges, 2) are the particle pairs a model declares (:mod:`models.protocol`);
every picture that draws the particles at a step draws their links at that step too,
in the particles' colour, so that a chain reads as a line and not as loose points.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection
from mpl_toolkits.mplot3d.art3d import Line3DCollection

__all__ = ["draw_links", "has_links", "with_links"]

#: Line width of the links [pt].
LINK_WIDTH = 1.2


def has_links(edges) -> bool:
    """True when ``edges`` holds at least one link."""
    return edges is not None and len(edges) > 0


def _segments(x: np.ndarray, edges) -> np.ndarray:
    """(n_edges, 2, dim) end points of the links of positions x (n_particles, dim) [m]."""
    return np.asarray(x, float)[np.asarray(edges, dtype=np.int64)]


def draw_links(ax, x, edges, *, color="k", alpha: float = 1.0, lw: float = LINK_WIDTH, zorder: float = 4):
    """Draw the links ``edges`` (n_edges, 2) of the particles at x (n_particles, dim) [m] on ``ax``
    (2-D or 3-D by dim); returns the collection (its ``set_segments`` moves it)."""
    seg = _segments(x, edges)
    if seg.shape[-1] == 3:
        lines = Line3DCollection(seg, colors=color, alpha=alpha, linewidths=lw)
        ax.add_collection3d(lines)
    else:
        lines = LineCollection(seg, colors=color, alpha=alpha, linewidths=lw, zorder=zorder)
        ax.add_collection(lines)
    return lines


def with_links(ax, x, edges, move, *, color="tab:blue"):
    """The per-frame update ``move(n)`` of an animation of x (n_steps+1, n_particles, dim), also
    moving the links ``edges`` to step n (``move`` itself unchanged without links)."""
    if not has_links(edges):
        return move
    lines = draw_links(ax, x[0], edges, color=color)

    def moved(n):
        move(n)
        lines.set_segments(_segments(x[n], edges))

    return moved
