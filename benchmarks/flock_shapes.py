"""Issue 13, point 3: does a flock of 100 form its shapes within 250 L-BFGS iterations?

For each shape scenario (``examples/scenarios/flock_shapes.toml``: a square, then a
cross; ``examples/scenarios/flock_letters.toml``: a T, then a ring), each start
(the flock's ``[model] seed``, which draws its wander force and the jitter of its
initial lattice, and optionally another initial velocity) and each variant of the
shape penalty, solve with the scenario's own solver settings (L-BFGS, 250
iterations, generated C) and print a table: iterations, status, wall time and the
share of agents within 0.1 m of each keyframe's region (measured with
``ShapeKeyframe.distance``, the Euclidean distance to the region as drawn, never
to the margin-shrunk target), and the worst of them.

Variants rewrite the shape keyframe tables of the scenario text before it is
loaded, so they are exactly what a scenario file can say:

* ``shipped``: the scenario file as it is.
* ``default``: every optional shape key removed (``fill``, ``margin``): what
  ``ShapeKeyframe(step, polygon)`` gives.
* ``quadratic``: ``margin = 0``, ``fill = 0``: the zero-inside, quadratic-outside
  penalty of the seed (the default before issue 13).
* ``margin=δ``, ``fill=f``, or both (``margin=0.1,fill=0.5``).
* ``staged``: continuation through ``[[stages]]``: 100 iterations on the first
  keyframe alone, then 150 on all of them (250 in all; combine it with the others,
  e.g. ``quadratic,staged``).
* ``starts=K``: multi-start, K solves of 250 / K iterations each (from u0 = 0 and
  from K − 1 random controls of 0.05 N), keeping the lowest φ.

    python benchmarks/flock_shapes.py                                  # everything (about 30 solves)
    python benchmarks/flock_shapes.py --scenario flock_shapes --seeds 0 1 2 --variants default quadratic
    python benchmarks/flock_shapes.py --quick                          # smoke size, one seed
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import time
import tomllib
from pathlib import Path

import numpy as np

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import ocp  # noqa: E402
from ocp.batch.sweep import dumps  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = {"flock_shapes": ROOT / "examples" / "scenarios" / "flock_shapes.toml",
             "flock_letters": ROOT / "examples" / "scenarios" / "flock_letters.toml"}
VARIANTS = ("shipped", "default", "quadratic", "fill=0.5", "margin=0.1", "margin=0.2")
#: The optional keys of a shape table that a variant sets or removes.
SHAPE_OPTIONS = ("fill", "margin")
#: Keys a variant may also set on every shape table (they are not removed by "default").
OTHER_KEYS = ("weight",)
STAGED_FIRST = 100  # iterations of the first stage of the "staged" variant (of the 250 in all)
PERTURBATION = 0.05  # [N]: standard deviation of the perturbed starts of the "starts=K" variant
TOLERANCE = 0.1  # [m]: an agent counts as in the shape when it is this close to the region


def variant_text(text: str, variant: str, seed: int, velocity: list[float] | None) -> str:
    """The scenario ``text`` with the start (seed, initial velocity) and the variant's shape keys."""
    doc = tomllib.loads(text)
    doc = copy.deepcopy(doc)
    doc.setdefault("model", {})["seed"] = int(seed)
    if velocity is not None:
        doc.setdefault("initial_state", {})["velocity"] = [float(v) for v in velocity]
    tokens = variant.split(",")
    if "shipped" in tokens:
        return dumps(doc)
    settings = {}
    for token in tokens:
        key, _, value = token.partition("=")
        if token == "quadratic":
            settings.update(fill=0.0, margin=0.0)
        elif token == "staged":     # continuation: the first keyframe alone, then all of them
            doc["stages"] = [{"name": "first keyframe", "keyframes": [1], "max_iter": STAGED_FIRST}]
            doc.setdefault("solver", {})["max_iter"] = doc.get("solver", {}).get("max_iter", 250) - STAGED_FIRST
        elif key == "starts":       # multi-start: handled by run_one
            pass
        elif key in SHAPE_OPTIONS + OTHER_KEYS and value:
            settings[key] = float(value)
        elif token != "default":
            raise SystemExit(f"unknown variant {variant!r}: give shipped, or default, quadratic, staged and "
                             f"key=value pairs of {', '.join(SHAPE_OPTIONS + OTHER_KEYS)} joined by commas")
    for table in doc.get("keyframes", []):
        if table.get("type") == "shape":
            for key in SHAPE_OPTIONS:
                table.pop(key, None)
            table.update(settings)
    return dumps(doc)


