"""Benchmarks of issue 4: rollout and adjoint gradient, CasADi VM vs generated C vs JAX.

Usage::

    python benchmarks/run.py [--scenario cloth-20|cloth-50|flock-100|all] [--repeats N]
                             [--out benchmarks/results.md] [--lbfgs-iterations K]
    python benchmarks/run.py --memory [--scenario ...] [--repeats N]   # only the peak-memory rows

Scenarios
---------
cloth-20, cloth-50
    ``models.Cloth.grid(n, n)`` with every default (the benchmark cloth: 1 m
    sheet, 0.1 kg particles, k = 50 N/m and c = 0.5 N s/m on every stretch, shear
    and bend spring, gravity, the two top corners pinned, symplectic Euler),
    x0 = rest positions, v0 = 0, n_steps = 100, dt = 0.01 s, one StateKeyframe
    at step 100 with x = rest positions + 0.1 m in every coordinate, weight 1,
    α = 1e-6.
flock-100
    ``models.Flock(100, dim=2, seed=0)`` with its default forces (the values in
    force are printed in the results file), x0, v0 = ``initial_state(velocity=(0.5, 0))``,
    n_steps = 200, dt = 0.1 s, one StateKeyframe at step 200 with
    x = x0 + (5 m, 0) (the whole flock moved 5 m along x), weight 1, α = 1e-3.

Every timing evaluates at the same controls u (normal, σ = 0.01 N, seed 0).

What is measured (per scenario)
-------------------------------
* forward simulation (all states q_0 … q_N) and φ + dφ/du, and their ratio, for
  the generated C called zero-copy through ``Function.buffer`` (numpy arrays in
  and out), for the same C called through the Python API
  (``problem.simulate``, ``problem.objective_and_gradient``, zero-copy through
  ``ocp._buffers.BufferedFunction`` since issue 12; target rows "via Python API /
  kernel" ≤ 1.2× for simulate and ≤ 1.1× for φ + ∇φ), for
  CasADi's virtual machine, and for JAX (``benchmarks/jax_models.py``: jit of
  value_and_grad through lax.scan, float64, CPU). JAX's φ and dφ/du are
  checked against CasADi's in the same process.
* the finite-difference gradient: K forward-difference evaluations of φ (compiled)
  on the full problem, extrapolated to all n_controls coordinates (+1 base
  evaluation); its agreement with the adjoint on those K coordinates is printed.
* compile time: generating the C source and running the compiler, in an empty
  cache folder (so the compiler really runs).
* peak memory: in a fresh subprocess per measurement, the peak RSS (VmHWM, reset
  through /proc/self/clear_refs just before the call) minus the RSS before one
  gradient evaluation, with the inputs and the output array already allocated;
  compared with the bytes of the stored trajectory, (n_steps + 1)·n_state·8. The
  compiled gradient is measured called directly (``ocp.codegen.native``, a work
  vector of untouched pages, as the evaluation methods call it), through
  ``Function.buffer`` (CasADi's zero-filled work vector), and as the API calls it
  (``benchmarks/peak_memory.py``). ``--memory`` runs only these rows (no JAX) and
  times φ + ∇φ through both paths.
* the optimiser's own share of an L-BFGS iteration: ``ocp.solve`` with
  ``ocp.LBFGS(max_iter=K)`` on the compiled problem (the default method, "auto",
  which is the two-loop path on these unbounded problems), and the same with
  ``method="scipy"`` (L-BFGS-B) for comparison; share =
  ``stats["time_optimizer"] / wall_time`` (time_optimizer is the wall time not
  spent inside φ / dφ/du evaluations). ``benchmarks/lbfgs_share.py`` measures
  only this, in repeated alternating rounds.

Method: every function is called once to warm up, then the variants of one
scenario are timed round-robin (so a load spike on this shared machine hits all
of them alike) and the median wall time of ``--repeats`` rounds is reported.
BLAS and XLA are pinned to one thread (see ``THREAD_ENV``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}
for _k, _v in THREAD_ENV.items():
    os.environ.setdefault(_k, _v)

REPO = Path(__file__).resolve().parents[1]

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
from peak_memory import measure_memory, memory_only, memory_rows, memory_table_rows  # noqa: E402, F401
from peak_memory import status_kb as _status_kb  # noqa: E402, F401  (memory_floor.py, long_horizon.py)
from scenarios import SCENARIOS, build, controls, round_robin, trajectory_bytes  # noqa: E402, F401  (also run.build …)

import ocp  # noqa: E402
from ocp import codegen  # noqa: E402
from ocp._buffers import BufferedFunction  # noqa: E402  (what the evaluation methods call)

FD_COORDINATES = 8          # K: finite-difference coordinates actually evaluated
FD_STEP = 1e-6              # forward-difference step [N]
TARGETS = {"jax": 0.8, "ratio": 2.5, "compile": 10.0, "share": 0.10, "memory": 2.0,
           "api_grad": 1.1, "api_sim": 1.2}


# ---------------------------------------------------------------------------- calling
class Buffered:
    """Zero-copy calls of a casadi Function on numpy arrays (``Function.buffer``)."""

    def __init__(self, f: ca.Function):
        self.buf, self.trigger = f.buffer()
        self.out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, o in enumerate(self.out):
            self.buf.set_res(i, memoryview(o))

    def __call__(self, *args):
        for i, a in enumerate(args):
            self.buf.set_arg(i, memoryview(a))
        self.trigger()
        return self.out


# ---------------------------------------------------------------------------- measurements
def measure_compile(problem) -> dict:
    with tempfile.TemporaryDirectory(prefix="kf-bench-cache-") as folder:
        t = time.perf_counter()
        compiled = problem.compile(cache_dir=folder)
        wall = time.perf_counter() - t
        info = compiled.compile_info
    return {"compile_wall": wall, "time_generate": info.time_generate, "time_compile": info.time_compile,
            "source_bytes": info.source_bytes, "flags": " ".join(info.flags)}


def measure_fd(compiled, u, grad, t_objective: float) -> dict:
    """Cost of a forward-difference gradient, from K evaluations, and its agreement."""
    f = Buffered(compiled.functions.objective)
    p = compiled.parameters
    f0 = float(f(u, p)[0][0])
    rng = np.random.default_rng(1)
    idx = rng.choice(u.size, FD_COORDINATES, replace=False)
    up = u.copy()
    t = time.perf_counter()
    fd = []
    for i in idx:
        up[i] += FD_STEP
        fd.append((float(f(up, p)[0][0]) - f0) / FD_STEP)
        up[i] = u[i]
    per_eval = (time.perf_counter() - t) / FD_COORDINATES
    fd = np.array(fd)
    scale = np.max(np.abs(grad))
    return {"fd_per_eval": per_eval, "fd_total": per_eval * (u.size + 1), "fd_t_objective": t_objective,
            "fd_max_error": float(np.max(np.abs(fd - grad[idx])) / scale)}


def measure_lbfgs(compiled, iterations: int) -> dict:
    """The default ``ocp.LBFGS`` (method "auto": the two-loop path on these unbounded problems)
    as ``lbfgs_*`` and scipy's L-BFGS-B (method "scipy") as ``lbfgs_scipy_*``, alternately."""
    out = {}
    for prefix, method in (("lbfgs", "auto"), ("lbfgs_scipy", "scipy")):
        sol = ocp.solve(compiled, ocp.LBFGS(max_iter=iterations, codegen=True, method=method))
        stats = sol.stats
        out |= {f"{prefix}_method": stats["method"], f"{prefix}_iterations": sol.iterations,
                f"{prefix}_evaluations": sol.n_evaluations, f"{prefix}_wall": sol.wall_time,
                f"{prefix}_t_eval": stats["time_evaluation"], f"{prefix}_t_opt": stats["time_optimizer"],
                f"{prefix}_share": stats["time_optimizer"] / sol.wall_time}
    return out


