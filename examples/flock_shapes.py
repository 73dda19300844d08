# %% [markdown]
# # A flock forms a square, then a cross
#
# The seed's shape experiment (Wojtan, Mucha & Turk 2006): 100 agents under
# collision avoidance, velocity matching, flock centering and wander are steered
# by the smallest control forces so that at one keyframe every agent is inside
# a square, and at a later keyframe inside a cross. The shape term sums a smooth
# penalty on each agent's distance outside the region (ocp.ShapeKeyframe), which
# starts a small margin inside the edges, and draws the agents' spread to the
# region's (``fill``); the cross is a union of two rectangles. With these defaults
# at least 95 % of the agents end within 0.1 m of each shape within the
# scenario's 250 iterations (benchmarks/flock_shapes.py).
#
# The problem is defined once, in examples/scenarios/flock_shapes.toml; the
# command line runs the same file (``python -m ocp run ...``).
#
# Run it: ``python examples/flock_shapes.py`` (``OCP_SMOKE=1`` for a small version).

# %%
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import ocp

SCENARIO = Path(__file__).parent / "scenarios" / "flock_shapes.toml"


def main(smoke: bool = False, out: str | Path = "out/flock_shapes", solver=None) -> dict:
    """Solve, print iterations / wall time / keyframe errors, write the storyboard PNG; return the figures."""
    out = Path(out)
    scenario = ocp.load_scenario(SCENARIO, smoke=smoke)
    problem = scenario.problem
    solver = solver or scenario.solver(verbose=not smoke)
    before = problem.keyframe_errors()
    sol = ocp.solve(problem, solver)
    print(sol.summary())
    print(f"keyframe errors [m]: before {np.round(before, 4)}, after {np.round(sol.keyframe_errors, 4)}; "
          f"{sol.iterations} iterations, {sol.wall_time:.2f} s")
    # the storyboard: the start and each keyframe, the paths since the previous panel,
    # the target, the uncontrolled flock at the same step, and each keyframe's error
    out.mkdir(parents=True, exist_ok=True)
    ocp.plotting.plot_storyboard(problem, sol, out / "flock_shapes.png",
                                 title="100 agents form a square, then a cross" if not smoke else None)
    return {"solution": sol, "problem": problem, "before": before, "after": sol.keyframe_errors,
            "picture": out / "flock_shapes.png"}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
