# %% [markdown]
# # L-BFGS-B against IPOPT on the same flock problem
#
# Both solve the same single-shooting NLP, min_u φ(u), with the gradient from
# the adjoint sweep: L-BFGS-B (the original paper's optimiser, through scipy;
# ``method="scipy"``, since without bounds ``ocp.LBFGS()`` runs the lean two-loop
# method instead) and IPOPT (interior point, limited-memory Hessian, through
# casadi.nlpsol). Each solve prints its progress (one line per iteration).
# Prints a side-by-side table and writes a convergence plot.
#
# Run it: ``python examples/flock_compare.py`` (``OCP_SMOKE=1`` for a small version).

# %%
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import models
import ocp


def build(smoke: bool = False):
    n_agents, n_steps = (10, 30) if smoke else (100, 60)
    flock = models.Flock(n_agents, dim=2, seed=2)
    x0, v0 = flock.initial_state(velocity=(0.5, 0.0))
    side = 3.0 * np.sqrt(n_agents / 20)
    square = np.array([[4.0, -side / 2], [4.0 + side, -side / 2], [4.0 + side, side / 2], [4.0, side / 2]])
    keyframes = [ocp.CenterOfMassKeyframe(n_steps // 2, [2.0, 1.5], weight=3.0),
                 ocp.ShapeKeyframe(n_steps, square)]
    return ocp.KeyframeProblem(flock, x0, v0, n_steps, 0.1, keyframes, alpha=1e-3)


def table(solutions: dict) -> str:
    """Markdown table: iterations, evaluations, wall time, objective, keyframe errors."""
    lines = ["| solver | status | iterations | evaluations | wall time [s] | objective | max keyframe error [m] |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for name, s in solutions.items():
        lines.append(f"| {name} | {s.status.name} | {s.iterations} | {s.n_evaluations} | {s.wall_time:.2f} "
                     f"| {s.objective:.6g} | {np.max(s.keyframe_errors):.3g} |")
    return "\n".join(lines)


def main(smoke: bool = False, out: str | Path = "out/flock_compare") -> dict:
    out = Path(out)
    problem = build(smoke)
    max_iter = 100 if smoke else 300
    verbose = not smoke
    solutions = {}
    for name, solver in (("L-BFGS-B", ocp.LBFGS(max_iter=max_iter, gtol=1e-8, method="scipy", verbose=verbose)),
                         ("IPOPT", ocp.Ipopt(max_iter=max_iter, tol=1e-8, verbose=verbose))):
        print(f"solving with {name} (compiling the problem first, cached after the first run) ...", flush=True)
        solutions[name] = ocp.solve(problem, solver)
        print(solutions[name].summary(), flush=True)
    print(table(solutions))
    ocp.plotting.plot_convergence(solutions, out / "flock_compare_convergence.png")
    return {"problem": problem, "solutions": solutions, "before": problem.keyframe_errors(),
            "picture": out / "flock_compare_convergence.png"}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