def run_scenario(name: str, repeats: int, lbfgs_iterations: int, vm_repeats: int) -> dict:
    print(f"[{name}] building", flush=True)
    t = time.perf_counter()
    problem, jax_factory, spec = build(name)
    r = {"scenario": name, "spec": spec, "build": time.perf_counter() - t}
    u, p = controls(problem), problem.parameters
    print(f"[{name}] compiling", flush=True)
    r |= measure_compile(problem)
    compiled = problem.compile()                       # the cache entry just built by the default folder
    c_sim, c_fg = Buffered(compiled.functions.simulate), Buffered(compiled.functions.objective_gradient)
    c_obj = Buffered(compiled.functions.objective)
    api_buffer = BufferedFunction(compiled.functions.objective_gradient)   # the API's path before the direct call
    print(f"[{name}] JAX: jit", flush=True)
    import jax

    t = time.perf_counter()
    J = jax_factory()
    uj = jax.numpy.asarray(u.reshape(problem.u_shape))
    fj, gj = J.value_and_grad(uj)
    jax.block_until_ready(J.simulate(uj))
    r["jax_jit"] = time.perf_counter() - t
    f_c, g_c = (a.copy() for a in c_fg(u, p))
    f_c = float(f_c[0])
    g_j = np.asarray(gj).ravel()
    r["jax_rel_f"] = abs(float(fj) - f_c) / abs(f_c)
    r["jax_rel_g"] = float(np.max(np.abs(g_j - g_c)) / np.max(np.abs(g_c)))
    f_vm, g_vm = problem.functions.objective_gradient(u, p)
    r["vm_rel_g"] = float(np.max(np.abs(np.asarray(g_vm).ravel() - g_c)) / np.max(np.abs(g_c)))
    print(f"[{name}] timing ({repeats} rounds)", flush=True)
    times = round_robin({
        "c_sim": lambda: c_sim(u, p),
        "c_grad": lambda: c_fg(u, p),
        "c_obj": lambda: c_obj(u, p),
        "api_sim": lambda: compiled.simulate(u),
        "api_grad": lambda: compiled.objective_and_gradient(u),
        "api_grad_buffer": lambda: api_buffer(u, p),
        "jax_sim": lambda: jax.block_until_ready(J.simulate(uj)),
        "jax_grad": lambda: jax.block_until_ready(J.value_and_grad(uj)),
    }, repeats)
    r |= times
    print(f"[{name}] virtual machine ({vm_repeats} rounds)", flush=True)
    vm_sim, vm_fg = problem.functions.simulate, problem.functions.objective_gradient
    r |= {f"vm_{k}": v for k, v in round_robin({"sim": lambda: vm_sim(u, p), "grad": lambda: vm_fg(u, p)},
                                               vm_repeats).items()}
    print(f"[{name}] finite differences", flush=True)
    r |= measure_fd(compiled, u, g_c, times["c_obj"])
    print(f"[{name}] L-BFGS ({lbfgs_iterations} iterations)", flush=True)
    r |= measure_lbfgs(compiled, lbfgs_iterations)
    print(f"[{name}] peak memory (subprocesses)", flush=True)
    r |= memory_rows(name, problem, compiled, u)
    return r


