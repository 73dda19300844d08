"""The implicit cloth step: CG against the direct solvers, its explicit reverse, residuals, codegen.

Finite differences are central, along random directions in u-space with
h = 1e-5: the truncation error is O(h²) and round-off O(1e-16 φ / h), so
about 1e-9 relative is expected; the tests allow 1e-6.
"""

from __future__ import annotations

import warnings

import casadi as ca
import helpers
import numpy as np
import pytest

import models
import ocp
from models.integrators import implicit_system
from models.linear_solve import cg_iterations
from ocp.objective import applied_forces

FD_STEP = 1e-5
FD_RTOL = 1e-6


def contact_cloth(n, **params):
    """An n×n benchmark cloth (damping 0.5) above a ground it touches within a few steps, and a sphere."""
    obstacles = (models.Ground(height=-0.02, damping=2.0, friction=1.0),
                 models.Sphere(center=(0.5, 0.25, 0.4), radius=0.3, damping=2.0, friction=1.0))
    return models.Cloth.grid(n, n, integrator="implicit_euler", obstacles=obstacles, **params)


def contact_problem(n, n_steps=20, **params):
    cloth = contact_cloth(n, **params)
    x0, v0 = cloth.initial_state()
    edge = cloth.index(n - 1, range(n))
    kfs = [ocp.StateKeyframe(step=n_steps, x=x0[edge] + [0.0, 0.3, 0.2], particles=edge),
           ocp.CenterOfMassKeyframe(step=n_steps, target=x0.mean(axis=0) + [0.0, 0.1, 0.0])]
    return ocp.KeyframeProblem(cloth, x0, v0, n_steps, 0.01, kfs, alpha=1e-3)


def random_state(cloth, seed=0):
    rng = np.random.default_rng(seed)
    x0, _ = cloth.initial_state()
    return (np.concatenate([x0.ravel() + 0.01 * rng.normal(size=x0.size), 0.3 * rng.normal(size=x0.size)]),
            0.1 * rng.normal(size=x0.size))


def forces_of(problem, u):
    us = ca.MX.sym("u", problem.n_controls)
    return np.asarray(ca.Function("forces", [us], [applied_forces(problem, us)])(u)).T


def vjp(step, q, u, seed):
    qs, us = ca.MX.sym("q", q.size), ca.MX.sym("u", u.size)
    out = step(qs, us)
    f = ca.Function("vjp", [qs, us], [ca.jtimes(out, qs, ca.DM(seed), True), ca.jtimes(out, us, ca.DM(seed), True)])
    return tuple(np.asarray(a).ravel() for a in f(q, u))


