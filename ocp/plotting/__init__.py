"""Pictures of a motion: trajectories with their keyframes, convergence, keyframe errors, animations.

All functions take plain results (an :class:`ocp.Trajectory`, an
:class:`ocp.Solution` or an :class:`ocp.Result`; keyframes; optionally a cloth's
triangle ``faces`` and the model's obstacles) and write a file when given a
path, atomically. They build matplotlib ``Figure`` objects directly, never
pyplot, so they need no display and leave an interactive session's backend
alone.

This package imports matplotlib (its ``Figure`` and animation writers, not
pyplot), so ``import ocp`` does not import it: ``ocp.plotting`` is imported at
its first use (the module ``__getattr__`` of ocp/__init__.py).

* :mod:`.storyboard`: :func:`plot_storyboard`, a panel for the start and each keyframe.
* :mod:`.effort`: :func:`plot_effort`, the control force per particle over time.
* :mod:`.figures`: :func:`plot_trajectories`, :func:`plot_convergence`, :func:`plot_keyframe_errors`.
* :mod:`.labels`: keyframe numbers (#1, #2, … in given order), error units, solver names.
* :mod:`.animation`: :func:`animate`, :func:`ffmpeg_path`, :func:`mp4_available`.
* :mod:`.draw`: keyframe targets and obstacle surfaces on an axis.
* :mod:`.links`: the links (``edges``) of a line-linked model, a chain, as lines.
* :func:`save_pictures` (here): every picture of a solve or a simulation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from models import capabilities

from ..solution import SolvedMotion
from .animation import animate, ffmpeg_path, mp4_available
from .effort import control_forces, plot_effort
from .figures import plot_convergence, plot_keyframe_errors, plot_trajectories
from .labels import keyframe_label, keyframe_number, keyframe_unit, solver_title
from .storyboard import plot_storyboard

__all__ = ["PICTURE_NAMES", "animate", "control_forces", "ffmpeg_path", "keyframe_label", "keyframe_number",
           "keyframe_unit", "mp4_available", "picture_paths", "plot_convergence", "plot_effort",
           "plot_keyframe_errors", "plot_storyboard", "plot_trajectories", "remove_pictures", "save_pictures",
           "solver_title"]

#: {kind: file name with "{stem}"}: every picture :func:`save_pictures` may write.
PICTURE_NAMES = {"gif": "{stem}.gif", "mp4": "{stem}.mp4", "storyboard": "{stem}_storyboard.png",
                 "keyframe errors": "{stem}_keyframe_errors.png", "effort": "{stem}_effort.png",
                 "convergence": "{stem}_convergence.png", "trajectories": "{stem}_trajectories.png"}


def picture_paths(folder, stem: str = "result") -> dict:
    """{kind: path} of every picture :func:`save_pictures` may write into ``folder`` for ``stem``
    (``trajectories`` is the name earlier versions wrote)."""
    return {kind: Path(folder) / name.format(stem=stem) for kind, name in PICTURE_NAMES.items()}


def save_pictures(problem, result, folder, stem: str = "result", *, fps: float = 20,
                  steps_per_frame: int = 1, faces=None, convergence: bool = True, mp4=None,
                  obstacles=None, edges=None) -> dict:
    """Every picture of a solve or simulation, written into ``folder``.

    problem : the :class:`ocp.KeyframeProblem` (keyframes; the uncontrolled motion).
    result : Solution or :class:`ocp.Result` (x, v, u; history for the convergence plot),
        or a Trajectory (then taken as uncontrolled): any :class:`ocp.Motion`, with its own dt.
    Writes ``STEM.gif`` (the motion with keyframe targets; uncontrolled motion grey in 2-D),
    ``STEM.mp4`` (when ffmpeg exists, or ``mp4=True``), ``STEM_storyboard.png`` (a panel
    for the start and each keyframe), ``STEM_keyframe_errors.png`` (each keyframe's error
    over time, controlled and uncontrolled), ``STEM_effort.png`` (control force over time,
    when there are controls) and, with ``convergence`` and a history,
    ``STEM_convergence.png``. A picture of an earlier run that this one does not write
    (e.g. the convergence plot of a solve, now a simulation) is removed, so that the
    folder holds only pictures of this result. Returns {kind: path}.
    faces : (n_faces, 3) triangles of a mesh model, drawn as its surface; obstacles : the model's
        obstacles (drawn grey in 3-D); edges : the links of a line-linked model (a chain), drawn as
        lines. Each defaults to the model's (``models.capabilities(problem.model)``, :mod:`models.protocol`).
    """
    folder = Path(folder)
    caps = capabilities(problem.model)
    faces = caps.faces if faces is None else faces
    obstacles = caps.obstacles if obstacles is None else obstacles
    edges = caps.edges if edges is None else edges
    traj = result.trajectory()
    solved = isinstance(result, SolvedMotion)
    controlled = solved and bool(np.any(result.u != 0))
    ref = problem.simulate() if controlled else None
    ref_2d = ref if traj.x.shape[2] == 2 else None
    kfs = problem.keyframes
    stride = max(int(steps_per_frame), 1)
    out = {}
    out["gif"] = animate(traj, folder / f"{stem}.gif", kfs, faces=faces, fps=fps, stride=stride,
                         reference=ref_2d, obstacles=obstacles, edges=edges)
    if mp4 if mp4 is not None else mp4_available():
        out["mp4"] = animate(traj, folder / f"{stem}.mp4", kfs, faces=faces, fps=fps, stride=stride,
                             reference=ref_2d, obstacles=obstacles, edges=edges)
    names = picture_paths(folder, stem)
    plot_storyboard(problem, result, names["storyboard"], reference=ref, faces=faces, obstacles=obstacles,
                    edges=edges)
    out["storyboard"] = names["storyboard"]
    curves = {"controlled": traj, "uncontrolled": ref} if controlled else {"uncontrolled": traj}
    plot_keyframe_errors(problem, curves, names["keyframe errors"])
    out["keyframe errors"] = names["keyframe errors"]
    if controlled:
        plot_effort(problem, result, names["effort"])
        out["effort"] = names["effort"]
    if convergence and solved and np.size(result.history) > 1:
        plot_convergence({result.solver or "solve": result}, names["convergence"])
        out["convergence"] = names["convergence"]
    remove_pictures(folder, stem, keep=out)
    return out


def remove_pictures(folder, stem: str = "result", keep=()) -> list[Path]:
    """Delete the pictures of ``stem`` in ``folder`` (:func:`picture_paths`) except the kinds in ``keep``.

    The result's own files (npz, JSON) are never touched. Returns the removed paths.
    """
    removed = []
    for kind, path in picture_paths(folder, stem).items():
        if kind not in keep and path.is_file():
            path.unlink()
            removed.append(path)
    return removed
