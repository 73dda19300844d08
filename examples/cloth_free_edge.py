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
# Run it: ``python examples/cloth_free_edge.py`` (``OCP_SMOKE=1`` for a small version).
# It writes PNG pictures and an animated GIF.

# %%
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

import models
import ocp

AMPLITUDE = 0.15  # [m], of both shapes


def sine(s):
    """Sine wave, one period across the edge; s in [0, 1] along the edge."""
    return AMPLITUDE * np.sin(2 * np.pi * s)


def vee(s):
    """A V: the ends out at +A, the middle at −A."""
    return AMPLITUDE * (4 * np.abs(s - 0.5) - 1)


def build(smoke: bool = False):
    """The problem and the cloth. Smoke: 6×6 cloth, 60 steps; full: 16×16, 120 steps."""
    n, n_steps = (6, 60) if smoke else (16, 120)
    cloth = models.Cloth.grid(
        n, n,                                          # 1 m × 1 m in the xz-plane, hanging
        pinned=list(range(n)),                         # the whole top row
        mass=0.5 / n**2,                               # 0.5 kg in all [kg]
        stretch_stiffness=50.0, shear_stiffness=20.0, bend_stiffness=1.0,  # [N/m]
        stretch_damping=0.02, shear_damping=0.02, bend_damping=0.005,      # [N s/m]
        drag=0.5 * 0.5 / n**2,                         # air drag 0.5 /s relative to the mass [kg/s]
        integrator="implicit_euler")
    x0, v0 = cloth.initial_state()
    edge = cloth.index(n - 1, np.arange(n))            # the free bottom row
    s = np.linspace(0.0, 1.0, n)

    def target(shape):
        x = x0[edge].copy()
        x[:, 1] = shape(s)
        return x

    keyframes = [ocp.StateKeyframe(step=n_steps // 2, x=target(sine), particles=edge),
                 ocp.StateKeyframe(step=n_steps, x=target(vee), particles=edge)]
    problem = ocp.KeyframeProblem(cloth, x0, v0, n_steps, 0.01, keyframes, alpha=1e-5)
    return problem, cloth


def pictures(problem, cloth, sol, out: Path) -> list[Path]:
    """Views from below of the free edge at both keyframes, 3-D snapshots, a GIF, convergence."""
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    edge = problem.keyframes[0].particles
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
    problem, cloth = build(smoke)
    solver = solver or ocp.LBFGS(max_iter=40 if smoke else 200, verbose=not smoke)
    before = problem.keyframe_errors()
    t = time.perf_counter()
    sol = ocp.solve(problem, solver)
    wall = time.perf_counter() - t
    print(sol.summary())
    print(f"cloth {cloth.grid_shape[0]}×{cloth.grid_shape[1]}, {problem.n_steps} implicit steps: "
          f"{sol.iterations} iterations, {wall:.1f} s")
    print(f"keyframe errors [m] (sine wave, V): uncontrolled {np.round(before, 4)}, "
          f"controlled {np.round(sol.keyframe_errors, 4)}")
    paths = pictures(problem, cloth, sol, out)
    print("wrote", ", ".join(str(p) for p in paths))
    return {"solution": sol, "problem": problem, "before": before, "after": sol.keyframe_errors,
            "pictures": paths}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
