"""Generated C size and compile time of many keyframes (issue 15: keyframes of one kind packed into one
mapped term).

A 4-agent flock, 10 steps, and K centre-of-mass keyframes spread over the steps (plus K state keyframes
on one particle). Prints, per K, the generated source size, the compile time (gcc -O3, fresh cache
folder), and φ, dφ/du of the compiled problem against the interpreted graph. Run:

    python benchmarks/keyframe_packing.py [K ...]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np

import models
import ocp


def problem(k: int, kinds=("com",)):
    flock = models.Flock(4, seed=1)
    x0, v0 = flock.initial_state()
    n_steps = 10
    rng = np.random.default_rng(0)
    kfs = []
    for i in range(k):
        step = 1 + i % n_steps
        if "com" in kinds:
            kfs.append(ocp.CenterOfMassKeyframe(step, rng.normal(size=2), weight=1.0 + i % 3))
        if "state" in kinds:
            kfs.append(ocp.StateKeyframe(step, x=rng.normal(size=(1, 2)), particles=[i % 4]))
    return ocp.KeyframeProblem(flock, x0, v0, n_steps, 0.1, kfs)


def main(counts):
    print(f"{'K':>6} {'kinds':>10} {'C source':>12} {'compile [s]':>12} {'|Δφ|/φ':>10} {'|Δg|/|g|':>10}")
    for k in counts:
        for kinds in (("com",), ("com", "state")):
            p = problem(k, kinds)
            src = ocp.codegen.generate_source(p)
            with tempfile.TemporaryDirectory() as cache:
                os.environ["OCP_CACHE_DIR"] = cache
                t = time.perf_counter()
                c = p.compile()
                t = time.perf_counter() - t
            u = np.random.default_rng(1).normal(size=p.n_controls) * 0.1
            f0, g0 = p.objective_and_gradient(u)
            f1, g1 = c.objective_and_gradient(u)
            print(f"{k:>6} {'+'.join(kinds):>10} {len(src) / 1024:>9.0f} KB {t:>12.2f} "
                  f"{abs(f1 - f0) / abs(f0):>10.1e} {np.linalg.norm(g1 - g0) / np.linalg.norm(g0):>10.1e}")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [30, 300, 3000])
