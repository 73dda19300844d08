"""Issue 12: how much memory the gradient dφ/du needs inside CasADi, and how much the generated C touches.

Usage::

    python benchmarks/memory_floor.py [--scenario cloth-20 cloth-50 flock-100]
                                      [--checkpointed STEPS] [--no-peak] [--breakdown]

For each scenario of ``benchmarks/run.py`` (same model, horizon, keyframe) it
prints, in units of the stored trajectory T = (N+1)·n_state·8 bytes:

* ``sz_w``: the work vector CasADi asks for (``Function.sz_w()``), of the
  library's ``objective_gradient`` and of smaller graphs that isolate the
  causes: the **minimal graph** (``mapaccum`` of the same step, the controls
  U (n_force, N) as the input, only a final-state cost ½‖q_N − q*‖², CasADi's
  own reverse mode), the library's rollout (its registered adjoint sweep
  ``adj1_rollout``) under the same final cost, that sweep alone, and the vjp of
  one step;
* the peak extra RSS of one call of the compiled C, in a fresh subprocess, two
  ways: with a zero-filled work vector (what ``Function.buffer`` and every
  CasADi caller allocate, so RSS = sz_w) and with a work vector of untouched
  pages (``mmap``-backed ``np.empty`` without huge pages, the C called through
  ctypes), so only the pages the generated code writes count. The inputs and
  outputs are allocated and written before the measured window (dφ/du itself,
  u-sized, is not counted), and one warm-up call (its work vector freed) pages the
  library's code in first.

* ``written / T``: the entries of the library gradient's work vector that one call
  actually writes, counted exactly (w filled with a sentinel bit pattern, one direct
  call through ``ocp.codegen.native``, entries still holding the sentinel counted as
  unwritten); the direct call's RSS is these pages.

``--breakdown``: for the library gradient, the written entries of each work-vector slot
of the generated entry function (its ``*wNN=w+offset`` declarations, in T and in units
of u) and of the region below them (the callees: rollout, adjoint sweep, one step's
temporaries), read from the generated C.

``--checkpointed STEPS``: also the checkpointed cloth-20 over STEPS steps
(``checkpoints="auto"`` under a small budget, i.e. ⌈√N⌉ segments), against
the bound of issue 12, 3·u + the checkpoints.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import run as bench  # benchmarks/run.py, beside this script: sets the BLAS thread environment before numpy loads

# isort: split
import casadi as ca
import numpy as np

import models
import ocp
from ocp.rollout import build_rollout, single_output


def graphs(problem) -> dict[str, ca.Function]:
    """The library's gradient and the smaller graphs that isolate where its work vector goes."""
    model, n = problem.model, problem.n_steps
    ns, nf = model.n_state, model.n_particles * model.dim
    step = single_output(model.step_function(problem.dt))
    q0, U, qt = ca.MX.sym("q0", ns), ca.MX.sym("U", nf, n), ca.MX.sym("qt", ns)

    def final_cost(Q):
        phi = 0.5 * ca.sumsqr(Q[:, -1] - qt)
        return ca.Function("minimal", [q0, U, qt], [phi, ca.gradient(phi, U)], ["q0", "U", "qt"], ["f", "g"])

    rollout = build_rollout(step, n, problem.base)
    return {"library objective_gradient (the benchmark problem)": problem.graph.objective_gradient,
            "minimal: mapaccum base 10, CasADi's reverse, final-state cost": final_cost(
                step.mapaccum("acc", n, {"base": 10})(q0, U)),
            "library rollout (adj1_rollout), final-state cost": final_cost(rollout(q0, U)),
            "adj1_rollout alone": rollout.reverse(1),
            "vjp of one step": step.reverse(1)}


def compile_function(fn: ca.Function, folder: Path) -> Path:
    """fn as a shared library (generated C, cc -O3): the library's own flags, no cache."""
    name = "floor_" + fn.name()
    cg = ca.CodeGenerator(name + ".c", {"with_header": False})
    cg.add(fn)
    cg.generate(str(folder) + os.sep)
    lib = folder / (name + ".so")
    subprocess.run(["cc", "-O3", "-fno-semantic-interposition", "-shared", "-fPIC", "-o", str(lib),
                    str(folder / (name + ".c")), "-lm"], check=True, capture_output=True, timeout=1800)
    return lib


