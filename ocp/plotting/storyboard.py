"""The storyboard: one panel for the start and one per keyframe step, side by side.

Each panel shows the step n and time t = n·dt [s], the keyframe's target q*_n
(red; a shape region filled and outlined as one union), the particles x_n at
that step (black; a cloth as its surface), the paths walked since the previous
panel (thin blue), the uncontrolled motion at the same step (grey, faded) and
the keyframe's RMS error in its own unit (m or m/s) against the uncontrolled
one. One legend explains the marks for every panel. Keyframes are numbered
from 1 (:mod:`.labels`).
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

from ..keyframes import MARK_KINDS
from ..solution import SolvedMotion
from .draw import (
    STATE_COLOR,
    TARGET_COLOR,
    TARGET_FILL,
    draw_measures_2d,
    draw_obstacles,
    draw_targets_2d,
    draw_targets_3d,
    measures,
    target_extent,
)
from .figures import save_figure
from .labels import keyframe_number, keyframe_unit, keyframes_by_step
from .links import draw_links, has_links

__all__ = ["plot_storyboard", "storyboard_steps"]

#: Panels per row.
COLUMNS = 4
#: At most this many particle paths are drawn per panel.
MAX_PATHS = 200
PATH_COLOR, START_COLOR, REFERENCE_COLOR = "tab:blue", "tab:green", "0.6"


def storyboard_steps(keyframes) -> list[tuple[int, list[int]]]:
    """[(step n, [indices k of the keyframes at n])], the start (step 0) first, in order of step."""
    panels = dict(keyframes_by_step(keyframes))
    panels.setdefault(0, [])
    return sorted(panels.items())


def plot_storyboard(problem, result, path=None, *, reference=None, faces=None, obstacles=(), title=None,
                    edges=None):
    """The storyboard of a solve or simulation (see the module docstring).

    problem : the :class:`ocp.KeyframeProblem` (keyframes, dt, the uncontrolled motion).
    result : Solution, Result or Trajectory of its n_steps.
    reference : the uncontrolled Trajectory; default ``problem.simulate()`` when the result
        has non-zero controls, none otherwise (the result then is the uncontrolled motion).
    faces : (n_faces, 3) triangles of a cloth; obstacles : 3-D obstacles, drawn grey.
    edges : (n_edges, 2) links of a line-linked model (a chain), drawn as lines at each panel's step.
    Given ``path`` the picture is written (atomically). Returns the figure.
    """
    traj = result.trajectory()
    controlled = isinstance(result, SolvedMotion) and bool(np.any(result.u != 0))
    if reference is None and controlled:
        reference = problem.simulate()
    ref = None if reference is None else reference.trajectory()
    kfs = tuple(problem.keyframes)
    errors = problem.keyframe_errors(trajectory=traj)
    ref_errors = None if ref is None else problem.keyframe_errors(trajectory=ref)
    panels = storyboard_steps(kfs)
    dim = traj.x.shape[2]
    ncols = min(len(panels), COLUMNS)
    nrows = math.ceil(len(panels) / ncols)
    box = _bounds(traj.x, None if ref is None else ref.x, kfs)
    if dim == 2:  # panels shaped like the data [in]: the axes, plus room for tick labels and titles
        aspect = float(np.clip((box[1][0] - box[0][0]) / (box[1][1] - box[0][1]), 0.5, 2.0))
        if aspect >= 1:
            width, height = 3.3 * aspect ** 0.5, 3.3 / aspect ** 0.5
        else:
            width, height = 3.3 * aspect + 0.7, 3.3
        width, height = width + 0.5, height + 0.9
    else:
        width, height = 3.8, 4.3
    legend_h = 0.45
    fig = Figure(figsize=(width * ncols, height * nrows + legend_h))
    mesh = faces is not None and len(faces) > 0
    previous = 0
    for i, (n, ks) in enumerate(panels):
        ax = fig.add_subplot(nrows, ncols, i + 1, projection="3d" if dim == 3 else None)
        panel_kfs = [kfs[k] for k in ks]
        if dim == 2:
            _panel_2d(ax, traj.x, None if ref is None else ref.x, panel_kfs, n, previous, box)
        else:
            _panel_3d(ax, traj.x, None if ref is None else ref.x, panel_kfs, n, previous, box,
                      faces if mesh else None, obstacles)
        if has_links(edges) and not mesh:
            if ref is not None:
                draw_links(ax, ref.x[n], edges, color=REFERENCE_COLOR, alpha=0.6, zorder=1)
            draw_links(ax, traj.x[n], edges, color=START_COLOR if n == 0 else STATE_COLOR)
        name = ", ".join(keyframe_number(k) for k in ks) if ks else "start"
        lines = [f"{name}   step {n}, t = {n * problem.dt:.3g} s"]
        for k in ks:
            unit = keyframe_unit(kfs[k])
            lines.append(f"{keyframe_number(k)} error {errors[k]:.3g} {unit}"
                         + ("" if ref_errors is None else f" (uncontrolled {ref_errors[k]:.3g} {unit})"))
        if not ks:
            lines.append("initial state x_0")
        ax.set_title("\n".join(lines), fontsize=9)
        previous = n
    fig.legend(handles=_legend(ref is not None, mesh, kfs, dim), loc="lower center", ncol=7, fontsize=9,
               frameon=False)
    if title:
        fig.suptitle(title)
    total = height * nrows + legend_h
    if dim == 2:
        fig.tight_layout(rect=(0, legend_h / total, 1, 1))
    else:  # tight_layout cuts the titles of 3-D axes
        fig.subplots_adjust(left=0.02, right=0.98, bottom=legend_h / total, top=1 - 0.2 / total, wspace=0.1,
                            hspace=0.25)
    if path is not None:
        save_figure(fig, path)
    return fig


def _bounds(x, ref, keyframes):
    """(lo, hi) corners [m] of everything drawn: both motions and the targets, padded by 5 %."""
    pts = [x.reshape(-1, x.shape[2])]
    if ref is not None:
        pts.append(ref.reshape(-1, x.shape[2]))
    pts = np.vstack(pts + target_extent(keyframes, x.shape[2]))
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.05 * float((hi - lo).max()) + 1e-9
    return lo - pad, hi + pad


def _paths(x, n, previous):
    """Indices of the particles whose path is drawn, and the steps previous..n."""
    idx = np.arange(x.shape[1])
    if idx.size > MAX_PATHS:
        idx = np.linspace(0, x.shape[1] - 1, MAX_PATHS).round().astype(int)
    return idx, slice(previous, n + 1)


def _panel_2d(ax, x, ref, kfs, n, previous, box) -> None:
    lo, hi = box
    draw_targets_2d(ax, kfs)
    if ref is not None:
        ax.plot(ref[n, :, 0], ref[n, :, 1], ".", color=REFERENCE_COLOR, ms=3, alpha=0.6, zorder=1)
    if n == 0:
        ax.plot(x[0, :, 0], x[0, :, 1], "o", color=START_COLOR, ms=3, zorder=5)
    else:
        idx, steps = _paths(x, n, previous)
        seg = x[steps][:, idx]
        ax.plot(seg[:, :, 0], seg[:, :, 1], "-", color=PATH_COLOR, lw=0.5, alpha=0.35, zorder=2)
        ax.plot(x[n, :, 0], x[n, :, 1], ".", color=STATE_COLOR, ms=4, zorder=5)
    draw_measures_2d(ax, kfs, x[n])
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)


def _panel_3d(ax, x, ref, kfs, n, previous, box, faces, obstacles) -> None:
    lo, hi = box
    draw_obstacles(ax, obstacles, lo, hi)
    draw_targets_3d(ax, kfs)
    if faces is not None:
        if ref is not None:
            ax.plot_trisurf(*ref[n].T, triangles=faces, color=REFERENCE_COLOR, alpha=0.2, edgecolor="none")
        ax.plot_trisurf(*x[n].T, triangles=faces, color=START_COLOR if n == 0 else PATH_COLOR, alpha=0.75,
                        edgecolor="none")
    else:
        if ref is not None:
            ax.scatter(*ref[n].T, s=3, color=REFERENCE_COLOR, alpha=0.5)
        if n > 0:
            idx, steps = _paths(x, n, previous)
            for i in idx:
                ax.plot(*x[steps, i].T, "-", color=PATH_COLOR, lw=0.5, alpha=0.35)
        ax.scatter(*x[n].T, s=4, color=START_COLOR if n == 0 else STATE_COLOR)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    box = np.maximum(hi - lo, 0.25 * (hi - lo).max())
    ax.set_box_aspect(tuple(box))
    for axis, share in zip((ax.xaxis, ax.yaxis, ax.zaxis), box / box.max()):  # a short axis, fewer ticks
        axis.set_major_locator(MaxNLocator(nbins=max(2, int(round(6 * share)))))
    ax.tick_params(labelsize=6)


def _legend(has_reference: bool, mesh: bool, keyframes, dim: int = 2) -> list:
    """Proxy artists explaining every panel's marks."""
    if mesh:
        handles = [Patch(color=START_COLOR, alpha=0.75, label="start"),
                   Patch(color=PATH_COLOR, alpha=0.75, label="at the step")]
    else:
        handles = [Line2D([], [], ls="", marker="o", ms=4, color=START_COLOR, label="start"),
                   Line2D([], [], color=PATH_COLOR, lw=1, alpha=0.6, label="path since the previous panel"),
                   Line2D([], [], ls="", marker=".", ms=7, color=STATE_COLOR, label="at the step")]
    handles += _target_handles(keyframes, dim, mesh)
    if has_reference:
        handles.append(Patch(color=REFERENCE_COLOR, alpha=0.5, label="uncontrolled, same step"))
    return handles


def _target_handles(keyframes, dim: int, mesh: bool) -> list:
    """Legend entries of the targets' marks: one per label, outlines first, then points (with the measures
    they are compared with, unless a mesh hides them), then target positions."""
    marks = [mark for kf in keyframes for mark in kf.target_marks(dim)]
    handles = []
    for kind in MARK_KINDS:
        for label in dict.fromkeys(mark.label for mark in marks if mark.kind == kind):
            if kind == "outline":
                handles.append(Patch(facecolor=TARGET_FILL, edgecolor=TARGET_COLOR, lw=2, label=label))
            elif kind == "point":
                handles.append(Line2D([], [], ls="", marker="x", ms=8, mew=2, color=TARGET_COLOR, label=label))
            else:
                handles.append(Line2D([], [], ls="", marker="o", ms=5, mfc="none" if dim == 2 else TARGET_COLOR,
                                      color=TARGET_COLOR, label=label))
        if kind == "point" and not mesh:
            handles += [Line2D([], [], ls="", marker="+", ms=9, mew=2, color=STATE_COLOR, label=m.label)
                        for m in measures(keyframes, dim)]
    return handles
