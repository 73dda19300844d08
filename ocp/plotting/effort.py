"""Control effort over time: where the solver pushes, and how hard against the model's own forces.

For every step n the control force on particle i is f_{n,i} = (C_n u)_i [N]
(the control map C_n of :mod:`ocp.controls`). The plot shows max_i ‖f_{n,i}‖
and the RMS over particles √(mean_i ‖f_{n,i}‖²) against the time t_n = n·dt,
with the model's natural forces for scale: the weight m_i·|g| of a model with
gravity, and the RMS of the exogenous forces e_n (a flock's wander). Keyframe
steps are marked and numbered from 1 (:mod:`.labels`).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from models import capabilities

from ..solution import SolvedMotion
from .figures import save_figure
from .labels import keyframe_number, keyframes_by_step

__all__ = ["control_forces", "natural_forces", "plot_effort"]


def control_forces(problem, u) -> np.ndarray:
    """(n_steps, n_particles, dim) control forces f_{n,i} = (C_n u)_i [N] of the controls u (any shape of u)."""
    model = problem.model
    return problem.controls.apply(problem.flat_u(u), problem.n_steps, model.n_particles, model.dim)


def natural_forces(problem) -> dict:
    """{label: (n_steps,) force magnitude [N]}: the model's forces for scale.

    "weight m·g (heaviest particle)" when the model has gravity, "exogenous e_n (RMS)" when it
    has time-only forces (a flock's wander). Either may be missing.
    """
    model, out = problem.model, {}
    g = capabilities(model).gravity
    if g is not None and np.linalg.norm(g) > 0:
        weight = float(np.max(np.asarray(model.masses, float)) * np.linalg.norm(g))
        out["weight m·g (heaviest particle)"] = np.full(problem.n_steps, weight)
    if problem.exogenous is not None:
        e = np.asarray(problem.exogenous).T.reshape(problem.n_steps, model.n_particles, model.dim)
        out["exogenous e_n (RMS over particles)"] = np.sqrt(np.mean(np.sum(e * e, axis=2), axis=1))
    return out


def plot_effort(problem, result, path=None, *, title=None):
    """‖f_{n,i}‖ over time: its max and RMS over particles, with the natural forces and keyframe steps.

    problem : the :class:`ocp.KeyframeProblem`; result : a Solution or Result with its controls u.
    Given ``path`` the picture is written (atomically). Returns the figure.
    """
    if not isinstance(result, SolvedMotion):
        raise ValueError("the control-effort plot needs controls: pass a Solution or Result, not a Trajectory")
    f = control_forces(problem, result.u)
    norms = np.linalg.norm(f, axis=2)  # (n_steps, n_particles)
    t = np.arange(problem.n_steps) * problem.dt
    fig = Figure(figsize=(7.5, 3.8))
    ax = fig.subplots()
    ax.plot(t, norms.max(axis=1), "-", color="tab:red", lw=1.5, label="max over particles ‖C_n u‖")
    ax.plot(t, np.sqrt(np.mean(norms**2, axis=1)), "-", color="tab:blue", lw=1.5, label="RMS over particles")
    for (label, values), style in zip(natural_forces(problem).items(), ("--", ":"), strict=False):
        ax.plot(t, values, style, color="0.35", lw=1.2, label=label)
    top = 1.08 * ax.get_ylim()[1]
    end = problem.n_steps * problem.dt
    for step, ks in keyframes_by_step(problem.keyframes):
        at = step * problem.dt
        ax.axvline(at, color="0.6", ls=":", lw=0.8)
        ha = "right" if at >= end - 1e-12 else "left" if at <= 1e-12 else "center"
        ax.text(at, top, ", ".join(keyframe_number(k) for k in ks), ha=ha, va="bottom", fontsize=8)
    ax.set_ylim(0, top)
    ax.set_xlim(0, end)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("control force per particle [N]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(title or "control effort (keyframes numbered at the top)", fontsize=10, pad=14)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig
