"""The flock model: its forces, their smoothness, reproducibility, and solver agreement."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import models
import ocp


def forces(flock, x, v):
    xs = ca.MX.sym("x", x.size)
    vs = ca.MX.sym("v", v.size)
    F = ca.Function("F", [xs, vs], [flock.force(xs, vs)])
    return np.asarray(F(x.ravel(), v.ravel())).reshape(x.shape)


@pytest.mark.parametrize("dim", [2, 3])
def test_pair_forces_obey_newtons_third_law(dim):
    # with wander and drag off only pair forces remain: they sum to zero
    flock = models.Flock(12, dim=dim, seed=1, wander_strength=0.0, drag=0.0)
    x0, v0 = flock.initial_state(spacing=0.4, velocity=np.ones(dim))
    F = forces(flock, x0, v0)
    assert np.max(np.abs(F)) > 1e-2
    np.testing.assert_allclose(F.sum(axis=0), 0.0, atol=1e-12)
    # momentum Σ m v is then conserved by the rollout
    problem = ocp.KeyframeProblem(flock, x0, v0, 30, 0.05, [ocp.CenterOfMassKeyframe(30, np.zeros(dim))])
    traj = problem.simulate()
    p = np.einsum("nid,i->nd", traj.v, flock.masses)
    np.testing.assert_allclose(p, np.repeat(p[:1], 31, axis=0), atol=1e-12)


def test_forces_and_their_jacobian_are_finite_when_agents_coincide():
    flock = models.Flock(3, seed=0)
    x = np.array([[0.0, 0.0], [0.0, 0.0], [0.3, 0.1]])  # agents 0 and 1 on top of each other
    v = np.zeros((3, 2))
    xs, vs = ca.MX.sym("x", 6), ca.MX.sym("v", 6)
    f = flock.force(xs, vs)
    J = ca.Function("J", [xs, vs], [ca.jacobian(f, xs), ca.jacobian(f, vs)])
    Jx, Jv = (np.asarray(a) for a in J(x.ravel(), v.ravel()))
    assert np.all(np.isfinite(Jx)) and np.all(np.isfinite(Jv))
    assert np.all(np.isfinite(forces(flock, x, v)))


def test_separation_force_is_c1_across_its_radius():
    flock = models.Flock(2, separation_radius=0.6, alignment_strength=0, cohesion_strength=0,
                         wander_strength=0, drag=0)
    k = flock.pair_kernel()
    xa = ca.SX.sym("xa", 2)
    dk = ca.Function("dk", [xa], [ca.jacobian(k(xa, ca.DM([0.0, 0.0]), ca.DM.zeros(2), ca.DM.zeros(2)), xa)])
    for r in (0.6 - 1e-7, 0.6 + 1e-7):
        assert np.abs(np.asarray(k(ca.DM([r, 0]), ca.DM.zeros(2), ca.DM.zeros(2), ca.DM.zeros(2)))).max() < 1e-12
        assert np.abs(np.asarray(dk(ca.DM([r, 0])))).max() < 1e-10


def test_same_seed_same_flock_other_seed_other_flock():
    a, b, c = models.Flock(20, seed=5), models.Flock(20, seed=5), models.Flock(20, seed=6)
    xa, va = a.initial_state()
    xb, vb = b.initial_state()
    xc, _ = c.initial_state()
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(va, vb)
    assert not np.allclose(xa, xc)
    np.testing.assert_array_equal(forces(a, xa, va), forces(b, xb, vb))
    np.testing.assert_array_equal(a.exogenous_forces(30, 0.1), b.exogenous_forces(30, 0.1))
    assert not np.allclose(a.exogenous_forces(30, 0.1), c.exogenous_forces(30, 0.1))


def test_time_wander_is_smooth_and_bounded_and_enters_the_rollout():
    flock = models.Flock(5, seed=3, wander_strength=0.4)
    e = flock.exogenous_forces(200, 0.05)
    assert e.shape == (200, 5, 2)
    assert np.max(np.abs(e)) <= 0.4 * np.sqrt(flock.wander_modes) + 1e-12
    assert np.max(np.abs(np.diff(e, axis=0))) < 0.05 * 2 * np.pi / 4.0 * 1.5 * 0.4 * np.sqrt(3)  # |de/dt| bound
    x0, v0 = flock.initial_state()
    kf = [ocp.CenterOfMassKeyframe(20, [0.0, 0.0])]
    calm = models.Flock(5, seed=3, wander_strength=0.0)
    a = ocp.KeyframeProblem(flock, x0, v0, 20, 0.05, kf).simulate()
    b = ocp.KeyframeProblem(calm, x0, v0, 20, 0.05, kf).simulate()
    # with pair forces cancelling, Σ m v changes only by drag and the wander impulse
    assert not np.allclose(a.x, b.x)


def test_space_wander_lives_in_the_step():
    flock = models.Flock(4, seed=2, wander="space")
    x0, v0 = flock.initial_state()
    assert not np.any(flock.exogenous_forces(10, 0.1))
    still = models.Flock(4, seed=2, wander="space", wander_strength=0)
    assert np.abs(forces(flock, x0, v0) - forces(still, x0, v0)).max() > 1e-3


def test_hundred_agents_build_quickly_in_2d_and_3d():
    # quick because the pair kernel is mapped, not expanded (measured ~0.03 s): the step is an MX
    # graph whose size does not grow with the agents (an expanded kernel grows as n²), so its
    # instruction count at 100 agents is that at 10 agents, whatever the machine's speed
    for dim in (2, 3):
        flock = models.Flock(100, dim=dim)
        step = flock.step_function(0.1)
        small = models.Flock(10, dim=dim).step_function(0.1)
        assert step.class_name() == "MXFunction"
        assert step.n_instructions() == small.n_instructions()
        x0, v0 = flock.initial_state()
        q1 = np.asarray(step(models.pack_state(x0, v0), np.zeros(100 * dim))).ravel()
        assert q1.size == 2 * 100 * dim
        assert np.all(np.isfinite(q1))


@pytest.mark.parametrize("dim", [2, 3])
def test_lbfgs_and_ipopt_reach_the_same_flock_optimum(dim):
    flock = models.Flock(6, dim=dim, seed=2)
    x0, v0 = flock.initial_state(velocity=np.r_[0.5, np.zeros(dim - 1)])
    square = np.array([[1.5, -0.5], [2.5, -0.5], [2.5, 0.5], [1.5, 0.5]])
    kfs = [ocp.CenterOfMassKeyframe(10, np.r_[1.0, 0.5, np.zeros(dim - 2)], weight=2.0),
           ocp.ShapeKeyframe(20, square)]
    problem = ocp.KeyframeProblem(flock, x0, v0, 20, 0.1, kfs, alpha=1e-2)
    a = ocp.solve(problem, ocp.LBFGS(gtol=1e-10, ftol=1e-15, codegen=False))
    b = ocp.solve(problem, ocp.Ipopt(tol=1e-10, codegen=False))
    assert a.status is ocp.Status.CONVERGED and b.status is ocp.Status.CONVERGED
    assert a.objective == pytest.approx(b.objective, rel=1e-6)
    np.testing.assert_allclose(a.u, b.u, atol=1e-4 * np.max(np.abs(b.u)))
    assert a.objective < 0.25 * problem.objective(np.zeros(problem.n_controls))
