"""One problem, three methods: L-BFGS-B and IPOPT on single shooting, IPOPT on multiple shooting.

Each method must reach the same optimum (objective and controls) on small
free-particle, flock and cloth problems. Tolerances: the optimisers stop at
‖dφ/du‖ ~ 1e-9 (L-BFGS-B gtol) or an NLP error of 1e-10 (IPOPT), so objectives
agree to ~1e-8 relative and controls to ~1e-4 of their scale.
"""

from __future__ import annotations

import casadi as ca
import helpers
import numpy as np
import pytest

import models
import ocp
from ocp.transcription.multiple_shooting import expanded_step, transcribe

METHODS = {name: helpers.SOLVERS[name] for name in ("lbfgs", "ipopt", "ipopt-ms")}


def free_problem():
    return helpers.free_particles(2, n_steps=20)


def flock_problem():
    return helpers.path_flock()


def cloth_problem(integrator="symplectic_euler", n=3, n_steps=15):
    return helpers.cloth(n, n_steps, integrator)


PROBLEMS = {"free": free_problem, "flock": flock_problem, "cloth": cloth_problem}


@pytest.mark.parametrize("kind", PROBLEMS)
def test_three_methods_reach_the_same_optimum(kind):
    problem = PROBLEMS[kind]()
    sols = {name: ocp.solve(problem, solver) for name, solver in METHODS.items()}
    ref = sols["lbfgs"]
    scale = np.max(np.abs(ref.u))
    for name, sol in sols.items():
        assert isinstance(sol, ocp.Solution) and sol.solver == name
        assert sol.success, sol.summary()
        assert sol.u.shape == problem.u_shape and sol.x.shape == (problem.n_steps + 1,) + problem.x0.shape
        assert sol.objective == pytest.approx(ref.objective, rel=1e-8), name
        np.testing.assert_allclose(sol.u, ref.u, rtol=0, atol=1e-4 * scale, err_msg=name)
        # the history holds φ(u_k) of the rollout for every method, ending at the optimum
        assert sol.history[-1] == pytest.approx(sol.objective, rel=1e-8)
        assert len(sol.history) == len(sol.history_time)
    assert np.max(np.abs(problem.gradient(sols["ipopt-ms"].u))) <= 1e-6 * np.max(np.abs(problem.gradient(0 * ref.u)))
    assert sols["ipopt-ms"].stats["constraint_violation"] <= 1e-9


def test_multiple_shooting_on_a_linear_quadratic_problem_is_one_newton_step():
    # exact Hessian + linear constraints + quadratic φ: the first IPOPT step lands on the optimum
    problem = free_problem()
    sol = ocp.solve(problem, METHODS["ipopt-ms"])
    assert sol.iterations <= 2 and sol.stats["hessian"] == "exact"


def test_multiple_shooting_nlp_layout_and_feasible_start():
    problem = flock_problem()
    rng = np.random.default_rng(0)
    u0 = 0.2 * rng.normal(size=problem.n_controls)
    tr = transcribe(problem, u0)
    ns, N = problem.model.n_state, problem.n_steps
    assert tr.name == "multiple_shooting" and tr.n_u == problem.n_controls
    assert tr.n_w == problem.n_controls + ns * N and tr.n_g == ns * N
    np.testing.assert_array_equal(tr.x0[:tr.n_u], u0)
    fg = ca.Function("fg", [tr.nlp["x"], tr.nlp["p"]], [tr.nlp["f"], tr.nlp["g"]])
    f, g = fg(tr.x0, problem.parameters)
    assert float(f) == pytest.approx(problem.objective(u0), rel=1e-12)     # φ(w0) = φ(u0) on the rollout
    assert np.max(np.abs(np.asarray(g))) <= 1e-12                            # the rollout start is feasible
    np.testing.assert_array_equal(tr.lbg, 0.0)
    np.testing.assert_array_equal(tr.ubg, 0.0)
    # the Hessian of the Lagrangian is sparse: each step couples its own states and controls
    lam = ca.MX.sym("lam", tr.n_g)
    H = ca.hessian(tr.nlp["f"] + ca.dot(lam, tr.nlp["g"]), tr.nlp["x"])[0]
    assert H.sparsity().nnz() < 0.2 * tr.n_w**2


