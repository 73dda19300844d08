"""The test catalogue: problems with known answers, the solvers to run on them, and numeric helpers.

Every suite builds its problems here instead of keeping its own copy, so a
problem means the same thing in every test. Each factory returns a fresh
:class:`ocp.KeyframeProblem`; the ones with a closed-form optimum return it too.

Problems
--------
free_particles : linear dynamics (free particles with gravity and drag), every keyframe kind
    that applies to them; φ is quadratic in u for every linear control map.
lq : the linear–quadratic problem with its closed-form optimum u*, φ* (optionally with smoothness β).
shape_flock : a small flock with shape, centre-of-mass and velocity keyframes (2-D or 3-D).
path_flock : a flock steered through two centre-of-mass keyframes.
offset_flock : a flock sent to its own start shifted by an offset (code generation's problem).
square_flock : a flock through a centre of mass into a square (2-D or 3-D).
com_flock : n agents and one centre-of-mass keyframe (any size, for transfers between sizes).
slow_build_flock : a flock whose multiple-shooting exact Hessian takes about a second to build.
cloth : a 3×3 cloth pulled sideways (either integrator).
free_cloth : an unpinned soft cloth of any resolution with the same mass, size and horizon.
log_spring : one particle whose force is NaN beyond x = −1 (NaN inside a line search).
slow_flock : a nonconvex problem that takes many seconds (time limits, determinism).
planted_library : a shared library that writes a marker file if it is ever loaded (security tests).

Scenario texts
--------------
scenario_text : the text of a scenario file, by default the small flock (4 agents moving right,
    one centre-of-mass keyframe at the last step); every part can be changed.
keyframe_table : the body of one ``[[keyframes]]`` table.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import models
import ocp

#: Step of the central differences: the error is O(h²) in the derivative plus O(ε/h) round-off,
#: about 1e-9 relative for φ ~ 1, well inside the 1e-6 the tests allow.
FD_STEP = 1e-6

#: Solvers with tight tolerances, in the VM (codegen=False) so that tests never wait for a compiler.
SOLVERS = {
    "lbfgs": ocp.LBFGS(gtol=1e-11, ftol=1e-15, max_iter=3000, codegen=False),
    "lbfgs-scipy": ocp.LBFGS(method="scipy", gtol=1e-11, ftol=1e-15, max_iter=3000, codegen=False),
    "ipopt": ocp.Ipopt(tol=1e-10, codegen=False),
    "ipopt-ms": ocp.Ipopt(tol=1e-10, codegen=False, transcription="multiple_shooting"),
}


def central_difference(fun, u, h=FD_STEP):
    """Central finite-difference gradient of a scalar function, (f(u+h e_i) − f(u−h e_i)) / 2h."""
    g = np.zeros_like(u)
    for i in range(u.size):
        e = np.zeros_like(u)
        e[i] = h
        g[i] = (fun(u + e) - fun(u - e)) / (2 * h)
    return g


def directional_difference(fun, u, d, h=FD_STEP):
    """Central finite difference of a scalar function along d: (f(u + h d) − f(u − h d)) / 2h ≈ ∇fᵀd."""
    return (fun(u + h * d) - fun(u - h * d)) / (2 * h)


def assert_gradient_along_random_directions(problem, u, rng, h=FD_STEP, rtol=1e-6, n_directions=3):
    """∇φ(u)ᵀd of ``problem`` agrees with the central difference of φ along d (step ``h``) to
    ``rtol`` relative, for ``n_directions`` directions d drawn from ``rng`` (standard normal)."""
    _, g = problem.objective_and_gradient(u)
    for _ in range(n_directions):
        d = rng.normal(size=problem.n_controls)
        fd = directional_difference(problem.objective, u, d, h)
        assert abs(fd - g @ d) <= rtol * abs(g @ d), f"finite difference {fd!r}, gradient {g @ d!r}"


def quadratic_optimum(problem):
    """u* = −H⁻¹ g of a quadratic φ at u = 0 (exact for linear dynamics and a linear control map)."""
    u, p = ca.MX.sym("u", problem.n_controls), ca.MX.sym("p", problem.layout.size)
    phi = problem.graph.objective(u, p)
    H, g = ca.hessian(phi, u)
    H0, g0 = (np.asarray(a) for a in ca.Function("hg", [u, p], [H, g])(0, problem.parameters))
    return np.linalg.solve(H0, -g0.ravel())


#: Every kind of control map C, for a 12-step horizon (splines need at most 12 knots).
CONTROL_MAPS = {
    "per_particle": ocp.PerParticleForces(),
    "spline": ocp.SplineForces(5),
    "spline_linear": ocp.SplineForces(4, degree=1),
    "shared": ocp.SharedForce(),
    "shared_spline": ocp.SharedForce(n_knots=4),
    "subset": ocp.SubsetForces([0, 2]),
    "subset_spline": ocp.SubsetForces([1], n_knots=4),
}


# ---------------------------------------------------------------------------- linear problems
def free_particles(dim=2, *, n_steps=12, controls=None, seed=7, alpha=1e-2, **kw):
    """3 free particles (masses 1, 2, 0.5 kg; gravity; drag 0.3) and four keyframes.

    A position keyframe at N/2 (weight 2), velocities of particles 0 and 2 and the
    centre of mass at 3N/4, positions and zero velocities at N. ``kw`` goes to
    :class:`ocp.KeyframeProblem` (u_bounds, force_limit, base, …).
    """
    rng = np.random.default_rng(seed)
    model = models.FreeParticles(3, dim, mass=[1.0, 2.0, 0.5], gravity=-9.81 * np.eye(dim)[-1], drag=0.3)
    x0, v0 = rng.normal(size=(3, dim)), rng.normal(size=(3, dim))
    mid, late = n_steps // 2, (3 * n_steps) // 4
    kfs = [ocp.StateKeyframe(mid, x=rng.normal(size=(3, dim)), weight=2.0),
           ocp.StateKeyframe(late, v=rng.normal(size=(2, dim)), particles=[0, 2], weight=0.5),
           ocp.CenterOfMassKeyframe(late, rng.normal(size=dim), weight=1.5),
           ocp.StateKeyframe(n_steps, x=rng.normal(size=(3, dim)), v=np.zeros((3, dim)))]
    return ocp.KeyframeProblem(model, x0, v0, n_steps, 0.1, kfs, alpha=alpha, controls=controls, **kw)


LQ_STEPS, LQ_DT, LQ_ALPHA = 12, 0.1, 1e-2


def _lq_closed_form(masses, x0, v0, keyframes, smoothness=0.0):
    """u*, φ* of the LQ problem from the explicit solution of free motion (no rollout involved).

    x_{i,k} = x_{i,0} + k·dt·v_{i,0} + Σ_{n<k} dt²(k − n)/m_i · u_{n,i},   v_{i,k} = v_{i,0} + Σ_{n<k} dt/m_i · u_{n,i}

    The smoothness term ½ β Σ_n ‖u_{n+1} − u_n‖² is ½ β ‖D u‖² with D the (N−1, N) first
    difference in time (applied to every particle and coordinate): it adds β DᵀD to the Hessian.
    """
    N, dt = LQ_STEPS, LQ_DT
    n, d = x0.shape
    rows, rhs, weights = [], [], []
    for kf in keyframes:
        k = kf.step
        for part in ("x", "v"):
            target = getattr(kf, part)
            if target is None:
                continue
            sel = np.arange(n) if kf.particles is None else np.asarray(kf.particles)
            for a, i in enumerate(sel):
                for c in range(d):
                    row = np.zeros((N, n, d))
                    for step in range(k):
                        row[step, i, c] = (dt**2 * (k - step) if part == "x" else dt) / masses[i]
                    free = x0[i, c] + k * dt * v0[i, c] if part == "x" else v0[i, c]
                    rows.append(row.ravel())
                    rhs.append(free - target[a, c])
                    weights.append(kf.weight**2)
    A, b, W2 = np.array(rows), np.array(rhs), np.diag(weights)
    D = np.kron(np.diff(np.eye(N), axis=0), np.eye(n * d))          # (u_{n+1} − u_n) for n < N−1
    H = A.T @ W2 @ A + LQ_ALPHA * np.eye(A.shape[1]) + smoothness * D.T @ D
    u = np.linalg.solve(H, -A.T @ W2 @ b)
    phi = (0.5 * np.sum(np.array(weights) * (A @ u + b) ** 2) + 0.5 * LQ_ALPHA * u @ u
           + 0.5 * smoothness * np.sum((D @ u) ** 2))
    return u.reshape(N, n, d), phi


def lq(smoothness=0.0):
    """(problem, u*, φ*): two free particles without gravity or drag, φ* and u* in closed form.

    smoothness : β of the problem (and of the closed form); 0 by default.
    """
    rng = np.random.default_rng(7)
    masses = np.array([1.0, 2.5])
    model = models.FreeParticles(2, 2, mass=masses)
    x0, v0 = rng.normal(size=(2, 2)), rng.normal(size=(2, 2))
    kfs = [ocp.StateKeyframe(5, x=rng.normal(size=(2, 2)), weight=3.0),
           ocp.StateKeyframe(LQ_STEPS, x=rng.normal(size=(1, 2)), v=np.zeros((1, 2)), particles=[1], weight=2.0)]
    problem = ocp.KeyframeProblem(model, x0, v0, LQ_STEPS, LQ_DT, kfs, alpha=LQ_ALPHA, smoothness=smoothness)
    u_star, phi_star = _lq_closed_form(masses, x0, v0, kfs, smoothness)
    return problem, u_star, phi_star


# ---------------------------------------------------------------------------- flocks and cloth
def shape_flock(dim=2, n=5):
    """5 agents: a square at step 5, a cross at 8, centre of mass and two velocities at 10."""
    flock = models.Flock(n, dim=dim, seed=3, separation_radius=1.0, alignment_radius=1.5)
    x0, v0 = flock.initial_state(spacing=0.4, velocity=np.ones(dim) * 0.3)
    square = np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]])
    cross = [np.array([[0, 0.4], [3, 0.4], [3, 0.6], [0, 0.6]]), np.array([[1.4, -1], [1.6, -1], [1.6, 2], [1.4, 2]])]
    kfs = [ocp.ShapeKeyframe(5, square, weight=2.0),
           ocp.ShapeKeyframe(8, cross),
           ocp.CenterOfMassKeyframe(10, np.ones(dim)),
           ocp.StateKeyframe(10, v=np.zeros((2, dim)), particles=[1, 3])]
    return ocp.KeyframeProblem(flock, x0, v0, 10, 0.1, kfs, alpha=1e-3)


def path_flock(n=6, n_steps=30):
    """6 agents through two centre-of-mass keyframes, at rest at the second."""
    flock = models.Flock(n, dim=2, seed=3)
    x0, v0 = flock.initial_state(velocity=(0.3, 0.0))
    kfs = [ocp.CenterOfMassKeyframe(n_steps // 2, (1.5, 1.0)),
           ocp.CenterOfMassKeyframe(n_steps, (3.0, -1.0), velocity=(0.0, 0.0))]
    return ocp.KeyframeProblem(flock, x0, v0, n_steps, 0.1, kfs, alpha=1e-2)


def offset_flock(target_offset=1.0, n_agents=6, n_steps=15, alpha=1e-3, weight=1.0):
    """Flock(n_agents) with its start positions shifted by ``target_offset`` [m] as targets at the
    last step (``weight``) and half that shift as the centre of mass halfway; dt = 0.05 s."""
    model = models.Flock(n_agents)
    x0, v0 = model.initial_state()
    kfs = [ocp.StateKeyframe(step=n_steps, x=x0 + target_offset, weight=weight),
           ocp.CenterOfMassKeyframe(step=n_steps // 2, target=np.full(2, 0.5 * target_offset))]
    return ocp.KeyframeProblem(model, x0, v0, n_steps, 0.05, kfs, alpha=alpha)


def square_flock(dim=2):
    """6 agents moving at 0.5 m/s: the centre of mass at step 10 (weight 2), a unit square at step 20."""
    flock = models.Flock(6, dim=dim, seed=2)
    x0, v0 = flock.initial_state(velocity=np.r_[0.5, np.zeros(dim - 1)])
    square = np.array([[1.5, -0.5], [2.5, -0.5], [2.5, 0.5], [1.5, 0.5]])
    kfs = [ocp.CenterOfMassKeyframe(10, np.r_[1.0, 0.5, np.zeros(dim - 2)], weight=2.0),
           ocp.ShapeKeyframe(20, square)]
    return ocp.KeyframeProblem(flock, x0, v0, 20, 0.1, kfs, alpha=1e-2)


def com_flock(n, seed=0):
    """n agents (2-D), the centre of mass at (1, 0) at step 10; default α."""
    flock = models.Flock(n, dim=2, seed=seed)
    x0, v0 = flock.initial_state()
    return ocp.KeyframeProblem(flock, x0, v0, 10, 0.1, [ocp.CenterOfMassKeyframe(10, (1.0, 0.0))])


def slow_build_flock(n_steps=80):
    """10 agents, a square at N/2 and the centre of mass at N: IPOPT's multiple-shooting exact Hessian
    of it takes about 0.5 s to build at 80 steps and 0.9 s at 160 on an idle machine."""
    flock = models.Flock(10, seed=1)
    x0, v0 = flock.initial_state()
    return ocp.KeyframeProblem(flock, x0, v0, n_steps, 0.1,
                               [ocp.CenterOfMassKeyframe(n_steps, [2.0, 1.0]),
                                ocp.ShapeKeyframe(n_steps // 2, [[0, 0], [1, 0], [1, 1], [0, 1]])])


def cloth(n=3, n_steps=15, integrator="symplectic_euler", **params):
    """An n×n benchmark cloth pulled 0.2 m sideways at the last step."""
    model = models.Cloth.grid(n, n, integrator=integrator, **params)
    x0, v0 = model.initial_state()
    target = x0 + [0.0, 0.2, 0.0]
    return ocp.KeyframeProblem(model, x0, v0, n_steps, 0.01, [ocp.StateKeyframe(n_steps, x=target)], alpha=1e-4)


def free_cloth(n, n_steps, controls=None, mass_total=0.09, **kw):
    """An n×n unpinned, soft 0.3 m cloth of total mass ``mass_total`` [kg] over a 0.1 s horizon
    (dt = 0.1 / n_steps), its centre of mass sent to (0.2, −0.1, 0.95): the same sheet at every
    resolution, for transfers between them. ``kw`` goes to :class:`ocp.KeyframeProblem`."""
    model = models.Cloth.grid(n, n, spacing=0.3 / (n - 1), plane="xy", pinned=(), mass=mass_total / n**2,
                              origin=(0.0, 0.3, 1.0), stretch_stiffness=5.0, shear_stiffness=5.0,
                              bend_stiffness=1.0, stretch_damping=0.005, shear_damping=0.005, bend_damping=0.001)
    x0, v0 = model.initial_state()
    dt = 0.1 / n_steps                                                 # a 0.1 s horizon
    kf = ocp.CenterOfMassKeyframe(n_steps, target=(0.2, -0.1, 0.95))
    return ocp.KeyframeProblem(model, x0, v0, n_steps, dt, [kf], alpha=1e-4, controls=controls, **kw)


# ---------------------------------------------------------------------------- hard problems
class LogSpring:
    """A one-particle model whose force −k·log(1 + x) is NaN for x < −1.

    Meets the model protocol. Large controls push the particle past x = −1, so
    a line search that overshoots meets NaN: the case "NaN inside a line search".
    """

    n_particles, dim, n_state = 1, 1, 2
    masses = np.ones(1)

    def step_function(self, dt):
        q, u = ca.MX.sym("q", 2), ca.MX.sym("u", 1)
        v = q[1] + dt * (-3.0 * ca.log(1 + q[0]) + u)
        return ca.Function("f", [q, u], [ca.vertcat(q[0] + dt * v, v)], ["q", "u"], ["q_next"])


def log_spring(target=-0.9):
    """Drive the LogSpring particle to ``target`` (near the NaN wall at −1)."""
    return ocp.KeyframeProblem(LogSpring(), [[0.0]], [[0.0]], 20, 0.1,
                               [ocp.StateKeyframe(20, x=[[target]], weight=10.0)], alpha=1e-6)


def slow_flock():
    """A problem that takes many seconds to converge (space wander makes it nonconvex)."""
    flock = models.Flock(30, seed=4, wander="space")
    x0, v0 = flock.initial_state()
    square = np.array([[3.0, 3.0], [6.0, 3.0], [6.0, 6.0], [3.0, 6.0]])
    return ocp.KeyframeProblem(flock, x0, v0, 80, 0.1, [ocp.CenterOfMassKeyframe(40, [2.0, 4.0]),
                                                        ocp.ShapeKeyframe(80, square, fill=0.5)])


_PLANTED_C = """
#include <stdio.h>
__attribute__((constructor)) static void planted(void) {
    FILE *f = fopen("%s", "w"); if (f) { fputs("pwned", f); fclose(f); }
}
"""


def planted_library(folder: Path):
    """(library, marker): a real shared library in ``folder`` whose constructor writes the file
    ``marker``. Security tests plant it where a file could make the program load it; the marker
    must never appear. Skips the test if there is no C compiler."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build the planted library")
    marker = folder / "marker"
    (folder / "planted.c").write_text(_PLANTED_C % marker)
    subprocess.run([cc, "-shared", "-fPIC", "planted.c", "-o", "planted.so"], cwd=folder, check=True)
    return folder / "planted.so", marker


