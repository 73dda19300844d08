# %% [markdown]
# # Coarse-to-fine: a cloth dropped onto a ring, optimised at low resolution first
#
# The seed's "low resolution for the optimisation, then high resolution". A
# 0.5 m square cloth (0.3 kg in all) starts flat, 1 m up and 0.5 m beside a ring
# (a torus). Keyframes: at t = 0.25 s its centre of mass is straight above the
# ring, still falling freely; at t = 0.8 s it has landed on the ring and come to
# rest, with its middle hanging down through the hole.
#
# The same scene is built at two resolutions: a coarse 7×7 cloth over 140 steps
# and the fine 13×13 cloth over 200 steps (symplectic Euler; each resolution at a
# stable step for its particle mass and the contact stiffness). The coarse problem
# is solved, its controls are carried over to the fine cloth, interpolated in space
# (bilinear on the grid) and in time, per unit mass (``ocp.transfer_controls``),
# and the fine problem starts from there. A cold start of the fine problem, with
# the same solver and iteration budget, is the reference.
#
# Run it: ``python examples/coarse_to_fine.py`` (``OCP_SMOKE=1`` for a small version).
# It prints a table and writes ``coarse_to_fine.png`` (convergence against wall
# time, and the final cloth of both fine solves).

# %%
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

import models
import ocp

RING_CENTER = np.array([0.0, 0.0, 0.5])  # [m]
HORIZON = 0.8                            # [s]
G = 9.81                                 # [m/s²]


def build(n: int, n_steps: int) -> ocp.KeyframeProblem:
    """The scene with an n × n cloth over ``n_steps`` steps of HORIZON / n_steps.

    Every physical quantity is resolution-independent: the cloth's size and total
    mass, the ring, and the contact (stiffness and damping scale with the particle
    mass m, so the contact frequency √(k/m) = 173 /s is the same at every n). The
    ring's tube (6 cm radius) is thicker than the coarse grid's spacing is wide, so
    even the coarse cloth cannot slip through it between particles. The keyframes
    are too: the centre of mass, and the centre particle (n odd).
    """
    if n % 2 == 0:
        raise ValueError("use an odd n, so that the cloth has a centre particle")
    width, dt = 0.5, HORIZON / n_steps
    m = 0.3 / n**2                                                  # [kg] per particle
    contact = dict(stiffness=3e4 * m, smoothing=0.004, damping=20.0 * m)
    ring = models.Torus(center=RING_CENTER, axis=(0, 0, 1), major_radius=0.18, minor_radius=0.06, **contact)
    start = np.array([0.5, 0.0, 1.0])                              # the cloth's centre at t = 0
    cloth = models.Cloth.grid(
        n, n, spacing=width / (n - 1), plane="xy", pinned=(), origin=start + (-width / 2, width / 2, 0.0),
        mass=m, stretch_stiffness=20.0, shear_stiffness=7.0, bend_stiffness=0.7,       # [N/m]
        stretch_damping=0.02, shear_damping=0.02, bend_damping=0.005,                  # [N s/m]
        drag=0.5 * m, obstacles=(ring,))
    x0, v0 = cloth.initial_state()
    k1 = round(0.25 / dt)
    t1 = k1 * dt
    centre = cloth.index(n // 2, n // 2)
    keyframes = [
        # straight above the ring, still in free fall
        ocp.CenterOfMassKeyframe(k1, target=(0.0, 0.0, start[2] - 0.5 * G * t1**2), velocity=(0.0, 0.0, -G * t1)),
        # landed on the ring, at rest ...
        ocp.CenterOfMassKeyframe(n_steps, target=RING_CENTER - [0, 0, 0.03], velocity=(0, 0, 0), weight=2.0),
        # ... with its middle hanging through the hole
        ocp.StateKeyframe(n_steps, x=[RING_CENTER - [0, 0, 0.15]], particles=[centre]),
    ]
    return ocp.KeyframeProblem(cloth, x0, v0, n_steps, dt, keyframes, alpha=1e-4)


def reach(sol: ocp.Solution, level: float, offset: float = 0.0):
    """(iteration, wall time + offset) of the first iterate with φ <= level, or None."""
    hit = np.flatnonzero(np.asarray(sol.history) <= level)
    return None if hit.size == 0 else (int(hit[0]), float(sol.history_time[hit[0]]) + offset)


def picture(coarse_sol, warm, cold, t_before_fine, fine, path: Path) -> Path:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 4.2))
    ax = fig.add_subplot(1, 3, 1)
    ax.semilogy(coarse_sol.history_time, coarse_sol.history, color="tab:green", label="coarse level")
    ax.semilogy(np.asarray(warm.history_time) + t_before_fine, warm.history, color="tab:blue",
                label="fine, warm start (after coarse)")
    ax.semilogy(cold.history_time, cold.history, color="tab:red", label="fine, cold start")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("objective φ")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ring = fine.model.obstacles[0]
    for k, (label, sol) in enumerate((("warm start", warm), ("cold start", cold))):
        a3 = fig.add_subplot(1, 3, k + 2, projection="3d")
        a3.plot_surface(*ring.surface(), color="tab:orange", alpha=0.45, linewidth=0)
        for step, alpha in ((0, 0.25), (fine.keyframes[0].step, 0.4), (fine.n_steps, 0.9)):
            x = sol.x[step]
            a3.plot_trisurf(x[:, 0], x[:, 1], x[:, 2], triangles=fine.model.faces, color="tab:blue",
                            alpha=alpha, edgecolor="none")
        a3.set_xlim(-0.4, 0.8)
        a3.set_ylim(-0.4, 0.4)
        a3.set_zlim(0.0, 1.05)
        a3.set_box_aspect((1.2, 0.8, 1.05))
        a3.view_init(elev=15, azim=-70)
        a3.set_title(f"fine cloth, {label}: φ = {sol.objective:.3g}", fontsize=9)
        a3.set_xticks([])
        a3.set_yticks([])
        a3.set_zticks([])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return path


