"""Which method wins where: L-BFGS and IPOPT on single shooting, IPOPT on multiple shooting.

Run: ``python benchmarks/transcriptions.py`` (``--quick`` for the small problems only).

Each problem is solved from u = 0 by the three methods at their default
tolerances (L-BFGS gtol 1e-9, IPOPT tol 1e-8), with the problem compiled
once beforehand (single shooting then evaluates compiled C; multiple shooting
builds its own NLP and runs in CasADi's virtual machine). The table gives
iterations, evaluations, wall time (for IPOPT including the NLP set-up, in
brackets), the time in function evaluations, the final φ and its gap to the
best φ of the three. Problems:

* free: non-interacting particles with gravity and drag (linear–quadratic);
* flock: a small flock steered through two centre-of-mass keyframes;
* cloth: a small hanging cloth moved sideways (symplectic Euler).
"""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np

import models
import ocp


def free(n=20, n_steps=60):
    rng = np.random.default_rng(0)
    model = models.FreeParticles(n, 2, mass=1.0, gravity=(0.0, -9.81), drag=0.3)
    kfs = [ocp.StateKeyframe(n_steps // 2, x=rng.normal(size=(n, 2)) + 2.0),
           ocp.StateKeyframe(n_steps, x=rng.normal(size=(n, 2)), v=np.zeros((n, 2)))]
    return ocp.KeyframeProblem(model, rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), n_steps, 0.05, kfs,
                               alpha=1e-3)


def flock(n=12, n_steps=60):
    fl = models.Flock(n, dim=2, seed=0)
    x0, v0 = fl.initial_state(velocity=(0.5, 0.0))
    kfs = [ocp.CenterOfMassKeyframe(n_steps // 2, (2.0, 2.0)),
           ocp.CenterOfMassKeyframe(n_steps, (4.0, -1.0), velocity=(0.0, 0.0))]
    return ocp.KeyframeProblem(fl, x0, v0, n_steps, 0.1, kfs, alpha=1e-3)


def cloth(n=5, n_steps=40):
    c = models.Cloth.grid(n, n)
    x0, v0 = c.initial_state()
    kfs = [ocp.StateKeyframe(n_steps, x=x0 + [0.0, 0.3, 0.0], v=np.zeros_like(x0))]
    return ocp.KeyframeProblem(c, x0, v0, n_steps, 0.01, kfs, alpha=1e-4)


def problems(quick: bool):
    out = [("free 20×2-D, 60 steps", free()), ("flock 12, 60 steps", flock()), ("cloth 5×5, 40 steps", cloth())]
    if not quick:
        out += [("free 50×2-D, 200 steps", free(50, 200)), ("flock 30, 100 steps", flock(30, 100)),
                ("cloth 8×8, 60 steps", cloth(8, 60))]
    return out


METHODS = {
    "L-BFGS, single shooting": ocp.LBFGS(),
    "IPOPT, single shooting": ocp.Ipopt(),
    "IPOPT, multiple shooting": ocp.Ipopt(transcription="multiple_shooting"),
}


def main(quick: bool = False) -> list[tuple]:
    rows = [("problem", "n_u", "method", "status", "iter", "evals", "wall [s] (setup)", "t_eval [s]", "φ", "gap")]
    for label, problem in problems(quick):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            problem = problem.compile()
        sols = {}
        for name, solver in METHODS.items():
            t = time.perf_counter()
            sols[name] = (ocp.solve(problem, solver), time.perf_counter() - t)
        best = min(s.objective for s, _ in sols.values())
        for name, (sol, wall) in sols.items():
            setup = sol.stats.get("time_setup")
            wall_s = f"{wall:.2f}" + (f" ({setup:.2f})" if setup is not None else "")
            rows.append((label, str(problem.n_controls), name, sol.status.name, str(sol.iterations),
                         str(sol.n_evaluations), wall_s, f"{sol.stats['time_evaluation']:.2f}",
                         f"{sol.objective:.8g}", f"{(sol.objective - best) / abs(best):.1e}"))
        rows.append(("",) * len(rows[0]))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip(), flush=True)
    return rows


if __name__ == "__main__":
    main(quick="--quick" in sys.argv[1:])
