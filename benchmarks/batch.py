"""Batches on Dask against one solve after another in one process (``python benchmarks/batch.py``).

The batch is 8 smoke scenarios: examples/scenarios/flock_path.toml and
flock_shapes.toml with ``[model] seed`` = 1..4 each, solved with their own
smoke settings (L-BFGS on generated C, pictures off). Both sides run exactly
:func:`ocp.batch.run_task` (build from text, compile (a cache hit after the
warm-up), solve, save the result), so the difference is where it runs:

* **one process**: the 8 tasks one after another in this process;
* **2 workers**: a LocalCluster of 2 one-thread worker processes on 127.0.0.1
  (started once; its start-up and the first, cold batch are reported apart).

Rounds alternate between the two after a warm-up of each, the median of
``--repeats`` is reported, and the ratio is taken in one process. The overhead
rows: a round trip of a trivial task carrying a Task (scheduler and
serialisation), the client's time per task minus the worker's own, and the
build time of a task whose generated C is a cache hit.
``--size full`` runs the full-size scenarios instead (seconds per task).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from distributed import Client, LocalCluster, wait

from ocp.batch import Case, dumps, run_task, tasks_for
from ocp.batch.sweep import set_key

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("flock_path", "flock_shapes")


def make_tasks(smoke: bool, max_iter: int | None) -> list:
    import tomllib

    cases = []
    for name in SCENARIOS:
        base = tomllib.loads((ROOT / "examples" / "scenarios" / f"{name}.toml").read_text())
        for seed in range(1, 5):
            doc = dict(base, name=f"{name}_seed-{seed}")
            doc["model"] = dict(doc["model"])
            set_key(doc, "model.seed", seed)
            cases.append(Case(name=doc["name"], text=dumps(doc), source=f"{name} seed {seed}"))
    return tasks_for(cases, smoke=smoke, max_iter=max_iter, pictures=False)


def sequential(tasks, out) -> tuple[float, list]:
    t0 = time.perf_counter()
    records = [run_task(task, out) for task in tasks]
    return time.perf_counter() - t0, records


def on_dask(client, tasks, out) -> tuple[float, list]:
    t0 = time.perf_counter()
    futures = [client.submit(run_task, task, out, pure=False) for task in tasks]
    records = [f.result() for f in futures]
    return time.perf_counter() - t0, records


def round_trip(client, task, n: int = 100) -> float:
    """Seconds per trivial task (its argument a Task with the scenario text), n at once, through the scheduler."""
    wait(client.map(_touch, [task] * 10, pure=False))  # warm-up
    t0 = time.perf_counter()
    futures = client.map(_touch, [task] * n, pure=False)
    wait(futures)
    return (time.perf_counter() - t0) / n


def _touch(task) -> int:
    return len(task.text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", choices=("smoke", "full"), default="smoke")
    parser.add_argument("--max-iter", type=int, default=None, help="override the scenarios' iteration limit")
    args = parser.parse_args()
    tasks = make_tasks(args.size == "smoke", args.max_iter)
    out = tempfile.mkdtemp(prefix="batch-bench-")
    os.environ.setdefault("OCP_CACHE_DIR", str(Path(out) / "cache"))

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=":0", silence_logs=40)
    client = Client(cluster)
    t_start = time.perf_counter() - t0
    t_seq_cold, _ = sequential(tasks, out)  # compiles every structure once (the cache is shared)
    t_cold, _ = on_dask(client, tasks, out)  # workers import ocp and load the libraries
    seq, par, records = [], [], []
    for _ in range(args.repeats):
        t, _ = sequential(tasks, out)
        seq.append(t)
        t, recs = on_dask(client, tasks, out)
        par.append(t)
        records.extend(recs)
    trip = round_trip(client, tasks[0])
    client.close()
    cluster.close()

    t_seq, t_par = statistics.median(seq), statistics.median(par)
    worker = statistics.median(r["time_task"] for r in records)
    solve = statistics.median(r["wall_time"] for r in records)
    build = statistics.median(r["time_build"] for r in records)
    hits = sum(bool(r.get("cache_hit")) for r in records)
    n = len(tasks)
    print(f"{n} {args.size} tasks ({', '.join(SCENARIOS)} x seeds 1-4), median of {args.repeats}, "
          f"load {os.getloadavg()[0]:.2f} / {os.cpu_count()} cores")
    print()
    print("| what | time [s] | per task [ms] | speed-up |")
    print("|---|---:|---:|---:|")
    print(f"| one process, one after another | {t_seq:.3f} | {1e3 * t_seq / n:.1f} | 1.00 |")
    print(f"| 2 local workers (warm) | {t_par:.3f} | {1e3 * t_par / n:.1f} | {t_seq / t_par:.2f} |")
    print(f"| 2 local workers, first batch (cold workers) | {t_cold:.3f} | {1e3 * t_cold / n:.1f} | "
          f"{t_seq / t_cold:.2f} |")
    print(f"| 2 local workers incl. cluster start-up ({t_start:.2f} s) and cold batch | {t_start + t_cold:.3f} | "
          f"{1e3 * (t_start + t_cold) / n:.1f} | {t_seq / (t_start + t_cold):.2f} |")
    print(f"| one process, first pass (compiles each structure) | {t_seq_cold:.3f} | "
          f"{1e3 * t_seq_cold / n:.1f} | |")
    print()
    print("| overhead | ms |")
    print("|---|---:|")
    print(f"| trivial task carrying a Task, 100 at once (scheduler + serialisation) | {1e3 * trip:.2f} |")
    print(f"| one task on a worker: whole run_task (median) | {1e3 * worker:.1f} |")
    print(f"| of which the solve | {1e3 * solve:.1f} |")
    print(f"| of which build from text + compile on a cache hit ({hits}/{len(records)} hits) | {1e3 * build:.1f} |")
    print(f"| 2-worker batch time per task minus the ideal (one-process time / 2) | "
          f"{1e3 * (t_par - t_seq / 2) / n:.1f} |")


if __name__ == "__main__":
    main()
