"""Convergence of the two L-BFGS methods on the flock examples: scipy's L-BFGS-B vs the lean method.

Usage::

    python benchmarks/lbfgs_convergence.py [--scenario flock_shapes flock_path] [--max-iter 2000]
                                           [--time-limit 120] [--smoke]

For each scenario file in examples/scenarios, each method solves the problem
twice with the scenario's own solver settings (compiled, the default):

* with the scenario's ``max_iter`` (what ``python -m ocp run`` and the example
  script do): objective, keyframe errors, iterations, evaluations, wall time;
* to convergence (``--max-iter`` / ``--time-limit`` as caps, default gtol and
  ftol): the status and the iterations and evaluations it took, and the
  iterations each method needed to come within 1e-2, 1e-4 and 1e-6 (relative)
  of the lower of the two final objectives;
* ``--perturbations K``: the scenario's max_iter again from K more starts
  u0 = 1e-9 N · N(0, 1) (seeds 1…K) besides u0 = 0. The flock problems are
  nonconvex and their iterates chaotic: a perturbation far below anything
  visible moves the objective after 250 iterations by several per cent, for
  either method, so one run per method says little; the median over starts says more.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import ocp  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
METHODS = ("scipy", "lean")
LEVELS = (1e-2, 1e-4, 1e-6)


def iterations_to(history: np.ndarray, target: float) -> int | None:
    hit = np.nonzero(history <= target)[0]
    return int(hit[0]) if hit.size else None


def spread(scenario, problem, k: int) -> list[str]:
    rows = []
    for m in METHODS:
        objs, evals = [], []
        for seed in range(k + 1):
            u0 = None if seed == 0 else 1e-9 * np.random.default_rng(seed).normal(size=problem.n_controls)
            sol = ocp.solve(problem, scenario.solver(method=m), u0=u0)
            objs.append(sol.objective)
            evals.append(sol.n_evaluations)
        rows.append(f"| {scenario.name} | {m} | scenario max_iter, {k + 1} starts | median {np.median(objs):.6g} "
                    f"(min {min(objs):.6g}, max {max(objs):.6g}) | median evaluations {np.median(evals):.0f} |")
        print(rows[-1], flush=True)
    return rows


def run(name: str, max_iter: int, time_limit: float, smoke: bool, perturbations: int) -> list[str]:
    scenario = ocp.load_scenario(REPO / "examples" / "scenarios" / f"{name}.toml", smoke=smoke)
    problem = scenario.problem.compile()
    f0 = problem.objective(None)
    rows = []
    for m in METHODS:
        sol = ocp.solve(problem, scenario.solver(method=m))
        rows.append(f"| {name} | {m} | scenario max_iter | {sol.status.name} | {sol.iterations} / {sol.n_evaluations} "
                    f"| {sol.objective:.6g} | {np.max(sol.keyframe_errors):.4f} | {sol.wall_time:.2f} s | |")
        print(rows[-1], flush=True)
    full = {m: ocp.solve(problem, scenario.solver(method=m, max_iter=max_iter, time_limit=time_limit))
            for m in METHODS}
    best = min(s.objective for s in full.values())
    for m, sol in full.items():
        reach = [iterations_to(sol.history, best + tol * abs(best)) for tol in LEVELS]
        reach = " / ".join("–" if r is None else str(r) for r in reach)
        rows.append(f"| {name} | {m} | to convergence | {sol.status.name} | {sol.iterations} / {sol.n_evaluations} "
                    f"| {sol.objective:.6g} | {np.max(sol.keyframe_errors):.4f} | {sol.wall_time:.2f} s | {reach} |")
        print(rows[-1], flush=True)
    print(f"[{name}] n_controls {problem.n_controls}, φ(0) = {f0:.6g}", flush=True)
    if perturbations:
        global SPREAD
        SPREAD += spread(scenario, problem, perturbations)
    return rows


SPREAD: list[str] = []


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["flock_shapes", "flock_path"])
    ap.add_argument("--max-iter", type=int, default=2000)
    ap.add_argument("--time-limit", type=float, default=120.0)
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--perturbations", type=int, default=0)
    ap.add_argument("--skip-convergence", action="store_true", help="only the --perturbations runs")
    args = ap.parse_args(argv)
    head = ("| scenario | method | run | status | iterations / evaluations | objective | max keyframe error [m] "
            "| wall | iterations to within " + " / ".join(f"{t:g}" for t in LEVELS) + " of the best |\n"
            "|---|---|---|---|---|---|---|---|---|")
    print(head)
    rows = []
    for n in args.scenario:
        if args.skip_convergence:
            scenario = ocp.load_scenario(REPO / "examples" / "scenarios" / f"{n}.toml", smoke=args.smoke)
            SPREAD.extend(spread(scenario, scenario.problem.compile(), args.perturbations))
        else:
            rows += run(n, args.max_iter, args.time_limit, args.smoke, args.perturbations)
    if rows:
        print("\n" + head + "\n" + "\n".join(rows))
    if SPREAD:
        print("\n| scenario | method | runs | objective | evaluations |\n|---|---|---|---|---|\n" + "\n".join(SPREAD))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