def api_targets(r: dict) -> list[tuple]:
    """Issue 12: the public API (``problem.simulate``, ``problem.objective_and_gradient``) against
    the kernel called zero-copy through ``Function.buffer``, same process, same rounds."""
    rows = []
    for key, label in (("grad", "φ + ∇φ"), ("sim", "simulate")):
        ratio = r[f"api_{key}"] / r[f"c_{key}"]
        limit = TARGETS[f"api_{key}"]
        rows.append((f"{label} via Python API / kernel ≤ {limit}×", r["scenario"], f"{ratio:.2f}×",
                     f"{limit}×", ratio <= limit))
    return rows


# ---------------------------------------------------------------------------- report
def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import jax
    import jaxlib
    import scipy

    argv, _ = codegen.cache.find_compiler()
    cc = subprocess.run([*argv, "--version"], capture_output=True, text=True).stdout.splitlines()[0] if argv else "none"
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "casadi": ca.__version__, "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "cc": cc, "flags": " ".join(codegen.DEFAULT_FLAGS), "load": os.getloadavg()}


def _ms(s):
    return f"{s * 1e3:.1f} ms" if s < 10 else f"{s:.0f} s"


def _s(s):
    return f"{s:.2f} s"


def _mb(b):
    return f"{b / 2**20:.1f} MiB"


