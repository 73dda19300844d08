"""Still pictures: particle paths with their keyframes, convergence, and keyframe errors over time.

Each function builds a matplotlib ``Figure`` directly (no pyplot, no global
backend change), so it works on machines without a display and leaves an
interactive session's backend alone; given ``path`` it also writes the picture
(atomically, at 110 dpi).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from matplotlib.figure import Figure

from .._files import atomic_path
from ..trajectory import positions
from .draw import draw_keyframe_states_2d, draw_obstacles, draw_targets_3d
from .labels import keyframe_label, keyframe_unit, solver_title
from .links import draw_links, has_links

__all__ = ["plot_convergence", "plot_keyframe_errors", "plot_trajectories", "save_figure"]

#: Resolution of the written pictures [dots per inch].
DPI = 110
#: Labels of plot_convergence shown as the solver's real name.
_REGISTRY_NAMES = ("lbfgs", "ipopt", "ipopt-ms")
#: At most this many particle paths are drawn in 3-D.
MAX_PATHS_3D = 200


def plot_trajectories(trajectory, keyframes=(), path=None, *, title=None, reference=None,
                      faces=None, ax=None, obstacles=(), edges=None):
    """Particle paths with keyframe targets (red) and the agents at keyframe steps (black).

    trajectory : Trajectory, Solution, Result, or an array x of shape (n_steps+1, n_particles, dim) [m].
    reference : optional second trajectory (e.g. the uncontrolled one), drawn grey (2-D).
    faces : (n_faces, 3) triangles for cloth (3-D), drawn at the start (faint) and
        at the keyframe steps.
    obstacles : 3-D obstacles of :mod:`models.obstacles`, drawn as grey surfaces.
    edges : (n_edges, 2) links of a line-linked model (a chain), drawn as lines at the
        start (green) and at the keyframe steps (black; the last step without keyframes).
    ax : an axis to draw on (then nothing is written); by default a new figure.
    Returns the figure.
    """
    x = positions(trajectory)
    dim = x.shape[2]
    own = ax is None
    if own:
        fig = Figure(figsize=(6.5, 6))
        ax = fig.add_subplot(111, projection="3d" if dim == 3 else None)
    else:
        fig = ax.figure
    if dim == 2:
        if reference is not None:
            r = positions(reference)
            ax.plot(r[:, :, 0], r[:, :, 1], "-", color="0.8", lw=0.5)
            ax.plot([], [], "-", color="0.8", lw=1, label="uncontrolled paths")
        ax.plot(x[:, :, 0], x[:, :, 1], "-", color="tab:blue", lw=0.6, alpha=0.5)
        ax.plot([], [], "-", color="tab:blue", lw=1, label="paths")
        ax.plot(x[0, :, 0], x[0, :, 1], "o", color="tab:green", ms=3, label="start")
        _links(ax, x, keyframes, edges)
        draw_keyframe_states_2d(ax, keyframes, x)
        if keyframes:
            ax.plot([], [], ".", color="k", ms=6, label="at the keyframe steps")
            ax.plot([], [], "-x", color="tab:red", lw=2, ms=8, mew=2, label="targets")
        ax.legend(fontsize=7, loc="best")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    else:
        _paths_3d(ax, x, keyframes, faces, obstacles)
        if not (faces is not None and len(faces) > 0):
            _links(ax, x, keyframes, edges)
    if title:
        ax.set_title(title)
    if path is not None and own:
        save_figure(fig, path)
    return fig


def _links(ax, x, keyframes, edges) -> None:
    """The links at the start (green) and at the keyframe steps (black; the last step without keyframes)."""
    if not has_links(edges):
        return
    draw_links(ax, x[0], edges, color="tab:green", alpha=0.8)
    for n in sorted({kf.step for kf in keyframes}) or [x.shape[0] - 1]:
        draw_links(ax, x[n], edges, color="k")


def _paths_3d(ax, x, keyframes, faces, obstacles) -> None:
    """The 3-D part of :func:`plot_trajectories`: obstacles, the states at the keyframe steps, the targets."""
    steps = sorted({kf.step for kf in keyframes}) or [x.shape[0] - 1]
    mesh = faces is not None and len(faces) > 0
    pts = x.reshape(-1, 3)
    draw_obstacles(ax, obstacles, pts.min(0), pts.max(0))
    if mesh and 0 not in steps:
        ax.plot_trisurf(x[0, :, 0], x[0, :, 1], x[0, :, 2], triangles=faces, alpha=0.25,
                        color="tab:green", edgecolor="none")
    for n in steps:
        xs = x[n]
        if mesh:
            ax.plot_trisurf(xs[:, 0], xs[:, 1], xs[:, 2], triangles=faces, alpha=0.6,
                            color="tab:blue", edgecolor="none")
        else:
            ax.scatter(xs[:, 0], xs[:, 1], xs[:, 2], s=4, color="k")
    if not mesh:
        for i in range(min(x.shape[1], MAX_PATHS_3D)):
            ax.plot(x[:, i, 0], x[:, i, 1], x[:, i, 2], "-", lw=0.5, alpha=0.6)
    draw_targets_3d(ax, keyframes)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def plot_convergence(solutions: dict, path=None, *, log_time: bool = False):
    """Objective φ against iteration and against wall time [s], one colour per solver.

    solutions : {label: Solution or Result}, each with its history. A label that is a
        registry name ("lbfgs", "ipopt") is shown as the solver's real name
        (:func:`.labels.solver_title`: "L-BFGS (two-loop, strong Wolfe)", "L-BFGS-B (scipy)", …).
    The solid line is the best objective so far; every recorded value (trial points of a
    line search that were rejected included) is drawn as light dots behind it.
    log_time : wall time on a logarithmic axis.
    Returns the figure.
    """
    fig = Figure(figsize=(10, 4))
    a1, a2 = fig.subplots(1, 2)
    for j, (name, sol) in enumerate(solutions.items()):
        color = f"C{j % 10}"
        label = solver_title(sol.solver or name, sol.stats) if name in _REGISTRY_NAMES else str(name)
        h = np.maximum(np.asarray(sol.history, float), 1e-300)
        h = np.where(np.isfinite(h), h, np.nan)
        best = np.fmin.accumulate(h) if h.size else h
        n = np.arange(h.size)
        tt = np.asarray(sol.history_time, float)
        for a, xs in ((a1, n), (a2, tt)):
            a.semilogy(xs, h, ".", color=color, ms=3, alpha=0.3)
            a.semilogy(xs, best, "-", color=color, lw=1.5, label=label)
    a1.set_xlabel("iteration")
    a2.set_xlabel("wall time [s]" + (" (log)" if log_time else ""))
    if log_time:
        a2.set_xscale("log")
    for a in (a1, a2):
        a.set_ylabel("objective φ")
        a.grid(True, which="both", alpha=0.3)
        a.legend(title="line: best so far; dots: every value", title_fontsize=8, fontsize=8)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_keyframe_errors(problem, trajectories: dict, path=None):
    """Each keyframe's error evaluated at every step, per trajectory (controlled vs not).

    Keyframes are numbered from 1 (:mod:`.labels`). For keyframe k, the curve shows
    √(c_k(q_n)/m_k) for all n: how far the
    system is from that keyframe over time [m, or m/s for velocity targets].
    One colour per keyframe, one line style per trajectory (the first solid);
    a dotted line and a dot mark the keyframe's own step.

    problem : the :class:`ocp.KeyframeProblem`; trajectories : {label: Trajectory,
    Solution or Result} of its n_steps. Returns the figure.
    """
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    kfs = problem.keyframes
    styles = ["-", "--", ":", "-."]
    lowest = np.inf
    for k, kf in enumerate(kfs):
        ax.axvline(kf.step * problem.dt, color=f"C{k % 10}", ls=":", lw=0.8)
    units = sorted({keyframe_unit(kf) for kf in kfs})
    per_step = None
    for j, (label, value) in enumerate(trajectories.items()):
        traj = value.trajectory()
        Q = traj.q
        if per_step is None:
            per_step = errors_per_step(problem.functions.keyframe_errors, Q.shape[0])
        curves = np.asarray(per_step(Q.T, problem.parameters))  # (K, N+1)
        for k, kf in enumerate(kfs):
            color = f"C{k % 10}"
            ax.plot(traj.times, curves[k], styles[j % len(styles)], color=color,
                    label=f"{label}: {keyframe_label(k, kf, problem.dt)}"
                    + ("" if len(units) == 1 else f" [{keyframe_unit(kf)}]"))
            ax.plot(traj.times[kf.step], curves[k, kf.step], "o", color=color, ms=4)
        lowest = min(lowest, float(np.min(curves)) if curves.size else np.inf)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"keyframe error [{units[0]}]" if len(units) == 1 else "keyframe error [unit in legend]")
    if lowest > 0:
        ax.set_yscale("log")
    else:  # an error of exactly zero (inside a shape) needs a linear part near 0
        ax.set_yscale("symlog", linthresh=1e-3)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def errors_per_step(keyframe_errors: ca.Function, n_columns: int) -> ca.Function:
    """(Q (n_state, N+1), p) -> (K, N+1): column n holds every keyframe's error e_k(q_n) at state q_n.

    keyframe_errors : the problem's (Q (n_state, N+1), p) -> (K,) Function, in
    which keyframe k reads only column ``kf.step`` of Q. Its value at the
    matrix of N+1 copies of q_n is therefore e_k(q_n) for every k. That matrix
    is built symbolically and the interpreted graph inlined, so the column
    selection reads q_n directly and each step costs one keyframe evaluation
    (O(N) over the trajectory); a compiled (external) Function is called as is.
    """
    q = ca.MX.sym("q", keyframe_errors.size1_in(0))
    p = ca.MX.sym("p", keyframe_errors.sparsity_in(1))
    (errors,) = keyframe_errors.call([ca.repmat(q, 1, n_columns), p], True, False)
    return ca.Function("keyframe_errors_per_step", [q, p], [errors]).map(n_columns)


def save_figure(fig, path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=DPI)
