# %% [markdown]
# # A cloth dropped into a ring
#
# The seed's first cloth experiment (Wojtan, Mucha & Turk 2006): a square cloth
# is dropped from above and beside a ring (a torus). Left alone it falls past
# the ring to the ground. Controlled by the smallest per-particle forces u_n, it
# lands in the ring instead: a first keyframe puts its centre of mass above the
# ring while it falls, and at the last keyframe the cloth lies on the ring with
# its middle hanging down through the hole. The ring's contact has a viscous
# friction, so the cloth grips the ring instead of sliding through it.
#
# The cloth uses the linearized implicit Euler step (Baraff & Witkin 1998) at
# dt = 0.01 s, far beyond the explicit limit of its light particles; CasADi
# differentiates through the sparse solve, so the gradient is the exact adjoint.
#
# The problem is defined once, in examples/scenarios/cloth_ring.toml: the
# cloth, the ring and the ground with their contact friction, the keyframes.
#
# Run it: ``python examples/cloth_ring.py`` (``OCP_SMOKE=1`` for a small version).
# It writes PNG pictures and an animated GIF (uncontrolled beside controlled).

# %%
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

import models
import ocp

SCENARIO = Path(__file__).parent / "scenarios" / "cloth_ring.toml"


def draw_cloth(ax, x, cloth, obstacles, title, limits):
    for ob in obstacles:
        if isinstance(ob, models.Ground):
            ax.plot_surface(*ob.surface(extent=0.45, center=(0.17, 0.0)), color="0.85", alpha=0.3, linewidth=0)
        else:
            ax.plot_surface(*ob.surface(), color="tab:orange", alpha=0.3, linewidth=0)
    ax.plot_trisurf(x[:, 0], x[:, 1], x[:, 2], triangles=cloth.faces, color="tab:blue", alpha=0.8,
                    edgecolor="none")
    (x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi) = limits
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_zlim(z_lo, z_hi)
    ax.set_box_aspect((x_hi - x_lo, y_hi - y_lo, z_hi - z_lo))
    ax.view_init(elev=10, azim=-60)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_zticks([])


def pictures(problem, cloth, obstacles, uncontrolled, sol, out: Path) -> list[Path]:
    """Snapshots (uncontrolled above, controlled below), an animated GIF of both, convergence."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    limits = ((-0.45, 0.8), (-0.45, 0.45), (0.0, 1.05))
    N = problem.n_steps
    steps = [0, N // 3, 2 * N // 3, N]
    fig = Figure(figsize=(12, 6))
    for row, (label, x) in enumerate((("uncontrolled", uncontrolled.x), ("controlled", sol.x))):
        for col, n in enumerate(steps):
            ax = fig.add_subplot(2, len(steps), row * len(steps) + col + 1, projection="3d")
            draw_cloth(ax, x[n], cloth, obstacles, f"{label}, t = {n * problem.dt:.2f} s", limits)
    fig.tight_layout()
    paths = [out / "cloth_ring.png"]
    fig.savefig(paths[0], dpi=90)

    fig = Figure(figsize=(9, 4.5))
    axes = [fig.add_subplot(1, 2, k + 1, projection="3d") for k in range(2)]

    def frame(n):
        for ax, label, x in zip(axes, ("uncontrolled", "controlled"), (uncontrolled.x, sol.x)):
            ax.clear()
            draw_cloth(ax, x[n], cloth, obstacles, f"{label}, t = {n * problem.dt:.2f} s", limits)

    stride = max(1, N // 40)
    anim = FuncAnimation(fig, frame, frames=list(range(0, N + 1, stride)))
    paths.append(out / "cloth_ring.gif")
    anim.save(paths[-1], writer=PillowWriter(fps=12), dpi=60)

    paths.append(out / "cloth_ring_convergence.png")
    ocp.plotting.plot_convergence({"L-BFGS": sol}, paths[-1])
    return paths


def main(smoke: bool = False, out: str | Path = "out/cloth_ring", solver=None) -> dict:
    """Solve, print iterations / wall time / keyframe errors, write pictures; return the figures.

    In the scenario file's stages: first only the keyframe during the fall (a
    nearly linear problem that steers the cloth above the ring; 40 iterations, 20
    in smoke runs), then all keyframes with the scenario's solver settings,
    warm-started from the first stage's forces.

    Returns {"solution", "problem", "uncontrolled" (Trajectory), "before", "after"
    (keyframe errors [m] without and with control), "pictures" (paths)}.
    """
    out = Path(out)
    scenario = ocp.load_scenario(SCENARIO, smoke=smoke)
    problem, cloth = scenario.problem, scenario.model
    obstacles = tuple(cloth.obstacles)
    uncontrolled = problem.simulate()
    before = problem.keyframe_errors(trajectory=uncontrolled)
    t = time.perf_counter()
    print("the scenario's stages first: steer the fall above the ring (first keyframe only; compiles the "
          "problem first) ...", flush=True)
    stages, u0 = ocp.scenario.solve_stages(scenario, verbose=not smoke)   # the [[stages]] of the scenario file
    for stage, done in zip(scenario.stages, stages):
        print(f"stage {stage.name!r} done after {time.perf_counter() - t:.1f} s: {done.summary()}", flush=True)
    print("then all keyframes, warm-started from the stages ...", flush=True)
    sol = ocp.solve(problem, solver or scenario.solver(verbose=not smoke), u0=u0)
    wall = time.perf_counter() - t
    print(sol.summary())
    counts = " + ".join(str(s.iterations) for s in [*stages, sol])
    print(f"cloth {cloth.grid_shape[0]}×{cloth.grid_shape[1]}, {problem.n_steps} implicit steps: "
          f"{counts} iterations, {wall:.1f} s")
    print(f"keyframe errors [m] (above the ring, on the ring, middle through the hole): "
          f"uncontrolled {np.round(before, 4)}, controlled {np.round(sol.keyframe_errors, 4)}")
    print("writing pictures ...", flush=True)
    paths = pictures(problem, cloth, obstacles, uncontrolled, sol, out)
    print("wrote", ", ".join(str(p) for p in paths))
    return {"solution": sol, "problem": problem, "uncontrolled": uncontrolled, "before": before,
            "after": sol.keyframe_errors, "pictures": paths}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
