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
# Between the keyframes the motion should look natural: the scenario's
# ``smoothness`` β penalises the change of every control force from one step to
# the next (½ β Σ_n ‖C_{n+1} u − C_n u‖²), so the forces rise and fall gently and
# the free corners do not fly up and snap back at a keyframe. The last row of the
# picture shows the bottom corners' height and the largest control force against
# a particle's weight over time (benchmarks/in_betweens.py measures the settings).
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
    fig = Figure(figsize=(12, 10.5))
    uncontrolled = problem.simulate()
    for col, (kf, name) in enumerate(zip(problem.keyframes, ("sine wave", "V"))):
        ax = fig.add_subplot(3, 2, col + 1)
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
        ax3 = fig.add_subplot(3, 2, col + 3, projection="3d")
        X = sol.x[kf.step]
        ax3.plot_trisurf(X[:, 0], X[:, 1], X[:, 2], triangles=cloth.faces, color="tab:blue", alpha=0.75,
                         edgecolor="none")
        ax3.plot(kf.x[:, 0], kf.x[:, 1], kf.x[:, 2], "o", color="tab:red", ms=3)
        ax3.set_xlim(-0.1, 1.1)
        ax3.set_ylim(-0.6, 0.6)
        ax3.set_zlim(-0.1, 1.1)
        ax3.view_init(elev=20, azim=-70)
        ax3.set_title(f"controlled cloth at t = {kf.step * problem.dt:.2f} s", fontsize=9)
    in_between_panels(fig, problem, cloth, sol, uncontrolled)
    fig.tight_layout()
    paths = [out / "cloth_free_edge.png"]
    fig.savefig(paths[0], dpi=90)
    paths.append(ocp.plotting.animate(sol, out / "cloth_free_edge.gif", problem.keyframes, faces=cloth.faces,
                                      fps=15, stride=max(1, problem.n_steps // 40), dpi=60,
                                      title="free edge"))
    paths.append(out / "cloth_free_edge_convergence.png")
    ocp.plotting.plot_convergence({"L-BFGS": sol}, paths[-1])
    return paths


def in_betweens(problem, cloth, sol, uncontrolled) -> dict:
    """How natural the motion between keyframes is (see benchmarks/in_betweens.py).

    corner_rise : max over steps of the bottom corners' height above their uncontrolled height [m].
    effort_max, effort_rms : max and RMS over steps and particles of ‖C_n u‖_i / (m_i g).
    """
    corners = [cloth.index(-1, 0), cloth.index(-1, -1)]
    rise = float((sol.x[:, corners, 2] - uncontrolled.x[:, corners, 2]).max())
    forces = problem.controls.apply(sol.u, problem.n_steps, cloth.n_particles, cloth.dim)
    ratio = np.linalg.norm(forces, axis=2) / (np.asarray(cloth.masses) * np.linalg.norm(cloth.gravity))
    return {"corner_rise": rise, "effort_max": float(ratio.max()), "effort_rms": float(np.sqrt(np.mean(ratio**2)))}


def in_between_panels(fig, problem, cloth, sol, uncontrolled) -> None:
    """The last row: the bottom corners' height, and the largest control force / weight, over time."""
    t = np.arange(problem.n_steps + 1) * problem.dt
    ax = fig.add_subplot(3, 2, 5)
    for j, style in ((0, "-"), (-1, "--")):
        i = cloth.index(-1, j)
        ax.plot(t, sol.x[:, i, 2], style, color="tab:blue", label=f"corner ({'left' if j == 0 else 'right'})")
    ax.plot(t, uncontrolled.x[:, cloth.index(-1, 0), 2], "-", color="0.6", label="uncontrolled")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("height z [m]")
    ax.set_title("bottom corners' height (keyframes dotted)", fontsize=10)
    ax2 = fig.add_subplot(3, 2, 6)
    forces = problem.controls.apply(sol.u, problem.n_steps, cloth.n_particles, cloth.dim)
    ratio = np.linalg.norm(forces, axis=2) / (np.asarray(cloth.masses) * np.linalg.norm(cloth.gravity))
    ax2.plot(t[:-1], ratio.max(axis=1), color="tab:red", label="max over particles")
    ax2.plot(t[:-1], np.sqrt(np.mean(ratio**2, axis=1)), color="tab:blue", label="RMS over particles")
    ax2.axhline(1.0, color="0.35", ls="--", lw=1, label="the particle's weight")
    ax2.set_ylim(0, None)
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("‖C_n u‖ / (m g)")
    ax2.set_title("control force against weight", fontsize=10)
    for a in (ax, ax2):
        for kf in problem.keyframes:
            a.axvline(kf.step * problem.dt, color="0.6", ls=":", lw=0.8)
        a.set_xlim(0, t[-1])
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8, loc="upper left")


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
    natural = in_betweens(problem, cloth, sol, problem.simulate())
    print(f"in-betweens (alpha = {problem.alpha:g}, smoothness = {problem.smoothness:g}): bottom corners rise "
          f"{natural['corner_rise']:.3f} m above the uncontrolled motion; control force max "
          f"{natural['effort_max']:.2f}, RMS {natural['effort_rms']:.2f} x the particle's weight")
    print("writing pictures ...", flush=True)
    paths = pictures(problem, cloth, sol, out)
    print("wrote", ", ".join(str(p) for p in paths))
    return {"solution": sol, "problem": problem, "before": before, "after": sol.keyframe_errors,
            "in_betweens": natural, "pictures": paths}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
