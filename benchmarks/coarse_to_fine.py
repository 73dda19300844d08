"""Coarse-to-fine against a cold start on the cloth-on-a-ring scene of examples/coarse_to_fine.py.

Run: ``python benchmarks/coarse_to_fine.py`` (about two minutes per solver).

The fine problem (13×13 cloth, 200 steps) is solved cold, then warm-started from
each coarse level in turn (coarser grid, fewer steps). Every solve gets the
same iteration budget. Per coarse level the table gives the coarse solve's time,
the warm start's φ on the fine problem, the fine warm solve's final φ, and the
fine iteration and total time (coarse level included) at which the warm start
first reaches the cold start's final φ ("never" if it does not). Contact makes
the landscape multimodal, so a coarse level can also lead into a worse basin.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import time
import warnings
from pathlib import Path

import ocp

LEVELS = [(5, 120), (7, 140), (9, 150)]
FINE = (13, 200)


def _example():
    path = Path(__file__).resolve().parents[1] / "examples" / "coarse_to_fine.py"
    spec = importlib.util.spec_from_file_location("example_coarse_to_fine", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def solvers(max_iter: int = 300) -> dict:
    out = {"L-BFGS (default)": ocp.LBFGS(max_iter=max_iter)}
    if "method" in {f.name for f in dataclasses.fields(ocp.LBFGS)}:
        out["L-BFGS-B (scipy)"] = ocp.LBFGS(max_iter=max_iter, method="scipy")
    return out


def main() -> list[tuple]:
    ex = _example()
    warnings.simplefilter("ignore")
    fine = ex.build(*FINE).compile()
    rows = [("solver", "start", "coarse [s]", "φ0 fine", "φ end", "reaches cold φ at", "total [s]")]
    for name, solver in solvers().items():
        t = time.perf_counter()
        cold = ocp.solve(fine, solver)
        t_cold = time.perf_counter() - t
        rows.append((name, "cold", "", f"{cold.history[0]:.3g}", f"{cold.objective:.4g}",
                     f"iteration {cold.iterations}", f"{t_cold:.1f}"))
        for n, N in LEVELS:
            coarse = ex.build(n, N).compile()
            t = time.perf_counter()
            sc = ocp.solve(coarse, solver)
            u0 = ocp.transfer_controls(coarse, sc.u, fine)
            t_before = time.perf_counter() - t
            warm = ocp.solve(fine, solver, u0=u0)
            hit = ex.reach(warm, cold.objective, t_before)
            rows.append((name, f"{n}×{n}, {N} steps", f"{t_before:.1f}", f"{warm.history[0]:.3g}",
                         f"{warm.objective:.4g}", "never" if hit is None else f"iteration {hit[0]}",
                         "" if hit is None else f"{hit[1]:.1f}"))
        rows.append(("",) * len(rows[0]))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip(), flush=True)
    return rows


if __name__ == "__main__":
    main()