def targets(results: list[dict]) -> list[tuple]:
    rows = []
    for r in results:
        n = r["scenario"]
        rows.append(("compiled gradient ≤ 0.8× JAX's", n, f"{r['c_grad'] / r['jax_grad']:.2f}×",
                     f"{TARGETS['jax']}×", r["c_grad"] <= TARGETS["jax"] * r["jax_grad"]))
        rows.append(("gradient ≤ 2.5× forward simulation", n, f"{r['c_grad'] / r['c_sim']:.2f}×",
                     f"{TARGETS['ratio']}×", r["c_grad"] <= TARGETS["ratio"] * r["c_sim"]))
        if n == "cloth-50":
            t = r["time_generate"] + r["time_compile"]
            rows.append(("compiling cloth-50 ≤ 10 s", n, f"{t:.1f} s", "10 s", t <= TARGETS["compile"]))
        rows.append((f"optimiser share ≤ 10 % of an L-BFGS iteration (default, {r.get('lbfgs_method', '?')})", n,
                     f"{100 * r['lbfgs_share']:.1f} %", "10 %", r["lbfgs_share"] <= TARGETS["share"]))
        rows += api_targets(r)
        rows.append(("peak memory ≤ 2× the stored trajectory", n,
                     f"{r['mem_c'] / r['trajectory_bytes']:.2f}×", f"{TARGETS['memory']}×",
                     r["mem_c"] <= TARGETS["memory"] * r["trajectory_bytes"]))
    return rows


