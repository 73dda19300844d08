"""Issue 12: the checkpointed gradient on long horizons, against the stored sweep.

Usage::

    python benchmarks/long_horizon.py [--case cloth-20x20000 cloth-50x2000 ...] [--repeats 3]
    python benchmarks/long_horizon.py --flock-solve [--flock-steps 10000] [--budget-mib 64]

Cases ``cloth-<n>x<N>``: the benchmark cloth of ``benchmarks/run.py`` (``Cloth.grid(n, n)``,
dt = 0.01 s, one StateKeyframe at step N, α = 1e-6) over N steps, compiled, once with
``checkpoints=0`` (every state stored) and once with ``checkpoints=⌈√N⌉``. For each: CPU
time of one φ + ∇φ through the public API (median of ``--repeats`` interleaved rounds
after a warm-up), the peak extra RSS of one gradient in a fresh subprocess (as
``run.py`` measures it), the work vector CasADi asks for (``sz_w``), and the largest
gradient difference between the two. Sizes compared: u (n_controls·8 bytes), the stored
trajectory ((N+1)·n_state·8) and the checkpoints (K+1 states).

``--flock-solve``: ``models.Flock(100, dim=2, seed=0)`` over ``--flock-steps`` steps of
dt = 0.1 s with centre-of-mass keyframes at N/2 and N, solved by ``ocp.LBFGS(max_iter=…)``
under ``memory_budget = --budget-mib`` MiB (``checkpoints="auto"``): which sweep "auto" chose,
the stored sweep's work vector it avoided, the peak RSS of the solve and its result.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run  # noqa: E402  (THREAD_ENV, controls, round_robin, measure_memory)

import models  # noqa: E402
import ocp  # noqa: E402
from ocp.rollout import stored_sweep_bytes  # noqa: E402


def cloth_case(n: int, n_steps: int, checkpoints) -> ocp.KeyframeProblem:
    model = models.Cloth.grid(n, n)
    x0, v0 = model.initial_state()
    kf = ocp.StateKeyframe(step=n_steps, x=x0 + 0.1, weight=1.0)
    return ocp.KeyframeProblem(model, x0, v0, n_steps, 0.01, [kf], alpha=1e-6, checkpoints=checkpoints)


def measure_case(n: int, n_steps: int, repeats: int, stored: bool = True) -> dict:
    """Both sweeps (or, ``stored=False``, only the checkpointed one) of the cloth case n×n over N steps."""
    k = int(np.ceil(np.sqrt(n_steps)))
    out = {"case": f"cloth-{n}x{n_steps}", "K": k}
    compiled, grads = {}, {}
    for label, ck in (("stored", 0), ("checkpointed", k))[0 if stored else 1:]:
        t = time.perf_counter()
        problem = cloth_case(n, n_steps, ck)
        out[f"{label}_build"] = time.perf_counter() - t
        t = time.perf_counter()
        compiled[label] = problem.compile()
        out[f"{label}_compile"] = time.perf_counter() - t
        out[f"{label}_sz_w"] = 8 * compiled[label].graph.objective_gradient.sz_w()
        print(f"[{out['case']}] {label}: built {out[f'{label}_build']:.1f} s, compiled "
              f"{out[f'{label}_compile']:.1f} s", flush=True)
    u = run.controls(compiled["checkpointed"])
    for label, c in compiled.items():
        grads[label] = c.objective_and_gradient(u)[1]
    times = run.round_robin({label: (lambda c=c: c.objective_and_gradient(u)) for label, c in compiled.items()},
                            repeats)
    for label, c in compiled.items():
        out[f"{label}_time"] = times[label]
        out[f"{label}_peak"] = run.measure_memory(out["case"], "c-api", c, u)["peak_extra"]
    if stored:
        g = grads["stored"]
        out["max_rel_diff"] = float(np.max(np.abs(grads["checkpointed"] - g)) / np.max(np.abs(g)))
    problem = compiled["checkpointed"]
    out |= {"u_bytes": 8 * problem.n_controls, "trajectory_bytes": run.trajectory_bytes(problem),
            "checkpoint_bytes": 8 * problem.model.n_state * len(compiled["checkpointed"].segments)}
    return out


def _mb(b):
    return f"{b / 2**20:.1f} MiB"


def case_table(results: list[dict]) -> str:
    t = ("| case | sweep | CPU per φ+∇φ | peak RSS of one ∇φ | sz_w | peak / (3·u + checkpoints) |\n"
         "|---|---|---|---|---|---|\n")
    for r in results:
        limit = 3 * r["u_bytes"] + r["checkpoint_bytes"]
        for label in ("stored", "checkpointed"):
            if f"{label}_time" not in r:
                continue
            sweep = "stored" if label == "stored" else f"checkpointed, K = {r['K']}"
            t += (f"| {r['case']} | {sweep} | {run._ms(r[f'{label}_time'])} | {_mb(r[f'{label}_peak'])} | "
                  f"{_mb(r[f'{label}_sz_w'])} | {r[f'{label}_peak'] / limit:.2f} |\n")
    t += "\n| case | u | stored trajectory | checkpoints | time checkpointed / stored | peak checkpointed / stored " \
         "| gradient difference (rel. to max) |\n|---|---|---|---|---|---|---|\n"
    for r in results:
        if "stored_time" not in r:
            t += (f"| {r['case']} | {_mb(r['u_bytes'])} | {_mb(r['trajectory_bytes'])} | "
                  f"{_mb(r['checkpoint_bytes'])} | (stored sweep not built) | | |\n")
            continue
        t += (f"| {r['case']} | {_mb(r['u_bytes'])} | {_mb(r['trajectory_bytes'])} | {_mb(r['checkpoint_bytes'])} | "
              f"{r['checkpointed_time'] / r['stored_time']:.2f}× | {r['checkpointed_peak'] / r['stored_peak']:.2f}× | "
              f"{r['max_rel_diff']:.0e} |\n")
    return t


def flock_solve(n_steps: int, budget_mib: float, iterations: int) -> str:
    flock = models.Flock(100, dim=2, seed=0)
    x0, v0 = flock.initial_state(velocity=(0.5, 0.0))
    kfs = [ocp.CenterOfMassKeyframe(n_steps // 2, x0.mean(axis=0) + [20.0, 5.0]),
           ocp.CenterOfMassKeyframe(n_steps, x0.mean(axis=0) + [40.0, 0.0])]
    t = time.perf_counter()
    problem = ocp.KeyframeProblem(flock, x0, v0, n_steps, 0.1, kfs, alpha=1e-3, memory_budget=budget_mib * 2**20)
    build = time.perf_counter() - t
    estimate = stored_sweep_bytes(problem.model.n_state, n_steps)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    sol = ocp.solve(problem, ocp.LBFGS(max_iter=iterations))
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    sweep = "stored" if problem.segments is None else f"checkpointed, {len(problem.segments) - 1} segments"
    work = 8 * problem.graph.objective_gradient.sz_w()
    lines = [f"flock-100 over {n_steps} steps (dt = 0.1 s, {problem.n_controls} controls), memory_budget = "
             f"{budget_mib:g} MiB: checkpoints='auto' chose the {sweep} sweep (stored trajectory "
             f"{_mb(run.trajectory_bytes(problem))}, the stored sweep's estimated work {_mb(estimate)}; "
             f"the gradient's work vector {_mb(work)}).",
             f"build {build:.1f} s; {sol.summary()}",
             f"max RSS of the process before / after the solve: {_mb(rss0)} / {_mb(rss1)}; "
             f"{sol.wall_time / max(sol.n_evaluations, 1):.2f} s wall per evaluation."]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", nargs="*", default=["cloth-20x20000", "cloth-50x2000"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--checkpointed-only", action="store_true",
                    help="skip the stored sweep (CasADi needs minutes to build a 20,000-step mapaccum)")
    ap.add_argument("--flock-solve", action="store_true")
    ap.add_argument("--flock-steps", type=int, default=10000)
    ap.add_argument("--budget-mib", type=float, default=64.0)
    ap.add_argument("--iterations", type=int, default=10)
    args = ap.parse_args(argv)
    if args.flock_solve:
        print(flock_solve(args.flock_steps, args.budget_mib, args.iterations))
        return 0
    results = []
    for case in args.case:
        n, n_steps = case.removeprefix("cloth-").split("x")
        results.append(measure_case(int(n), int(n_steps), args.repeats, stored=not args.checkpointed_only))
    print(case_table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
