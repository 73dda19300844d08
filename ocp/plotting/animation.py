"""Animations of a motion: an animated GIF, or an MP4 when ffmpeg exists.

The static parts (keyframe targets q*_n, obstacles, limits) are drawn once; each
frame only moves the particles, so frames render fast. The keyframe ahead of
the current step is drawn solid, the others faint.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
from matplotlib.figure import Figure

from .._files import atomic_path
from ..trajectory import Motion, positions
from .draw import FADED, draw_obstacles, draw_targets_2d, draw_targets_3d, measures, target_extent
from .labels import keyframe_number
from .links import with_links

__all__ = ["animate", "ffmpeg_path", "mp4_available"]


def animate(trajectory, path, keyframes=(), *, faces=None, fps: int = 20, stride: int = 1,
            reference=None, title=None, dpi: int = 80, obstacles=(), edges=None):
    """Animated GIF (or MP4 if ``path`` ends in .mp4 and ffmpeg exists) of the motion.

    trajectory : Trajectory, Solution, Result, or an array x of shape (n_steps+1, n_particles, dim) [m].
    keyframes : drawn in red; the next keyframe ahead of the current step is solid, the others faint,
        and the title names it (#1, #2, … as in every picture) with the step and time.
    faces : (n_faces, 3) triangles of a cloth (3-D).
    fps : frames per second; stride : simulation steps per frame.
    reference : optional second trajectory (e.g. uncontrolled), drawn grey (2-D).
    obstacles : obstacles of :mod:`models.obstacles`, drawn in every frame (3-D).
    edges : (n_edges, 2) links of a line-linked model (a chain), drawn as lines in every frame.
    The file is written atomically; returns its path.
    """
    x = positions(trajectory)
    dt = trajectory.dt if isinstance(trajectory, Motion) else None
    keyframes = tuple(keyframes)
    if x.shape[2] == 2:
        fig, ax, targets, move = _layout_2d(x, keyframes, None if reference is None else positions(reference))
    else:
        fig, ax, targets, move = _layout_3d(x, keyframes, faces, obstacles)
    move = with_links(ax, x, edges, move)

    def draw(n):
        active = _active_keyframe(keyframes, n)
        for k, artist in targets:
            artist.set_alpha(1.0 if active is None or k == active else FADED)
        move(n)
        when = f"step {n}" + ("" if dt is None else f", t = {n * dt:.2f} s")
        ahead = "" if active is None else (
            f"   {'next' if keyframes[active].step >= n else 'last'}: keyframe {keyframe_number(active)} "
            f"at step {keyframes[active].step}")
        ax.set_title(f"{title + ': ' if title else ''}{when}{ahead}", fontsize=9)
        return []

    frames = list(range(0, x.shape[0], max(int(stride), 1)))
    if frames[-1] != x.shape[0] - 1:
        frames.append(x.shape[0] - 1)
    return _write_movie(FuncAnimation(fig, draw, frames=frames), path, fps=fps, dpi=dpi)


def _layout_2d(x, keyframes, reference):
    """Figure, axis, target artists and the per-frame update for a 2-D motion x (n_steps+1, n_particles, 2).

    The limits hold the motion, the reference motion (same shape, or None) and the targets.
    """
    pts = x.reshape(-1, 2)
    if reference is not None:
        pts = np.vstack([pts, reference.reshape(-1, 2)])
    targets = target_extent(keyframes, 2)
    if targets:
        pts = np.vstack([pts] + targets)
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.1 * (hi - lo).max() + 1e-9
    aspect = float(np.clip((hi[0] - lo[0] + 2 * pad) / (hi[1] - lo[1] + 2 * pad), 0.6, 2.0))
    fig = Figure(figsize=(4.0 * aspect + 0.6, 4.4) if aspect >= 1 else (4.6, 4.0 / aspect))
    ax = fig.add_subplot(111, projection=None)
    artists = draw_targets_2d(ax, keyframes)
    ref_pts = ax.plot([], [], ".", color="0.7", ms=4)[0] if reference is not None else None
    particles = ax.plot([], [], ".", color="tab:blue", ms=5)[0]
    # what the targets are compared with (a centre of mass: the particles' mean), its path so far and "+"
    followed = [(m.at(x), ax.plot([], [], "-", color="k", lw=1)[0], ax.plot([], [], "+", color="k", ms=10, mew=2)[0])
                for m in measures(keyframes, 2)]
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")

    def move(n):
        if ref_pts is not None:
            ref_pts.set_data(reference[n, :, 0], reference[n, :, 1])
        particles.set_data(x[n, :, 0], x[n, :, 1])
        for path, line, mark in followed:
            line.set_data(path[:n + 1, 0], path[:n + 1, 1])
            mark.set_data([path[n, 0]], [path[n, 1]])

    return fig, ax, artists, move


def _layout_3d(x, keyframes, faces, obstacles):
    """Figure, axis, target artists and the per-frame update for a 3-D motion x (n_steps+1, n_particles, 3).

    The box has the motion's true proportions; a cloth (``faces``) is drawn as a surface, else points.
    """
    pts = x.reshape(-1, 3)
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.1 * (hi - lo).max() + 1e-9
    fig = Figure(figsize=(5, 5))
    ax = fig.add_subplot(111, projection="3d")
    draw_obstacles(ax, obstacles, lo, hi)
    artists = draw_targets_3d(ax, keyframes)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_zlim(lo[2] - pad, hi[2] + pad)
    ax.set_box_aspect(tuple(np.maximum(hi - lo + 2 * pad, 0.25 * (hi - lo).max())))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    mesh = faces is not None and len(faces) > 0
    moving = []

    def move(n):
        while moving:
            moving.pop().remove()
        if mesh:
            moving.append(ax.plot_trisurf(x[n, :, 0], x[n, :, 1], x[n, :, 2], triangles=faces,
                                          color="tab:blue", alpha=0.7, edgecolor="none"))
        else:
            moving.append(ax.scatter(x[n, :, 0], x[n, :, 1], x[n, :, 2], s=4, color="tab:blue"))

    return fig, ax, artists, move


def _active_keyframe(keyframes, n):
    """Index of the next keyframe at or after step n (the last one once all are past), or None."""
    if not keyframes:
        return None
    order = sorted(range(len(keyframes)), key=lambda k: keyframes[k].step)
    for k in order:
        if keyframes[k].step >= n:
            return k
    return order[-1]


def _write_movie(anim, path, *, fps, dpi) -> Path:
    """Save ``anim`` atomically to ``path``: MP4 (H.264) for a .mp4 suffix, else GIF."""
    path = Path(path)
    with atomic_path(path) as tmp:
        if path.suffix == ".mp4":
            exe = ffmpeg_path()
            if exe is None:
                raise RuntimeError("writing MP4 needs ffmpeg: install it (or pip install imageio-ffmpeg)")
            with matplotlib.rc_context({"animation.ffmpeg_path": exe}):
                # yuv420p plays everywhere; it needs even frame sizes, which -vf makes sure of
                writer = FFMpegWriter(fps=fps, codec="h264", extra_args=[
                    "-pix_fmt", "yuv420p", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"])
                anim.save(tmp, writer=writer, dpi=dpi)
        else:
            anim.save(tmp, writer=PillowWriter(fps=fps), dpi=dpi)
    return path


def ffmpeg_path() -> str | None:
    """The ffmpeg executable for MP4: ``ffmpeg`` on PATH (or matplotlib's
    ``animation.ffmpeg_path``), else the one shipped by the optional
    ``imageio-ffmpeg`` package, else None."""
    configured = matplotlib.rcParams.get("animation.ffmpeg_path", "ffmpeg")
    found = shutil.which(configured)
    if found:
        return found
    try:
        import imageio_ffmpeg  # optional dependency
    except ImportError:
        return None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except (RuntimeError, OSError):
        return None


def mp4_available() -> bool:
    """True when an ffmpeg executable exists, so :func:`animate` can write MP4."""
    return ffmpeg_path() is not None
