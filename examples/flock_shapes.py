# %% [markdown]
# # A flock forms a square, then a cross
#
# The seed's shape experiment (Wojtan, Mucha & Turk 2006, §flocking): 100 agents
# under collision avoidance, velocity matching, flock centering and wander are
# steered by the smallest control forces so that at one keyframe every agent is
# inside a square, and at a later keyframe inside a cross. The shape term sums a
# smooth penalty on each agent's distance outside the region (ocp.ShapeKeyframe);
# the cross is a union of two rectangles.
#
# Run it: ``python examples/flock_shapes.py`` (``OCP_SMOKE=1`` for a small version).

# %%
from __future__ import annotations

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


def build(smoke: bool = False):
    """The problem: (problem, flock). Smoke: 16 agents, 40 steps."""
    n_agents, n_steps, dt = (16, 40, 0.1) if smoke else (100, 80, 0.1)
    scale = np.sqrt(n_agents / 100)  # shapes sized for the flock
    flock = models.Flock(n_agents, dim=2, seed=0)
    x0, v0 = flock.initial_state(velocity=(0.5, 0.0))
    square = rectangle(4.0, 0.0, 8.4 * scale, 8.4 * scale)
    arm, width = 10.8 * scale, 3.6 * scale
    cross = [rectangle(4.0, 6.0, arm, width), rectangle(4.0, 6.0, width, arm)]
    keyframes = [
        ocp.ShapeKeyframe(n_steps // 2, square, weight=1.0),
        ocp.ShapeKeyframe(n_steps, cross, weight=1.0),
    ]
    problem = ocp.KeyframeProblem(flock, x0, v0, n_steps, dt, keyframes, alpha=1e-3)
    return problem, flock


def main(smoke: bool = False, out: str | Path = "out/flock_shapes", solver=None) -> dict:
    """Solve, print iterations / wall time / keyframe errors, write a PNG; return figures."""
    out = Path(out)
    problem, flock = build(smoke)
    solver = solver or ocp.LBFGS(max_iter=60 if smoke else 250, verbose=not smoke)
    before = problem.keyframe_errors()
    t = time.perf_counter()
    sol = ocp.solve(problem, solver)
    wall = time.perf_counter() - t
    print(sol.summary())
    print(f"keyframe errors (RMS distance outside the shape) [m]: before {np.round(before, 4)}, "
          f"after {np.round(sol.keyframe_errors, 4)}; {sol.iterations} iterations, {wall:.1f} s")
    ocp.plotting.plot_trajectories(sol, problem.keyframes, out / "flock_shapes.png",
                                   reference=problem.simulate(),
                                   title="flock: square, then cross")
    return {"solution": sol, "problem": problem, "before": before, "after": sol.keyframe_errors,
            "picture": out / "flock_shapes.png"}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