def main(smoke: bool = False, out: str | Path = "out/coarse_to_fine", solver=None) -> dict:
    """Coarse solve, transfer, fine warm solve, fine cold solve; print a table, write a PNG.

    Returns {"coarse", "warm", "cold" (Solutions), "u0" (transferred controls),
    "times" (dict of seconds), "table" (list of rows), "picture" (path)}.
    """
    out = Path(out)
    (n_c, N_c), (n_f, N_f), iters = ((5, 100), (7, 120), 20) if smoke else ((7, 140), (13, 200), 300)
    solver = solver or ocp.LBFGS(max_iter=iters, verbose=not smoke)
    coarse, fine = build(n_c, N_c), build(n_f, N_f)
    t = time.perf_counter()
    print(f"compiling the coarse ({n_c}×{n_c}) and fine ({n_f}×{n_f}) problems ...", flush=True)
    coarse, fine = coarse.compile(), fine.compile()               # compiled once, outside the timings
    t_compile = time.perf_counter() - t
    print(f"compiled in {t_compile:.1f} s; 1/3: coarse solve ...", flush=True)

    t = time.perf_counter()
    coarse_sol = ocp.solve(coarse, solver)
    t_coarse = time.perf_counter() - t
    t = time.perf_counter()
    u0 = ocp.transfer_controls(coarse, coarse_sol.u, fine)
    t_transfer = time.perf_counter() - t
    t = time.perf_counter()
    print(f"coarse done in {t_coarse:.1f} s; 2/3: fine solve warm-started from the coarse forces ...", flush=True)
    warm = ocp.solve(fine, solver, u0=u0)
    t_warm = time.perf_counter() - t
    t = time.perf_counter()
    print(f"warm done in {t_warm:.1f} s; 3/3: fine solve from zero forces (cold) ...", flush=True)
    cold = ocp.solve(fine, solver)
    t_cold = time.perf_counter() - t

    t_before = t_coarse + t_transfer
    rows = [("run", "iterations", "wall [s]", "φ start", "φ end", "keyframe errors [m, m/s]")]
    for label, sol, wall in ((f"coarse {n_c}×{n_c}, {N_c} steps", coarse_sol, t_coarse),
                             (f"fine {n_f}×{n_f}, {N_f} steps, warm", warm, t_warm),
                             (f"fine {n_f}×{n_f}, {N_f} steps, cold", cold, t_cold)):
        rows.append((label, str(sol.iterations), f"{wall:.1f}", f"{sol.history[0]:.4g}", f"{sol.objective:.4g}",
                     " ".join(f"{e:.3f}" for e in sol.keyframe_errors)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    print("\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows))
    print(f"(compile {t_compile:.1f} s, transfer {t_transfer * 1e3:.0f} ms, not in the solves' times)")
    # how far the cold start got, and when the warm start (coarse level included) got there
    level = cold.objective
    hit = reach(warm, level, t_before)
    if hit is None:
        print(f"the warm start ended at φ = {warm.objective:.4g}, above the cold start's {level:.4g}")
    else:
        print(f"the warm start reaches the cold start's final φ = {level:.4g} at fine iteration {hit[0]} "
              f"of {cold.iterations}, after {hit[1]:.1f} s including the coarse level ({t_cold:.1f} s cold): "
              f"{cold.iterations - hit[0]} fine iterations and {t_cold - hit[1]:.1f} s saved")
    for factor in (2.0, 1.2):
        lv = factor * min(warm.objective, cold.objective)
        w, c = reach(warm, lv, t_before), reach(cold, lv)
        fmt = lambda r: "never" if r is None else f"iteration {r[0]} ({r[1]:.1f} s)"  # noqa: E731
        print(f"φ <= {factor:g} × best = {lv:.4g}: warm {fmt(w)}, cold {fmt(c)}")
    path = picture(coarse_sol, warm, cold, t_before, fine, out / "coarse_to_fine.png")
    print("wrote", path)
    return {"coarse": coarse_sol, "warm": warm, "cold": cold, "u0": u0, "table": rows, "picture": path,
            "times": {"compile": t_compile, "coarse": t_coarse, "transfer": t_transfer, "warm": t_warm,
                      "cold": t_cold}}


# %%
if __name__ == "__main__":
    main(smoke=os.environ.get("OCP_SMOKE") == "1")