def markdown(results: list[dict], info: dict, repeats: int) -> str:
    names = [r["scenario"] for r in results]
    head = "| | " + " | ".join(names) + " |\n|---|" + "---|" * len(names) + "\n"

    def row(label, fmt):
        return f"| {label} | " + " | ".join(fmt(r) for r in results) + " |\n"

    t = "## Results\n\nTimes are median CPU times of one call (see Method below).\n\n" + head
    t += row("particles / controls n_controls", lambda r: f"{r['spec']['n_particles']} / {r['spec']['n_controls']}")
    t += row("steps N, dt", lambda r: f"{r['spec']['n_steps']}, {r['spec']['dt']} s")
    t += row("**forward simulation, C** (q_0…q_N)", lambda r: _ms(r["c_sim"]))
    t += row("**φ + ∇φ, C**", lambda r: _ms(r["c_grad"]))
    t += row("**ratio ∇φ / simulation, C**", lambda r: f"{r['c_grad'] / r['c_sim']:.2f}")
    t += row("φ alone, C", lambda r: _ms(r["c_obj"]))
    t += row("forward simulation, JAX", lambda r: _ms(r["jax_sim"]))
    t += row("**φ + ∇φ, JAX**", lambda r: _ms(r["jax_grad"]))
    t += row("ratio ∇φ / simulation, JAX", lambda r: f"{r['jax_grad'] / r['jax_sim']:.2f}")
    t += row("**C ∇φ / JAX ∇φ**", lambda r: f"{r['c_grad'] / r['jax_grad']:.2f}")
    t += row("(wall clock: ∇φ C / JAX)", lambda r: f"{_ms(r['c_grad_wall'])} / {_ms(r['jax_grad_wall'])}")
    t += row("JAX vs C: rel. error φ / ∇φ", lambda r: f"{r['jax_rel_f']:.0e} / {r['jax_rel_g']:.0e}")
    t += row("forward simulation, CasADi VM", lambda r: _ms(r["vm_sim"]))
    t += row("φ + ∇φ, CasADi VM", lambda r: _ms(r["vm_grad"]))
    t += row("ratio ∇φ / simulation, VM", lambda r: f"{r['vm_grad'] / r['vm_sim']:.2f}")
    t += row("VM / C (∇φ)", lambda r: f"{r['vm_grad'] / r['c_grad']:.1f}×")
    t += row("C vs VM: rel. error ∇φ", lambda r: f"{r['vm_rel_g']:.0e}")
    t += row("simulate via Python API, C", lambda r: _ms(r["api_sim"]))
    t += row("φ + ∇φ via Python API, C", lambda r: _ms(r["api_grad"]))
    t += row("φ + ∇φ via Python API through Function.buffer (before the direct call)",
             lambda r: _ms(r["api_grad_buffer"]))
    t += row("**via Python API / kernel: simulate, φ + ∇φ**",
             lambda r: f"{r['api_sim'] / r['c_sim']:.2f} / {r['api_grad'] / r['c_grad']:.2f}")
    t += row("finite-difference ∇φ, C (extrapolated)", lambda r: _s(r["fd_total"]))
    t += row("FD / adjoint", lambda r: f"{r['fd_total'] / r['c_grad']:.0f}×")
    t += row(f"FD vs adjoint on {FD_COORDINATES} coordinates (rel.)", lambda r: f"{r['fd_max_error']:.0e}")
    t += row("compile: generate + cc", lambda r: f"{r['time_generate']:.1f} + {r['time_compile']:.1f} s")
    t += row("generated source", lambda r: _mb(r["source_bytes"]))
    t += row("JAX jit (first call)", lambda r: _s(r["jax_jit"]))
    t += row("stored trajectory (N+1)·n_state·8", lambda r: _mb(r["trajectory_bytes"]))
    t += memory_table_rows(row)
    for prefix, label in (("lbfgs", "L-BFGS (default: two-loop)"), ("lbfgs_scipy", "L-BFGS-B (scipy)")):
        if f"{prefix}_iterations" not in results[0]:
            continue
        t += row(f"{label}: iterations / evaluations",
                 lambda r, p=prefix: f"{r[p + '_iterations']} / {r[p + '_evaluations']}")
        t += row(f"{label}: wall per iteration",
                 lambda r, p=prefix: _ms(r[p + "_wall"] / max(r[p + "_iterations"], 1)))
        t += row(f"{label}: optimiser time per iteration",
                 lambda r, p=prefix: _ms(r[p + "_t_opt"] / max(r[p + "_iterations"], 1)))
        t += row(f"**{label}: optimiser share**", lambda r, p=prefix: f"{100 * r[p + '_share']:.1f} %")
    t += "\n## Targets\n\n| target | scenario | measured | limit | |\n|---|---|---|---|---|\n"
    for label, n, measured, limit, ok in targets(results):
        t += f"| {label} | {n} | {measured} | {limit} | {'PASS' if ok else 'FAIL'} |\n"
    load = ", ".join(f"{x:.1f}" for x in info["load"])
    t += (f"\n## Machine\n\n{info['cpu']}, {info['cores']} cores (shared; load average at the end {load}); "
          f"{info['platform']}; Python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']}, "
          f"CasADi {info['casadi']}, JAX {info['jax']} (jaxlib {info['jaxlib']}); {info['cc']}, "
          f"flags `{info['flags']}`.\n\nThreads: "
          + ", ".join(f"`{k}={os.environ[k]}`" for k in THREAD_ENV)
          + f". Median CPU time (process_time) of {repeats} interleaved rounds after a warm-up; peak memory by "
          f"{results[0].get('mem_method', 'VmHWM')} in a fresh subprocess per measurement.\n")
    flock = [r for r in results if r["scenario"] == "flock-100"]
    if flock:
        spec = flock[0]["spec"]
        t += "\nflock-100 forces: " + ", ".join(f"{k} = {v}" for k, v in spec.items()
                                                if k not in ("n_particles", "dim", "n_steps", "dt", "alpha",
                                                             "n_controls", "n_state")) + ".\n"
    return t


