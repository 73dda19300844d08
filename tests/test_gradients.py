"""dφ/du: reverse-mode AD through the mapaccum rollout against central finite
differences, and against the explicit adjoint sweep of ocp.adjoint.

Finite differences use h = 1e-6 in float64: truncation error O(h²) and
round-off O(ε_mach·|φ|/h) ≈ 1e-10 relative, so 1e-6 relative is a safe bound.
"""

from __future__ import annotations

import numpy as np
import pytest

import models
import ocp
from conftest import central_difference


def free_problem(dim, rng):
    model = models.FreeParticles(3, dim, mass=[1.0, 2.0, 0.5], gravity=-9.81 * np.eye(dim)[-1], drag=0.3)
    x0 = rng.normal(size=(3, dim))
    v0 = rng.normal(size=(3, dim))
    kfs = [ocp.StateKeyframe(4, x=rng.normal(size=(3, dim)), weight=2.0),
           ocp.StateKeyframe(7, v=rng.normal(size=(2, dim)), particles=[0, 2], weight=0.5),
           ocp.CenterOfMassKeyframe(8, rng.normal(size=dim), weight=1.5)]
    return ocp.KeyframeProblem(model, x0, v0, 8, 0.1, kfs, alpha=0.01)


def flock_problem(dim, rng, n=5):
    flock = models.Flock(n, dim=dim, seed=3, separation_radius=1.0, alignment_radius=1.5)
    x0, v0 = flock.initial_state(spacing=0.4, velocity=np.ones(dim) * 0.3)
    square = np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]])
    cross = [np.array([[0, 0.4], [3, 0.4], [3, 0.6], [0, 0.6]]), np.array([[1.4, -1], [1.6, -1], [1.6, 2], [1.4, 2]])]
    kfs = [ocp.ShapeKeyframe(5, square, weight=2.0),
           ocp.ShapeKeyframe(8, cross),
           ocp.CenterOfMassKeyframe(10, np.ones(dim)),
           ocp.StateKeyframe(10, v=np.zeros((2, dim)), particles=[1, 3])]
    return ocp.KeyframeProblem(flock, x0, v0, 10, 0.1, kfs, alpha=1e-3)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kind", ["free", "flock"])
def test_gradient_matches_central_differences(kind, dim, rng):
    problem = free_problem(dim, rng) if kind == "free" else flock_problem(dim, rng)
    u = 0.3 * rng.normal(size=problem.n_controls)
    g = problem.gradient(u)
    g_fd = central_difference(problem.objective, u)
    rel = np.linalg.norm(g - g_fd) / np.linalg.norm(g_fd)
    assert rel <= 1e-6, rel
    assert np.linalg.norm(g) > 1e-3  # a non-trivial gradient


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kind", ["free", "flock"])
def test_explicit_adjoint_sweep_equals_ad(kind, dim, rng):
    problem = free_problem(dim, rng) if kind == "free" else flock_problem(dim, rng)
    u = 0.3 * rng.normal(size=problem.u_shape)
    g_ad = problem.gradient(u)
    g_adj, q_hat = ocp.adjoint_gradient(problem, u)
    assert g_adj.shape == problem.u_shape == g_ad.shape
    assert np.max(np.abs(g_adj - g_ad)) <= 1e-12 * max(1.0, np.max(np.abs(g_ad)))
    assert q_hat.shape == (problem.n_steps + 1, problem.model.n_state)


def test_flat_and_shaped_controls_agree(rng):
    problem = free_problem(2, rng)
    u = rng.normal(size=problem.u_shape)
    f1, g1 = problem.objective_and_gradient(u)
    f2, g2 = problem.objective_and_gradient(u.ravel())
    assert f1 == f2
    assert g1.shape == problem.u_shape and g2.shape == (problem.n_controls,)
    np.testing.assert_array_equal(g1.ravel(), g2)


@pytest.mark.parametrize("base", [2, 3, 10, 50])
def test_mapaccum_base_does_not_change_numbers(base, rng):
    problem = flock_problem(2, rng)
    u = 0.3 * rng.normal(size=problem.n_controls)
    other = problem.replace(base=base)
    np.testing.assert_allclose(other.gradient(u), problem.gradient(u), rtol=1e-12, atol=1e-14)