# ---------------------------------------------------------------------- the step
@pytest.mark.parametrize("preconditioner", ["jacobi", "block_jacobi"])
def test_cg_step_matches_the_direct_step_to_its_tolerance(preconditioner):
    cg = contact_cloth(8, preconditioner=preconditioner, drag=0.2)
    ldl = models.Cloth.grid(8, 8, integrator="implicit_euler", obstacles=cg.obstacles, drag=0.2, linear_solver="ldl")
    q, u = random_state(cg)
    a = np.asarray(cg.step_function(0.01)(q, u)).ravel()
    b = np.asarray(ldl.step_function(0.01)(q, u)).ravel()
    dv = b[cg.n_state // 2:] - q[cg.n_state // 2:]
    assert np.linalg.norm(a - b) <= 1e-9 * np.linalg.norm(dv)
    few = models.Cloth.grid(8, 8, integrator="implicit_euler", obstacles=cg.obstacles, drag=0.2, cg_iterations=2)
    c = np.asarray(few.step_function(0.01)(q, u)).ravel()
    assert np.linalg.norm(c - b) > 1e-4 * np.linalg.norm(dv)  # the count matters: 2 iterations are not enough


def test_condition_estimate_bounds_the_scaled_system():
    cloth = contact_cloth(6)
    q, u = random_state(cloth, seed=2)
    sys = implicit_system(cloth._forces.linearize, cloth.masses, 3, 0.01, cloth.pinned)
    a, _ = sys.system(q, u)
    A = ca.DM(sys.pattern.sparsity, a).full()
    d = 1 / np.sqrt(np.diag(A))
    ev = np.linalg.eigvalsh(d[:, None] * A * d[None, :])
    kappa = cloth.condition_estimate(0.01)
    assert ev.min() > 0 and ev.max() / ev.min() <= kappa
    assert cloth.cg_iteration_count(0.01) == cg_iterations(kappa, 1e-12)
    assert cg_iterations(kappa, 1e-14) > cg_iterations(kappa, 1e-12)


@pytest.mark.parametrize("solver", ["cg", "ldl", "qr", "csparse"])
def test_explicit_reverse_matches_central_differences_of_the_step(solver):
    cloth = contact_cloth(5, linear_solver=solver, pinned=[0, 4, 12], implicit_families=("stretch", "shear"),
                          drag=0.1)
    step = cloth.step_function(0.01)
    assert "adj1_f" in str(step.reverse(1))  # the registered reverse, not CasADi's AD of the solve
    q, u = random_state(cloth, seed=3)
    rng = np.random.default_rng(4)
    seed = rng.normal(size=q.size)
    gq, gu = vjp(step, q, u, seed)
    for g, which, h in ((gq, 0, 1e-6), (gu, 1, 1e-3)):  # the step is linear in u: any h is exact
        d = rng.normal(size=g.size)
        args = [[q, u], [q, u]]
        args[0][which] = args[0][which] + h * d
        args[1][which] = args[1][which] - h * d
        fd = (seed @ np.asarray(step(*args[0])).ravel() - seed @ np.asarray(step(*args[1])).ravel()) / (2 * h)
        assert abs(fd - g @ d) <= 1e-7 * abs(g @ d)


@pytest.mark.parametrize("solver", ["ldl", "qr"])
def test_explicit_reverse_equals_casadis_ad_of_the_direct_solve(solver):
    cloth = contact_cloth(5, linear_solver=solver)
    q, u = random_state(cloth, seed=5)
    sys = implicit_system(cloth._forces.linearize, cloth.masses, 3, 0.01, cloth.pinned)
    qs, us = ca.MX.sym("q", q.size), ca.MX.sym("u", u.size)
    a, b = sys.system(qs, us)
    nd = u.size
    v_next = ca.DM(sys.free) * (qs[nd:] + ca.solve(ca.MX(sys.pattern.sparsity, a), b, solver))
    plain = ca.Function("plain", [qs, us], [ca.vertcat(qs[:nd] + 0.01 * v_next, v_next)])
    seed = np.random.default_rng(6).normal(size=q.size)
    ours, ref = vjp(cloth.step_function(0.01), q, u, seed), vjp(plain, q, u, seed)
    for x, y in zip(ours, ref, strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-11 * np.abs(y).max())


def test_reverse_solves_once_and_never_re_solves_forward():
    for solver, name in (("ldl", "solve"), ("cg", "cg_solve")):
        step = contact_cloth(4, linear_solver=solver).step_function(0.01)
        adj = step.reverse(1)
        calls = [adj.instruction_MX(k) for k in range(adj.n_instructions())
                 if adj.instruction_id(k) in (ca.OP_CALL, ca.OP_SOLVE)]
        names = [c.which_function().name() if c.is_call() else "solve" for c in calls]
        assert names.count(name) == 1, (solver, names)


# ---------------------------------------------------------------------- gradients of the problem
@pytest.mark.parametrize("n", [10, 30])
def test_cg_gradient_matches_central_differences_in_contact(n):
    problem = contact_problem(n, n_steps=20 if n == 10 else 12).compile()
    traj = problem.simulate()
    for ob in problem.model.obstacles:
        assert np.sum(ob.distance(traj.x.reshape(-1, 3)) < ob.smoothing) > 0  # both obstacles touch the cloth
    rng = np.random.default_rng(1)
    u = 0.05 * rng.normal(size=problem.n_controls)
    helpers.assert_gradient_along_random_directions(problem, u, rng, FD_STEP, FD_RTOL)


def test_cg_gradient_matches_the_direct_solve():
    cg, ldl = contact_problem(10), contact_problem(10, linear_solver="ldl")
    u = 0.05 * np.random.default_rng(2).normal(size=cg.n_controls)
    (f1, g1), (f2, g2) = cg.objective_and_gradient(u), ldl.objective_and_gradient(u)
    assert f1 == pytest.approx(f2, rel=1e-10)
    assert np.linalg.norm(g1 - g2) <= 1e-8 * np.linalg.norm(g2)


# ---------------------------------------------------------------------- residuals
def test_residuals_after_a_rollout_and_the_warning_names_step_and_fix():
    problem = contact_problem(8)
    u = 0.05 * np.random.default_rng(3).normal(size=problem.n_controls)
    traj, forces = problem.simulate(u), forces_of(problem, u)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = problem.model.linear_residuals(traj.q, forces, problem.dt)
    assert r.shape == (problem.n_steps,) and r.max() <= problem.model.cg_tolerance
    few = contact_problem(8, cg_iterations=3)
    traj = few.simulate(u)
    with pytest.warns(RuntimeWarning, match=r"step \d+ .*cg_iterations.*linear_solver='ldl'"):
        r3 = few.model.linear_residuals(traj.q, forces, few.dt)
    assert r3.max() > 1e3 * r.max()
    with pytest.raises(ValueError, match=r"and forces \(n_steps, 192\)"):
        few.model.linear_residuals(traj.q, forces[:-1], few.dt)


def test_every_solve_checks_its_cg_residuals():
    problem = contact_problem(6, n_steps=10)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        sol = ocp.solve(problem, ocp.LBFGS(max_iter=2, codegen=False))
    assert 0 <= sol.stats["linear_residual_max"] <= problem.model.cg_tolerance
    few = contact_problem(6, n_steps=10, cg_iterations=2)
    with pytest.warns(RuntimeWarning, match=r"the CG solve of step \d+ .*cg_iterations"):
        sol = ocp.solve(few, ocp.LBFGS(max_iter=2, codegen=False))
    assert sol.stats["linear_residual_max"] > few.model.cg_tolerance


def test_stiff_system_warns_to_use_a_direct_solver():
    cloth = models.Cloth.grid(4, 4, integrator="implicit_euler", stretch_stiffness=5e4)
    with pytest.warns(RuntimeWarning, match="linear_solver='ldl'"):
        cloth.step_function(1 / 30)


# ---------------------------------------------------------------------- code generation
def test_compiled_cg_matches_the_vm():
    problem = contact_problem(10, n_steps=10)
    compiled = problem.compile()
    assert compiled.compile_info.compiled
    u = 0.05 * np.random.default_rng(5).normal(size=problem.n_controls)
    (f1, g1), (f2, g2) = problem.objective_and_gradient(u), compiled.objective_and_gradient(u)
    assert f1 == pytest.approx(f2, rel=1e-13)
    np.testing.assert_allclose(g2, g1, rtol=0, atol=1e-12 * np.abs(g1).max())


def test_compiled_60x60_runs_and_ldl_refuses_the_stack():
    problem = contact_problem(60, n_steps=2)
    compiled = problem.compile()
    assert compiled.compile_info.compiled
    u = 0.05 * np.random.default_rng(6).normal(size=problem.n_controls)
    f, g = compiled.objective_and_gradient(u)
    f_vm, g_vm = problem.objective_and_gradient(u)
    assert f == pytest.approx(f_vm, rel=1e-12) and np.linalg.norm(g - g_vm) <= 1e-11 * np.linalg.norm(g_vm)
    ldl = contact_problem(30, n_steps=1, linear_solver="ldl")
    with pytest.warns(ocp.CodegenWarning, match=r"MiB of local arrays on the C stack \(lt\["):
        fallback = ldl.compile()
    assert not fallback.compile_info.compiled
    assert fallback.objective(u[:ldl.n_controls]) == pytest.approx(ldl.objective(u[:ldl.n_controls]))