def run_one(name: str, variant: str, seed: int, velocity, smoke: bool, max_iter: int | None) -> dict:
    """Solve one case; return the row of the table."""
    text = variant_text(SCENARIOS[name].read_text(), variant, seed, velocity)
    scenario = ocp.scenario.scenario_from_text(text, source=f"{name}[{variant}, seed {seed}]", smoke=smoke,
                                      check_smoke=False)
    problem = scenario.problem
    options = {} if max_iter is None else {"max_iter": max_iter}
    starts = [int(t.partition("=")[2]) for t in variant.split(",") if t.startswith("starts=")]
    start = time.perf_counter()
    if starts:      # multi-start: K solves sharing the budget, from u0 = 0 and K − 1 perturbed starts
        k = starts[0]
        budget = (max_iter or scenario.solver().max_iter) // k
        rng = np.random.default_rng(seed)
        solutions = [ocp.solve(problem, scenario.solver(max_iter=budget),
                               u0=None if j == 0 else PERTURBATION * rng.standard_normal(problem.u_shape))
                     for j in range(k)]
        sol = min(solutions, key=lambda s: s.objective)
        iterations = sum(s.iterations for s in solutions)
    else:
        stages, u0 = ocp.scenario.solve_stages(scenario, **options)
        sol = ocp.solve(problem, scenario.solver(**options), u0=u0)
        iterations = sol.iterations + sum(s.iterations for s in stages)
    wall = time.perf_counter() - start
    shares = [float(np.mean(kf.distance(sol.x[kf.step]) <= TOLERANCE)) for kf in problem.keyframes
              if isinstance(kf, ocp.ShapeKeyframe)]
    worst = max(float(kf.distance(sol.x[kf.step]).max()) for kf in problem.keyframes
                if isinstance(kf, ocp.ShapeKeyframe))
    return {"scenario": name, "seed": seed, "velocity": velocity, "variant": variant,
            "iterations": iterations, "status": sol.status.name, "wall": wall,
            "shares": shares, "worst": worst}


def print_row(row: dict) -> None:
    start = f"seed {row['seed']}" + ("" if row["velocity"] is None else f", v0 {row['velocity']}")
    shares = " | ".join(f"{100 * s:.0f} %" for s in row["shares"])
    print(f"| {row['scenario']} | {start} | {row['variant']} | {row['iterations']} | {row['status']} | "
          f"{row['wall']:.1f} | {shares} | {100 * min(row['shares']):.0f} % | {row['worst']:.3f} |", flush=True)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", choices=sorted(SCENARIOS), default=sorted(SCENARIOS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--velocity", nargs=2, type=float, default=None,
                    help="initial velocity [m/s] instead of the scenario's (another kind of start)")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--max-iter", type=int, default=None, help="default: the scenario's (250)")
    ap.add_argument("--smoke", action="store_true", help="the scenarios' smoke sizes")
    ap.add_argument("--quick", action="store_true", help="smoke sizes, seed 0, variants shipped and default")
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.variants, args.smoke = [0], ["shipped", "default"], True
    load = os.getloadavg()
    print(f"# flock shapes: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; within = within {TOLERANCE} m of the region")
    print("| scenario | start | variant | iterations | status | wall [s] | within, keyframe 1 | 2 | worst keyframe "
          "| farthest agent [m] |")
    print("|---|---|---|---:|---|---:|---:|---:|---:|---:|")
    rows = []
    for name in args.scenario:
        for seed in args.seeds:
            for variant in args.variants:
                row = run_one(name, variant, seed, args.velocity, args.smoke, args.max_iter)
                print_row(row)
                rows.append(row)
    load = os.getloadavg()
    print(f"# load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    return rows


if __name__ == "__main__":
    main()
