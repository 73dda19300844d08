"""Control maps C_n: shapes, linearity, the effort Σ‖C_n u‖², gradients, and solves through both solvers.

The reference optimum is exact: free particles with linear drag are linear, so
φ(u) = φ(0) + gᵀu + ½ uᵀHu is quadratic for every linear map C and its
minimiser is u* = −H⁻¹ g (H and g from CasADi at u = 0).
"""

from __future__ import annotations

import casadi as ca
import helpers
import numpy as np
import pytest
from helpers import central_difference, quadratic_optimum

import models
import ocp
from ocp.controls import bspline_basis

N, DIM = 12, 2

MAPS = helpers.CONTROL_MAPS
SHAPES = {
    "per_particle": (N, 3, DIM), "spline": (5, 3, DIM), "spline_linear": (4, 3, DIM), "shared": (N, DIM),
    "shared_spline": (4, DIM), "subset": (N, 2, DIM), "subset_spline": (4, 1, DIM),
}


def free_problem(controls, **kw):
    return helpers.free_particles(DIM, n_steps=N, controls=controls, **kw)


# ---------------------------------------------------------------------------- the maps as matrices
@pytest.mark.parametrize("name", MAPS)
def test_shape_matrix_effort_and_fit_agree(name, rng):
    cmap = MAPS[name]
    n = 3
    assert cmap.shape(N, n, DIM) == SHAPES[name]
    problem = free_problem(cmap)
    assert problem.u_shape == SHAPES[name] and problem.n_controls == np.prod(SHAPES[name])
    u = rng.normal(size=problem.n_controls)
    us = ca.MX.sym("u", problem.n_controls)
    f = ca.Function("f", [us], [cmap.forces(us, N, n, DIM), cmap.effort(us, N, n, DIM),
                                cmap.force_vectors(us, N, n, DIM)])
    F, effort, V = (np.asarray(a) for a in f(u))
    C = cmap.matrix(N, n, DIM)
    assert C.shape == (N * n * DIM, problem.n_controls)
    forces = cmap.apply(u, N, n, DIM)
    assert forces.shape == (N, n, DIM)
    # column n of F is C_n u, and F.ravel(order="F") = C u
    np.testing.assert_allclose(F.ravel(order="F"), C @ u, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(F.T.reshape(N, n, DIM), forces, rtol=1e-14, atol=1e-14)
    # the effort term is Σ_n ‖C_n u‖²
    assert effort.item() == pytest.approx(np.sum(forces**2), rel=1e-13)
    # every force the limit sees is a particle's force at some step, and every non-zero force is seen
    seen = {tuple(np.round(c, 12)) for c in V.T}
    actual = {tuple(np.round(c, 12)) for c in forces.reshape(-1, DIM) if np.any(c != 0)}
    assert actual <= seen
    # fit inverts apply on the range of C
    np.testing.assert_allclose(cmap.fit(forces, N, n, DIM).ravel(), u, rtol=1e-9, atol=1e-10)


def test_spline_basis_properties():
    B = bspline_basis(20, 6, 3)
    assert B.shape == (20, 6)
    np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=1e-14)        # partition of unity
    assert np.all(B >= -1e-15)
    assert np.all((B > 1e-15).sum(axis=1) <= 4)                         # local support: degree + 1
    np.testing.assert_allclose(B[0], np.eye(6)[0], atol=1e-14)         # clamped: ends take end knots
    np.testing.assert_allclose(B[-1], np.eye(6)[-1], atol=1e-14)
    np.testing.assert_allclose(bspline_basis(9, 9, 1), np.eye(9), atol=1e-14)
    np.testing.assert_allclose(bspline_basis(7, 1, 0), np.ones((7, 1)))


def test_spline_with_one_knot_per_step_and_degree_one_is_per_particle(rng):
    a = free_problem(ocp.PerParticleForces())
    b = free_problem(ocp.SplineForces(N, degree=1))
    u = rng.normal(size=a.u_shape)
    fa, ga = a.objective_and_gradient(u)
    fb, gb = b.objective_and_gradient(u)
    assert fb == pytest.approx(fa, rel=1e-13)
    np.testing.assert_allclose(gb, ga, rtol=1e-11, atol=1e-12)


def test_spline_cuts_the_controls_and_holds_constants():
    problem = free_problem(ocp.SplineForces(4))
    assert problem.n_controls * N // 4 == free_problem(None).n_controls
    knots = np.broadcast_to([0.5, -1.0], (4, 3, DIM))                  # the same value at every knot
    F = problem.controls.apply(knots, N, 3, DIM)
    np.testing.assert_allclose(F, np.broadcast_to([0.5, -1.0], F.shape), atol=1e-14)


def test_shared_force_is_the_same_on_every_particle(rng):
    cmap = ocp.SharedForce()
    u = rng.normal(size=(N, DIM))
    F = cmap.apply(u, N, 3, DIM)
    for i in range(3):
        np.testing.assert_array_equal(F[:, i], u)
    problem = free_problem(cmap)
    us = ca.MX.sym("u", problem.n_controls)
    eff = ca.Function("e", [us], [cmap.effort(us, N, 3, DIM)])
    assert float(eff(u.ravel())) == pytest.approx(3 * np.sum(u**2))    # n_particles Σ‖f_n‖²


