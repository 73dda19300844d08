"""Keyframe terms against hand-computed values: state, centre of mass and shape penalties."""

from __future__ import annotations

import numpy as np
import pytest

import models
import ocp

SQUARE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
#: The seed's pure outside-distance penalty (the defaults add a margin and a fill term; tests/test_shapes.py).
SEED = {"fill": 0.0, "margin": 0.0}
CROSS = [np.array([[-3.0, -0.5], [3.0, -0.5], [3.0, 0.5], [-3.0, 0.5]]),
         np.array([[-0.5, -3.0], [0.5, -3.0], [0.5, 3.0], [-0.5, 3.0]])]


def phi_at(x, keyframe, dim=2, v=None):
    """φ with α = 0 for a static snapshot x (n, dim) at step 0."""
    n = x.shape[0]
    model = models.FreeParticles(n, dim)
    v = np.zeros_like(x) if v is None else v
    problem = ocp.KeyframeProblem(model, x, v, 1, 0.1, [keyframe], alpha=0.0)
    return problem.objective(np.zeros(problem.n_controls)), problem.keyframe_errors()


def test_shape_penalty_is_zero_inside_and_squared_distance_outside():
    inside = np.array([[0.5, 0.5], [1.9, 1.2], [1.0, 1.0]])
    phi, err = phi_at(inside, ocp.ShapeKeyframe(0, SQUARE, **SEED))
    assert phi == 0.0 and err[0] == 0.0
    # outside along an edge (distance 0.5) and beyond a right-angled corner (0.3, 0.4 -> 0.5)
    outside = np.array([[2.5, 1.0], [-0.3, -0.4]])
    phi, err = phi_at(outside, ocp.ShapeKeyframe(0, SQUARE, weight=2.0, **SEED))
    assert phi == pytest.approx(0.5 * 4.0 * (0.25 + 0.25))
    assert err[0] == pytest.approx(0.5)  # RMS outside distance


def test_shape_accepts_clockwise_vertices():
    x = np.array([[2.5, 1.0]])
    assert phi_at(x, ocp.ShapeKeyframe(0, SQUARE[::-1], **SEED))[0] == pytest.approx(0.125)


def test_union_of_polygons_is_zero_in_every_arm_and_near_min_outside():
    arms = np.array([[2.5, 0.0], [0.0, -2.5], [0.0, 0.0]])
    assert phi_at(arms, ocp.ShapeKeyframe(0, CROSS, **SEED))[0] == 0.0
    # outside both: distance 1 to the horizontal arm, 2.5 to the vertical one
    phi, _ = phi_at(np.array([[2.0, 1.5]]), ocp.ShapeKeyframe(0, CROSS, **SEED))
    p1, p2 = 1.0, 1.5**2
    assert phi == pytest.approx(0.5 * p1 * p2 / (p1 + p2), rel=1e-9)


def test_shape_in_a_3d_plane():
    plane = (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    kf = ocp.ShapeKeyframe(0, SQUARE, plane=plane, **SEED)
    x = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.5], [3.0, 1.0, 1.0]])
    phi, _ = phi_at(x, kf, dim=3)
    assert phi == pytest.approx(0.5 * (0.0 + 0.25 + 1.0))


def test_center_of_mass_is_mass_weighted():
    model = models.FreeParticles(2, 2, mass=[1.0, 3.0])
    x = np.array([[0.0, 0.0], [4.0, 0.0]])  # centre of mass (3, 0)
    kf = ocp.CenterOfMassKeyframe(0, [1.0, 0.0], weight=1.0)
    problem = ocp.KeyframeProblem(model, x, np.zeros((2, 2)), 1, 0.1, [kf], alpha=0.0)
    assert problem.objective(None) == pytest.approx(0.5 * 4.0)
    assert problem.keyframe_errors()[0] == pytest.approx(2.0)


def test_state_keyframe_on_a_subset_with_velocities():
    x = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    v = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    kf = ocp.StateKeyframe(0, x=[[1.0, 2.0]], v=[[0.0, 0.0]], particles=[1], weight=3.0)
    phi, err = phi_at(x, kf, v=v)
    assert phi == pytest.approx(0.5 * 9.0 * (1.0 + 1.0))
    assert err[0] == pytest.approx(np.sqrt(2.0))


def test_changing_a_target_reuses_the_structure():
    model = models.FreeParticles(1, 2)
    a = ocp.KeyframeProblem(model, [[0.0, 0.0]], [[0.0, 0.0]], 3, 0.1, [ocp.CenterOfMassKeyframe(3, [1.0, 0.0])])
    b = a.replace(keyframes=[ocp.CenterOfMassKeyframe(3, [0.0, 2.0])])
    assert a.layout == b.layout
    assert a.parameters.size == b.parameters.size and not np.allclose(a.parameters, b.parameters)


def test_fill_term_is_zero_for_agents_spread_like_the_region_and_positive_when_crowded():
    kf = ocp.ShapeKeyframe(0, SQUARE, fill=1.0, margin=0.0)
    mu, cov = kf.region_moments()
    np.testing.assert_allclose(mu, [1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(cov, np.diag([1 / 3, 1 / 3]), atol=1e-5)  # side²/12
    g = (np.arange(20) + 0.5) / 20 * 2.0
    spread = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    assert phi_at(spread, kf)[0] < 1e-3
    crowded = 0.1 * (spread - 1.0) + 1.0  # all inside, but in the middle
    assert phi_at(crowded, ocp.ShapeKeyframe(0, SQUARE, **SEED))[0] == 0.0
    assert phi_at(crowded, kf)[0] > 1.0
