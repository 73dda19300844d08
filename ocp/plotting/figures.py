"""Pictures: trajectories with their keyframes, convergence, and animations.

All functions take plain results (a :class:`ocp.Trajectory` or a
:class:`ocp.Solution`, keyframes, optionally the model's triangle ``faces``)
and write a file when given ``path``. They build matplotlib ``Figure`` objects
directly (no pyplot, no global backend change), so they work on machines
without a display and leave an interactive session's backend alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..keyframes import CenterOfMassKeyframe, ShapeKeyframe, StateKeyframe

__all__ = ["plot_trajectories", "plot_convergence", "plot_keyframe_errors", "animate", "save_pictures",
           "mp4_available", "ffmpeg_path"]


def _xy(traj):
    return traj.x if hasattr(traj, "x") else np.asarray(traj)


def _draw_targets_2d(ax, keyframes, active=None):
    """Keyframe targets in red; with ``active`` (a keyframe index) the others are drawn faint.

    Returns [(keyframe index, artist)] so that an animation can change the emphasis.
    """
    artists = []
    for k, kf in enumerate(keyframes):
        alpha = 0.25 if active is not None and k != active else 1.0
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


def _active_keyframe(keyframes, n):
    """Index of the next keyframe at or after step n (the last one once all are past), or None."""
    if not keyframes:
        return None
    order = sorted(range(len(keyframes)), key=lambda k: keyframes[k].step)
    for k in order:
        if keyframes[k].step >= n:
            return k
    return order[-1]


def _draw_obstacles(ax, obstacles, lo, hi):
    """Obstacles with a ``draw(ax, ...)`` method; planes get a patch covering the data bounds."""
    center = 0.5 * (np.asarray(lo) + np.asarray(hi))
    extent = 0.6 * float(np.max(np.asarray(hi) - np.asarray(lo))) + 1e-9
    for ob in obstacles or ():
        if not hasattr(ob, "draw"):
            continue
        if hasattr(ob, "normal") or hasattr(ob, "height"):
            try:
                ob.draw(ax, extent=extent, center=center)
                continue
            except TypeError:
                pass
        ob.draw(ax)


def _draw_targets_3d(ax, keyframes, active=None):
    """3-D keyframe targets; returns [(keyframe index, artist)] like :func:`_draw_targets_2d`."""
    artists = []
    for k, kf in enumerate(keyframes):
        alpha = 0.25 if active is not None and k != active else 1.0
        if isinstance(kf, StateKeyframe) and kf.x is not None:
            artists.append((k, ax.scatter(kf.x[:, 0], kf.x[:, 1], kf.x[:, 2], color="tab:red", s=8,
                                          alpha=alpha)))
        elif isinstance(kf, CenterOfMassKeyframe):
            artists.append((k, ax.scatter(*kf.target, color="tab:red", marker="x", s=80, alpha=alpha)))
        elif isinstance(kf, ShapeKeyframe):
            o, e1, e2 = kf._plane()
            for poly in kf.polygons:
                closed = np.vstack([poly, poly[:1]])
                pts = o[None, :] + closed[:, :1] * e1[None, :] + closed[:, 1:2] * e2[None, :]
                artists += [(k, a) for a in ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-", color="tab:red",
                                                    lw=2, alpha=alpha)]
    return artists


def _draw_keyframes_2d(ax, keyframes, x):
    _draw_targets_2d(ax, keyframes)
    for kf in keyframes:
        ax.plot(x[kf.step][:, 0], x[kf.step][:, 1], ".", color="k", ms=4, zorder=5)


def plot_trajectories(trajectory, keyframes=(), path=None, *, title=None, reference=None,
                      faces=None, ax=None, obstacles=()):
    """Particle paths with keyframe targets (red) and the agents at keyframe steps (black).

    trajectory : Trajectory, Solution or Result (x of shape (n_steps+1, n_particles, dim)).
    reference : optional second trajectory (e.g. the uncontrolled one), drawn grey.
    faces : (n_faces, 3) triangles for cloth (3-D), drawn at the start (faint) and
        at the keyframe steps.
    obstacles : 3-D obstacles with a ``draw(ax)`` method (e.g. :mod:`models.obstacles`).
    """
    x = _xy(trajectory)
    dim = x.shape[2]
    own = ax is None
    if own:
        fig = Figure(figsize=(6.5, 6))
        ax = fig.add_subplot(111, projection="3d" if dim == 3 else None)
    else:
        fig = ax.figure
    if dim == 2:
        if reference is not None:
            r = _xy(reference)
            ax.plot(r[:, :, 0], r[:, :, 1], "-", color="0.8", lw=0.5)
        ax.plot(x[:, :, 0], x[:, :, 1], "-", lw=0.6, alpha=0.7)
        ax.plot(x[0, :, 0], x[0, :, 1], "o", color="tab:green", ms=3, label="start")
        _draw_keyframes_2d(ax, keyframes, x)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    else:
        steps = sorted({kf.step for kf in keyframes}) or [x.shape[0] - 1]
        pts = x.reshape(-1, 3)
        _draw_obstacles(ax, obstacles, pts.min(0), pts.max(0))
        if faces is not None and len(faces) and 0 not in steps:
            ax.plot_trisurf(x[0, :, 0], x[0, :, 1], x[0, :, 2], triangles=faces, alpha=0.25,
                            color="tab:green", edgecolor="none")
        for n in steps:
            xs = x[n]
            if faces is not None and len(faces):
                ax.plot_trisurf(xs[:, 0], xs[:, 1], xs[:, 2], triangles=faces, alpha=0.6,
                                color="tab:blue", edgecolor="none")
            else:
                ax.scatter(xs[:, 0], xs[:, 1], xs[:, 2], s=4, color="k")
        if faces is None or not len(faces):
            for i in range(min(x.shape[1], 200)):
                ax.plot(x[:, i, 0], x[:, i, 1], x[:, i, 2], "-", lw=0.5, alpha=0.6)
        _draw_targets_3d(ax, keyframes)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
    if title:
        ax.set_title(title)
    if path is not None and own:
        _save(fig, path)
    return fig


def plot_convergence(solutions: dict, path=None):
    """Objective against iteration and against wall time, one line per solver."""
    fig = Figure(figsize=(10, 4))
    a1, a2 = fig.subplots(1, 2)
    for name, sol in solutions.items():
        h = np.asarray(sol.history, float)
        a1.semilogy(np.arange(h.size), np.maximum(h, 1e-300), label=name)
        a2.semilogy(np.asarray(sol.history_time), np.maximum(h, 1e-300), label=name)
    a1.set_xlabel("iteration")
    a2.set_xlabel("wall time [s]")
    for a in (a1, a2):
        a.set_ylabel("objective φ")
        a.grid(True, which="both", alpha=0.3)
        a.legend()
    fig.tight_layout()
    if path is not None:
        _save(fig, path)
    return fig


def plot_keyframe_errors(problem, trajectories: dict, path=None):
    """Each keyframe's error evaluated at every step, per trajectory (controlled vs not).

    For keyframe k, the curve shows √(c_k(q_n)/m_k) for all n: how far the
    system is from that keyframe over time [m, or m/s for velocity targets].
    One colour per keyframe, one line style per trajectory (the first solid);
    a dotted line and a dot mark the keyframe's own step.
    """
    import casadi as ca

    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    kfs = problem.keyframes
    err = problem.functions["keyframe_errors"]
    styles = ["-", "--", ":", "-."]
    lowest = np.inf
    for k, kf in enumerate(kfs):
        ax.axvline(kf.step * problem.dt, color=f"C{k % 10}", ls=":", lw=0.8)
    for j, (label, traj) in enumerate(trajectories.items()):
        Q = traj.q
        curves = np.zeros((len(kfs), Q.shape[0]))
        for n in range(Q.shape[0]):
            Qn = np.repeat(Q[n][:, None], Q.shape[0], axis=1)
            curves[:, n] = np.asarray(err(ca.DM(Qn), problem.parameters)).ravel()
        for k, kf in enumerate(kfs):
            color = f"C{k % 10}"
            ax.plot(traj.times, curves[k], styles[j % len(styles)], color=color,
                    label=f"{label}: keyframe {k} (step {kf.step})")
            ax.plot(traj.times[kf.step], curves[k, kf.step], "o", color=color, ms=4)
        lowest = min(lowest, float(np.min(curves)) if curves.size else np.inf)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("keyframe error [m]")
    if lowest > 0:
        ax.set_yscale("log")
    else:  # an error of exactly zero (inside a shape) needs a linear part near 0
        ax.set_yscale("symlog", linthresh=1e-3)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        _save(fig, path)
    return fig


def animate(trajectory, path, keyframes=(), *, faces=None, fps: int = 20, stride: int = 1,
            reference=None, title=None, dpi: int = 80, obstacles=()):
    """Animated GIF (or MP4 if ``path`` ends in .mp4 and ffmpeg exists) of the motion.

    trajectory : Trajectory, Solution or Result (x of shape (n_steps+1, n_particles, dim)).
    keyframes : drawn in red; the next keyframe ahead of the current step is solid, the others faint.
    faces : (n_faces, 3) triangles of a cloth (3-D).
    fps : frames per second; stride : simulation steps per frame.
    reference : optional second trajectory (e.g. uncontrolled), drawn grey (2-D).
    obstacles : objects with a ``draw(ax)`` method, drawn in every frame (3-D).
    The file is written atomically; returns its path.
    """
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    x = _xy(trajectory)
    dim = x.shape[2]
    frames = list(range(0, x.shape[0], max(int(stride), 1)))
    if frames[-1] != x.shape[0] - 1:
        frames.append(x.shape[0] - 1)
    keyframes = tuple(keyframes)
    has_com = any(isinstance(kf, CenterOfMassKeyframe) for kf in keyframes)
    pts = x.reshape(-1, dim)
    if reference is not None and dim == 2:
        pts = np.vstack([pts, _xy(reference).reshape(-1, dim)])
    if dim == 2:
        targets = [np.asarray(p) for kf in keyframes if isinstance(kf, ShapeKeyframe) for p in kf.polygons]
        targets += [np.asarray(kf.target)[None, :2] for kf in keyframes
                    if isinstance(kf, CenterOfMassKeyframe)]
        if targets:
            pts = np.vstack([pts] + targets)
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.1 * (hi - lo).max() + 1e-9
    if dim == 2:
        aspect = float(np.clip((hi[0] - lo[0] + 2 * pad) / (hi[1] - lo[1] + 2 * pad), 0.6, 2.0))
        fig = Figure(figsize=(4.0 * aspect + 0.6, 4.4) if aspect >= 1 else (4.6, 4.0 / aspect))
    else:
        fig = Figure(figsize=(5, 5))
    ax = fig.add_subplot(111, projection="3d" if dim == 3 else None)

    # Static parts are drawn once; each frame only moves the particles (fast to render).
    if dim == 2:
        targets = _draw_targets_2d(ax, keyframes)
        ref_pts = ax.plot([], [], ".", color="0.7", ms=4)[0] if reference is not None else None
        pts_2d = ax.plot([], [], ".", color="tab:blue", ms=5)[0]
        com_line = ax.plot([], [], "-", color="k", lw=1)[0] if has_com else None
        com_mark = ax.plot([], [], "+", color="k", ms=10, mew=2)[0] if has_com else None
        com = x.mean(axis=1)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    else:
        _draw_obstacles(ax, obstacles, lo, hi)
        targets = _draw_targets_3d(ax, keyframes)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_zlim(lo[2] - pad, hi[2] + pad)
        ax.set_box_aspect(tuple(np.maximum(hi - lo + 2 * pad, 0.25 * (hi - lo).max())))  # true proportions
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
    moving = []

    def draw(n):
        active = _active_keyframe(keyframes, n)
        for k, artist in targets:
            artist.set_alpha(1.0 if active is None or k == active else 0.25)
        if dim == 2:
            if ref_pts is not None:
                r = _xy(reference)
                ref_pts.set_data(r[n, :, 0], r[n, :, 1])
            pts_2d.set_data(x[n, :, 0], x[n, :, 1])
            if has_com:
                com_line.set_data(com[:n + 1, 0], com[:n + 1, 1])
                com_mark.set_data([com[n, 0]], [com[n, 1]])
        else:
            while moving:
                moving.pop().remove()
            if faces is not None and len(faces):
                moving.append(ax.plot_trisurf(x[n, :, 0], x[n, :, 1], x[n, :, 2], triangles=faces,
                                              color="tab:blue", alpha=0.7, edgecolor="none"))
            else:
                moving.append(ax.scatter(x[n, :, 0], x[n, :, 1], x[n, :, 2], s=4, color="tab:blue"))
        ax.set_title(f"{title + ': ' if title else ''}step {n}")
        return []

    anim = FuncAnimation(fig, draw, frames=frames)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        if path.suffix == ".mp4":
            import matplotlib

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
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def ffmpeg_path() -> str | None:
    """The ffmpeg executable for MP4: ``ffmpeg`` on PATH (or matplotlib's
    ``animation.ffmpeg_path``), else the one shipped by the optional
    ``imageio-ffmpeg`` package, else None."""
    import shutil

    import matplotlib

    configured = matplotlib.rcParams.get("animation.ffmpeg_path", "ffmpeg")
    found = shutil.which(configured)
    if found:
        return found
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except (RuntimeError, OSError):
        return None


def mp4_available() -> bool:
    """True when an ffmpeg executable exists, so :func:`animate` can write MP4."""
    return ffmpeg_path() is not None


def save_pictures(problem, result, folder, stem: str = "result", *, fps: float = 20,
                  steps_per_frame: int = 1, faces=None, convergence: bool = True, mp4=None,
                  obstacles=()) -> dict:
    """Every picture of a solve or simulation, written into ``folder``.

    problem : the :class:`ocp.KeyframeProblem` (keyframes; the uncontrolled motion).
    result : Solution or :class:`ocp.Result` (x, v, dt; history for the convergence plot).
    Writes ``STEM.gif`` (the motion with keyframe targets; uncontrolled motion grey in 2-D),
    ``STEM.mp4`` (when ffmpeg exists, or ``mp4=True``), ``STEM_keyframe_errors.png``
    (each keyframe's error over time, controlled and uncontrolled),
    ``STEM_trajectories.png`` and, with ``convergence`` and a history,
    ``STEM_convergence.png``. Returns {kind: path}.
    """
    from ..trajectory import Trajectory

    folder = Path(folder)
    traj = Trajectory(np.asarray(result.x), np.asarray(result.v),
                      float(getattr(result, "dt", problem.dt)))
    controlled = bool(np.any(np.asarray(result.u) != 0))
    ref = problem.simulate() if controlled else None
    kfs = problem.keyframes
    stride = max(int(steps_per_frame), 1)
    out = {}
    out["gif"] = animate(traj, folder / f"{stem}.gif", kfs, faces=faces, fps=fps, stride=stride,
                         reference=ref if traj.x.shape[2] == 2 else None, obstacles=obstacles)
    if mp4 if mp4 is not None else mp4_available():
        out["mp4"] = animate(traj, folder / f"{stem}.mp4", kfs, faces=faces, fps=fps, stride=stride,
                             reference=ref if traj.x.shape[2] == 2 else None, obstacles=obstacles)
    curves = {"controlled": traj, "uncontrolled": ref} if controlled else {"uncontrolled": traj}
    path = folder / f"{stem}_keyframe_errors.png"
    plot_keyframe_errors(problem, curves, path)
    out["keyframe errors"] = path
    path = folder / f"{stem}_trajectories.png"
    plot_trajectories(traj, kfs, path, reference=ref if traj.x.shape[2] == 2 else None, faces=faces,
                      obstacles=obstacles)
    out["trajectories"] = path
    history = np.asarray(getattr(result, "history", ()))
    if convergence and history.size > 1:
        path = folder / f"{stem}_convergence.png"
        plot_convergence({getattr(result, "solver", "") or "solve": result}, path)
        out["convergence"] = path
    return out


def _save(fig, path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=110)
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()
