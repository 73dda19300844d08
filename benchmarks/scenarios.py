"""The benchmark scenarios (cloth-20, cloth-50, flock-100) and the round-robin timer, shared by the scripts.

``benchmarks/run.py`` describes the scenarios and re-exports these names (``run.build``,
``run.controls``, … for the other scripts); ``benchmarks/peak_memory.py`` imports them
from here, so that neither of the two imports the other.
"""

from __future__ import annotations

import time

import numpy as np

import models
import ocp

SCENARIOS = ("cloth-20", "cloth-50", "flock-100")


# ---------------------------------------------------------------------------- scenarios
def build(name: str, problem: bool = True):
    """(problem or None, jax_problem_factory, spec dict) of a scenario."""
    import jax_models  # the sibling module (this script's folder is on sys.path)

    if name.startswith("cloth-"):
        n = int(name.split("-")[1])
        model = models.Cloth.grid(n, n)
        x0, v0 = model.initial_state()
        n_steps, dt, alpha, target = 100, 0.01, 1e-6, x0 + 0.1
        make_jax = jax_models.cloth_problem
        spec = {"grid": f"{n}x{n}", "n_springs": int(model.n_springs)}
    elif name == "flock-100":
        model = models.Flock(100, dim=2, seed=0)
        x0, v0 = model.initial_state(velocity=(0.5, 0.0))
        n_steps, dt, alpha, target = 200, 0.1, 1e-3, x0 + np.array([5.0, 0.0])
        make_jax = jax_models.flock_problem
        spec = {"n_pairs": int(len(model.pairs))} | {
            f: getattr(model, f) for f in ("separation_strength", "separation_radius", "separation_softening",
                                           "alignment_strength", "alignment_radius", "cohesion_strength",
                                           "cohesion_radius", "wander", "wander_strength", "wander_period",
                                           "wander_length", "wander_modes", "drag") if hasattr(model, f)}
    else:
        raise ValueError(f"unknown scenario {name!r}; choose from {SCENARIOS}")
    keyframe = ocp.StateKeyframe(step=n_steps, x=target, weight=1.0)
    if problem:
        problem = ocp.KeyframeProblem(model, x0, v0, n_steps, dt, [keyframe], alpha=alpha)
    spec |= {"n_particles": model.n_particles, "dim": model.dim, "n_steps": n_steps, "dt": dt,
             "alpha": alpha, "n_controls": n_steps * model.n_particles * model.dim, "n_state": model.n_state}

    def jax_factory():
        return make_jax(model, n_steps, dt, x0, v0, target, 1.0, alpha)

    return problem, jax_factory, spec


def controls(problem) -> np.ndarray:
    return 0.01 * np.random.default_rng(0).normal(size=problem.n_controls)


def trajectory_bytes(problem) -> int:
    return (problem.n_steps + 1) * problem.model.n_state * 8


def round_robin(calls: dict, repeats: int) -> dict:
    """Median CPU time [s] (and, as ``<name>_wall``, wall time) of each callable.

    Timed in interleaved rounds after one warm-up call each. CPU time of the
    process (``time.process_time``, all threads) is the primary figure: on this
    shared 2-core machine the wall time of a single-threaded call is inflated by
    whatever else runs, the CPU time much less.
    """
    for fn in calls.values():
        fn()
    cpu, wall = {k: [] for k in calls}, {k: [] for k in calls}
    for _ in range(repeats):
        for k, fn in calls.items():
            t, c = time.perf_counter(), time.process_time()
            fn()
            cpu[k].append(time.process_time() - c)
            wall[k].append(time.perf_counter() - t)
    out = {k: float(np.median(v)) for k, v in cpu.items()}
    out |= {f"{k}_wall": float(np.median(v)) for k, v in wall.items()}
    return out
