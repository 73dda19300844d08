"""Issue 12: two threads for the pair / spring map of one step, in generated C.

Usage::

    python benchmarks/threads.py [--scenario cloth-50 flock-100] [--repeats 5]

The models lift their spring (cloth) and pair (flock) kernels over all pairs with
``models.kernels.lift_pairs``, a serial ``Function.map``. Here the scenarios of
``benchmarks/run.py`` are rebuilt with that map as ``kernel.map(n_pairs, "thread", 2)``
(CasADi generates POSIX-thread code for it), both builds compiled with
``-pthread -DCASADI_THREAD_TYPE=CASADI_THREAD_TYPE_POSIX``, and timed in interleaved
rounds: wall time (what two threads can lower) and CPU time of simulate and of
φ + ∇φ, called zero-copy. The gradients of both builds are compared.

The lifted map is swapped for the measurement only (the model modules import
``lift_pairs`` by name; this script rebinds that name while it builds).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run  # noqa: E402

from models import flock, kernels  # noqa: E402
from models.cloth import forces as cloth_forces  # noqa: E402
from ocp import codegen  # noqa: E402


def threaded_lift_pairs(n_threads: int):
    """``models.kernels.lift_pairs`` with its kernel map on ``n_threads`` POSIX threads (same gather and scatter)."""
    def lift(kernel, ia, ib, n_particles, dim, *, parallel="serial"):
        ia_l, ib_l = np.asarray(ia, int).tolist(), np.asarray(ib, int).tolist()
        mapped = kernel.map(len(ia_l), "thread", n_threads)
        S = kernels.scatter_matrix(np.asarray(ia, int), np.asarray(ib, int), n_particles)

        def force(x, v, *params):
            X, V = ca.reshape(x, dim, n_particles), ca.reshape(v, dim, n_particles)
            Fp = mapped(X[:, ia_l], X[:, ib_l], V[:, ia_l], V[:, ib_l], *params)
            return ca.reshape(ca.mtimes(Fp, S), n_particles * dim, 1)
        return force
    return lift


def build(name: str, n_threads: int) -> dict:
    """{"simulate", "objective_gradient"} compiled Functions of scenario ``name``, map on n_threads."""
    saved = cloth_forces.lift_pairs, flock.lift_pairs
    if n_threads > 1:
        cloth_forces.lift_pairs = flock.lift_pairs = threaded_lift_pairs(n_threads)
    try:
        problem, _, _ = run.build(name)
    finally:
        cloth_forces.lift_pairs, flock.lift_pairs = saved
    # compiled here, not by problem.compile(): the threaded source carries an #error line for
    # unknown thread types, which compile_problem takes for an unsupported part
    folder = Path(tempfile.mkdtemp(prefix="kf-threads-"))
    (folder / "p.c").write_text(codegen.generate_source(problem))
    argv, _ = codegen.cache.find_compiler()
    flags = [*codegen.DEFAULT_FLAGS, "-fPIC", "-shared", "-pthread", "-DCASADI_THREAD_TYPE=CASADI_THREAD_TYPE_POSIX"]
    subprocess.run([*argv, *flags, str(folder / "p.c"), "-o", str(folder / "p.so"), "-lm"], check=True)
    fns = {k: ca.external(k, str(folder / "p.so")) for k in ("simulate", "objective_gradient")}
    return fns | {"problem": problem}


def measure(name: str, repeats: int) -> dict:
    builds = {k: build(name, k) for k in (1, 2)}
    u = run.controls(builds[1]["problem"])
    p = builds[1]["problem"].parameters
    calls, grads = {}, {}
    for k, c in builds.items():
        sim, fg = run.Buffered(c["simulate"]), run.Buffered(c["objective_gradient"])
        grads[k] = fg(u, p)[1].copy()
        calls[f"sim{k}"] = lambda sim=sim: sim(u, p)
        calls[f"grad{k}"] = lambda fg=fg: fg(u, p)
    t = run.round_robin(calls, repeats)
    t["diff"] = float(np.max(np.abs(grads[2] - grads[1])) / np.max(np.abs(grads[1])))
    t["scenario"] = name
    return t


def table(results: list[dict]) -> str:
    out = ("| scenario | call | 1 thread wall / CPU | 2 threads wall / CPU | speed-up (wall) | ∇φ difference |\n"
           "|---|---|---|---|---|---|\n")
    for r in results:
        for key, label in (("sim", "simulate"), ("grad", "φ + ∇φ")):
            out += (f"| {r['scenario']} | {label} | {run._ms(r[key + '1_wall'])} / {run._ms(r[key + '1'])} | "
                    f"{run._ms(r[key + '2_wall'])} / {run._ms(r[key + '2'])} | "
                    f"{r[key + '1_wall'] / r[key + '2_wall']:.2f}× | {r['diff']:.0e} |\n")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="*", default=["cloth-50", "flock-100"])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    print(table([measure(n, args.repeats) for n in args.scenario]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
