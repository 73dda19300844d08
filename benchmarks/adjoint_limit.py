"""How far ∇φ / forward can fall inside CasADi: the cost of one step's vector–Jacobian product.

    python benchmarks/adjoint_limit.py [--repeats 7]

The adjoint sweep (ocp/adjoint.py) evaluates, for every step, the vector–Jacobian
product of the step f, ``f.reverse(1)``: (q_n, u_n, q_{n+1}, q̂) -> ((∂f/∂q)ᵀ q̂, (∂f/∂u)ᵀ q̂).
A gradient costs one forward sweep plus N of these, so with a perfect sweep (no
copies, no objective)

    ∇φ / forward  >=  1 + r,    r = cost(vjp of one step) / cost(one step),

and the target ∇φ / forward <= 2.5 needs r <= 1.5. This script measures r in generated
C (the same flags as ocp.codegen): both Functions mapped serially over the N steps of
the benchmark scenarios of benchmarks/run.py (Function.map, N independent calls,
inputs from a real rollout), called through Function.buffer; and, beside it, the
ratio the public API gives (compiled objective_gradient against simulate). Process
CPU time, median of interleaved rounds after a warm-up.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

import models  # noqa: E402
import ocp  # noqa: E402
from ocp.codegen import DEFAULT_FLAGS  # noqa: E402


def scenario(name: str) -> ocp.KeyframeProblem:
    """The benchmark scenarios of benchmarks/run.py (same sizes, steps and keyframes)."""
    if name.startswith("cloth-"):
        n = int(name.split("-")[1])
        model = models.Cloth.grid(n, n)
        x0, v0 = model.initial_state()
        n_steps, dt, alpha, target = 100, 0.01, 1e-6, x0 + 0.1
    else:
        model = models.Flock(100, dim=2, seed=0)
        x0, v0 = model.initial_state(velocity=(0.5, 0.0))
        n_steps, dt, alpha, target = 200, 0.1, 1e-3, x0 + np.array([5.0, 0.0])
    return ocp.KeyframeProblem(model, x0, v0, n_steps, dt, [ocp.StateKeyframe(n_steps, x=target)], alpha=alpha)


def compiled(functions: list[ca.Function], folder: Path) -> dict[str, ca.Function]:
    """The Functions as generated C, compiled with ocp.codegen's default flags and loaded."""
    cg = ca.CodeGenerator("limit", {"with_header": False})
    for f in functions:
        cg.add(f)
    cg.generate(str(folder) + os.sep)
    library = folder / "limit.so"
    subprocess.run(["cc", *DEFAULT_FLAGS, "-fPIC", "-shared", str(folder / "limit.c"), "-o", str(library), "-lm"],
                   check=True)
    return {f.name(): ca.external(f.name(), str(library)) for f in functions}


def buffered(fn: ca.Function, *inputs):
    buf, call = fn.buffer()
    keep = [np.ascontiguousarray(np.asarray(a, dtype=float).ravel(order="F")) for a in inputs]
    for k, a in enumerate(keep):
        buf.set_arg(k, memoryview(a))
    outs = [np.empty(fn.nnz_out(k)) for k in range(fn.n_out())]
    for k, o in enumerate(outs):
        buf.set_res(k, memoryview(o))
    return lambda: (call(), keep, outs, buf)  # the arrays live as long as the call


def median_cpu(calls: dict, repeats: int) -> dict:
    for fn in calls.values():
        fn()
    times = {k: [] for k in calls}
    for _ in range(repeats):
        for k, fn in calls.items():
            c = time.process_time()
            fn()
            times[k].append(time.process_time() - c)
    return {k: float(np.median(v)) for k, v in times.items()}


def measure(name: str, repeats: int) -> dict:
    problem = scenario(name)
    N = problem.n_steps
    step = problem.step_function
    u = 0.01 * np.random.default_rng(0).normal(size=problem.n_controls)
    Q = problem.simulate(u).q.T                                    # (n_state, N+1), a real rollout
    n, d = problem.model.n_particles, problem.model.dim
    U = np.asarray(problem.controls.apply(problem.shaped_u(u), N, n, d)).reshape(N, n * d).T   # C_n u, (n*d, N)
    if problem.exogenous is not None:
        U = U + problem.exogenous
    lam = np.random.default_rng(1).normal(size=Q[:, 1:].shape)
    forward = step.map("steps", "serial", N, [], [])
    vjp = step.reverse(1).map("vjps", "serial", N, [], [])
    with tempfile.TemporaryDirectory() as tmp:
        fns = compiled([forward, vjp], Path(tmp))
        fast = problem.compile()
        t = median_cpu({
            "steps": buffered(fns["steps"], Q[:, :-1], U),
            "vjps": buffered(fns["vjps"], Q[:, :-1], U, Q[:, 1:], lam),
            "simulate": lambda: fast.simulate(u),
            "gradient": lambda: fast.objective_and_gradient(u),
        }, repeats)
    r = t["vjps"] / t["steps"]
    return {"name": name, "N": N, "n_state": problem.model.n_state, "step_ms": 1e3 * t["steps"] / N,
            "vjp_ms": 1e3 * t["vjps"] / N, "r": r, "bound": 1 + r, "api": t["gradient"] / t["simulate"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--scenario", nargs="*", default=["cloth-20", "cloth-50", "flock-100"])
    args = parser.parse_args(argv)
    rows = [measure(name, args.repeats) for name in args.scenario]
    load = os.getloadavg()[0]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {load:.1f}; "
          f"CasADi {ca.__version__}; flags {' '.join(DEFAULT_FLAGS)}; median CPU time of {args.repeats} rounds\n")
    print("| scenario | N | n_state | one step [ms] | its vjp [ms] | r = vjp / step | bound 1 + r on ∇φ/forward "
          "| ∇φ/forward through the API |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['name']} | {row['N']} | {row['n_state']} | {row['step_ms']:.3f} | {row['vjp_ms']:.3f} "
              f"| {row['r']:.2f} | {row['bound']:.2f} | {row['api']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