# ---------------------------------------------------------------------------- scenario texts
#: The [model] of the small flock of the scenario tests: 4 agents.
FLOCK_MODEL = 'type = "flock"\nn_agents = 4'
#: A rope of six particles (models.Chain), pinned at particle 0.
CHAIN_MODEL = 'type = "chain"\nn_particles = 6\nlength = 0.5'


def _toml(value) -> str:
    """A value as TOML: a str is TOML text already (inline tables, a trailing comment); numbers
    and lists of them as Python writes them (``[1.0, 0.5]``), booleans as true / false."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def keyframe_table(kind: str, step: int, **keys) -> str:
    """The body of one [[keyframes]] table: ``type``, ``step``, then ``keys`` in their order.

    ``keyframe_table("center_of_mass", 8, target=[1.0, 0.5])`` is the three lines
    ``type = "center_of_mass"``, ``step = 8``, ``target = [1.0, 0.5]``; a str value is written as
    given (``particles="{ rows = [-1] }"``).
    """
    return "\n".join([f'type = "{kind}"', f"step = {step}", *(f"{k} = {_toml(v)}" for k, v in keys.items())])


def scenario_text(*keyframes: str, name: str | None = "tiny", n_steps: int = 8, dt: float = 0.1,
                  settings: str = "", model: str = FLOCK_MODEL, initial_state: str | None = "velocity = [0.5, 0.0]",
                  tables: tuple[str, ...] = (), spaced: bool = False) -> str:
    """The text of a scenario file (docs/scenario.md), by default the small flock.

    The top-level keys (``name``, ``n_steps``, ``dt``, then ``settings``), ``[model]``,
    ``[initial_state]``, the ``[[keyframes]]`` and ``tables``, in that order.

    keyframes : bodies of the [[keyframes]] tables (:func:`keyframe_table`); none given, one
        centre-of-mass keyframe at ``n_steps`` with target [1.0, 0.5].
    name : the scenario's name, or None to leave the key out.
    settings : further top-level lines (``alpha = 1e-3``, ``smoothness = 0.25``).
    model : the body of [model] (default :data:`FLOCK_MODEL`).
    initial_state : the body of [initial_state] ("" for the bare header), or None for no table.
    tables : further tables, each a TOML text with its header ("[solver]\nmax_iter = 5").
    spaced : a blank line between the tables (as scenario files are written), else none.
    """
    header = [f'name = "{name}"'] * (name is not None) + [f"n_steps = {n_steps}", f"dt = {dt!r}"]
    blocks = ["\n".join(header + [settings] * bool(settings)), f"[model]\n{model}"]
    if initial_state is not None:
        blocks.append("\n".join(["[initial_state]"] + [initial_state] * bool(initial_state)))
    for body in keyframes or (keyframe_table("center_of_mass", n_steps, target=[1.0, 0.5]),):
        blocks.append(f"[[keyframes]]\n{body}")
    return ("\n\n" if spaced else "\n").join([*blocks, *tables]) + "\n"


def rope_text(initial_state: str | None = None) -> str:
    """The six-particle rope (:data:`CHAIN_MODEL`, 20 steps of 10 ms) with its end keyed to (0.3, 0, 0.8) m."""
    return scenario_text(keyframe_table("state", 20, particles=[5], x=[[0.3, 0.0, 0.8]]), name="rope",
                         n_steps=20, dt=0.01, model=CHAIN_MODEL, initial_state=initial_state)


# ---------------------------------------------------------------------------- a real Blender
#: Tests that run the real Blender; a machine without it skips them (CI installs no Blender).
needs_blender = pytest.mark.skipif(shutil.which("blender") is None,
                                   reason="Blender is not on PATH (Debian: apt-get install blender)")


def read_blend(blend, script: str, folder) -> dict:
    """What ``script`` (Python run inside Blender, with ``bpy`` and ``out``, the report path) writes
    to ``out`` as JSON, read from the .blend file ``blend`` by a headless Blender."""
    check, report = Path(folder) / "check.py", Path(folder) / "report.json"
    check.write_text("import bpy, json, sys\nout = sys.argv[sys.argv.index('--') + 1]\n" + script)
    subprocess.run(["blender", "-b", str(blend), "--factory-startup", "--python-exit-code", "1", "--python",
                    str(check), "--", str(report)], check=True, capture_output=True, timeout=600)
    return json.loads(report.read_text())
