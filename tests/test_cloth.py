"""models.Cloth, models.obstacles and the linearized implicit Euler step.

Gradients are checked against central finite differences with step h = 1e-5
along random directions: the truncation error is O(h²) and the round-off
O(1e-16 φ / h), so about 1e-9 relative is observed; the tests allow 1e-6.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import casadi as ca
import helpers
import numpy as np
import pytest
from conftest import load_example

import models
import ocp

FD_STEP = 1e-5
FD_RTOL = 1e-6


def no_damping():
    return dict(stretch_damping=0.0, shear_damping=0.0, bend_damping=0.0)


def spring_set(pairs):
    return {tuple(sorted(p)) for p in np.asarray(pairs).tolist()}


# ---------------------------------------------------------------------- construction
def test_grid_benchmark_defaults():
    n = 5
    cloth = models.Cloth.grid(n, n)
    h = 1.0 / (n - 1)
    assert cloth.n_particles == n * n and cloth.dim == 3 and cloth.n_state == 6 * n * n
    for i in range(n):
        for j in range(n):
            k = cloth.index(i, j)
            assert k == i * n + j
            np.testing.assert_allclose(cloth.rest_positions[k], [j * h, 0.0, 1.0 - i * h], atol=1e-15)
    np.testing.assert_array_equal(cloth.masses, np.full(n * n, 0.1))
    np.testing.assert_array_equal(cloth.stiffness, np.full(cloth.n_springs, 50.0))
    np.testing.assert_array_equal(cloth.damping, np.full(cloth.n_springs, 0.5))
    np.testing.assert_array_equal(cloth._g, [0.0, 0.0, -9.81])
    assert sorted(cloth.pinned.tolist()) == [0, n - 1]
    assert cloth.integrator == "symplectic_euler"
    assert isinstance(cloth, models.ParticleModel)
    assert cloth.faces.shape == (2 * (n - 1) ** 2, 3)


def test_grid_springs_are_the_specified_families():
    rows, cols = 3, 4
    cloth = models.Cloth.grid(rows, cols)
    ij = lambda i, j: i * cols + j  # noqa: E731
    stretch = {(ij(i, j), ij(i, j + 1)) for i in range(rows) for j in range(cols - 1)}
    stretch |= {(ij(i, j), ij(i + 1, j)) for i in range(rows - 1) for j in range(cols)}
    shear = {(ij(i, j), ij(i + 1, j + 1)) for i in range(rows - 1) for j in range(cols - 1)}
    shear |= {tuple(sorted((ij(i, j + 1), ij(i + 1, j)))) for i in range(rows - 1) for j in range(cols - 1)}
    bend = {(ij(i, j), ij(i, j + 2)) for i in range(rows) for j in range(cols - 2)}
    bend |= {(ij(i, j), ij(i + 2, j)) for i in range(rows - 2) for j in range(cols)}
    assert spring_set(cloth.stretch_springs) == stretch
    assert spring_set(cloth.shear_springs) == shear
    assert spring_set(cloth.bend_springs) == bend
    assert cloth.n_springs == len(stretch) + len(shear) + len(bend) == 17 + 12 + 10
    h = 1.0 / (cols - 1)
    np.testing.assert_allclose(cloth.rest_lengths[cloth.family == 0], h)
    np.testing.assert_allclose(cloth.rest_lengths[cloth.family == 1], h * np.sqrt(2))
    np.testing.assert_allclose(cloth.rest_lengths[cloth.family == 2], 2 * h)


def test_mesh_springs_on_a_triangulated_grid():
    grid = models.Cloth.grid(4, 5)
    mesh = models.Cloth.from_mesh(grid.rest_positions, grid.faces)
    rows, cols = grid.grid_shape
    n_diag = (rows - 1) * (cols - 1)
    # stretch: the grid's structural springs plus one diagonal per quad (the triangles' edges)
    assert spring_set(grid.stretch_springs) < spring_set(mesh.stretch_springs)
    assert len(mesh.stretch_springs) == len(grid.stretch_springs) + n_diag
    # shear: the other diagonal of every quad is among the shear springs
    other_diag = spring_set(grid.shear_springs) - spring_set(mesh.stretch_springs)
    assert len(other_diag) == n_diag and other_diag <= spring_set(mesh.shear_springs)
    # bend: every grid bend spring (skip one vertex along a row or column)
    assert spring_set(grid.bend_springs) <= spring_set(mesh.bend_springs)
    all_pairs = np.sort(mesh.springs, axis=1)
    assert np.unique(all_pairs, axis=0).shape[0] == mesh.n_springs  # no pair twice
    assert mesh.faces.shape == grid.faces.shape and len(mesh.pinned) == 0


def test_mesh_cloth_from_an_irregular_triangulation():
    from scipy.spatial import Delaunay

    P = np.random.default_rng(0).uniform(size=(40, 2))
    triangles = Delaunay(P).simplices
    cloth = models.Cloth.from_mesh(np.column_stack([P[:, 0], np.zeros(40), P[:, 1]]), triangles,
                                   pinned=[int(np.argmax(P[:, 1]))])
    edges = {tuple(sorted(e)) for t in triangles.tolist() for e in ((t[0], t[1]), (t[1], t[2]), (t[0], t[2]))}
    assert spring_set(cloth.stretch_springs) == edges
    interior = sum(1 for e in edges if sum(set(e) <= set(t) for t in triangles.tolist()) == 2)
    assert len(cloth.shear_springs) <= interior and len(cloth.bend_springs) > 0
    x0, v0 = cloth.initial_state()
    traj = ocp.KeyframeProblem(cloth, x0, v0, 50, 0.005, [ocp.StateKeyframe(step=50, x=x0)]).simulate()
    assert np.all(np.isfinite(traj.x)) and 0.05 < np.abs(traj.x - x0).max() < 1.0


def test_mesh_density_lumps_triangle_area():
    V = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0], [2, 1, 0]], float)
    T = [[0, 1, 2], [1, 3, 2]]
    cloth = models.Cloth.from_mesh(V, T, density=0.3)
    assert cloth.masses.sum() == pytest.approx(0.3 * 2.0)
    np.testing.assert_allclose(cloth.masses, [0.1, 0.2, 0.2, 0.1])
    assert spring_set(cloth.shear_springs) == {(0, 3)}


DEGENERATE = {
    "repeated vertex": ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 1]], "repeats a vertex"),
    "zero area": ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], "zero area"),
    "unused vertex": ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]], [[0, 1, 2]], "belongs to no triangle"),
    "non-manifold": ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]],
                     [[0, 1, 2], [0, 1, 3], [0, 1, 4]], "non-manifold"),
    "out of range": ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], "outside 0..2"),
    "twice": ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2], [2, 1, 0]], "given twice"),
    "no triangle": ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.zeros((0, 3)), "empty"),
}


@pytest.mark.parametrize("case", sorted(DEGENERATE))
def test_degenerate_mesh_raises(case):
    V, T, message = DEGENERATE[case]
    with pytest.raises(ValueError, match=message):
        models.Cloth.from_mesh(np.asarray(V, float), T)


@pytest.mark.parametrize("call, error, message", [
    (lambda: models.Cloth.grid(1, 4), ValueError, "rows must be >= 2"),
    (lambda: models.Cloth.grid(4, 1), ValueError, "cols must be >= 2"),
    (lambda: models.Cloth.grid(2.5, 4), TypeError, "rows must be an integer"),
    (lambda: models.Cloth.grid(3, 3, stretch_stiffness=-1.0), ValueError, "stretch_stiffness must be >= 0"),
    (lambda: models.Cloth.grid(3, 3, bend_damping=-0.1), ValueError, "bend_damping must be >= 0"),
    (lambda: models.Cloth.grid(3, 3, pinned=[0, 9]), ValueError, "pinned holds index 9, outside 0..8"),
    (lambda: models.Cloth.grid(3, 3, pinned=[-1]), ValueError, "outside 0..8"),
    (lambda: models.Cloth.grid(3, 3, pinned=[0.5]), TypeError, "integer particle indices"),
    (lambda: models.Cloth.grid(3, 3, mass=0.0), ValueError, "mass must be > 0"),
    (lambda: models.Cloth.grid(3, 3, integrator="implicit"), ValueError, "did you mean 'implicit_euler'"),
    (lambda: models.Cloth.grid(3, 3, linear_solver="mumps"), ValueError, "linear_solver must be one of"),
    (lambda: models.Cloth.grid(3, 3, obstacles=["ground"]), TypeError, "obstacles must hold"),
    (lambda: models.Cloth.grid(3, 3, implicit_families=("stretch", "bending")), ValueError, "bending"),
    (lambda: models.Cloth.grid(3, 3, spacing=0.0), ValueError, "spacing must be > 0"),
    (lambda: models.Torus(major_radius=0.1, minor_radius=0.2), ValueError, "must be smaller"),
    (lambda: models.Sphere(radius=-1.0), ValueError, "radius must be > 0"),
    (lambda: models.Plane(normal=(0, 0, 0)), ValueError, "non-zero"),
    (lambda: models.Ground(stiffness=-5.0), ValueError, "stiffness must be >= 0"),
    (lambda: models.Cloth(rest_positions=np.zeros((2, 3)), stretch_springs=[[0, 1]]),
     ValueError, "zero rest length"),
    (lambda: models.Cloth(rest_positions=np.eye(3), stretch_springs=[[0, 1], [1, 0]]),
     ValueError, "two springs"),
    (lambda: models.Cloth.grid(3, 3).step_function(-0.01), ValueError, "dt must be > 0"),
])
def test_bad_input_raises(call, error, message):
    with pytest.raises(error, match=message):
        call()


# ---------------------------------------------------------------------- forces
def test_spring_force_formula():
    k, c = 30.0, 0.7
    X = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    cloth = models.Cloth(rest_positions=X, stretch_springs=[[0, 1]], stretch_stiffness=k,
                         stretch_damping=c, gravity=None)
    x = np.array([[0.1, -0.2, 0.3], [0.4, 0.5, 0.2]])
    v = np.array([[1.0, 0.0, -1.0], [0.5, 2.0, 0.0]])
    d = x[1] - x[0]
    L = np.linalg.norm(d)
    dhat = d / L
    f_a = (k * (L - 0.5) + c * (v[1] - v[0]) @ dhat) * dhat
    F = cloth.force(x, v)
    np.testing.assert_allclose(F[0], f_a, rtol=1e-8)
    np.testing.assert_allclose(F[1], -f_a, rtol=1e-8)


def test_spring_force_safe_at_zero_length():
    cloth = models.Cloth.grid(2, 2, gravity=None, pinned=())
    x, v = cloth.initial_state()
    x[1] = x[0]  # a stretch spring of length 0
    v[1] = v[0] + 1.0
    F = cloth.force(x, v)
    K, D = cloth.jacobians(x, v)
    assert np.all(np.isfinite(F)) and np.all(np.isfinite(K.data)) and np.all(np.isfinite(D.data))
    q, u = ca.MX.sym("q", cloth.n_state), ca.MX.sym("u", 12)
    step = cloth.step_function(0.01)
    grad = ca.Function("g", [q, u], [ca.jacobian(ca.sumsqr(step(q, u)), q)])
    assert np.all(np.isfinite(np.asarray(grad(np.concatenate([x.ravel(), v.ravel()]), np.zeros(12)))))


def obstacle_cloth(**params):
    obstacles = (models.Ground(height=0.03, stiffness=500.0, smoothing=0.02, damping=0.5),
                 models.Sphere(center=(0.4, 0.25, 0.35), radius=0.3, stiffness=500.0, smoothing=0.02),
                 models.Torus(center=(0.7, 0.0, 0.6), axis=(0, 1, 0), major_radius=0.2,
                              minor_radius=0.05, stiffness=500.0, smoothing=0.02))
    return models.Cloth.grid(4, 4, obstacles=obstacles, drag=0.05, **params)


@pytest.mark.parametrize("solver", ["qr", "ldl", "cg"])
def test_jacobians_are_the_exact_derivatives(solver):
    cloth = obstacle_cloth(linear_solver=solver)
    rng = np.random.default_rng(0)
    x, v = cloth.initial_state()
    x = x + 0.05 * rng.normal(size=x.shape)
    v = rng.normal(size=x.shape)
    xs, vs = ca.MX.sym("x", 48), ca.MX.sym("v", 48)
    F = cloth.force(xs, vs)
    dense = ca.Function("J", [xs, vs], [ca.jacobian(F, xs), ca.jacobian(F, vs)])
    Kd, Dd = (np.asarray(a) for a in dense(x.ravel(), v.ravel()))
    if solver != "qr":
        Kd = 0.5 * (Kd + Kd.T)  # "ldl" and "cg" use the symmetric part of ∂F/∂x
    K, D = cloth.jacobians(x, v)
    scale = np.abs(Kd).max()
    assert np.abs(K.toarray() - Kd).max() <= 1e-12 * scale
    assert np.abs(D.toarray() - Dd).max() <= 1e-12 * np.abs(Dd).max()
    assert np.abs(K - K.T).max() <= 1e-12 * scale if solver != "qr" else True


@pytest.mark.parametrize("solver", ["qr", "ldl", "cg"])
def test_implicit_step_is_the_linearized_backward_euler_formula(solver):
    """(M − dt D − dt² K) Δv = dt (F + dt K v + u) on the free coordinates, Δv = 0 on the pinned."""
    cloth = obstacle_cloth(integrator="implicit_euler", linear_solver=solver, pinned=[0, 3, 6])
    rng = np.random.default_rng(9)
    x, v = cloth.initial_state()
    x = x + 0.03 * rng.normal(size=x.shape)
    v = rng.normal(size=x.shape)
    v[cloth.pinned] = 0.0
    u = rng.normal(size=48)
    dt = 0.01
    K, D = (a.toarray() for a in cloth.jacobians(x, v))
    F = cloth.force(x, v).ravel()
    A = np.diag(np.repeat(cloth.masses, 3)) - dt * D - dt**2 * K
    b = dt * (F + dt * K @ v.ravel() + u)
    free = np.repeat(~np.isin(np.arange(16), cloth.pinned), 3)
    dv = np.zeros(48)
    dv[free] = np.linalg.solve(A[np.ix_(free, free)], b[free])
    q = np.asarray(cloth.step_function(dt)(np.concatenate([x.ravel(), v.ravel()]), u)).ravel()
    np.testing.assert_allclose(q[48:], v.ravel() + dv, rtol=0, atol=1e-12)
    np.testing.assert_allclose(q[:48], x.ravel() + dt * (v.ravel() + dv), rtol=0, atol=1e-12)


def test_linear_solvers_agree():
    x0, v0 = models.Cloth.grid(4, 4).initial_state()
    v0 = np.random.default_rng(1).normal(size=v0.shape) * 0.2
    q0 = np.concatenate([x0.ravel(), v0.ravel()])
    u = np.random.default_rng(2).normal(size=48)

    def step(**params):
        cloth = obstacle_cloth(integrator="implicit_euler", **params)
        return np.asarray(cloth.step_function(0.01)(q0, u)).ravel()

    exact = step(linear_solver="qr")
    np.testing.assert_allclose(step(linear_solver="csparse"), exact, rtol=0, atol=1e-12)
    # "ldl" drops only the skew part of the damping's ∂F/∂x: equal without spring or obstacle damping
    ldl = step(linear_solver="ldl")
    assert 0 < np.abs(ldl - exact).max() < 0.01 * np.abs(exact - q0).max()
    undamped = dict(no_damping())
    np.testing.assert_allclose(step(linear_solver="ldl", **undamped), step(linear_solver="qr", **undamped),
                               rtol=0, atol=1e-12)


# ---------------------------------------------------------------------- obstacles
def test_obstacle_signed_distances():
    torus = models.Torus(center=(1, 2, 3), axis=(0, 0, 2), major_radius=0.5, minor_radius=0.1)
    pts = np.array([[1, 2, 3], [1.5, 2, 3], [1.5, 2, 3.3], [1, 2.9, 3], [1, 2, 4]])
    np.testing.assert_allclose(torus.distance(pts), [0.4, -0.1, 0.2, 0.3, np.hypot(0.5, 1) - 0.1],
                               atol=1e-8)
    sphere = models.Sphere(center=(0, 0, 1), radius=0.5)
    np.testing.assert_allclose(sphere.distance([[0, 0, 1], [0, 2, 1]]), [-0.5, 1.5], atol=1e-8)
    plane = models.Plane(point=(0, 0, 1), normal=(0, 0, -3))
    np.testing.assert_allclose(plane.distance([[5, 5, 0], [0, 0, 2]]), [1, -1])
    ground = models.Ground(height=0.2)
    np.testing.assert_allclose(ground.distance([[0, 0, 0.5]]), [0.3])


@pytest.mark.parametrize("obstacle", [
    models.Ground(height=0.0), models.Plane(normal=(1, 1, 0)), models.Sphere(center=(0, 0, 0), radius=0.3),
    models.Torus(center=(0, 0, 0), major_radius=0.3, minor_radius=0.1, damping=2.0)])
def test_obstacle_force_is_smooth_and_the_energy_gradient(obstacle):
    k = obstacle.kernel()
    x, v = ca.SX.sym("x", 3), ca.SX.sym("v", 3)
    f, psi, _ = k(x, v)
    J = ca.Function("J", [x, v], [f, ca.gradient(psi, x), ca.jacobian(f, x)])
    rng = np.random.default_rng(3)
    # random points, plus the singular ones of the safe norms (sphere centre, torus axis and core)
    points = [rng.normal(scale=0.3, size=3) for _ in range(20)] + [np.zeros(3), [0.3, 0, 0], [0, 0, 0.2]]
    for p in points:
        fo, grad_psi, jac = (np.asarray(a) for a in J(p, np.zeros(3)))
        assert np.all(np.isfinite(jac))
        np.testing.assert_allclose(fo, -grad_psi, atol=1e-12)  # conservative without velocity
    # inside, the force pushes out along the normal: on a plane it is ≈ k δ deep inside
    if isinstance(obstacle, models.Ground):
        fo = np.asarray(k([0, 0, -0.1], [0, 0, 0])[0]).ravel()
        assert fo[2] == pytest.approx(obstacle.stiffness * 0.1, rel=1e-3) and abs(fo[:2]).max() == 0


# ---------------------------------------------------------------------- gradients
def contact_problem(integrator, solver="ldl"):
    cloth = obstacle_cloth(integrator=integrator, linear_solver=solver)
    x0, v0 = cloth.initial_state()
    kf = [ocp.StateKeyframe(step=8, x=x0[-4:] + [0, 0.2, 0.1], particles=np.arange(12, 16)),
          ocp.CenterOfMassKeyframe(step=12, target=x0.mean(0) + [0.1, 0.1, 0.0])]
    return ocp.KeyframeProblem(cloth, x0, v0, 12, 0.01, kf, alpha=1e-3)


@pytest.mark.parametrize("integrator, solver", [("symplectic_euler", "ldl"), ("implicit_euler", "ldl"),
                                                ("implicit_euler", "qr"), ("implicit_euler", "cg")])
def test_gradient_matches_central_differences_in_contact(integrator, solver):
    problem = contact_problem(integrator, solver)
    traj = problem.simulate()
    in_contact = [np.sum(ob.distance(traj.x.reshape(-1, 3)) < ob.smoothing) for ob in problem.model.obstacles]
    assert min(in_contact) > 0  # every obstacle touches the cloth during the motion
    rng = np.random.default_rng(1)
    u = 0.5 * rng.normal(size=problem.n_controls)
    helpers.assert_gradient_along_random_directions(problem, u, rng, FD_STEP, FD_RTOL)


@pytest.mark.parametrize("integrator", ["symplectic_euler", "implicit_euler"])
def test_explicit_adjoint_sweep_matches_ad(integrator):
    problem = contact_problem(integrator)
    u = 0.3 * np.random.default_rng(4).normal(size=problem.u_shape)
    grad, q_hat = ocp.adjoint_gradient(problem, u)
    g = problem.gradient(u)
    assert q_hat.shape == (problem.n_steps + 1, problem.model.n_state)
    np.testing.assert_allclose(grad, g, rtol=0, atol=1e-12 * np.abs(g).max())


# ---------------------------------------------------------------------- physics
def test_undamped_symplectic_euler_conserves_energy():
    """Drift of E = kinetic + spring + gravity, over 1000 steps, within 2 % of the peak kinetic
    energy; the error is O(dt) (it shrinks with dt) and does not grow with time."""
    cloth = models.Cloth.grid(5, 5, **no_damping())
    x0, v0 = cloth.initial_state()
    drift = {}
    for dt, n_steps in ((0.005, 400), (0.002, 1000)):
        problem = ocp.KeyframeProblem(cloth, x0, v0, n_steps, dt, [ocp.StateKeyframe(step=n_steps, x=x0)])
        traj = problem.simulate()
        E = np.array([cloth.energy(traj.x[n], traj.v[n]) for n in range(n_steps + 1)])
        kinetic = 0.5 * np.einsum("i,nid->n", cloth.masses, traj.v**2)
        drift[dt] = np.abs(E - E[0]).max() / kinetic.max()
        half = n_steps // 2
        # bounded: the second half drifts no further than the first
        assert np.abs(E[half:] - E[0]).max() <= 1.5 * np.abs(E[:half] - E[0]).max()
    assert drift[0.002] < 0.02
    assert 1.8 < drift[0.005] / drift[0.002] < 3.5  # first order in dt (ratio 2.5 expected)


@pytest.mark.parametrize("integrator", ["symplectic_euler", "implicit_euler"])
def test_momentum_is_conserved_without_external_force(integrator):
    cloth = models.Cloth.grid(4, 5, gravity=None, pinned=(), integrator=integrator,
                              mass=np.linspace(0.05, 0.2, 20))
    rng = np.random.default_rng(5)
    x0, _ = cloth.initial_state()
    x0 = x0 + 0.05 * rng.normal(size=x0.shape)
    v0 = rng.normal(size=x0.shape)
    problem = ocp.KeyframeProblem(cloth, x0, v0, 50, 0.01, [ocp.StateKeyframe(step=50, x=x0)])
    traj = problem.simulate()
    P = np.einsum("i,nid->nd", cloth.masses, traj.v)
    F = np.array([cloth.force(traj.x[n], traj.v[n]).sum(axis=0) for n in (0, 25, 50)])
    scale = np.abs(cloth.force(traj.x[0], traj.v[0])).max()
    assert np.abs(F).max() <= 1e-12 * scale  # spring forces sum to zero
    assert np.abs(P - P[0]).max() <= 1e-12 * np.abs(P[0]).max()
    assert np.abs(traj.x - x0).max() > 0.1  # the cloth did move


def test_implicit_is_stable_where_symplectic_diverges():
    """k = 2e4 N/m on m = 0.1 kg at dt = 0.01 s: ω dt ≈ 30 ≫ 2, far past the explicit limit."""
    rng = np.random.default_rng(6)
    stiff = dict(stretch_stiffness=2e4, shear_stiffness=2e4, bend_stiffness=2e4)
    explicit = models.Cloth.grid(5, 5, **stiff)
    implicit = dataclasses.replace(explicit, integrator="implicit_euler")
    x0, v0 = explicit.initial_state()
    v0 = 0.1 * rng.normal(size=v0.shape)
    v0[explicit.pinned] = 0
    keyframes = [ocp.StateKeyframe(step=100, x=x0)]
    assert explicit.max_stable_dt() < 0.01 and implicit.max_stable_dt() == np.inf
    with pytest.warns(ocp.StabilityWarning, match="max_stable_dt"):
        problem = ocp.KeyframeProblem(explicit, x0, v0, 100, 0.01, keyframes)
    with pytest.raises(ocp.DivergenceError):
        problem.simulate()
    traj = ocp.KeyframeProblem(implicit, x0, v0, 100, 0.01, keyframes).simulate()
    assert np.all(np.isfinite(traj.x)) and np.abs(traj.x - x0).max() < 0.05
    E = np.array([implicit.energy(traj.x[n], traj.v[n]) for n in range(101)])
    assert E[-1] < E[0] and np.all(np.diff(E) <= 1e-9 * abs(E[0]))  # implicit Euler only dissipates


def test_max_stable_dt_brackets_the_explicit_limit():
    """The estimate is conservative but close: stable at the estimate, diverging at 2× it."""
    cloth = models.Cloth.grid(5, 5, stretch_stiffness=500.0, shear_stiffness=500.0, bend_stiffness=500.0)
    dt_max = cloth.max_stable_dt()
    assert 0.01 < models.Cloth.grid(50, 50).max_stable_dt()  # the benchmark cloth at dt = 0.01 is fine
    x0, v0 = cloth.initial_state()
    v0 = 0.1 * np.random.default_rng(10).normal(size=v0.shape)
    v0[cloth.pinned] = 0
    for factor, stable in ((1.0, True), (2.0, False)):
        dt = factor * dt_max
        n = int(np.ceil(3.0 / dt))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ocp.StabilityWarning)
            problem = ocp.KeyframeProblem(cloth, x0, v0, n, dt, [ocp.StateKeyframe(step=n, x=x0)])
        try:
            displacement = np.abs(problem.simulate().x - x0).max()
        except ocp.DivergenceError:
            displacement = np.inf
        assert (displacement < 1.0) if stable else (displacement > 5.0)


@pytest.mark.parametrize("integrator", ["symplectic_euler", "implicit_euler"])
def test_pinned_particles_stay_put(integrator):
    cloth = obstacle_cloth(integrator=integrator, pinned=[0, 3, 5])
    x0, _ = cloth.initial_state()
    v0 = np.random.default_rng(7).normal(size=x0.shape)
    problem = ocp.KeyframeProblem(cloth, x0, v0, 20, 0.01, [ocp.StateKeyframe(step=20, x=x0)])
    traj = problem.simulate(np.random.default_rng(8).normal(size=problem.u_shape))
    # after the first update the pinned velocities are zero; positions move by dt·0 from then on
    np.testing.assert_array_equal(traj.v[1:, [0, 3, 5]], 0.0)
    np.testing.assert_array_equal(traj.x[1:, [0, 3, 5]], np.broadcast_to(x0[[0, 3, 5]], (20, 3, 3)))
    assert np.abs(traj.x[:, 1] - x0[1]).max() > 1e-3


def test_implicit_and_symplectic_converge_together():
    """Both are first-order: their difference at t = 0.4 s shrinks about linearly with dt."""
    gaps = []
    for dt in (0.01, 0.005):
        n = int(round(0.4 / dt))
        ends = []
        for integrator in ("symplectic_euler", "implicit_euler"):
            cloth = models.Cloth.grid(4, 4, integrator=integrator)
            x0, v0 = cloth.initial_state()
            problem = ocp.KeyframeProblem(cloth, x0, v0, n, dt, [ocp.StateKeyframe(step=n, x=x0)])
            ends.append(problem.simulate().x[-1])
        gaps.append(np.abs(ends[0] - ends[1]).max())
    assert gaps[1] < 0.7 * gaps[0] and gaps[0] < 0.05


def test_implicit_families_leave_bend_springs_explicit():
    full = models.Cloth.grid(6, 6, integrator="implicit_euler")
    part = dataclasses.replace(full, implicit_families=("stretch", "shear"))
    x, v = full.initial_state()
    K_full, _ = full.jacobians(x, v)
    K_part, _ = part.jacobians(x, v)
    assert K_part.nnz < K_full.nnz
    np.testing.assert_allclose(part.force(x, v), full.force(x, v))  # same force law
    ends = []
    for cloth in (full, part):
        problem = ocp.KeyframeProblem(cloth, x, v, 40, 0.01, [ocp.StateKeyframe(step=40, x=x)])
        ends.append(problem.simulate().x[-1])
    assert np.abs(ends[0] - ends[1]).max() < 0.01


def test_keyframes_on_a_subset_velocity_and_centre_of_mass():
    cloth = models.Cloth.grid(4, 4, pinned=[0, 1, 2, 3])
    x0, v0 = cloth.initial_state()
    edge = cloth.index(3, np.arange(4))
    keyframes = [ocp.StateKeyframe(step=10, x=x0[edge] + [0, 0.1, 0], particles=edge),
                 ocp.StateKeyframe(step=15, v=np.tile([0.0, -0.5, 0.0], (4, 1)), particles=edge),
                 ocp.CenterOfMassKeyframe(step=20, target=x0.mean(axis=0) + [0.0, 0.05, 0.0], weight=4.0)]
    problem = ocp.KeyframeProblem(cloth, x0, v0, 20, 0.01, keyframes, alpha=1e-6)
    before = problem.keyframe_errors()
    sol = ocp.solve(problem, ocp.LBFGS(max_iter=100))
    assert np.all(sol.keyframe_errors < 0.02 * before)


# ---------------------------------------------------------------------- examples
@pytest.mark.parametrize("name, factor", [("cloth_ring", 10.0), ("cloth_free_edge", 4.0)])
def test_example_smoke_run_reduces_keyframe_error(name, factor, tmp_path):
    result = load_example(name).main(smoke=True, out=tmp_path)
    before, after = np.asarray(result["before"]), np.asarray(result["after"])
    assert np.all(after * factor <= before), (before, after)
    for picture in result["pictures"]:
        assert Path(picture).stat().st_size > 1000


def test_grid_index_counts_from_the_end_but_never_wraps():
    cloth = models.Cloth.grid(10, 10)
    assert cloth.index(0, 0) == 0 and cloth.index(9, 9) == 99
    assert cloth.index(-1, 0) == 90 and cloth.index(-10, -1) == 9  # from the end, as in Python
    np.testing.assert_array_equal(cloth.index(9, range(10)), np.arange(90, 100))
    np.testing.assert_array_equal(cloth.index(-1, np.arange(10)), cloth.index(9, np.arange(10)))
    for i, j, field in ((10, 0, "i = 10"), (0, 10, "j = 10"), (-11, 0, "i = -11"), (np.array([3, 12]), 0, "i = 12")):
        with pytest.raises(ValueError, match=field):
            cloth.index(i, j)  # before, 10 wrapped onto the pinned row 0
    with pytest.raises(TypeError, match="integers"):
        cloth.index(1.5, 0)
