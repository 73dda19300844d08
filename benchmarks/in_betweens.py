"""Natural in-betweens on the free-edge shot (issue 13, point 4): how the motion between keyframes looks.

The free-edge shot (examples/scenarios/cloth_free_edge.toml, 16×16 implicit cloth, 120 steps)
hits its two keyframes; this script measures what happens between them for several settings
of the effort weight α, the smoothness weight β (``smoothness``, ½ β Σ_n ‖C_{n+1} u − C_n u‖²)
and spline controls, each solved by the scenario's own solver (L-BFGS, 200 iterations) from
zero controls:

* **dev unkeyed**: max over steps n and unkeyed, unpinned particles i of ‖x_{n,i} − x̄_{n,i}‖ [m],
  x̄ the uncontrolled motion (u = 0) at the same step; the keyframes constrain the bottom row only;
* **corner rise**: max over n of z_{n,c} − z̄_{n,c} [m] over the two bottom corners c (how far they
  fly up above where they would hang uncontrolled);
* **effort max / RMS**: max and RMS over n and i of ‖C_n u‖_i / (m_i g), the control force
  against the particle's weight;
* **jump max**: max over n and i of ‖(C_{n+1} u − C_n u)_i‖ / (m_i g), the largest change of a
  control force in one step (a "snap");
* the keyframe errors [m], iterations, status and wall time (compiling included, cached after
  the first run).

    python benchmarks/in_betweens.py                 # every setting, full size (about 15 min on 2 cores)
    python benchmarks/in_betweens.py --only shipped smooth-1e-2
    python benchmarks/in_betweens.py --smoke         # the [smoke] size, seconds
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

import ocp

SCENARIO = Path(__file__).resolve().parent.parent / "examples" / "scenarios" / "cloth_free_edge.toml"

#: name -> changes to the scenario's problem. "before" is the shot as first shipped (α = 1e-5, no β);
#: the scenario now ships "alpha-1e-3+smooth-1e-1".
SETTINGS = {
    "before": dict(alpha=1e-5, smoothness=0.0),
    "alpha-1e-4": dict(alpha=1e-4, smoothness=0.0),
    "alpha-1e-3": dict(alpha=1e-3, smoothness=0.0),
    "smooth-1e-3": dict(alpha=1e-5, smoothness=1e-3),
    "smooth-1e-2": dict(alpha=1e-5, smoothness=1e-2),
    "smooth-1e-1": dict(alpha=1e-5, smoothness=1e-1),
    "alpha-1e-4+smooth-1e-2": dict(alpha=1e-4, smoothness=1e-2),
    "alpha-1e-2": dict(alpha=1e-2, smoothness=0.0),
    "alpha-1e-3+smooth-1e-1": dict(alpha=1e-3, smoothness=1e-1),
    "alpha-1e-3+smooth-1": dict(alpha=1e-3, smoothness=1.0),
    "smooth-1": dict(alpha=1e-5, smoothness=1.0),
    "alpha-1e-2+smooth-1e-1": dict(alpha=1e-2, smoothness=1e-1),
    "spline-13": dict(alpha=1e-5, smoothness=0.0, controls=ocp.SplineForces(13)),
}


def in_between_measures(problem, u, uncontrolled=None) -> dict:
    """The measures of the module docstring for controls u of the free-edge ``problem`` (a cloth grid)."""
    cloth = problem.model
    n, d, N = cloth.n_particles, cloth.dim, problem.n_steps
    traj = problem.simulate(u)
    free = uncontrolled if uncontrolled is not None else problem.simulate()
    keyed = np.zeros(n, bool)
    for kf in problem.keyframes:
        sel = kf.selection(cloth)
        keyed[np.arange(n) if sel is None else np.asarray(sel)] = True
    keyed[np.asarray(cloth.pinned, dtype=int)] = True
    dev = np.linalg.norm(traj.x - free.x, axis=2)                      # (N+1, n)
    corners = [cloth.index(-1, 0), cloth.index(-1, -1)]
    rise = (traj.x[:, corners, 2] - free.x[:, corners, 2]).max()
    g = np.linalg.norm(np.asarray(cloth.gravity, float))
    weight = np.asarray(cloth.masses, float) * g                        # (n,) [N]
    forces = problem.controls.apply(problem.flat_u(u), N, n, d)         # (N, n, d) [N]
    ratio = np.linalg.norm(forces, axis=2) / weight
    jump = np.linalg.norm(np.diff(forces, axis=0), axis=2) / weight
    return {"dev_unkeyed": float(dev[:, ~keyed].max()), "corner_rise": float(rise),
            "effort_max": float(ratio.max()), "effort_rms": float(np.sqrt(np.mean(ratio**2))),
            "jump_max": float(jump.max()) if jump.size else 0.0}


def run(name: str, base, solver) -> dict:
    problem = base.replace(**SETTINGS[name])
    t = time.perf_counter()
    sol = ocp.solve(problem, solver)
    wall = time.perf_counter() - t
    row = in_between_measures(problem, sol.u)
    row.update(name=name, alpha=problem.alpha, smoothness=problem.smoothness,
               controls=type(problem.controls).__name__, errors=np.asarray(sol.keyframe_errors),
               iterations=sol.iterations, status=sol.status.name, wall=wall)
    return row


def table(rows) -> str:
    head = ("| setting | α | β | dev unkeyed [m] | corner rise [m] | effort max / RMS [m g] | jump max [m g] "
            "| keyframe errors [m] | iterations | status | wall [s] |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        errors = ", ".join(f"{e:.4f}" for e in r["errors"])
        lines.append(f"| {r['name']} | {r['alpha']:g} | {r['smoothness']:g} | {r['dev_unkeyed']:.3f} | "
                     f"{r['corner_rise']:.3f} | {r['effort_max']:.2f} / {r['effort_rms']:.2f} | {r['jump_max']:.2f} | "
                     f"{errors} | {r['iterations']} | {r['status']} | {r['wall']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="+", choices=sorted(SETTINGS), help="settings to run (default all)")
    parser.add_argument("--smoke", action="store_true", help="the scenario's [smoke] size")
    parser.add_argument("--max-iter", type=int, default=None, help="iterations (default the scenario's)")
    args = parser.parse_args(argv)
    scenario = ocp.load_scenario(SCENARIO, smoke=args.smoke)
    solver = scenario.solver(max_iter=args.max_iter)
    base = scenario.problem
    free = base.simulate()
    print(f"{base!r}; uncontrolled keyframe errors {np.round(base.keyframe_errors(trajectory=free), 4)} m")
    print(f"shipped setting: alpha = {base.alpha:g}, smoothness = {base.smoothness:g}; "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    rows = []
    for name in args.only or SETTINGS:
        rows.append(run(name, base, solver))
        r = rows[-1]
        print(f"  {name}: {r['iterations']} iterations, {r['wall']:.0f} s, errors {np.round(r['errors'], 4)}, "
              f"corner rise {r['corner_rise']:.3f} m", flush=True)
    print()
    print(table(rows))
    print(f"\nload average at the end: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    return rows


if __name__ == "__main__":
    main()
