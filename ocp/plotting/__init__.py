"""Pictures of a motion: trajectories with their keyframes, convergence, keyframe errors, animations.

All functions take plain results (an :class:`ocp.Trajectory`, an
:class:`ocp.Solution` or an :class:`ocp.Result`; keyframes; optionally a cloth's
triangle ``faces`` and the model's obstacles) and write a file when given a
path, atomically. They build matplotlib ``Figure`` objects directly, never
pyplot, so they need no display and leave an interactive session's backend
alone.

``import ocp`` imports this package and so matplotlib (its ``Figure`` and
animation writers, not pyplot): a known start-up cost, accepted so that the
pictures are always at hand.

* :mod:`.figures`: :func:`plot_trajectories`, :func:`plot_convergence`, :func:`plot_keyframe_errors`.
* :mod:`.animation`: :func:`animate`, :func:`ffmpeg_path`, :func:`mp4_available`.
* :mod:`.draw`: keyframe targets and obstacle surfaces on an axis.
* :func:`save_pictures` (here): every picture of a solve or a simulation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._motion import motion
from .animation import animate, ffmpeg_path, mp4_available
from .figures import plot_convergence, plot_keyframe_errors, plot_trajectories

__all__ = ["animate", "ffmpeg_path", "mp4_available", "plot_convergence", "plot_keyframe_errors",
           "plot_trajectories", "save_pictures"]


def save_pictures(problem, result, folder, stem: str = "result", *, fps: float = 20,
                  steps_per_frame: int = 1, faces=None, convergence: bool = True, mp4=None,
                  obstacles=()) -> dict:
    """Every picture of a solve or simulation, written into ``folder``.

    problem : the :class:`ocp.KeyframeProblem` (keyframes; the uncontrolled motion).
    result : Solution or :class:`ocp.Result` (x, v, u; history for the convergence plot),
        or a Trajectory (then taken as uncontrolled). Its dt, else ``problem.dt``.
    Writes ``STEM.gif`` (the motion with keyframe targets; uncontrolled motion grey in 2-D),
    ``STEM.mp4`` (when ffmpeg exists, or ``mp4=True``), ``STEM_keyframe_errors.png``
    (each keyframe's error over time, controlled and uncontrolled),
    ``STEM_trajectories.png`` and, with ``convergence`` and a history,
    ``STEM_convergence.png``. Returns {kind: path}.
    """
    folder = Path(folder)
    run = motion(result, dt=problem.dt)
    traj = run.trajectory()
    controlled = run.u is not None and bool(np.any(run.u != 0))
    ref = problem.simulate() if controlled else None
    ref_2d = ref if traj.x.shape[2] == 2 else None
    kfs = problem.keyframes
    stride = max(int(steps_per_frame), 1)
    out = {}
    out["gif"] = animate(traj, folder / f"{stem}.gif", kfs, faces=faces, fps=fps, stride=stride,
                         reference=ref_2d, obstacles=obstacles)
    if mp4 if mp4 is not None else mp4_available():
        out["mp4"] = animate(traj, folder / f"{stem}.mp4", kfs, faces=faces, fps=fps, stride=stride,
                             reference=ref_2d, obstacles=obstacles)
    curves = {"controlled": traj, "uncontrolled": ref} if controlled else {"uncontrolled": traj}
    path = folder / f"{stem}_keyframe_errors.png"
    plot_keyframe_errors(problem, curves, path)
    out["keyframe errors"] = path
    path = folder / f"{stem}_trajectories.png"
    plot_trajectories(traj, kfs, path, reference=ref_2d, faces=faces, obstacles=obstacles)
    out["trajectories"] = path
    if convergence and run.history.size > 1:
        path = folder / f"{stem}_convergence.png"
        plot_convergence({run.solver or "solve": run}, path)
        out["convergence"] = path
    return out
