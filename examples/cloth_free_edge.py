# %% [markdown]
# # A hanging cloth's free edge draws a sine wave, then a V
#
# The seed's second cloth experiment (Wojtan, Mucha & Turk 2006): a square cloth
# hangs from its top edge (every particle of the top row pinned). Its free
# bottom edge is driven by the smallest per-particle forces u_n to form a sine
# wave at a first keyframe and a V at a second. Both shapes are drawn out of the
# cloth's plane (along y), so they show best from below; the keyframes constrain
# the positions of the bottom row only (ocp.StateKeyframe with ``particles``).
#
# The cloth uses the linearized implicit Euler step (Baraff & Witkin 1998) at
# dt = 0.01 s; the gradient is the exact adjoint through the sparse solves.
#
# The problem is defined once, in examples/scenarios/cloth_free_edge.toml: the
# sine wave is a ``wave`` target (the edge's rest positions shifted by
# 0.15 sin(2π s) m along y), the V a ``path`` through (0, 0.15), (0.5, −0.15)
# and (1, 0.15) m.
#
# Run it: ``python examples/cloth_free_edge.py`` (``OCP_SMOKE=1`` for a small version).
# It writes PNG pictures and an animated GIF.

# %%
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

import ocp

SCENARIO = Path(__file__).parent / "scenarios" / "cloth_free_edge.toml"


def pictures(problem, cloth, sol, out: Path) -> list[Path]:
    """Views from below of the free edge at both keyframes, 3-D snapshots, a GIF, convergence."""
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    edge = np.asarray(problem.keyframes[0].selection(cloth))  # the free bottom row
    fig = Figure(figsize=(12, 7.5))
    uncontrolled = problem.simulate()
    for col, (kf, name) in enumerate(zip(problem.keyframes, ("sine wave", "V"))):
        ax = fig.add_subplot(2, 2, col + 1)
        ax.plot(kf.x[:, 0], kf.x[:, 1], "o--", color="tab:red", mfc="none", label="keyframe x*")
        ax.plot(sol.x[kf.step][edge, 0], sol.x[kf.step][edge, 1], ".-", color="tab:blue", label="controlled")
        ax.plot(uncontrolled.x[kf.step][edge, 0], uncontrolled.x[kf.step][edge, 1], "-", color="0.6",
                label="uncontrolled")
        ax.set_title(f"free edge from below at t = {kf.step * problem.dt:.2f} s: {name}")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.set_ylim(-0.35, 0.35)
        ax.legend(fontsize=8, loc="upper right")
        ax3 = fig.add_subplot(2, 2, col + 3, projection="3d")
        X = sol.x[kf.step]
        ax3.plot_trisurf(X[:, 0], X[:, 1], X[:, 2], triangles=cloth.faces, color="tab:blue", alpha=0.75,
                         edgecolor="none")
        ax3.plot(kf.x[:, 0], kf.x[:, 1], kf.x[:, 2], "o", color="tab:red", ms=3)
        ax3.set_xlim(-0.1, 1.1)
        ax3.set_ylim(-0.6, 0.6)
        ax3.set_zlim(-0.1, 1.1)
        ax3.view_init(elev=20, azim=-70)
        ax3.set_title(f"controlled cloth at t = {kf.step * problem.dt:.2f} s", fontsize=9)
    fig.tight_layout()
    paths = [out / "cloth_free_edge.png"]
    fig.savefig(paths[0], dpi=90)
    paths.append(ocp.plotting.animate(sol, out / "cloth_free_edge.gif", problem.keyframes, faces=cloth.faces,
                                      fps=15, stride=max(1, problem.n_steps // 40), dpi=60,
                                      title="free edge"))
    paths.append(out / "cloth_free_edge_convergence.png")
    ocp.plotting.plot_convergence({"L-BFGS": sol}, paths[-1])
    return paths


def main(smoke: bool = False, out: str | Path = "out/cloth_free_edge", solver=None) -> dict:
    """Solve, print iterations / wall time / keyframe errors, write pictures; return the figures.

    Returns {"solution", "problem", "before", "after" (keyframe errors [m]
    without and with control), "pictures" (paths)}.
    """
    out = Path(out)
    scenario = ocp.load_scenario(SCENARIO, smoke=smoke)
    problem, cloth = scenario.problem, scenario.model
    solver = solver or scenario.solver(verbose=not smoke)
    before = problem.keyframe_errors()
    t = time.perf_counter()
    print(f"solving {problem!r} (compiles the problem first; cached after the first run) ...", flush=True)
    sol = ocp.solve(problem, solver)
    wall = time.perf_counter() - t
    print(sol.summary())
    print(f"cloth {cloth.grid_shape[0]}×{cloth.grid_shape[1]}, {problem.n_steps} implicit steps: "
          f"{sol.iterations} iterations, {wall:.1f} s")
    print(f"keyframe errors [m] (sine wave, V): uncontrolled {np.round(before, 4)}, "
          f"controlled {np.round(sol.keyframe_errors, 4)}")
    print("writing pictures ...", flush=True)
    paths = pictures(problem, cloth, sol, out)
    print("wrote", ", ".join(str(p) for p in paths))
    return {"solution": sol, "problem": problem, "before": before, "after": sol.keyframe_errors,
            "pictures": paths}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
