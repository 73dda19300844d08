"""Scaled controls u = S ũ (ocp/scaling.py, KeyframeProblem(control_scale=...), [controls] scale).

The scaled view has the same φ at corresponding points, its gradient is s ⊙ ∇φ (and the
central differences of φ̃), bounds map to l / s and h / s, both solvers reach the
closed-form optimum through it, and what solve() returns is in N.
"""

from __future__ import annotations

import helpers
import numpy as np
import pytest
from helpers import keyframe_table, scenario_text

import models
import ocp
from ocp.scaling import ScaledControls, control_scale
from ocp.scenario import scenario_from_text

SETTINGS = ["mass", "impulse", "jacobi"]


def _scaled_pair(setting, controls=None):
    problem = helpers.free_particles(controls=controls).replace(control_scale=setting)
    return problem, problem.scaled()


@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("kind", sorted(helpers.CONTROL_MAPS))
def test_same_objective_and_scaled_gradient(setting, kind):
    problem, view = _scaled_pair(setting, helpers.CONTROL_MAPS[kind])
    s = problem.scale
    assert s is not None and s.shape == (problem.n_controls,) and np.all(s > 0)
    rng = np.random.default_rng(3)
    ut = rng.normal(size=problem.n_controls)
    u = s * ut
    assert view.objective(ut) == pytest.approx(problem.objective(u), rel=1e-13)
    g, gt = problem.gradient(u), view.gradient(ut)
    np.testing.assert_allclose(gt, s * g, rtol=1e-12, atol=1e-14 * np.abs(s * g).max())
    fd = helpers.central_difference(view.objective, ut, h=1e-6 * max(1.0, np.abs(ut).max()))
    np.testing.assert_allclose(gt, fd, rtol=1e-6, atol=1e-7 * np.abs(gt).max())
    # trajectories and forces are those of the physical u = s ⊙ ũ
    np.testing.assert_allclose(view.simulate(ut).x, problem.simulate(u).x, rtol=1e-13, atol=1e-13)
    n, d = problem.model.n_particles, problem.model.dim
    np.testing.assert_allclose(view.controls.apply(ut, problem.n_steps, n, d),
                               problem.controls.apply(u, problem.n_steps, n, d), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(view.controls.fit(problem.controls.apply(u, problem.n_steps, n, d),
                                                 problem.n_steps, n, d).ravel(), ut, rtol=1e-8, atol=1e-8)


def test_mass_and_impulse_scales_are_the_driven_particles_masses():
    problem = helpers.free_particles()                   # masses 1, 2, 0.5 kg, dt = 0.1 s
    masses, N, d = problem.model.masses, problem.n_steps, problem.model.dim
    per = control_scale("mass", ocp.PerParticleForces(), masses, N, d, problem.dt).reshape(N, 3, d)
    np.testing.assert_allclose(per, np.broadcast_to(masses[None, :, None], (N, 3, d)))
    impulse = control_scale("impulse", ocp.SplineForces(5), masses, N, d, problem.dt).reshape(5, 3, d)
    np.testing.assert_allclose(impulse, np.broadcast_to(masses[None, :, None] / 0.1, (5, 3, d)))
    shared = control_scale("mass", ocp.SharedForce(), masses, N, d, problem.dt)
    np.testing.assert_allclose(shared, masses.mean())    # one force on every particle: their mean mass
    subset = control_scale("mass", ocp.SubsetForces([2, 0]), masses, N, d, problem.dt).reshape(N, 2, d)
    np.testing.assert_allclose(subset[0, :, 0], [0.5, 1.0])
    # masses of 1 and the identity: no scaling at all
    flock = helpers.path_flock().replace(control_scale="mass")
    assert flock.scale is None and flock.scaled() is flock


def _hessian_diagonal(problem):
    import casadi as ca
    u, p = ca.MX.sym("u", problem.n_controls), ca.MX.sym("p", problem.layout.size)
    H, _ = ca.hessian(problem.graph.objective(u, p), u)
    return np.diag(np.asarray(ca.Function("H", [u, p], [H])(0, problem.parameters)))


def test_jacobi_is_the_hessian_diagonal_for_free_particles():
    """Linear dynamics, quadratic φ: s = 1 / √diag(∇²φ) exactly (state and centre-of-mass keyframes)."""
    problem, _, _ = helpers.lq()
    problem = problem.replace(keyframes=problem.keyframes + (ocp.CenterOfMassKeyframe(8, [0.3, -0.2],
                                                                                      velocity=[0.0, 1.0],
                                                                                      weight=1.5),))
    s = problem.replace(control_scale="jacobi").scale
    np.testing.assert_allclose(s, 1.0 / np.sqrt(_hessian_diagonal(problem)), rtol=1e-10)
    # the scaled Hessian has a unit diagonal
    np.testing.assert_allclose(_hessian_diagonal(problem.replace(control_scale="jacobi").scaled()), 1.0,
                               rtol=1e-10)


def test_jacobi_refuses_controls_without_effect():
    problem = helpers.free_particles(alpha=0.0)          # the last keyframe is at n_steps: every control acts
    assert problem.replace(control_scale="jacobi").scale is not None
    early = problem.replace(keyframes=problem.keyframes[:1])   # controls after step N/2 do nothing
    with pytest.raises(ValueError, match="without effect on φ.*alpha > 0"):
        early.replace(control_scale="jacobi")


@pytest.mark.parametrize("solver", ["lbfgs", "lbfgs-scipy", "ipopt", "ipopt-ms"])
@pytest.mark.parametrize("setting", ["mass", "jacobi"])
def test_solvers_reach_the_closed_form_optimum_through_the_scaling(solver, setting):
    problem, u_star, phi_star = helpers.lq()
    scaled = problem.replace(control_scale=setting)
    seen = []
    sol = ocp.solve(scaled, helpers.SOLVERS[solver].__class__(**{**_settings(helpers.SOLVERS[solver]),
                                                                   "callback": seen.append}))
    assert sol.u.shape == problem.u_shape
    np.testing.assert_allclose(sol.u, u_star, rtol=1e-5, atol=1e-6 * np.abs(u_star).max())
    assert sol.objective == pytest.approx(phi_star, rel=1e-9)
    assert sol.stats["control_scale"] == setting
    np.testing.assert_allclose(sol.x, problem.simulate(sol.u).x, rtol=1e-12, atol=1e-12)
    # the callbacks see forces [N] too: φ of the iterate's u is its objective
    last = [it for it in seen if it.u is not None][-1]
    assert problem.objective(last.u) == pytest.approx(last.objective, rel=1e-9)


def _settings(solver):
    import dataclasses
    return {f.name: getattr(solver, f.name) for f in dataclasses.fields(solver) if f.init}


@pytest.mark.parametrize("solver", ["lbfgs-scipy", "ipopt"])
def test_bounds_map_to_the_scaled_variables(solver):
    problem = helpers.free_particles(u_bounds=(-1.5, 2.0))
    reference = ocp.solve(problem, helpers.SOLVERS[solver])
    scaled = problem.replace(control_scale="mass")
    view = scaled.scaled()
    s = scaled.scale
    np.testing.assert_allclose(view.u_bounds[0], -1.5 / s)
    np.testing.assert_allclose(view.u_bounds[1], 2.0 / s)
    assert np.isclose(np.clip(2.0 / s, *view.u_bounds), 2.0 / s).all()
    sol = ocp.solve(scaled, helpers.SOLVERS[solver])
    assert sol.u.min() >= -1.5 - 1e-9 and sol.u.max() <= 2.0 + 1e-9
    assert np.sum(np.isclose(sol.u, -1.5) | np.isclose(sol.u, 2.0)) > 0     # some bound is active
    assert sol.objective == pytest.approx(reference.objective, rel=1e-7)
    np.testing.assert_allclose(sol.u, reference.u, atol=1e-4)


def test_compiled_scaled_view_equals_the_interpreted_one(tmp_path):
    problem = helpers.cloth(n=3, n_steps=10).replace(control_scale="jacobi")
    compiled = problem.compile(cache_dir=tmp_path)
    view, cview = problem.scaled(), compiled.scaled()
    assert cview.compile_info.compiled
    ut = np.random.default_rng(0).normal(size=problem.n_controls)
    f, g = view.objective_and_gradient(ut)
    cf, cg = cview.objective_and_gradient(ut)
    assert cf == pytest.approx(f, rel=1e-12)
    np.testing.assert_allclose(cg, g, rtol=1e-9, atol=1e-12 * np.abs(g).max())
    np.testing.assert_allclose(cview.simulate(ut).x, view.simulate(ut).x, rtol=1e-12, atol=1e-12)
    sol = ocp.solve(compiled, ocp.LBFGS(max_iter=30))
    ref = ocp.solve(problem, ocp.LBFGS(max_iter=30, codegen=False))
    assert sol.objective == pytest.approx(ref.objective, rel=1e-6)


def test_array_scale_and_its_errors():
    problem = helpers.free_particles()
    s = np.linspace(0.5, 2.0, problem.model.n_particles)[None, :, None]
    scaled = problem.replace(control_scale=s)
    np.testing.assert_allclose(scaled.scale.reshape(problem.u_shape), np.broadcast_to(s, problem.u_shape))
    assert "control_scale='array'" in repr(scaled)
    assert problem.replace(control_scale=1.0).scale is None
    with pytest.raises(ValueError, match="'mass'"):
        problem.replace(control_scale="mas")
    with pytest.raises(ValueError, match="> 0"):
        problem.replace(control_scale=-1.0)
    with pytest.raises(ValueError, match="broadcasts"):
        problem.replace(control_scale=np.ones(7))
    with pytest.raises(ValueError, match="finite"):
        problem.replace(control_scale=np.nan)


def _ring_text(scale_line: str) -> str:
    return scenario_text(keyframe_table("center_of_mass", -1, target=[0.5, 0.1, 0.5]), name=None, n_steps=10, dt=0.01,
                         model='type = "cloth"\nrows = 3\ncols = 3\nmass = 0.002\nintegrator = "implicit_euler"',
                         initial_state=None, tables=(f"[controls]\n{scale_line}",))


def test_scenario_key():
    sc = scenario_from_text(_ring_text('scale = "jacobi"'), smoke=False)
    assert sc.problem.control_scale == "jacobi" and sc.problem.scale is not None
    assert scenario_from_text(_ring_text(""), smoke=False).problem.control_scale is None
    with pytest.raises(ValueError, match=r"scale.*'mass'"):
        scenario_from_text(_ring_text('scale = "mas"'), smoke=False)
    with pytest.raises(ValueError, match="scale"):
        scenario_from_text(_ring_text("scale = 2.0"), smoke=False)


def test_scaled_solution_saves_and_plots_in_newtons(tmp_path):
    model = models.FreeParticles(2, 2, mass=[0.01, 0.002])
    x0 = np.array([[0.0, 0.0], [1.0, 0.0]])
    problem = ocp.KeyframeProblem(model, x0, np.zeros((2, 2)), 10, 0.1,
                                  [ocp.StateKeyframe(10, x=x0 + 0.5)], alpha=1e-6, control_scale="mass")
    sol = ocp.solve(problem, ocp.LBFGS(codegen=False))
    assert sol.keyframe_errors.max() < 1e-3
    result = ocp.Result.from_solution(sol, dt=problem.dt)
    path = ocp.save_result(result, tmp_path / "r")
    np.testing.assert_array_equal(ocp.load_result(path).u, sol.u)
    np.testing.assert_allclose(problem.simulate(ocp.load_result(path).u).x, sol.x, rtol=1e-12, atol=1e-12)


def test_scaled_controls_matrix():
    masses, N, d = np.array([1.0, 2.0]), 4, 2
    base = ocp.SplineForces(3, degree=2)
    s = control_scale("mass", base, masses, N, d, 0.1)
    scaled = ScaledControls(base, s)
    ut = np.arange(base.n_controls(N, 2, d), dtype=float)
    np.testing.assert_allclose(scaled.matrix(N, 2, d) @ ut, base.matrix(N, 2, d) @ (s * ut))
