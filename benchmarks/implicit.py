"""Benchmarks of issue 11: the implicit cloth step (CG and direct) through the public API.

Usage::

    python benchmarks/implicit.py [--table targets|scaling|stiffness|compression|all] [--repeats N]
                                  [--sizes 10,20,30,50,70] [--out FILE]

Problem (``problem(n)``): ``models.Cloth.grid(n, n, integrator="implicit_euler")``
with every other default (k = 50 N/m, c = 0.5 N s/m on every spring, 0.1 kg
particles, gravity, two top corners pinned), n_steps = 100, dt = 0.01 s, a
``StateKeyframe`` at step 100 on the bottom row at x0 + (0, 0.3, 0.2) and a
``CenterOfMassKeyframe`` at x0.mean + (0, 0.1, 0); α = 1e-3; controls
N(0, 0.01²), seed 0.

Tables
------
targets
    cloth-50: φ+∇φ of the implicit cloth ("cg", the default) through
    ``ocp.KeyframeProblem(...).compile().objective_and_gradient``, against the
    compiled symplectic φ+∇φ of the same cloth and against the scipy direct
    reference (:class:`ScipyReference`), timed round-robin in one process; the
    compile time (generate + gcc, empty cache folder).
scaling
    φ+∇φ, compiled, per size: CG iterations, compile time, cost per step and per
    particle-step, for "cg" (and "ldl" up to 30×30).
stiffness
    k = 500 and 5,000 N/m on every spring at dt = 1/30 s (30 steps, 1 s), 20×20:
    condition estimate, CG iterations chosen, the worst achieved residual
    (``Cloth.linear_residuals``), φ+∇φ for Jacobi, block-Jacobi and "ldl".
compression
    the 50 × 50 free edge's light cloth (examples/scenarios/cloth_free_edge_50.toml's
    physics, 0.2 g particles, dt² k / m = 25 at dt = 10 ms), unpinned, released from its
    rest shape squeezed to 90 % plus 2 mm noise, 20 uncontrolled steps of 10 ms in the
    VM: the worst CG residual and the rollout's CPU time for ``compression`` "exact"
    and "clamped", Jacobi and block-Jacobi, and several iteration counts.

Timing: process CPU time, median of ``--repeats`` interleaved rounds after a
warm-up (:func:`round_robin`); BLAS pinned to one thread.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time
from pathlib import Path

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sps  # noqa: E402
import scipy.sparse.linalg as spla  # noqa: E402

import models  # noqa: E402
import ocp  # noqa: E402
from models.cloth.implicit import ClothBlocks  # noqa: E402
from models.integrators import implicit_system  # noqa: E402
from ocp.objective import applied_forces, objective_of_states  # noqa: E402

TARGETS = {"vs_symplectic": 25.0, "vs_scipy": 2.5, "compile": 15.0}


# ---------------------------------------------------------------------------- the problem
def problem(n: int, n_steps: int = 100, dt: float = 0.01, **params) -> ocp.KeyframeProblem:
    """The benchmark problem of the module docstring on an n×n cloth (Cloth parameters in ``params``)."""
    params.setdefault("integrator", "implicit_euler")
    cloth = models.Cloth.grid(n, n, **params)
    x0, v0 = cloth.initial_state()
    edge = cloth.index(n - 1, range(n))
    kfs = [ocp.StateKeyframe(step=n_steps, x=x0[edge] + [0.0, 0.3, 0.2], particles=edge),
           ocp.CenterOfMassKeyframe(step=n_steps, target=x0.mean(axis=0) + [0.0, 0.1, 0.0])]
    return ocp.KeyframeProblem(cloth, x0, v0, n_steps=n_steps, dt=dt, keyframes=kfs, alpha=1e-3)


def controls(prob) -> np.ndarray:
    return 0.01 * np.random.default_rng(0).normal(size=prob.n_controls)


def round_robin(calls: dict, repeats: int) -> dict:
    """Median CPU time [s] of each callable, interleaved rounds after one warm-up call each."""
    for fn in calls.values():
        fn()
    cpu = {k: [] for k in calls}
    for _ in range(repeats):
        for k, fn in calls.items():
            c = time.process_time()
            fn()
            cpu[k].append(time.process_time() - c)
    return {k: float(np.median(v)) for k, v in cpu.items()}


def compiled(prob):
    """(compiled problem, generate + compile seconds) in an empty cache folder."""
    with tempfile.TemporaryDirectory(prefix="kf-implicit-") as folder:
        c = prob.compile(cache_dir=folder)
        info = c.compile_info
        return c, info.time_generate + info.time_compile


# ---------------------------------------------------------------------------- scipy reference
def _external(name: str, fns: list[ca.Function], folder: str) -> dict:
    """The Functions ``fns`` generated into one C library, compiled with gcc and loaded."""
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in fns:
        cg.add(f)
    src = Path(folder) / f"{name}.c"
    cg.generate(str(Path(folder)) + os.sep)
    lib = Path(folder) / f"{name}.so"
    subprocess.run(["gcc", "-O3", "-fPIC", "-shared", str(src), "-o", str(lib)], check=True)
    return {f.name(): ca.external(f.name(), str(lib)) for f in fns}


class ScipyReference:
    """φ and ∇φ of an implicit-cloth problem with SuperLU and stored factors (the direct reference).

    The assembled system (a, b) and the σ-gradient kernels are the model's own
    expressions in compiled C; each step's A is factorised once by
    ``scipy.sparse.linalg.splu`` (SuperLU, MMD on AᵀA + A, the ordering for a
    symmetric pattern) in the forward sweep, the factor is kept, and the
    backward sweep does one transposed solve with it per step (module
    docstring of :mod:`models.integrators`).
    """

    def __init__(self, prob, folder: str):
        cloth, dt = prob.model, prob.dt
        self.prob, self.dt = prob, dt
        sys = implicit_system(cloth._forces.linearize, cloth.masses, cloth.dim, dt, cloth.pinned)
        self.sys, self.free = sys, sys.free
        pat = sys.pattern
        self.nd = pat.sparsity.size1()
        n_state = 2 * self.nd
        q, u = ca.MX.sym("q", n_state), ca.MX.sym("u", self.nd)
        lam, dv = ca.MX.sym("lam", self.nd), ca.MX.sym("dv", self.nd)
        a, b = sys.system(q, u)
        blocks = ClothBlocks(cloth._forces, cloth.pinned, dt)  # the step's own σ-gradient kernels
        sigma = ca.Function("ref_sigma", [q, u, lam, dv],
                            [ca.vertcat(*blocks.sigma_gradient(q[:self.nd], q[self.nd:], lam, dv))])
        system = ca.Function("ref_system", [q, u], [a, b])
        us = ca.MX.sym("u_all", prob.n_controls)
        forces = applied_forces(prob, us)
        lam_f = ca.MX.sym("lam_f", forces.size1(), prob.n_steps)
        Qs, ps = ca.MX.sym("Q", n_state, prob.n_steps + 1), ca.MX.sym("p", prob.parameters.size)
        phi = objective_of_states(prob, Qs, us, ps)
        fns = [system, sigma, ca.Function("ref_forces", [us], [forces]),
               ca.Function("ref_pull", [us, lam_f], [ca.jtimes(forces, us, lam_f, True)]),
               ca.Function("ref_phi", [Qs, us, ps], [phi, ca.gradient(phi, Qs), ca.gradient(phi, us)])]
        self.f = _external("implicit_reference", fns, folder)
        self.csc = (np.asarray(pat.sparsity.colind()), np.asarray(pat.sparsity.row()))

    def objective_and_gradient(self, u):
        prob, f, dt, nd, P = self.prob, self.f, self.dt, self.nd, self.free
        N = prob.n_steps
        U = np.asarray(f["ref_forces"](u))
        Q = np.empty((2 * nd, N + 1))
        Q[:, 0] = np.concatenate([np.ravel(prob.x0), np.ravel(prob.v0)])
        lus = []
        for i in range(N):
            a, b = f["ref_system"](Q[:, i], U[:, i])
            A = sps.csc_matrix((np.asarray(a).ravel(), self.csc[1], self.csc[0]), shape=(nd, nd))
            lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A")
            lus.append(lu)
            dv = lu.solve(np.asarray(b).ravel())
            v_next = P * (Q[nd:, i] + dv)
            Q[nd:, i + 1] = v_next
            Q[:nd, i + 1] = Q[:nd, i] + dt * v_next
        phi, dQ, du = f["ref_phi"](Q, u, prob.parameters)
        dQ = np.asarray(dQ)
        lam = dQ[:, N].copy()
        gU = np.empty((nd, N))
        for i in range(N - 1, -1, -1):
            w = P * (lam[nd:] + dt * lam[:nd])
            lam_i = lus[i].solve(w, trans="T")
            dv = P * (Q[nd:, i + 1] - Q[nd:, i])
            adj = np.asarray(f["ref_sigma"](Q[:, i], U[:, i], lam_i, dv)).ravel()
            adj[:nd] += lam[:nd]
            adj[nd:] += w
            gU[:, i] = dt * P * lam_i
            lam = adj + dQ[:, i]
        grad = np.asarray(f["ref_pull"](u, gU)).ravel() + np.asarray(du).ravel()
        return float(phi), grad


# ---------------------------------------------------------------------------- tables
def targets_table(repeats: int, n: int = 50) -> tuple[list[tuple], dict]:
    """Rows (target, measured, limit, met) for cloth-n, and the raw figures."""
    t = time.process_time()
    imp = problem(n)
    build = time.process_time() - t
    imp_c, t_compile = compiled(imp)
    sym_c, _ = compiled(problem(n, integrator="symplectic_euler"))
    u = controls(imp)
    with tempfile.TemporaryDirectory(prefix="kf-implicit-ref-") as folder:
        ref = ScipyReference(imp, folder)
        f_imp, g_imp = imp_c.objective_and_gradient(u)
        f_ref, g_ref = ref.objective_and_gradient(u)
        t = round_robin({"implicit": lambda: imp_c.objective_and_gradient(u),
                         "symplectic": lambda: sym_c.objective_and_gradient(u),
                         "scipy": lambda: ref.objective_and_gradient(u)}, repeats)
    agree = float(np.linalg.norm(g_imp - g_ref) / np.linalg.norm(g_ref))
    fig = dict(t, build=build, compile=t_compile, iterations=imp.model.cg_iteration_count(imp.dt),
               phi=f_imp, phi_ref=f_ref, grad_vs_ref=agree, n=n)
    rows = [(f"implicit cloth-{n} φ+∇φ ≤ {TARGETS['vs_symplectic']:g}× compiled symplectic",
             f"{t['implicit'] / t['symplectic']:.1f}×", t["implicit"] <= TARGETS["vs_symplectic"] * t["symplectic"]),
            (f"≥ {TARGETS['vs_scipy']:g}× faster than scipy SuperLU with stored factors",
             f"{t['scipy'] / t['implicit']:.2f}×", t["scipy"] >= TARGETS["vs_scipy"] * t["implicit"]),
            (f"compile implicit cloth-{n} ≤ {TARGETS['compile']:g} s", f"{t_compile:.1f} s",
             t_compile <= TARGETS["compile"])]
    return rows, fig


def scaling_table(sizes, repeats: int, ldl_max: int = 30) -> list[dict]:
    out = []
    for n in sizes:
        for solver in ("cg", "ldl"):
            if solver == "ldl" and n > ldl_max:
                continue
            prob = problem(n, linear_solver=solver)
            c, t_compile = compiled(prob)
            u = controls(prob)
            t = round_robin({"grad": lambda c=c, u=u: c.objective_and_gradient(u),
                             "sim": lambda c=c, u=u: c.simulate(u)}, repeats)
            it = prob.model.cg_iteration_count(prob.dt) if solver == "cg" else ""
            out.append({"n": n, "particles": n * n, "solver": solver, "iterations": it, "compile": t_compile,
                        "sim": t["sim"], "grad": t["grad"], "per_step_ms": 1e3 * t["grad"] / prob.n_steps,
                        "per_particle_step_us": 1e6 * t["grad"] / prob.n_steps / (n * n)})
            print(out[-1], flush=True)
    return out


def stiffness_table(repeats: int, n: int = 20) -> list[dict]:
    out = []
    dt, n_steps = 1.0 / 30.0, 30
    for k in (50.0, 500.0, 5000.0):
        stiff = {f"{fam}_stiffness": k for fam in ("stretch", "shear", "bend")}
        for solver, pre in (("cg", "jacobi"), ("cg", "block_jacobi"), ("ldl", "jacobi")):
            prob = problem(n, n_steps=n_steps, dt=dt, linear_solver=solver, preconditioner=pre, **stiff)
            cloth = prob.model
            c, _ = compiled(prob)
            u = controls(prob)
            traj = c.simulate(u)
            forces = np.asarray(ca.Function("F", [us := ca.MX.sym("u", prob.n_controls)],
                                            [applied_forces(prob, us)])(u)).T
            r = cloth.linear_residuals(traj.q, forces, dt, warn=False)
            t = round_robin({"grad": lambda c=c, u=u: c.objective_and_gradient(u)}, repeats)
            out.append({"k": k, "solver": solver, "preconditioner": pre if solver == "cg" else "",
                        "kappa_estimate": cloth.condition_estimate(dt),
                        "iterations": cloth.cg_iteration_count(dt) if solver == "cg" else "",
                        "max_residual": float(r.max()), "grad": t["grad"]})
            print(out[-1], flush=True)
    return out


def compression_table(repeats: int, n: int = 50, n_steps: int = 20) -> list[dict]:
    out = []
    light = dict(mass=0.0002, stretch_stiffness=50.0, shear_stiffness=20.0, bend_stiffness=1.0,
                 stretch_damping=0.02, shear_damping=0.02, bend_damping=0.005, drag=0.0001,
                 integrator="implicit_euler", cg_tolerance=1e-8, pinned=[])
    x_rest = models.Cloth.grid(n, n, **light).rest_positions
    x0 = 0.9 * x_rest + 0.002 * np.random.default_rng(0).normal(size=x_rest.shape)
    for compression, pre, its in (("exact", "jacobi", 149), ("clamped", "jacobi", 149), ("clamped", "jacobi", 175),
                                  ("clamped", "block_jacobi", 110), ("clamped", "block_jacobi", 125),
                                  ("clamped", "block_jacobi", 135), ("clamped", "block_jacobi", 149)):
        cloth = models.Cloth.grid(n, n, compression=compression, preconditioner=pre, cg_iterations=its, **light)
        prob = ocp.KeyframeProblem(cloth, x0, np.zeros_like(x0), n_steps, 0.01,
                                   [ocp.StateKeyframe(n_steps, x=x_rest)], alpha=1e-3)
        traj = prob.simulate()
        r = cloth.linear_residuals(traj.q, np.zeros((n_steps, x0.size)), 0.01, warn=False)
        t = round_robin({"sim": lambda p=prob: p.simulate()}, repeats)
        out.append({"compression": compression, "preconditioner": pre, "iterations": its,
                    "max_residual": float(r.max()), "max_x": float(np.abs(traj.x).max()), "sim": t["sim"]})
        print(out[-1], flush=True)
    return out


def _md(rows: list[dict], cols: list[tuple]) -> str:
    head = "| " + " | ".join(c[0] for c in cols) + " |\n|" + "---|" * len(cols) + "\n"
    body = "".join("| " + " | ".join(c[2](r[c[1]]) if r[c[1]] != "" else "–" for c in cols) + " |\n"
                   for r in rows)
    return head + body


def _g(fmt):
    return lambda v: format(v, fmt)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", default="all", choices=("targets", "scaling", "stiffness", "compression", "all"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", default="10,20,30,50,70")
    ap.add_argument("--out", default=None, help="also write the tables (markdown) to this file")
    args = ap.parse_args(argv)
    text = f"Load before: {os.getloadavg()[0]:.2f}\n\n"
    if args.table in ("targets", "all"):
        rows, fig = targets_table(args.repeats)
        text += ("| target | measured | met |\n|---|---|---|\n"
                 + "".join(f"| {a} | {b} | {'yes' if c else 'NO'} |\n" for a, b, c in rows)
                 + "\n" + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                                    for k, v in fig.items()) + "\n\n")
    if args.table in ("scaling", "all"):
        sizes = [int(s) for s in args.sizes.split(",")]
        text += _md(scaling_table(sizes, args.repeats),
                    [("n×n", "n", str), ("particles", "particles", str), ("solver", "solver", str),
                     ("CG iterations", "iterations", str), ("compile [s]", "compile", _g(".1f")),
                     ("simulate [s]", "sim", _g(".3f")), ("φ+∇φ [s]", "grad", _g(".3f")),
                     ("per step [ms]", "per_step_ms", _g(".2f")),
                     ("per particle-step [µs]", "per_particle_step_us", _g(".2f"))]) + "\n"
    if args.table in ("stiffness", "all"):
        text += _md(stiffness_table(args.repeats),
                    [("k [N/m]", "k", _g("g")), ("solver", "solver", str), ("preconditioner", "preconditioner", str),
                     ("κ estimate", "kappa_estimate", _g(".3g")), ("CG iterations", "iterations", str),
                     ("worst residual", "max_residual", _g(".1e")), ("φ+∇φ [s]", "grad", _g(".3f"))]) + "\n"
    if args.table in ("compression", "all"):
        text += _md(compression_table(args.repeats),
                    [("compression", "compression", str), ("preconditioner", "preconditioner", str),
                     ("CG iterations", "iterations", str), ("worst residual", "max_residual", _g(".1e")),
                     ("max |x| [m]", "max_x", _g(".2f")), ("rollout [s]", "sim", _g(".2f"))]) + "\n"
    text += f"Load after: {os.getloadavg()[0]:.2f}\n"
    print("\n" + text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
