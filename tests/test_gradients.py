"""dφ/du: reverse-mode AD through the mapaccum rollout against central finite
differences, and against the explicit adjoint sweep of ocp.adjoint.

Finite differences use h = 1e-6 in float64: truncation error O(h²) and
round-off O(ε_mach·|φ|/h) ≈ 1e-10 relative, so 1e-6 relative is a safe bound.
"""

from __future__ import annotations

import helpers
import numpy as np
import pytest
from helpers import central_difference

import ocp


def make(kind, dim):
    return helpers.free_particles(dim, n_steps=8) if kind == "free" else helpers.shape_flock(dim)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kind", ["free", "flock"])
def test_gradient_matches_central_differences(kind, dim, rng):
    problem = make(kind, dim)
    u = 0.3 * rng.normal(size=problem.n_controls)
    g = problem.gradient(u)
    g_fd = central_difference(problem.objective, u)
    rel = np.linalg.norm(g - g_fd) / np.linalg.norm(g_fd)
    assert rel <= 1e-6, rel
    assert np.linalg.norm(g) > 1e-3  # a non-trivial gradient


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kind", ["free", "flock"])
def test_explicit_adjoint_sweep_equals_ad(kind, dim, rng):
    problem = make(kind, dim)
    u = 0.3 * rng.normal(size=problem.u_shape)
    g_ad = problem.gradient(u)
    g_adj, q_hat = ocp.adjoint_gradient(problem, u)
    assert g_adj.shape == problem.u_shape == g_ad.shape
    assert np.max(np.abs(g_adj - g_ad)) <= 1e-12 * max(1.0, np.max(np.abs(g_ad)))
    assert q_hat.shape == (problem.n_steps + 1, problem.model.n_state)


def test_flat_and_shaped_controls_agree(rng):
    problem = make("free", 2)
    u = rng.normal(size=problem.u_shape)
    f1, g1 = problem.objective_and_gradient(u)
    f2, g2 = problem.objective_and_gradient(u.ravel())
    assert f1 == f2
    assert g1.shape == problem.u_shape and g2.shape == (problem.n_controls,)
    np.testing.assert_array_equal(g1.ravel(), g2)


@pytest.mark.parametrize("base", [2, 3, 10, 50])
def test_mapaccum_base_does_not_change_numbers(base, rng):
    problem = make("flock", 2)
    u = 0.3 * rng.normal(size=problem.n_controls)
    other = problem.replace(base=base)
    np.testing.assert_allclose(other.gradient(u), problem.gradient(u), rtol=1e-12, atol=1e-14)