def test_subset_leaves_the_other_particles_alone(rng):
    problem = free_problem(ocp.SubsetForces([0, 2]))
    free = problem.simulate()
    pushed = problem.simulate(rng.normal(size=problem.u_shape))
    np.testing.assert_allclose(pushed.x[:, 1], free.x[:, 1], rtol=0, atol=1e-14)
    assert np.max(np.abs(pushed.x[:, 0] - free.x[:, 0])) > 1e-3
    F = problem.controls.apply(np.ones(problem.n_controls), N, 3, DIM)
    assert np.all(F[:, 1] == 0) and np.all(F[:, [0, 2]] == 1)


@pytest.mark.parametrize("name", ["spline", "shared_spline", "subset_spline"])
def test_gradient_through_a_map_matches_central_differences(name, rng):
    flock = models.Flock(4, dim=2, seed=3, separation_radius=1.0)
    x0, v0 = flock.initial_state(spacing=0.5, velocity=(0.3, 0.0))
    problem = ocp.KeyframeProblem(flock, x0, v0, N, 0.1, [ocp.CenterOfMassKeyframe(N, (1.0, 0.5))],
                                  alpha=1e-2, controls=MAPS[name] if name != "subset_spline"
                                  else ocp.SubsetForces([1, 3], n_knots=4))
    u = 0.3 * rng.normal(size=problem.n_controls)
    g = problem.gradient(u)
    g_fd = central_difference(problem.objective, u)
    assert np.linalg.norm(g - g_fd) <= 1e-6 * np.linalg.norm(g_fd)
    g_adj, _ = ocp.adjoint_gradient(problem, u)
    np.testing.assert_allclose(g_adj.ravel(), g, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------- solves
@pytest.mark.parametrize("solver", [ocp.LBFGS(gtol=1e-12, ftol=1e-15, codegen=False),
                                    ocp.Ipopt(tol=1e-11, codegen=False)], ids=["lbfgs", "ipopt"])
@pytest.mark.parametrize("name", MAPS)
def test_each_map_solves_to_the_quadratic_optimum(name, solver):
    problem = free_problem(MAPS[name])
    u_star = quadratic_optimum(problem)
    sol = ocp.solve(problem, solver)
    assert sol.success, sol.summary()
    assert sol.u.shape == problem.u_shape
    assert sol.objective == pytest.approx(problem.objective(u_star), rel=1e-9)
    np.testing.assert_allclose(sol.u.ravel(), u_star, rtol=0, atol=1e-4 * max(1.0, np.max(np.abs(u_star))))


def test_fewer_controls_cannot_do_better():
    full = ocp.solve(free_problem(None), ocp.LBFGS(codegen=False, gtol=1e-12)).objective
    for name in ("spline", "shared", "subset", "subset_spline"):
        assert ocp.solve(free_problem(MAPS[name]), ocp.LBFGS(codegen=False, gtol=1e-12)).objective >= full * (1 - 1e-9)


def test_compiled_spline_problem_evaluates_like_the_interpreted_one(rng, tmp_path):
    problem = free_problem(ocp.SubsetForces([0, 1], n_knots=5))
    compiled = problem.compile(cache_dir=tmp_path)
    u = rng.normal(size=problem.n_controls)
    f1, g1 = problem.objective_and_gradient(u)
    f2, g2 = compiled.objective_and_gradient(u)
    assert f2 == pytest.approx(f1, rel=1e-12)
    np.testing.assert_allclose(g2, g1, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------- validation
@pytest.mark.parametrize("make, error, match", [
    (lambda: ocp.SplineForces(2), ValueError, r"n_knots >= 4"),
    (lambda: ocp.SplineForces(None), ValueError, r"n_knots is required"),
    (lambda: ocp.SplineForces(5, degree=-1), ValueError, r"degree must be >= 0"),
    (lambda: ocp.SplineForces(5.0), TypeError, r"n_knots must be an integer"),
    (lambda: ocp.SharedForce(n_knots=0), ValueError, r"n_knots must be >= 1"),
    (lambda: ocp.SubsetForces([]), TypeError, r"non-empty"),
    (lambda: ocp.SubsetForces([1, 1]), ValueError, r"repeated"),
    (lambda: ocp.SubsetForces([-1]), ValueError, r"negative"),
    (lambda: ocp.SubsetForces([True, False]), TypeError, r"boolean mask"),
])
def test_bad_maps_are_refused(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_map_that_does_not_fit_the_problem_is_refused():
    with pytest.raises(ValueError, match=r"n_knots = 20 exceeds n_steps = 12"):
        free_problem(ocp.SplineForces(20))
    with pytest.raises(ValueError, match=r"index 5, outside 0..2"):
        free_problem(ocp.SubsetForces([0, 5]))
    with pytest.raises(ValueError, match=r"expected \(n_steps, n_particles, dim\)"):
        ocp.SplineForces(4).fit(np.zeros((3, 3, 2)), N, 3, DIM)
