"""Issue 13, point 2: scaled controls (``control_scale``) before and after, on the four experiments.

For each problem and each setting of ``KeyframeProblem(control_scale=...)`` the
scenario's own problem (its final solve: every keyframe, no ``[[stages]]``) is solved
from u = 0 with the scenario's solver settings (L-BFGS, compiled C), and the table
shows iterations, evaluations, wall time, final φ, keyframe errors, status and the
gradient's max-norm at the start in the variables the solver sees (‖s ⊙ ∇φ(0)‖∞;
the physical ‖∇φ(0)‖∞ [N⁻¹ units of φ] is the "none" row).

Problems: ``examples/scenarios/{flock_path, flock_shapes, cloth_ring,
cloth_free_edge}.toml`` at full size, and the ring cloth at 30×30 and 50×50 built
from ``cloth_ring.toml`` like its ``[smoke]`` table builds 10×10: the same 0.5 m,
0.3 kg sheet, mass, drag and contact stiffness, damping and friction scaled with the
particle mass (``ring_at``).

    python benchmarks/conditioning.py                       # everything (about an hour on 2 shared cores)
    python benchmarks/conditioning.py --only cloth_ring --scales none mass
    python benchmarks/conditioning.py --max-iter ring_50=30 --json raw.json

One row is printed as soon as it is measured (a long run never loses the finished rows).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

import ocp  # noqa: E402
from ocp.scenario import scenario_from_text  # noqa: E402

SCENARIOS = Path(__file__).resolve().parents[1] / "examples" / "scenarios"
EXPERIMENTS = ("flock_path", "flock_shapes", "cloth_ring", "cloth_free_edge", "ring_30", "ring_50")
SCALES = ("none", "mass", "impulse", "jacobi")
#: Iteration budgets where the scenario's own would take too long on this machine.
DEFAULT_MAX_ITER = {"ring_30": 100, "ring_50": 30}

RING_TOTAL_MASS = 0.3      # [kg]
RING_SIZE = 0.5            # [m]


def ring_at(n: int) -> str:
    """cloth_ring.toml at n × n particles: its text with a [smoke] table for that size (load with smoke=True).

    As the file's own [smoke] does: spacing 0.5 m / (n − 1), mass 0.3 kg / n², drag 0.5 /s × mass,
    contact stiffness 3e4 × mass, normal damping 20 × mass, friction 100 × mass (ring), 20 × mass (ground).
    """
    text = (SCENARIOS / "cloth_ring.toml").read_text()
    text = text[:text.index("\n[smoke]")]
    m = RING_TOTAL_MASS / n**2

    def obstacle(head: str, friction: float) -> str:
        return (f"\n[[smoke.model.obstacles]]\n{head}\nstiffness = {3e4 * m!r}\nsmoothing = 0.004\n"
                f"damping = {20 * m!r}\nfriction = {friction!r}\n")
    return (text + f"\n[smoke]\nrows = {n}\ncols = {n}\nscale_keyframes = false\n"
            f"\n[smoke.model]\nspacing = {RING_SIZE / (n - 1)!r}\nmass = {m!r}\ndrag = {0.5 * m!r}\n"
            + obstacle('type = "torus"\ncenter = [0.0, 0.0, 0.5]\naxis = [0.0, 0.0, 1.0]\n'
                       'major_radius = 0.16\nminor_radius = 0.05', 100 * m)
            + obstacle('type = "ground"\nheight = 0.0', 20 * m))


def scenario(name: str):
    match = re.fullmatch(r"ring_(\d+)", name)
    if match:
        return scenario_from_text(ring_at(int(match.group(1))), source=f"cloth_ring at {name}", smoke=True,
                                      name=name)
    return ocp.load_scenario(SCENARIOS / f"{name}.toml", smoke=False)


def measure(name: str, scale: str, max_iter: int | None, time_limit: float | None = None) -> dict | None:
    sc = scenario(name)
    problem = sc.problem.replace(control_scale=scale).compile()
    solver = sc.solver("lbfgs", max_iter=max_iter, time_limit=time_limit)
    g0 = problem.gradient(None).ravel()
    seen = g0 if problem.scale is None else problem.scale * g0
    if scale != "none" and problem.scale is None:
        return None                                   # S = I here (e.g. "mass" with masses of 1): the "none" row
    sol = ocp.solve(problem, solver)
    return {"experiment": name, "scale": scale, "size": f"{problem.model.n_particles} × {problem.n_steps}",
            "n_controls": problem.n_controls, "max_iter": solver.max_iter, "iterations": sol.iterations,
            "evaluations": sol.n_evaluations, "wall_time": sol.wall_time,
            "time_per_iteration": sol.wall_time / max(sol.iterations, 1), "objective": sol.objective,
            "keyframe_errors": [float(e) for e in sol.keyframe_errors], "status": sol.status.name,
            "grad0": float(np.abs(g0).max()), "grad0_seen": float(np.abs(seen).max())}


HEADER = ("| experiment | particles × steps | scale | iterations (budget) | evaluations | wall [s] | s / iter "
          "| final φ | keyframe errors [m] | status | ‖s⊙∇φ(0)‖∞ |\n|---|---|---|---|---|---|---|---|---|---|---|")


def row(r: dict) -> str:
    errors = ", ".join(f"{e:.3g}" for e in r["keyframe_errors"])
    return (f"| {r['experiment']} | {r['size']} | {r['scale']} | {r['iterations']} ({r['max_iter']}) | "
            f"{r['evaluations']} | {r['wall_time']:.1f} | {r['time_per_iteration']:.2f} | {r['objective']:.4g} | "
            f"{errors} | {r['status']} | {r['grad0_seen']:.3g} |")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=EXPERIMENTS, default=list(EXPERIMENTS))
    parser.add_argument("--scales", nargs="+", choices=SCALES, default=list(SCALES))
    parser.add_argument("--max-iter", nargs="+", default=[], metavar="NAME=N",
                        help="iteration budgets per experiment (default: the scenario's; ring_30=100, ring_50=30)")
    parser.add_argument("--time-limit", nargs="+", default=[], metavar="NAME=S",
                        help="wall-time budgets [s] per experiment (default none)")
    parser.add_argument("--json", help="append every row as one JSON line to this file")
    args = parser.parse_args(argv)
    budgets = dict(DEFAULT_MAX_ITER)
    for item in args.max_iter:
        key, _, value = item.partition("=")
        if key not in EXPERIMENTS or not value.isdigit():
            parser.error(f"--max-iter takes NAME=N with NAME one of {', '.join(EXPERIMENTS)}, got {item!r}")
        budgets[key] = int(value)
    limits = {}
    for item in args.time_limit:
        key, _, value = item.partition("=")
        if key not in EXPERIMENTS or not value.replace(".", "", 1).isdigit():
            parser.error(f"--time-limit takes NAME=S with NAME one of {', '.join(EXPERIMENTS)}, got {item!r}")
        limits[key] = float(value)
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores", flush=True)
    print(HEADER, flush=True)
    for name in args.only:
        for scale in args.scales:
            r = measure(name, scale, budgets.get(name), limits.get(name))
            if r is None:
                print(f"| {name} | | {scale} | the same as none (S = I) | | | | | | | |", flush=True)
                continue
            print(row(r), flush=True)
            if args.json:
                with open(args.json, "a") as fh:
                    fh.write(json.dumps(r) + "\n")
    print(f"# load at the end {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