def test_multiple_shooting_with_an_implicit_cloth_step_that_cannot_expand():
    problem = helpers.cloth(3, 8, "implicit_euler", linear_solver="ldl")
    assert not expanded_step(problem.step).is_a("SXFunction")              # the sparse solve stays MX
    a = ocp.solve(problem, METHODS["lbfgs"])
    b = ocp.solve(problem, METHODS["ipopt-ms"])
    assert b.success and b.objective == pytest.approx(a.objective, rel=1e-7)


@pytest.mark.parametrize("controls", [ocp.SplineForces(5), ocp.SubsetForces([0, 2], n_knots=4),
                                      ocp.SharedForce()], ids=["spline", "subset_spline", "shared"])
def test_multiple_shooting_with_control_maps_and_bounds(controls):
    problem = free_problem().replace(controls=controls)
    a = ocp.solve(problem, METHODS["lbfgs"])
    bound = 0.5 * np.max(np.abs(a.u))
    bounded = problem.replace(u_bounds=(-bound, bound))
    ss, ms = ocp.solve(bounded, METHODS["lbfgs"]), ocp.solve(bounded, METHODS["ipopt-ms"])
    assert ms.success and np.max(np.abs(ms.u)) <= bound
    assert ms.objective == pytest.approx(ss.objective, rel=1e-8)


def test_multiple_shooting_with_the_cg_implicit_step():
    problem = cloth_problem("implicit_euler", n=3, n_steps=8)                # CG: the step expands to SX
    a = ocp.solve(problem, METHODS["lbfgs"])
    b = ocp.solve(problem, METHODS["ipopt-ms"])
    assert b.success and b.objective == pytest.approx(a.objective, rel=1e-7)


def test_multiple_shooting_on_a_compiled_problem():
    # the default codegen=True compiles the problem; multiple shooting builds its NLP
    # from the interpreted step and uses the compiled rollout for φ(u_k)
    problem = free_problem()
    sol = ocp.solve(problem, ocp.Ipopt(tol=1e-10, transcription="multiple_shooting"))
    ref = ocp.solve(problem, METHODS["ipopt"])
    assert sol.success and sol.objective == pytest.approx(ref.objective, rel=1e-8)


def test_transcription_settings():
    assert ocp.Ipopt().transcription == "single_shooting" and ocp.Ipopt().name == "ipopt"
    ms = ocp.Ipopt(transcription="multiple_shooting")
    assert ms.name == "ipopt-ms" and ms.hessian_approximation == "exact"
    assert ocp.Ipopt().hessian_approximation == "limited-memory"
    lm = ocp.Ipopt(transcription="multiple_shooting", hessian="limited-memory")
    assert lm.hessian_approximation == "limited-memory"
    with pytest.raises(ValueError, match=r"transcription must be one of .*did you mean 'multiple_shooting'"):
        ocp.Ipopt(transcription="multiple_shootin")
    with pytest.raises(ValueError, match=r"Ipopt.hessian must be"):
        ocp.Ipopt(hessian="bfgs")


def test_multiple_shooting_stops_at_the_iteration_limit_with_a_feasible_rollout():
    # the space wander keeps this problem nonlinear enough not to converge in one Newton step
    problem = flock_problem().replace(model=models.Flock(6, dim=2, seed=3, wander="space"))
    sol = ocp.solve(problem, ocp.Ipopt(max_iter=1, codegen=False, transcription="multiple_shooting"))
    assert sol.status is ocp.Status.MAX_ITERATIONS
    # the returned controls are the best iterate by the rollout's φ, never worse than u = 0
    assert sol.objective <= problem.objective(np.zeros(problem.n_controls))
    assert sol.objective == pytest.approx(problem.objective(sol.u), rel=1e-12)
