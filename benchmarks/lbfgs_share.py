"""The optimiser's own share of an L-BFGS iteration: scipy's L-BFGS-B vs the lean method.

Usage::

    python benchmarks/lbfgs_share.py [--scenario cloth-20 cloth-50 flock-100] [--iterations 25]
                                     [--repeats 3] [--history 10] [--method scipy lean]
                                     [--cpu] [--json FILE]

Each scenario is built by ``benchmarks/run.py``'s ``build`` (the same problems as
the main benchmark), compiled (codegen, the default), and solved with
``ocp.LBFGS(max_iter=K, method=m)`` for m = "scipy" and "lean", the two
methods alternating for ``--repeats`` rounds (medians reported; a load spike on
the shared machine hits both alike). The solves take no callback, as in
``benchmarks/run.py`` (a callback receives a copy of u per iteration).

Reported per method:

* share = ``stats["time_optimizer"] / wall_time``, the figure of the benchmark
  target (wall time not spent inside φ / dφ/du evaluations; it includes the
  tracker's bookkeeping, the set-up and the final simulation of the returned controls);
* optimiser time per iteration = ``stats["time_optimizer"] / iterations``;
* evaluations per iteration, wall time per evaluation and per iteration.

All timings are wall clock, as in ``stats`` (``--cpu``: process CPU time, the
tracker's clock replaced); BLAS is pinned to one thread. To compare two versions
of the library, run this script alternately with each tree first on PYTHONPATH
and ``--json``; the JSON names the ``ocp`` it measured.

Last, the floor of the share: one direction −H g with a full memory of m pairs
(the two passes over the stored vectors that every L-BFGS iteration makes)
against one evaluation, CPU time, alternating, and the same direction's
bandwidth floor (bytes moved / the bandwidth of a numpy copy; :func:`direction_floor`).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import run as bench  # benchmarks/run.py, beside this script: sets the BLAS thread environment before numpy loads

# isort: split
import numpy as np

import ocp

METHODS = ("scipy", "lean")


def one_solve(compiled, method: str, iterations: int, history: int) -> dict:
    """One solve as benchmarks/run.py times it (no callback: a callback receives a copy of u
    per iteration, which the library makes only for callbacks)."""
    solver = ocp.LBFGS(max_iter=iterations, history_length=history, method=method, codegen=True)
    cpu = time.process_time()
    sol = ocp.solve(compiled, solver)
    cpu = time.process_time() - cpu
    st = sol.stats
    its = max(sol.iterations, 1)
    return {"method": method, "iterations": sol.iterations, "evaluations": sol.n_evaluations,
            "status": sol.status.name, "objective": sol.objective, "wall": sol.wall_time, "cpu": cpu,
            "share": st["time_optimizer"] / sol.wall_time, "opt_per_it": st["time_optimizer"] / its,
            "evals_per_it": sol.n_evaluations / its,
            "per_eval": st["time_evaluation"] / max(sol.n_evaluations, 1)}


def measure(name: str, iterations: int, repeats: int, history: int, methods=METHODS,
            passes: bool = False) -> dict:
    problem, _, spec = bench.build(name)
    compiled = problem.compile()
    ocp.solve(compiled, ocp.LBFGS(max_iter=1, codegen=True))        # warm-up (loads the library)
    runs = {m: [] for m in methods}
    for _ in range(repeats):
        for m in methods:
            runs[m].append(one_solve(compiled, m, iterations, history))
            r = runs[m][-1]
            print(f"[{name}] {m:>8}: {r['iterations']} it / {r['evaluations']} ev, share {100 * r['share']:.1f} %, "
                  f"opt {1e3 * r['opt_per_it']:.2f} ms/it, {1e3 * r['per_eval']:.1f} ms/eval", flush=True)
    out = {"scenario": name, "n_controls": spec["n_controls"], "methods": list(methods)}
    for m, rs in runs.items():
        out[m] = {k: (float(np.median([r[k] for r in rs])) if isinstance(rs[0][k], float) else rs[0][k])
                  for k in rs[0]}
    out["floor"] = direction_floor(compiled, history, max(5 * repeats, 9))
    if passes:
        out["passes"] = pass_profile(compiled, history, max(10 * repeats, 20))
        print(pass_table(name, spec["n_controls"], out["passes"]), flush=True)
    return out


def copy_bandwidth(n_bytes: int, repeats: int = 9) -> float:
    """Memory bandwidth [bytes/s]: median of np.copyto between two preallocated arrays of
    ``n_bytes`` (read + write = 2 × n_bytes moved; the pages touched beforehand)."""
    a, b = np.ones(n_bytes // 8), np.zeros(n_bytes // 8)
    np.copyto(b, a)
    times = []
    for _ in range(repeats):
        c = time.process_time()
        np.copyto(b, a)
        times.append(time.process_time() - c)
    return 2 * a.nbytes / max(float(np.median(times)), 1e-9)


def direction_floor(compiled, history: int, repeats: int) -> dict:
    """CPU time of one direction −H g with a full memory of m pairs against one evaluation, alternately,
    and the bandwidth floor of that direction.

    The direction (two matrix–vector passes over the 2m stored n-vectors and the m×m
    algebra, :meth:`ocp.solvers.lbfgs_memory.Memory.direction`) is the part of an
    iteration that no implementation of L-BFGS with m pairs avoids; alternating it
    with an evaluation leaves the caches as a solve does. Pairs: s random, y = D s with
    D diagonal in [1, 10] (positive curvature, so all m are kept). The floor: the bytes
    the two passes must read (2 × 2m × n × 8, plus g and d) at the bandwidth of a numpy
    copy of the same size.
    """
    from ocp.solvers.lbfgs_memory import Memory, workspace

    rng = np.random.default_rng(0)
    u = bench.controls(compiled)
    n = u.size
    memory = Memory(history, n)
    diag = rng.uniform(1.0, 10.0, size=n)
    _, g = compiled.objective_and_gradient(u)
    g = np.ascontiguousarray(g, float).reshape(-1)
    d = workspace(n)
    for _ in range(history + 1):
        memory.direction(g, out=d)
        s = rng.normal(size=n)
        memory.push(1.0, s, g + diag * s, g)
    t_eval, t_dir = [], []
    for _ in range(repeats):
        c = time.process_time()
        compiled.objective_and_gradient(u)
        t_eval.append(time.process_time() - c)
        c = time.process_time()
        memory.direction(g, out=d)
        t_dir.append(time.process_time() - c)
    moved = (2 * 2 * memory.count + 3) * n * 8           # Z read twice, g twice, d written once
    bandwidth = copy_bandwidth(2 * memory.count * n * 8)
    return {"pairs": memory.count, "eval": float(np.median(t_eval)), "direction": float(np.median(t_dir)),
            "bytes": moved, "bandwidth": bandwidth, "bandwidth_floor": moved / bandwidth}


def pass_profile(compiled, history: int, repeats: int) -> dict:
    """CPU time of every n-vector pass of one lean iteration (first trial accepted, full memory, m pairs),
    the separate operations of the unfused loop against the fused passes, each iteration after
    an evaluation (which leaves the caches as a solve does), the two orders alternating.

    Returns {pass name: median seconds}; names starting "old:" are the unfused loop's
    operations, "new:" the fused ones.
    """
    from scipy.linalg import blas

    from ocp._buffers import all_finite
    from ocp.solvers.lbfgs_memory import Memory, workspace
    from ocp.solvers.lbfgs_passes import direction_pass, finite_slope, pair_pass

    rng = np.random.default_rng(0)
    u = bench.controls(compiled)
    n = u.size
    call = compiled._call("objective_gradient")
    memory = Memory(history, n)
    diag = rng.uniform(1.0, 10.0, size=n)
    g = np.array(call(u, compiled.parameters)[1])
    d, x, trial, best, g_new = (workspace(n) for _ in range(5))
    x[:] = u
    for _ in range(history + 1):
        memory.direction(g, out=d)
        s = rng.normal(size=n)
        memory.push(1.0, s, g + diag * s, g)
    Zu = memory.Z[:2 * memory.used]
    coef = 1e-3 * rng.normal(size=2 * memory.used)
    r = memory.spare
    S, Y = memory.S[r], memory.Y[r]
    ddot, daxpy, idamax = blas.ddot, blas.daxpy, blas.idamax
    old = {"old: finite test of g₊ (sum)": lambda: all_finite(g_new),
           "old: copy of the best u": lambda: np.copyto(best, trial),
           "old: slope g₊ᵀd": lambda: ddot(g_new, d),
           "old: s = t d": lambda: np.multiply(d, 0.5, out=S),
           "old: y = g₊ − g": lambda: np.subtract(g_new, g, out=Y),
           "old: sᵀy, yᵀy, sᵀs": lambda: (ddot(S, Y), ddot(Y, Y), ddot(S, S)),
           "old: ‖g₊‖∞": lambda: idamax(g_new),
           "direction pass 1: Zᵀg": lambda: Zu @ g,
           "old: d = −γ g": lambda: np.multiply(g, -0.5, out=d),
           "old: pass 2, d += Zᵀc (dgemv)": lambda: blas.dgemv(1.0, Zu.T, coef, beta=1.0, y=d, overwrite_y=1),
           "old: slope gᵀd": lambda: ddot(g, d),
           "old: trial = x + t d (copy, daxpy)": lambda: (np.copyto(trial, x), daxpy(d, trial, a=1.0))}
    new = {"new: slope g₊ᵀd (also the finite test)": lambda: finite_slope(g_new, d),
           "new: pair pass (s, y, sᵀy, yᵀy, sᵀs, ‖g₊‖∞)":
           lambda: pair_pass(memory.parts, g_new, g, d, 0.5, S, Y),
           "direction pass 1: Zᵀg": lambda: Zu @ g,
           "new: pass 2 (dgemv) + blocked −γ g, gᵀd, trial point":
           lambda: direction_pass(memory.parts, Zu, coef, g, 0.5, d, x, trial, 1.0)}
    times: dict[str, list[float]] = {}
    for k in range(repeats):
        for ops in ((old, new) if k % 2 == 0 else (new, old)):
            call(trial, compiled.parameters, out=(np.empty(1), g_new))      # an evaluation between
            for name, op in ops.items():
                c = time.process_time()
                op()
                times.setdefault(name, []).append(time.process_time() - c)
    return {name: float(np.median(v)) for name, v in times.items()}


def pass_table(name: str, n: int, profile: dict) -> str:
    old = sum(v for k, v in profile.items() if not k.startswith("new:"))
    new = sum(v for k, v in profile.items() if not k.startswith("old:"))
    t = (f"\nOne lean iteration's n-vector passes at {name} (n = {n}), CPU ms, median, after an evaluation:\n\n"
         "| pass | ms |\n|---|---|\n")
    t += "".join(f"| {k} | {1e3 * v:.3f} |\n" for k, v in profile.items())
    return t + f"| **unfused total** | **{1e3 * old:.2f}** |\n| **fused total** | **{1e3 * new:.2f}** |\n"


def table(results: list[dict], iterations: int, repeats: int, history: int, cpu: bool = False) -> str:
    t = (f"L-BFGS, {iterations} iterations, history m = {history}, compiled φ/∇φ; median of {repeats} "
         f"alternating rounds, {'process CPU time' if cpu else 'wall clock'}.\n\n"
         "| scenario (n_controls) | method | iterations / evaluations | evaluations per iteration "
         "| ms per evaluation | wall ms per iteration | optimiser ms per iteration | **share** |\n"
         "|---|---|---|---|---|---|---|---|\n")
    for r in results:
        for m in r["methods"]:
            x = r[m]
            t += (f"| {r['scenario']} ({r['n_controls']}) | {m} | {x['iterations']} / {x['evaluations']} "
                  f"| {x['evals_per_it']:.2f} | {1e3 * x['per_eval']:.1f} "
                  f"| {1e3 * x['wall'] / max(x['iterations'], 1):.1f} | {1e3 * x['opt_per_it']:.2f} "
                  f"| **{100 * x['share']:.1f} %** |\n")
    t += ("\nThe floor: CPU time of one direction with a full memory (m pairs: two passes over the 2m "
          "stored n-vectors) against one evaluation, alternating, median; its bandwidth floor = bytes the "
          "two passes move / the bandwidth of a numpy copy of the stored vectors' size; share floor = "
          "direction / (direction + evaluations per iteration × evaluation), with the lean run's "
          "evaluations per iteration.\n\n| scenario (n_controls) | pairs | stored vectors [MiB] "
          "| direction [ms CPU] | bandwidth [GB/s] | bandwidth floor [ms] | evaluation [ms CPU] "
          "| evaluations per iteration | **share floor** |\n|---|---|---|---|---|---|---|---|---|\n")
    for r in results:
        f = r["floor"]
        epi = r["lean"]["evals_per_it"] if "lean" in r else 1.0
        share = f["direction"] / (f["direction"] + epi * f["eval"])
        mib = 2 * f["pairs"] * r["n_controls"] * 8 / 2 ** 20
        t += (f"| {r['scenario']} ({r['n_controls']}) | {f['pairs']} | {mib:.0f} "
              f"| {1e3 * f['direction']:.2f} | {f['bandwidth'] / 1e9:.1f} | {1e3 * f['bandwidth_floor']:.2f} "
              f"| {1e3 * f['eval']:.1f} | {epi:.2f} | **{100 * share:.1f} %** |\n")
    return t


def cpu_clock() -> None:
    """Make the solvers' Tracker time everything (evaluations, wall_time) by process CPU time.

    On the shared machine the wall time of a memory-bound pass and of a compute-bound
    evaluation are inflated unequally by other jobs; CPU time is not (it still feels
    their effect on the caches and the memory bandwidth).
    """
    import types

    import ocp.solvers.tracking as tracking
    tracking.time = types.SimpleNamespace(perf_counter=time.process_time)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["cloth-20", "cloth-50"], choices=bench.SCENARIOS)
    ap.add_argument("--iterations", type=int, default=25)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--history", type=int, default=10)
    ap.add_argument("--cpu", action="store_true",
                    help="time the solves by process CPU time instead of the wall clock (a loaded machine)")
    ap.add_argument("--method", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--json", help="also write the medians to this JSON file")
    ap.add_argument("--passes", action="store_true",
                    help="also time every n-vector pass of one iteration, unfused against fused")
    args = ap.parse_args(argv)
    if args.cpu:
        cpu_clock()
    results = [measure(n, args.iterations, args.repeats, args.history, tuple(args.method), args.passes)
               for n in args.scenario]
    if args.json:
        Path(args.json).write_text(json.dumps({"results": results, "load": os.getloadavg(),
                                               "ocp": ocp.__file__}, indent=1))
    print()
    print(table(results, args.iterations, args.repeats, args.history, args.cpu))
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"load average at the end: {load}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
