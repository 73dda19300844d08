"""The smoothness term ½ β Σ_n ‖C_{n+1} u − C_n u‖² (``smoothness``, issue 13 point 4).

Its value against numpy for every control map, its gradient against central
differences and the explicit adjoint sweep, the LQ problem's closed form with the
term, L-BFGS against IPOPT (both transcriptions), generated C against the
interpreter, β as a parameter of p (no rebuild), and the scenario key's errors.
"""

from __future__ import annotations

import re

import helpers
import numpy as np
import pytest
from helpers import keyframe_table, scenario_text

import ocp
from ocp import codegen
from ocp import scenario as sc
from ocp.codegen import cache as _cache
from ocp.objective import control_roughness

BETA = 0.3
needs_cc = pytest.mark.skipif(_cache.find_compiler()[0] is None, reason="no C compiler (cc, gcc, clang or $CC)")


def _roughness_numpy(problem, u) -> float:
    """Σ_n ‖f_{n+1} − f_n‖² from the numeric forces C u (n_steps, n_particles, dim), no CasADi involved."""
    m = problem.model
    F = problem.controls.matrix(problem.n_steps, m.n_particles, m.dim) @ problem.flat_u(u)
    F = F.reshape(problem.n_steps, m.n_particles * m.dim)
    return float(np.sum((F[1:] - F[:-1]) ** 2))


def _random_u(problem, seed=0, scale=1.0):
    return scale * np.random.default_rng(seed).normal(size=problem.u_shape)


# ---------------------------------------------------------------------------- value
@pytest.mark.parametrize("name", sorted(helpers.CONTROL_MAPS))
def test_value_is_half_beta_times_the_squared_force_changes(name):
    problem = helpers.free_particles(controls=helpers.CONTROL_MAPS[name], smoothness=BETA)
    off = problem.replace(smoothness=0.0)
    u = _random_u(problem)
    expected = 0.5 * BETA * _roughness_numpy(problem, u)
    assert expected > 0.01           # a real contribution, far above round-off
    assert problem.objective(u) - off.objective(u) == pytest.approx(expected, rel=1e-11)


def test_exogenous_forces_are_not_smoothed():
    """A flock's wander e_n is part of the applied force but not of C_n u: the term ignores it."""
    problem = helpers.path_flock().replace(smoothness=BETA)
    assert problem.exogenous is not None and np.ptp(problem.exogenous) > 0
    u = _random_u(problem, scale=0.1)
    diff = problem.objective(u) - problem.replace(smoothness=0.0).objective(u)
    assert diff == pytest.approx(0.5 * BETA * _roughness_numpy(problem, u), rel=1e-10)
    # constant controls have no change: the term is zero although the wander changes every step
    const = np.broadcast_to(_random_u(problem, 1)[:1], problem.u_shape)
    assert problem.objective(const) == pytest.approx(problem.replace(smoothness=0.0).objective(const), rel=1e-13)


def test_one_step_has_nothing_to_smooth_and_numpy_helper():
    problem = helpers.free_particles(n_steps=1, smoothness=5.0)
    u = _random_u(problem)
    assert problem.objective(u) == pytest.approx(problem.replace(smoothness=0.0).objective(u), rel=1e-14)
    F = np.arange(12.0).reshape(3, 4)
    assert control_roughness(F) == 3 * 3 * 1.0   # every column differs from the last by 1
    assert control_roughness(F[:, :1]) == 0.0


def test_beta_is_a_parameter_of_p():
    """Every β > 0 is evaluated by the same Functions: only p changes (compiled Functions need no
    rebuild). β = 0 builds a graph without the term (test_zero_smoothness_leaves_the_term_out_of_the_graph)."""
    problem = helpers.free_particles(smoothness=1.0)
    other = problem.replace(smoothness=2.5)
    L = problem.layout
    assert L == other.layout and L.size == problem.parameters.size
    assert problem.parameters[L.smoothness] == 1.0 and other.parameters[L.smoothness] == 2.5
    assert problem.replace(smoothness=0.0).parameters[L.smoothness] == 0.0
    assert problem.parameters[L.alpha] == problem.alpha
    np.testing.assert_array_equal(problem.parameters[L.weights], [kf.weight for kf in problem.keyframes])
    u = _random_u(problem)
    via_p = float(problem.functions.objective(u.ravel(), other.parameters))
    assert via_p == pytest.approx(other.objective(u), rel=1e-14)