# ---------------------------------------------------------------------------- implicit cloth (issue 11)
def implicit_targets(repeats: int) -> str:
    """The speed-target rows of the implicit cloth-50 (``benchmarks/implicit.py``), as markdown.

    Implicit φ+∇φ through ``compile().objective_and_gradient`` against the compiled
    symplectic φ+∇φ of the same cloth and the scipy SuperLU reference with stored
    factors, all in this process, and the compile time.
    """
    import implicit  # benchmarks/implicit.py, next to this script

    rows, fig = implicit.targets_table(repeats)
    return ("## Implicit cloth-50 (issue 11)\n\n| target | measured | met |\n|---|---|---|\n"
            + "".join(f"| {a} | {b} | {'yes' if c else 'NO'} |\n" for a, b, c in rows)
            + f"\nφ+∇φ CPU s: implicit {fig['implicit']:.3f}, symplectic {fig['symplectic']:.3f}, "
              f"scipy reference {fig['scipy']:.3f}; CG iterations {fig['iterations']}; "
              f"gradient vs reference {fig['grad_vs_ref']:.1e}.\n")


def kept_sections(old: str, new: str) -> str:
    """The ``## `` sections of the previous results file ``old`` that ``new`` does not write again.

    Other scripts' figures and earlier passes' accounts live in results.md under their own
    headings; a re-run replaces only its own sections (Results, Targets, Machine, and the
    implicit cloth's with ``--implicit``) and keeps the rest, in their order, after them.
    """
    written = {line.strip() for line in new.splitlines() if line.startswith("## ")}
    sections, current = [], None
    for line in old.splitlines(keepends=True):
        if line.startswith("## "):
            current = [line]
            sections.append(current)
        elif current is not None:
            current.append(line)
    kept = ["".join(sec) for sec in sections if sec[0].strip() not in written]
    return ("\n" + "".join(kept).rstrip("\n") + "\n") if kept else ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="all", choices=(*SCENARIOS, "all"))
    ap.add_argument("--repeats", type=int, default=7, help="timed rounds per variant (default 7)")
    ap.add_argument("--vm-repeats", type=int, default=3, help="timed rounds for the virtual machine (default 3)")
    ap.add_argument("--lbfgs-iterations", type=int, default=25, help="L-BFGS iterations (default 25)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results.md"))
    ap.add_argument("--json", default=None, help="also write the raw numbers to this JSON file")
    ap.add_argument("--implicit", action="store_true", help="also the implicit cloth-50 targets (issue 11)")
    ap.add_argument("--memory", action="store_true",
                    help="only the peak-memory rows and φ+∇φ through Function.buffer vs the direct call "
                         "(prints a table, writes nothing)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    names = SCENARIOS if args.scenario == "all" else (args.scenario,)
    if args.memory:
        print("\n" + memory_only(names, args.repeats))
        return 0
    results = [run_scenario(n, args.repeats, args.lbfgs_iterations, args.vm_repeats) for n in names]
    text = markdown(results, machine(), args.repeats)
    if args.implicit:
        text += "\n" + implicit_targets(args.repeats)
    print("\n" + text)
    out = Path(args.out)
    kept = kept_sections(out.read_text(encoding="utf-8") if out.exists() else "", text)
    out.write_text(f"# Benchmark results\n\nWritten by `python benchmarks/run.py "
                   f"--scenario {args.scenario} --repeats {args.repeats}`.\n\n" + text + kept, encoding="utf-8")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=str))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