def measure_peak(library: Path, fname: str, inputs: list[np.ndarray], n_out: list[int], lazy: bool) -> dict:
    """Peak extra RSS of one call of ``fname`` in ``library`` in a fresh subprocess."""
    with tempfile.TemporaryDirectory(prefix="kf-floor-") as folder:
        paths = []
        for i, a in enumerate(inputs):
            paths.append(str(Path(folder) / f"in{i}.npy"))
            np.save(paths[-1], np.ascontiguousarray(a, float).reshape(-1))
        job = {"library": str(library), "name": fname, "inputs": paths, "n_out": n_out, "lazy": lazy}
        env = os.environ | {"MALLOC_MMAP_THRESHOLD_": "65536", "MALLOC_TRIM_THRESHOLD_": "65536"}
        run = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--_child", json.dumps(job)],
                             capture_output=True, text=True, env=env, timeout=1800)
    if run.returncode != 0:
        raise RuntimeError(f"memory subprocess failed:\n{run.stderr[-2000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def _child(job: dict) -> None:
    import gc

    try:
        from numpy._core.multiarray import _set_madvise_hugepage
        _set_madvise_hugepage(False)          # a touched byte must not fault in 2 MiB
    except ImportError:
        pass
    lib = ctypes.CDLL(job["library"])
    name = job["name"]
    sizes = (ctypes.c_longlong * 4)()
    getattr(lib, name + "_work")(*(ctypes.byref(sizes, 8 * i) for i in range(4)))
    sz_arg, sz_res, sz_iw, sz_w = (int(s) for s in sizes)
    ins = [np.load(p) for p in job["inputs"]]
    outs = [np.ones(n) for n in job["n_out"]]           # written before the window
    arg = (ctypes.c_void_p * max(sz_arg, len(ins)))(*[a.ctypes.data for a in ins])
    res = (ctypes.c_void_p * max(sz_res, len(outs)))(*[o.ctypes.data for o in outs])
    iw = np.zeros(max(sz_iw, 1), dtype=np.int64)
    fn = getattr(lib, name)
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    warm = np.zeros(max(sz_w, 1))                       # warm-up: the library's code pages paged in
    fn(ctypes.addressof(arg), ctypes.addressof(res), iw.ctypes.data, warm.ctypes.data, 0)
    del warm
    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")       # VmHWM := VmRSS
    before = bench._status_kb("VmRSS")
    w = np.empty(max(sz_w, 1)) if job["lazy"] else np.zeros(max(sz_w, 1))
    if not job["lazy"]:
        w[:] = 0.0                                      # zero-filled as CasADi's buffers are
    status = fn(ctypes.addressof(arg), ctypes.addressof(res), iw.ctypes.data, w.ctypes.data, 0)
    peak = bench._status_kb("VmHWM")
    print(json.dumps({"peak_extra": max(peak - before, 0) * 1024, "sz_w": sz_w * 8, "status": int(status)}))


_SENTINEL = np.uint64(0x7FF8DEAD0000BEEF)   # a NaN no arithmetic produces


def written_entries(compiled, u) -> np.ndarray:
    """(sz_w,) bool: the entries of objective_gradient's work vector one direct call writes."""
    direct = compiled.compile_info.native["objective_gradient"]
    ws = direct.workspace()
    ws.w.view(np.uint64)[:] = _SENTINEL
    direct.run(ws, [u, compiled.parameters], [np.zeros(1), np.zeros(u.size)])
    return ws.w.view(np.uint64) != _SENTINEL


def breakdown(problem, written: np.ndarray) -> list[tuple[str, int, int]]:
    """(slot, size, written entries) of each work-vector slot of the generated objective_gradient."""
    source = ocp.codegen.generate_source(problem)
    entry = re.search(r"int objective_gradient\(.*?\{\s*return (casadi_f\d+)\(", source, re.S).group(1)
    body = re.search(rf"static int {entry}\(.*?\n}}\n", source, re.S).group(0)
    slots = sorted((int(off), name) for name, off in re.findall(r"\*(w\d+)=w\+(\d+)", body))
    rows = [("below the entry's slots: the callees (rollout, adjoint sweep, one step)", slots[0][0],
             int(written[:slots[0][0]].sum()))]
    for (off, name), (end, _) in zip(slots, slots[1:] + [(written.size, "")]):
        rows.append((f"{entry}: {name}", end - off, int(written[off:end].sum())))
    return rows


def checkpointed_cloth(n_steps: int):
    """The benchmark cloth-20 over n_steps with checkpoints="auto" under a 1 MiB budget (⌈√N⌉ segments)."""
    model = models.Cloth.grid(20, 20)
    x0, v0 = model.initial_state()
    keyframe = ocp.StateKeyframe(step=n_steps, x=x0 + 0.1, weight=1.0)
    return ocp.KeyframeProblem(model, x0, v0, n_steps, 0.01, [keyframe], alpha=1e-6, checkpoints="auto",
                               memory_budget=2 ** 20)


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 2 and sys.argv[1] == "--_child":
        _child(json.loads(sys.argv[2]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["cloth-20", "cloth-50", "flock-100"], choices=bench.SCENARIOS)
    ap.add_argument("--checkpointed", type=int, default=None, metavar="STEPS")
    ap.add_argument("--no-peak", action="store_true", help="only the work-vector sizes (no compile, no subprocess)")
    ap.add_argument("--breakdown", action="store_true", help="the written entries of each slot of the library's w")
    args = ap.parse_args(argv)
    cases = [(name, bench.build(name)[0]) for name in args.scenario]
    if args.checkpointed:
        problem = checkpointed_cloth(args.checkpointed)
        cases.append((f"cloth-20 × {args.checkpointed}, checkpointed (K = {len(problem.segments) - 1})", problem))
    out = ["| scenario | graph | sz_w / T | peak, zero-filled w / T | peak, pages the C touches / T | written / T |",
           "|---|---|---|---|---|---|"]
    parts = []
    for name, problem in cases:
        model = problem.model
        T = (problem.n_steps + 1) * model.n_state * 8
        u = bench.controls(problem)
        compiled = problem.compile() if not args.no_peak else None
        todo = graphs(problem) if "checkpointed" not in name else {
            "library objective_gradient (checkpointed)": problem.graph.objective_gradient}
        with tempfile.TemporaryDirectory(prefix="kf-floor-lib-") as folder:
            for label, fn in todo.items():
                cells = [f"{fn.sz_w() * 8 / T:.2f}", "–", "–", "–"]
                if not args.no_peak and not label.startswith(("adj1", "vjp")):
                    if label.startswith("library objective_gradient"):
                        lib, fname, ins = compiled.compile_info.library, "objective_gradient", [u, problem.parameters]
                    else:
                        lib, fname = compile_function(fn, Path(folder)), fn.name()
                        q0 = problem.graph.simulate(u, problem.parameters).full()[:, 0]
                        ins = [q0, u, q0 + 0.01]
                    n_out = [fn.nnz_out(i) for i in range(fn.n_out())]
                    zero, lazy = (measure_peak(Path(lib), fname, ins, n_out, z) for z in (False, True))
                    cells[1:3] = [f"{zero['peak_extra'] / T:.2f}", f"{lazy['peak_extra'] / T:.2f}"]
                    if label.startswith("library objective_gradient"):
                        written = written_entries(compiled, u)
                        cells[3] = f"{8 * written.sum() / T:.2f}"
                        if args.breakdown:
                            parts += [f"| {name} | {slot} | {8 * size / T:.2f} T = {size / u.size:.2f} u | "
                                      f"{8 * n / T:.2f} T |" for slot, size, n in breakdown(problem, written)]
                    if problem.segments is not None:     # issue 12's bound: 3·u + the stored segment ends
                        bound = 3 * u.size * 8 + len(problem.segments) * model.n_state * 8
                        cells[2] += (f" ({lazy['peak_extra'] / bound:.2f}× the bound 3·u + checkpoints; "
                                     f"zero-filled {zero['peak_extra'] / bound:.2f}×)")
                out.append(f"| {name} (T = {T / 2 ** 20:.1f} MiB, u = {u.size * 8 / T:.2f} T) | {label} | "
                           + " | ".join(cells) + " |")
                print(out[-1], flush=True)
    print()
    print("\n".join(out))
    if parts:
        print("\n| scenario | work-vector slot | size | written |\n|---|---|---|---|\n" + "\n".join(parts))
    print(f"\nload average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