# ---------------------------------------------------------------------------- gradient
@pytest.mark.parametrize("make", [
    lambda: helpers.free_particles(controls=ocp.SplineForces(5), smoothness=BETA),
    lambda: helpers.cloth(3, n_steps=8).replace(smoothness=1e-2),
    lambda: helpers.cloth(3, n_steps=8, integrator="implicit_euler").replace(smoothness=1e-2),
], ids=["free-spline", "cloth", "cloth-implicit"])
def test_gradient_matches_central_differences_and_the_adjoint_sweep(make):
    problem = make()
    u = _random_u(problem, scale=0.05).ravel()
    g = problem.gradient(u)
    fd = helpers.central_difference(problem.objective, u)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(fd)))
    reference, _ = ocp.adjoint_gradient(problem, u)
    np.testing.assert_allclose(reference.ravel(), g, rtol=1e-10, atol=1e-12 * np.max(np.abs(g)))
    # the term's share: β · Dᵀ D F pulled back through C (numpy) is the gradient's change
    off = problem.replace(smoothness=0.0)
    m = problem.model
    C = problem.controls.matrix(problem.n_steps, m.n_particles, m.dim)
    N, nd = problem.n_steps, m.n_particles * m.dim
    D = np.kron(np.diff(np.eye(N), axis=0), np.eye(nd))
    np.testing.assert_allclose(g - off.gradient(u), problem.smoothness * C.T @ (D.T @ (D @ (C @ u))),
                               rtol=1e-8, atol=1e-10 * np.max(np.abs(g)))


