# %% [markdown]
# # A flock follows a curved path
#
# The seed's first flocking experiment: 100 agents under collision avoidance,
# velocity matching, flock centering and wander follow an S-bend, set by
# centre-of-mass keyframes ‖W_n (q^cm_n − q^cm*_n)‖² placed along it
# (ocp.CenterOfMassKeyframe). Between keyframes the flock moves freely.
#
# The problem is defined once, in examples/scenarios/flock_path.toml.
#
# Run it: ``python examples/flock_path.py`` (``OCP_SMOKE=1`` for a small version).

# %%
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import ocp

SCENARIO = Path(__file__).parent / "scenarios" / "flock_path.toml"


def path_point(s: float) -> np.ndarray:
    """The curve of the scenario's keyframes, s ∈ [0, 1]: 8 m long, ±2.5 m wide [m]."""
    return np.array([8.0 * s, 2.5 * np.sin(2 * np.pi * s)])


def main(smoke: bool = False, out: str | Path = "out/flock_path", solver=None) -> dict:
    """Solve, print the figures, write a PNG; return them."""
    out = Path(out)
    scenario = ocp.load_scenario(SCENARIO, smoke=smoke)
    problem, flock = scenario.problem, scenario.model
    solver = solver or scenario.solver(verbose=not smoke)
    before = problem.keyframe_errors()
    sol = ocp.solve(problem, solver)
    print(sol.summary())
    print(f"centre-of-mass errors [m]: before {np.round(before, 3)}, after {np.round(sol.keyframe_errors, 4)}")
    fig = ocp.plotting.plot_trajectories(sol, problem.keyframes, None, reference=problem.simulate(),
                                         title="flock following a path (grey: uncontrolled)")
    curve = np.array([path_point(s) for s in np.linspace(0, 1, 100)])
    fig.axes[0].plot(curve[:, 0], curve[:, 1], "--", color="tab:red", lw=1)
    com = ocp.Trajectory(sol.x, sol.v, problem.dt).center_of_mass(flock.masses)
    fig.axes[0].plot(com[:, 0], com[:, 1], "-", color="k", lw=2, label="centre of mass")
    fig.axes[0].plot([], [], "--", color="tab:red", lw=1, label="the S-curve")
    fig.axes[0].legend(fontsize=7)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "flock_path.png", dpi=110)
    return {"solution": sol, "problem": problem, "before": before, "after": sol.keyframe_errors,
            "picture": out / "flock_path.png"}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
