# %% [markdown]
# # A flock forms a square, then a cross
#
# The seed's shape experiment (Wojtan, Mucha & Turk 2006, §flocking): 100 agents
# under collision avoidance, velocity matching, flock centering and wander are
# steered by the smallest control forces so that at one keyframe every agent is
# inside a square, and at a later keyframe inside a cross. The shape term sums a
# smooth penalty on each agent's distance outside the region (ocp.ShapeKeyframe);
# the cross is a union of two rectangles. ``fill > 0`` adds a moment-matching term
# so that the agents spread over the shape instead of crowding into one arm.
#
# Run it: ``python examples/flock_shapes.py`` (``OCP_SMOKE=1`` for a small version).

# %%
from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

import models
import ocp


def rectangle(cx, cy, w, h):
    """(4, 2) corners of an axis-aligned rectangle centred at (cx, cy)."""
    return np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2],
                     [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2]])


def build(smoke: bool = False, size: float = 1.2, fill: float = 0.0):
    """The problem: (problem, flock). Smoke: 16 agents, 40 steps.

    size scales the shapes (1: a 7 m square, a cross of 9 m × 3 m arms); fill is
    ShapeKeyframe.fill.
    """
    n_agents, n_steps, dt = (16, 40, 0.1) if smoke else (100, 80, 0.1)
    scale = size * np.sqrt(n_agents / 100)  # shapes sized for the flock
    flock = models.Flock(n_agents, dim=2, seed=0)
    x0, v0 = flock.initial_state(velocity=(0.5, 0.0))
    square = rectangle(4.0, 0.0, 7.0 * scale, 7.0 * scale)
    arm, width = 9.0 * scale, 3.0 * scale
    cross = [rectangle(4.0, 6.0, arm, width), rectangle(4.0, 6.0, width, arm)]
    keyframes = [
        ocp.ShapeKeyframe(n_steps // 2, square, weight=1.0, fill=fill),
        ocp.ShapeKeyframe(n_steps, cross, weight=1.0, fill=fill),
    ]
    problem = ocp.KeyframeProblem(flock, x0, v0, n_steps, dt, keyframes, alpha=1e-3)
    return problem, flock


def main(smoke: bool = False, out: str | Path = "out/flock_shapes", solver=None, **build_args) -> dict:
    """Solve, print iterations / wall time / keyframe errors, write a PNG; return figures."""
    out = Path(out)
    problem, flock = build(smoke, **build_args)
    solver = solver or ocp.LBFGS(max_iter=60 if smoke else 250, verbose=not smoke)
    before = problem.keyframe_errors()
    t = time.perf_counter()
    sol = ocp.solve(problem, solver)
    wall = time.perf_counter() - t
    print(sol.summary())
    print(f"keyframe errors (RMS distance outside the shape) [m]: before {np.round(before, 4)}, "
          f"after {np.round(sol.keyframe_errors, 4)}; {sol.iterations} iterations, {wall:.1f} s")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5.2))
    start = 0
    for k, kf in enumerate(problem.keyframes):
        ax = fig.add_subplot(1, len(problem.keyframes), k + 1)
        part = ocp.Trajectory(sol.x[start:kf.step + 1], sol.v[start:kf.step + 1], problem.dt)
        ocp.plotting.plot_trajectories(part, [dataclasses.replace(kf, step=kf.step - start)], ax=ax)
        ax.set_title(f"steps {start}–{kf.step}: keyframe {k + 1}, error {sol.keyframe_errors[k]:.2f} m")
        start = kf.step
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / "flock_shapes.png", dpi=110)
    return {"solution": sol, "problem": problem, "before": before, "after": sol.keyframe_errors,
            "picture": out / "flock_shapes.png"}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
