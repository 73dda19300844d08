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

RING_CENTER = np.array([0.0, 0.0, 0.5])  # [m]


def build(smoke: bool = False):
    """The problem, the cloth and its obstacles. Smoke: 10×10 cloth, 60 steps; full: 14×14, 100."""
    n, n_steps = (10, 60) if smoke else (14, 100)
    dt, above = 0.01, 25        # the first keyframe at t = 0.25 s, during the fall
    width = 0.5                 # [m]
    m = 0.3 / n**2              # particle mass [kg]: 0.3 kg in all
    # contact: ω = √(k/m) = 173 /s, light normal damping, viscous friction (the cloth grips the ring)
    contact = dict(stiffness=3e4 * m, smoothing=0.004, damping=20.0 * m)
    ring = models.Torus(center=RING_CENTER, axis=(0, 0, 1), major_radius=0.16, minor_radius=0.05,
                        friction=100.0 * m, **contact)
    ground = models.Ground(height=0.0, friction=20.0 * m, **contact)
    cloth = models.Cloth.grid(
        n, n, spacing=width / (n - 1), plane="xy", pinned=(),
        origin=(0.5 - width / 2, width / 2, 0.9),     # centre (0.5, 0, 0.9): beside the ring
        mass=m,
        stretch_stiffness=10.0, shear_stiffness=3.0, bend_stiffness=0.3,    # [N/m]
        stretch_damping=0.02, shear_damping=0.02, bend_damping=0.005,       # [N s/m]
        drag=0.5 * m,                                  # air drag [kg/s]: 0.5 /s relative to the mass
        obstacles=(ring, ground), integrator="implicit_euler")
    x0, v0 = cloth.initial_state()
    t1 = above * dt
    k = n // 2
    middle = [cloth.index(i, j) for i in (k - 1, k) for j in (k - 1, k)]
    keyframes = [
        # still falling freely, but straight down above the ring
        ocp.CenterOfMassKeyframe(step=above, target=(0.0, 0.0, 0.9 - 0.5 * 9.81 * t1**2),
                                 velocity=(0.0, 0.0, -9.81 * t1)),
        # in the ring at the end: the centre of mass on the ring ...
        ocp.CenterOfMassKeyframe(step=n_steps, target=RING_CENTER - [0, 0, 0.03]),
        # ... and the middle of the cloth hanging down through the hole
        ocp.StateKeyframe(step=n_steps, x=x0[middle] - x0[middle].mean(axis=0) + RING_CENTER - [0, 0, 0.12],
                          particles=middle),
    ]
    problem = ocp.KeyframeProblem(cloth, x0, v0, n_steps, dt, keyframes, alpha=1e-4)
    return problem, cloth, (ring, ground)


def draw_cloth(ax, x, cloth, obstacles, title, limits):
    for ob in obstacles:
        if isinstance(ob, models.Ground):
            ob.draw(ax, color="0.85", alpha=0.3, extent=0.45, center=(0.17, 0.0))
        else:
            ob.draw(ax, color="tab:orange", alpha=0.3)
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

    Two stages: first only the keyframe during the fall (a nearly linear problem
    that steers the cloth above the ring), then all keyframes, warm-started
    from the first stage's forces.

    Returns {"solution", "problem", "uncontrolled" (Trajectory), "before", "after"
    (keyframe errors [m] without and with control), "pictures" (paths)}.
    """
    out = Path(out)
    problem, cloth, obstacles = build(smoke)
    iters = (20, 40) if smoke else (40, 200)
    uncontrolled = problem.simulate()
    before = problem.keyframe_errors(trajectory=uncontrolled)
    t = time.perf_counter()
    fall = ocp.solve(problem.replace(keyframes=problem.keyframes[:1]),
                     solver or ocp.LBFGS(max_iter=iters[0]))
    sol = ocp.solve(problem, solver or ocp.LBFGS(max_iter=iters[1], verbose=not smoke), u0=fall.u)
    wall = time.perf_counter() - t
    print(sol.summary())
    print(f"cloth {cloth.grid_shape[0]}×{cloth.grid_shape[1]}, {problem.n_steps} implicit steps: "
          f"{fall.iterations} + {sol.iterations} iterations, {wall:.1f} s")
    print(f"keyframe errors [m] (above the ring, on the ring, middle through the hole): "
          f"uncontrolled {np.round(before, 4)}, controlled {np.round(sol.keyframe_errors, 4)}")
    paths = pictures(problem, cloth, obstacles, uncontrolled, sol, out)
    print("wrote", ", ".join(str(p) for p in paths))
    return {"solution": sol, "problem": problem, "uncontrolled": uncontrolled, "before": before,
            "after": sol.keyframe_errors, "pictures": paths}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
