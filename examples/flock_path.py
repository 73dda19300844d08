# %% [markdown]
# # A flock follows a curved path
#
# The seed's first flocking experiment: 100 agents under collision avoidance,
# velocity matching, flock centering and wander follow a curve, set by
# centre-of-mass keyframes ‖W_n (q^cm_n − q^cm*_n)‖² placed along it
# (ocp.CenterOfMassKeyframe). Between keyframes the flock moves freely.
#
# Run it: ``python examples/flock_path.py`` (``OCP_SMOKE=1`` for a small version).

# %%
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import models
import ocp


def path_point(s: float) -> np.ndarray:
    """The curve, s ∈ [0, 1]: an S-bend 8 m long and ±2.5 m wide [m]."""
    return np.array([8.0 * s, 2.5 * np.sin(2 * np.pi * s)])


def build(smoke: bool = False):
    """(problem, flock): keyframes every n_steps/5 steps along the curve."""
    n_agents, n_steps = (16, 40) if smoke else (100, 100)
    flock = models.Flock(n_agents, dim=2, seed=1)
    x0, v0 = flock.initial_state()
    steps = np.linspace(0, n_steps, 6).astype(int)[1:]
    keyframes = [ocp.CenterOfMassKeyframe(int(n), path_point(n / n_steps), weight=3.0) for n in steps]
    problem = ocp.KeyframeProblem(flock, x0, v0, n_steps, 0.1, keyframes, alpha=1e-3)
    return problem, flock


def main(smoke: bool = False, out: str | Path = "out/flock_path", solver=None) -> dict:
    """Solve, print the figures, write a PNG; return them."""
    out = Path(out)
    problem, flock = build(smoke)
    solver = solver or ocp.LBFGS(max_iter=40 if smoke else 200, verbose=not smoke)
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
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "flock_path.png", dpi=110)
    return {"solution": sol, "problem": problem, "before": before, "after": sol.keyframe_errors,
            "picture": out / "flock_path.png"}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
