"""The peak-memory rows of ``benchmarks/run.py`` (issue 12): one gradient in a fresh subprocess.

Usage::

    python benchmarks/run.py --memory [--scenario cloth-20|cloth-50|flock-100|all] [--repeats N]

prints only these rows (no JAX) and the CPU time of one φ + ∇φ through the two paths of the
evaluation methods (``Function.buffer`` before, the direct call now), reusing the work vector
("warm") and with a fresh one per call ("cold"), round-robin in one process. The full
``run.py`` includes the same rows in its table. ``benchmarks/long_horizon.py`` and
``benchmarks/memory_floor.py`` use :func:`measure_memory` / :func:`status_kb` too.

Peak memory = VmHWM (reset through ``/proc/self/clear_refs`` just before the call) minus the
RSS before it, in a child that loads only the library (or the JAX model), with glibc's mmap
threshold fixed so memory freed earlier cannot hide the peak. One warm-up call (its buffers
freed) comes first, so the library's code pages are not counted: they are file-backed, the
same at every horizon, and how many a first call maps varied between runs by up to 0.5 T.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

#: Kinds of measurement (:func:`measure_memory`).
MEMORY_KINDS = ("c", "c-buffer", "c-api", "c-api-buffer", "jax")
_CHECKPOINTED = (("mem_ck", "c"), ("mem_ck-buffer", "c-buffer"), ("mem_ck-api", "c-api"),
                 ("mem_ck-api-buffer", "c-api-buffer"))


def measure_memory(name: str, kind: str, compiled=None, u=None) -> dict:
    """Peak extra RSS [bytes] of one gradient evaluation, in a fresh subprocess.

    The compiled objective_gradient, its work vector allocated inside the measured
    window: "c" called directly (``ocp.codegen.native``: ctypes, a work vector of
    untouched mmap pages, as compiled problems call it since issue 12's second
    pass), "c-buffer" through ``Function.buffer`` (a zero-filled work vector of
    sz_w doubles, as every CasADi caller allocates it); the output arrays exist
    before the window. "c-api" / "c-api-buffer": the same library called as
    ``problem.objective_and_gradient`` calls it now / called it before (a
    ``BufferedFunction`` with / without the direct call: its own work vector, a
    fresh gradient array, both inside the window). "jax": the jitted
    value_and_grad of scenario ``name``, compiled and run once before the window.
    """
    with tempfile.TemporaryDirectory(prefix="kf-bench-mem-") as folder:
        job = {"name": name, "kind": kind, "u": str(Path(folder) / "u.npy"), "p": str(Path(folder) / "p.npy")}
        if kind != "jax":
            job["library"] = str(compiled.compile_info.library)
            np.save(job["p"], compiled.parameters)
        np.save(job["u"], u)
        env = os.environ | {"MALLOC_MMAP_THRESHOLD_": "65536", "MALLOC_TRIM_THRESHOLD_": "65536"}
        cmd = [sys.executable, str(Path(__file__).resolve()), "--_child", json.dumps(job)]
        run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    if run.returncode != 0:
        raise RuntimeError(f"memory subprocess failed:\n{run.stderr[-2000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def status_kb(field: str) -> int:
    """A field of /proc/self/status [kB] (VmRSS, VmHWM)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def _compiled_evaluation(job: dict, u: np.ndarray):
    from ocp._buffers import BufferedFunction  # what KeyframeProblem.objective_and_gradient calls
    from ocp.codegen import native

    fg = ca.external("objective_gradient", job["library"])
    direct, why_not = native.bind(job["library"], "objective_gradient", fg)
    if direct is None:
        raise RuntimeError(f"no direct call: {why_not}")
    p = np.load(job["p"])
    grad, phi = np.ones(u.size), np.ones(1)          # written before the window
    if job["kind"] == "c-buffer":
        def evaluate():
            buf, trigger = fg.buffer()               # allocates the work vector, zero-filled
            for i, a in enumerate((u, p)):
                buf.set_arg(i, memoryview(a))
            buf.set_res(0, memoryview(phi))
            buf.set_res(1, memoryview(grad))
            trigger()
    elif job["kind"] == "c":
        def evaluate():
            direct.run(direct.workspace(), [u, p], [phi, grad])   # w mapped: only written pages count
    else:
        def evaluate():                              # a problem's first call: its buffer made inside
            f, g = BufferedFunction(fg, direct if job["kind"] == "c-api" else None)(u, p)
            return float(f[0]), g
    return evaluate


def _jax_evaluation(name: str, u: np.ndarray):
    import jax
    import scenarios  # benchmarks/scenarios.py: the scenario's JAX model

    J = scenarios.build(name, problem=False)[1]()
    uj = jax.numpy.asarray(u.reshape(J.u_shape))
    jax.block_until_ready(J.value_and_grad(uj))      # jit-compiled and run once
    return lambda: jax.block_until_ready(J.value_and_grad(uj))