def test_checkpointed_gradient_is_the_stored_sweeps():
    problem = helpers.cloth(3, n_steps=12).replace(smoothness=1e-2, checkpoints=None)
    checkpointed = problem.replace(checkpoints=3)
    assert checkpointed.segments is not None
    u = _random_u(problem, scale=0.05)
    np.testing.assert_allclose(checkpointed.gradient(u), problem.gradient(u), rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------------------- optima
def test_lq_closed_form_with_smoothness():
    problem, u_star, phi_star = helpers.lq(smoothness=BETA)
    plain_u = helpers.lq()[1]
    assert np.max(np.abs(u_star - plain_u)) > 0.1 * np.max(np.abs(plain_u))   # β changes the optimum
    assert problem.objective(u_star) == pytest.approx(phi_star, rel=1e-12)
    assert np.max(np.abs(problem.gradient(u_star))) < 1e-10
    np.testing.assert_allclose(helpers.quadratic_optimum(problem), u_star.ravel(), rtol=1e-9, atol=1e-12)
    for name in ("lbfgs", "ipopt"):
        sol = ocp.solve(problem, helpers.SOLVERS[name])
        assert sol.objective == pytest.approx(phi_star, rel=1e-9), name
        np.testing.assert_allclose(sol.u, u_star, atol=1e-6 * np.max(np.abs(u_star)))


def test_smoothness_reduces_the_force_changes_at_the_optimum():
    problem, rough, _ = helpers.lq()
    smooth = helpers.lq(smoothness=10 * BETA)[1]
    assert np.abs(np.diff(smooth, axis=0)).max() < 0.5 * np.abs(np.diff(rough, axis=0)).max()


def test_lbfgs_and_both_ipopt_transcriptions_agree_on_a_cloth():
    problem = helpers.cloth(3, n_steps=10).replace(smoothness=1e-2)
    sols = {name: ocp.solve(problem, helpers.SOLVERS[name]) for name in ("lbfgs", "ipopt", "ipopt-ms")}
    ref = sols["ipopt-ms"]
    assert ref.status is ocp.Status.CONVERGED
    for name, sol in sols.items():
        assert sol.objective == pytest.approx(ref.objective, rel=1e-6), name
        np.testing.assert_allclose(sol.u, ref.u, atol=1e-4 * np.max(np.abs(ref.u)), err_msg=name)
    # and the term is active at the optimum: without it the optimum differs
    plain = ocp.solve(problem.replace(smoothness=0.0), helpers.SOLVERS["lbfgs"])
    assert np.max(np.abs(plain.u - ref.u)) > 1e-2 * np.max(np.abs(ref.u))


# ---------------------------------------------------------------------------- generated C
@needs_cc
def test_compiled_c_equals_the_interpreter(tmp_path, monkeypatch):
    monkeypatch.setenv(codegen.CACHE_ENV, str(tmp_path))
    problem = helpers.free_particles(controls=ocp.SplineForces(5), smoothness=BETA)
    compiled = problem.compile()
    assert compiled.compile_info.compiled
    u = _random_u(problem)
    assert compiled.objective(u) == pytest.approx(problem.objective(u), rel=1e-13)
    np.testing.assert_allclose(compiled.gradient(u), problem.gradient(u), rtol=1e-12, atol=1e-13)
    # another β > 0 is the same source: a cache hit, no new compile
    again = problem.replace(smoothness=7.0)
    assert codegen.generate_source(again) == codegen.generate_source(problem)
    hit = again.compile()
    assert hit.compile_info.cache_hit
    assert hit.objective(u) == pytest.approx(again.objective(u), rel=1e-13)


def test_zero_smoothness_leaves_the_term_out_of_the_graph():
    """β = 0 builds no roughness term: another source, a smaller work vector, the same φ and ∇φ as
    the graph with the term evaluated at β = 0."""
    rough = helpers.cloth().replace(smoothness=BETA)
    plain = rough.replace(smoothness=0.0)
    assert codegen.generate_source(plain) != codegen.generate_source(rough)
    g_rough, g_plain = rough.graph.objective_gradient, plain.graph.objective_gradient
    assert g_plain.sz_w() < g_rough.sz_w()
    u = _random_u(plain)
    p0 = rough.parameters.copy()
    p0[rough.layout.smoothness] = 0.0
    np.testing.assert_array_equal(p0, plain.parameters)
    f_r, df_r = (np.asarray(a).ravel() for a in g_rough(u.ravel(), p0))
    f_p, df_p = (np.asarray(a).ravel() for a in g_plain(u.ravel(), p0))
    assert f_p[0] == pytest.approx(f_r[0], rel=1e-14)
    np.testing.assert_allclose(df_p, df_r, rtol=1e-13, atol=1e-15 * np.max(np.abs(df_r)))
    # the β = 0 graph handed a p with β ≠ 0 is NaN, never a silently wrong φ; p itself is read-only
    p1 = plain.parameters.copy()
    p1[plain.layout.smoothness] = BETA
    f1, df1 = (np.asarray(a).ravel() for a in g_plain(u.ravel(), p1))
    assert np.isnan(f1[0]) and np.isnan(df1).all()
    with pytest.raises(ValueError, match="read-only"):
        plain.parameters[plain.layout.smoothness] = BETA


# ---------------------------------------------------------------------------- validation
def test_problem_refuses_bad_smoothness():
    problem = helpers.free_particles()
    assert problem.smoothness == 0.0 and "smoothness" not in repr(problem)
    with pytest.raises(ValueError, match="smoothness must be >= 0"):
        problem.replace(smoothness=-1.0)
    with pytest.raises(ValueError, match="smoothness must be finite"):
        problem.replace(smoothness=float("nan"))
    with pytest.raises(TypeError, match="smoothness must be a real number"):
        problem.replace(smoothness="0.1")
    kept = problem.replace(smoothness=0.5).replace(alpha=0.1)
    assert kept.smoothness == 0.5 and "smoothness=0.5" in repr(kept)


SCENARIO = scenario_text(
    keyframe_table("center_of_mass", 10, target=[1.0, 0.0]), name=None, n_steps=10,
    settings="alpha = 1e-3\nsmoothness = 0.25", model='type = "free_particles"\nn_particles = 2\ndim = 2',
    initial_state=None, spaced=True)


def test_scenario_key_reaches_the_problem():
    assert sc.scenario_from_text(SCENARIO, smoke=False).problem.smoothness == 0.25
    assert sc.scenario_from_text(SCENARIO.replace("smoothness = 0.25\n", ""), smoke=False).problem.smoothness == 0.0


@pytest.mark.parametrize("new, match", [
    ("smoothness = -0.1", r"smoothness must be >= 0 .*0 turns it off"),
    ('smoothness = "high"', r"smoothness must be a (real )?number"),
    ("smoothness = nan", r"smoothness must be finite|nan"),
    ("smoothness = true", r"smoothness must be a (real )?number"),
    ("smoothnes = 0.25", r"unknown key 'smoothnes'.*did you mean 'smoothness'"),
])
def test_scenario_key_errors_name_key_and_line(new, match):
    text = SCENARIO.replace("smoothness = 0.25", new)
    with pytest.raises(ValueError) as info:
        sc.scenario_from_text(text, source="bad.toml", smoke=False)
    msg = str(info.value)
    assert re.search(match, msg), msg
    assert msg.startswith("bad.toml, line 4"), msg


def test_smoke_table_overrides_alpha_and_smoothness():
    text = SCENARIO + "\n[smoke]\nn_steps = 4\nalpha = 1e-5\nsmoothness = 0.5\n"
    full, smoke = (sc.scenario_from_text(text, smoke=s).problem for s in (False, True))
    assert (full.alpha, full.smoothness) == (1e-3, 0.25)
    assert (smoke.alpha, smoke.smoothness, smoke.n_steps) == (1e-5, 0.5, 4)
    bad = text.replace("smoothness = 0.5", "smoothness = -2.0")
    with pytest.raises(ValueError) as info:
        sc.scenario_from_text(bad, source="bad.toml", smoke=True)
    assert re.match(rf"bad\.toml, line {bad.splitlines().index('smoothness = -2.0') + 1}: ", str(info.value))
    assert "smoothness must be >= 0" in str(info.value)