def _child(job: dict) -> None:
    import gc
    import resource

    u = np.load(job["u"])
    evaluate = _jax_evaluation(job["name"], u) if job["kind"] == "jax" else _compiled_evaluation(job, u)
    evaluate()           # warm-up: the library's code pages (file-backed, ~0.1–0.6 T, varying) paged in
    gc.collect()
    try:
        Path("/proc/self/clear_refs").write_text("5")  # reset VmHWM to the current RSS (Linux >= 4.0)
        reset = True
    except OSError:
        reset = False
    before = status_kb("VmRSS") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    evaluate()
    peak = status_kb("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"peak_extra": max(peak - before, 0) * 1024, "method": "VmHWM" if reset else "ru_maxrss"}))


# ---------------------------------------------------------------------------- rows
def memory_rows(name: str, problem, compiled, u, jax: bool = True) -> dict:
    """The peak-memory figures of a scenario: every kind of :data:`MEMORY_KINDS` (JAX only with
    ``jax``), and the same four compiled kinds of the checkpointed gradient (``checkpoints=⌈√N⌉``)."""
    r = {"trajectory_bytes": (problem.n_steps + 1) * problem.model.n_state * 8}
    for kind in MEMORY_KINDS if jax else MEMORY_KINDS[:-1]:
        m = measure_memory(name, kind, compiled, u)
        r[f"mem_{kind}"] = m["peak_extra"]
        r["mem_method"] = m["method"]
    k = int(np.ceil(np.sqrt(problem.n_steps)))
    checkpointed = problem.replace(checkpoints=k).compile()
    return r | {"ck_K": k} | {key: measure_memory(name, kind, checkpointed, u)["peak_extra"]
                              for key, kind in _CHECKPOINTED}


def _mb(b):
    return f"{b / 2**20:.1f} MiB"


def _ms(s):
    return f"{s * 1e3:.1f} ms"


def memory_table_rows(row, jax: bool = True) -> str:
    """The peak-memory rows of run.py's table (``row(label, fmt)`` formats one row)."""

    def mem(key, ck=False):
        return lambda r: (f"{_mb(r[key])} ({r[key] / r['trajectory_bytes']:.2f}×"
                          + (f", K = {r['ck_K']})" if ck else ")"))

    t = row("peak memory of ∇φ, C, direct call (× trajectory)", mem("mem_c"))
    t += row("peak memory of ∇φ, C through Function.buffer (zero-filled work vector)", mem("mem_c-buffer"))
    t += row("peak memory of ∇φ, C, checkpoints = ⌈√N⌉, direct call", mem("mem_ck", True))
    t += row("peak memory of ∇φ, C, checkpoints = ⌈√N⌉, through Function.buffer", mem("mem_ck-buffer", True))
    t += row("peak memory of ∇φ via Python API, C (the fresh ∇φ included)", mem("mem_c-api"))
    t += row("(before: via Python API through Function.buffer)", mem("mem_c-api-buffer"))
    t += row("peak memory of ∇φ via Python API, checkpoints = ⌈√N⌉", mem("mem_ck-api", True))
    t += row("(before: via Python API, checkpoints = ⌈√N⌉, through Function.buffer)",
             mem("mem_ck-api-buffer", True))
    if jax:
        t += row("peak memory of ∇φ, JAX", mem("mem_jax"))
    return t


# ---------------------------------------------------------------------------- run.py --memory
def _scenario(name: str, repeats: int) -> dict:
    import scenarios  # benchmarks/scenarios.py: build, controls, round_robin

    from ocp._buffers import BufferedFunction

    print(f"[{name}] building and compiling", flush=True)
    problem = scenarios.build(name)[0]
    compiled = problem.compile()
    u, p = scenarios.controls(problem), compiled.parameters
    fg = compiled.functions.objective_gradient
    direct = compiled.compile_info.native["objective_gradient"]
    old, new = BufferedFunction(fg), BufferedFunction(fg, direct)
    same = all(np.array_equal(a, b) for a, b in zip(old(u, p), new(u, p)))
    print(f"[{name}] timing ({repeats} rounds)", flush=True)
    r = {"scenario": name, "bitwise": same} | scenarios.round_robin({
        "warm_buffer": lambda: old(u, p), "warm_direct": lambda: new(u, p),
        "cold_buffer": lambda: BufferedFunction(fg)(u, p),
        "cold_direct": lambda: BufferedFunction(fg, direct)(u, p),
        "api": lambda: compiled.objective_and_gradient(u)}, repeats)
    print(f"[{name}] peak memory (subprocesses)", flush=True)
    return r | memory_rows(name, problem, compiled, u, jax=False)


def memory_only(names, repeats: int) -> str:
    """``run.py --memory``: the table of :func:`memory_table_rows` (no JAX) and the φ + ∇φ timings."""
    results = [_scenario(name, repeats) for name in names]
    head = "| | " + " | ".join(names) + " |\n|---|" + "---|" * len(names) + "\n"

    def row(label, fmt):
        return f"| {label} | " + " | ".join(fmt(r) for r in results) + " |\n"

    def pair(a, b):
        return lambda r: f"{_ms(r[a])} / {_ms(r[b])} ({r[b] / r[a]:.2f}×)"

    t = head + row("stored trajectory T = (N+1)·n_state·8", lambda r: _mb(r["trajectory_bytes"]))
    t += memory_table_rows(row, jax=False)
    t += row("φ + ∇φ, work vector reused: Function.buffer / direct call", pair("warm_buffer", "warm_direct"))
    t += row("φ + ∇φ, fresh work vector per call: Function.buffer / direct call", pair("cold_buffer", "cold_direct"))
    t += row("φ + ∇φ via Python API (`objective_and_gradient`)", lambda r: _ms(r["api"]))
    t += row("direct call bit-identical to Function.buffer", lambda r: "yes" if r["bitwise"] else "NO")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return t + (f"\nMedian CPU time of {repeats} interleaved rounds after a warm-up; peak memory by "
                f"{results[0]['mem_method']} in a fresh subprocess each; load average at the end {load}.\n")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--_child":
        _child(json.loads(sys.argv[2]))
    else:
        raise SystemExit("run this through benchmarks/run.py --memory")
