"""The shape penalty's margin and fill (issue 13, point 3): geometry by hand, gradients by central
differences, the distance to the region, validation, and a small solve that puts every agent inside."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from helpers import FD_STEP, keyframe_table, scenario_text

import models
import ocp
from ocp.scenario import scenario_from_text
from ocp.shapes import DEFAULT_FILL, DEFAULT_MARGIN, MARGIN_SHARE

RECT = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]])      # inradius 1
CROSS = [np.array([[-3.0, -0.5], [3.0, -0.5], [3.0, 0.5], [-3.0, 0.5]]),
         np.array([[-0.5, -3.0], [0.5, -3.0], [0.5, 3.0], [-0.5, 3.0]])]


def cost_function(keyframe, n, dim=2, error=False):
    """c(X) and ∂c/∂X as CasADi Functions of X (dim, n), the keyframe's own target filled in."""
    model = models.FreeParticles(n, dim)
    X = ca.SX.sym("X", dim, n)
    target = ca.DM(keyframe.target_vector(model))
    method = keyframe.error_cost if error else keyframe.cost
    c = method(X, ca.SX.zeros(dim, n), target, np.ones(n), list(range(n)))
    return ca.Function("c", [X], [c]), ca.Function("g", [X], [ca.gradient(c, X)])


def cost_at(keyframe, points, error=False):
    """c_n of points (n, dim) [m²]."""
    points = np.atleast_2d(np.asarray(points, float))
    c, _ = cost_function(keyframe, len(points), points.shape[1], error)
    return float(c(points.T))


# ---------------------------------------------------------------------------- the margin's geometry
def test_margin_shrinks_every_edge_by_delta():
    """δ = 0.25 on the 4 × 2 rectangle: the penalty is the squared distance to [0.25, 3.75] × [0.25, 1.75]."""
    kf = ocp.ShapeKeyframe(0, RECT, fill=0.0, margin=0.25)
    assert kf.inset == 0.25
    assert cost_at(kf, [[2.0, 1.0]]) == 0.0                              # deep inside
    assert cost_at(kf, [[3.7, 1.7]]) == 0.0                              # inside the shrunk rectangle
    assert cost_at(kf, [[3.9, 1.0]]) == pytest.approx(0.15**2)           # inside, 0.1 m from the edge
    assert cost_at(kf, [[4.5, 1.0]]) == pytest.approx(0.75**2)           # outside an edge
    assert cost_at(kf, [[4.3, 2.4]]) == pytest.approx(0.55**2 + 0.65**2)  # beyond a corner
    assert cost_at(kf, [[-0.1, 0.1]]) == pytest.approx(0.35**2 + 0.15**2)
    # the error is measured to the region as drawn, without margin or fill
    assert cost_at(kf, [[3.9, 1.0]], error=True) == 0.0
    assert cost_at(kf, [[4.5, 1.0]], error=True) == pytest.approx(0.25)


def test_the_penalty_slope_at_the_edge_is_two_delta():
    kf = ocp.ShapeKeyframe(0, RECT, fill=0.0, margin=0.1)
    _, g = cost_function(kf, 1)
    assert float(g(np.array([[4.0], [1.0]]))[0]) == pytest.approx(0.2)   # d/dx (x − 4 + δ)² at x = 4
    seed = ocp.ShapeKeyframe(0, RECT, fill=0.0, margin=0.0)
    assert float(cost_function(seed, 1)[1](np.array([[4.0], [1.0]]))[0]) == 0.0


def test_margin_of_a_union_shrinks_each_piece():
    kf = ocp.ShapeKeyframe(0, CROSS, fill=0.0, margin=0.1)
    assert cost_at(kf, [[0.0, 0.0], [2.5, 0.0], [0.0, -2.85]]) == 0.0
    # 0.45 up in the horizontal arm, away from the vertical one: 0.05 into the band of its margin
    # (p_1 = 0.05²) and 2.1 beyond the shrunk vertical arm (p_2 = 2.1²): P = p_1 p_2 / (p_1 + p_2)
    p1, p2 = 0.05**2, 2.1**2
    assert cost_at(kf, [[2.5, 0.45]]) == pytest.approx(p1 * p2 / (p1 + p2), rel=1e-9)


def test_automatic_margin():
    """None: DEFAULT_MARGIN, capped at MARGIN_SHARE of the smallest inradius (a hand computation)."""
    assert ocp.ShapeKeyframe(0, RECT).inset == DEFAULT_MARGIN                 # inradius 1
    small = RECT * 0.1                                                         # 0.4 × 0.2, inradius 0.1
    assert ocp.ShapeKeyframe(0, small).inset == pytest.approx(MARGIN_SHARE * 0.1)
    triangle = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.4]])                  # inradius (a+b−c)/2 = 0.1
    assert ocp.ShapeKeyframe(0, triangle).inset == pytest.approx(MARGIN_SHARE * 0.1, rel=1e-6)
    assert ocp.ShapeKeyframe(0, [RECT, small + 5]).inset == pytest.approx(MARGIN_SHARE * 0.1)
    assert ocp.ShapeKeyframe(0, RECT).fill == DEFAULT_FILL


def test_margin_is_a_parameter_not_structure():
    model = models.FreeParticles(3, 2)
    a, b = (ocp.ShapeKeyframe(0, RECT, margin=m) for m in (0.0, 0.3))
    assert a.pack_key(model) == b.pack_key(model)
    ta, tb = a.target_vector(model), b.target_vector(model)
    assert ta.shape == tb.shape and np.count_nonzero(ta != tb) == 1


def test_packed_shapes_keep_their_own_margins():
    """Two shapes of one structure are one mapped term (PACK_MIN = 2); each keeps its δ."""
    x = np.array([[3.9, 1.0], [4.5, 1.0]])
    keyframes = [ocp.ShapeKeyframe(0, RECT, fill=0.0, margin=0.25), ocp.ShapeKeyframe(0, RECT, fill=0.0, margin=0.0)]
    problem = ocp.KeyframeProblem(models.FreeParticles(2, 2), x, np.zeros_like(x), 1, 0.1, keyframes, alpha=0.0)
    expected = 0.5 * (0.15**2 + 0.75**2) + 0.5 * 0.5**2
    assert problem.objective(np.zeros(problem.n_controls)) == pytest.approx(expected, rel=1e-12)


# ---------------------------------------------------------------------------- gradients
@pytest.mark.parametrize("fill", [0.0, 1.0])
@pytest.mark.parametrize("region", ["rect", "cross"])
def test_gradient_against_central_differences_near_and_across_the_edge(region, fill):
    polygon, delta = (RECT, 0.2) if region == "rect" else (CROSS, 0.1)
    kf = ocp.ShapeKeyframe(0, polygon, fill=fill, margin=delta)
    if region == "rect":   # deep inside, in the margin's band, on both sides of the edge, beyond a corner
        pts = np.array([[2.0, 1.0], [3.9, 1.0], [3.999, 1.3], [4.001, 0.7], [4.2, 1.0], [4.3, 2.4],
                        [0.1, 0.05], [1.0, 1.85]])
    else:                  # in an arm, at the seam of the arms, just outside an inner corner, beyond an end
        pts = np.array([[2.0, 0.0], [0.45, 0.45], [0.52, 0.51], [0.6, 0.7], [3.05, 0.2], [-0.2, 2.95]])
    c, g = cost_function(kf, len(pts))
    X = pts.T.copy()
    grad = np.array(g(X))
    fd = np.zeros_like(X)
    for idx in np.ndindex(*X.shape):
        e = np.zeros_like(X)
        e[idx] = FD_STEP
        fd[idx] = (float(c(X + e)) - float(c(X - e))) / (2 * FD_STEP)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)
    assert np.any(grad != 0)


# ---------------------------------------------------------------------------- the distance to the region
def test_distance_to_the_region_by_hand():
    kf = ocp.ShapeKeyframe(0, RECT)
    d = kf.distance([[2.0, 1.0], [4.0, 1.0], [5.0, 1.0], [4.3, 2.4], [-3.0, -4.0], [2.0, -0.25]])
    np.testing.assert_allclose(d, [0.0, 0.0, 1.0, 0.5, 5.0, 0.25])
    cross = ocp.ShapeKeyframe(0, CROSS)
    np.testing.assert_allclose(cross.distance([[2.5, 0.0], [0.0, 2.9], [1.0, 1.0], [2.0, 1.5]]),
                               [0.0, 0.0, 0.5, 1.0])
    plane = (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    flat = ocp.ShapeKeyframe(0, RECT, plane=plane)
    np.testing.assert_allclose(flat.distance([[2.0, 1.0, 1.5], [5.0, 1.0, 0.0]]), [0.5, np.sqrt(2.0)])


def test_distance_agrees_with_the_penalty_without_margin_and_fill():
    """Along edges and at right-angled corners the seed's penalty is the squared distance."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2.0, 6.0, size=(40, 2))
    kf = ocp.ShapeKeyframe(0, RECT, fill=0.0, margin=0.0)
    assert cost_at(kf, pts) == pytest.approx(np.sum(kf.distance(pts) ** 2), rel=1e-12)


# ---------------------------------------------------------------------------- validation
@pytest.mark.parametrize("margin, message", [(1.0, "inradius is 1"), (-0.1, "margin"), (float("nan"), "margin")])
def test_bad_margin_is_refused_with_the_fix(margin, message):
    with pytest.raises(ValueError, match=message):
        ocp.ShapeKeyframe(0, RECT, margin=margin)


def _scenario(extra: str) -> str:
    shape = keyframe_table("shape", 4, rectangles=[[0.0, 0.0, 4.0, 2.0]])
    return scenario_text(f"{shape}\n{extra}", name=None, n_steps=4, model='type = "free_particles"\nn_particles = 3',
                         initial_state=None)


def test_scenario_margin_and_fill_keys():
    kf = scenario_from_text(_scenario(extra="margin = 0.05\nfill = 0.0")).problem.keyframes[0]
    assert (kf.inset, kf.fill) == (0.05, 0.0)
    kf = scenario_from_text(_scenario(extra="")).problem.keyframes[0]
    assert (kf.inset, kf.fill) == (DEFAULT_MARGIN, DEFAULT_FILL)
    for bad, words in (("margin = 1.5", "inradius"), ("margin = -1.0", "margin"), ('margin = "big"', "margin")):
        with pytest.raises(ValueError, match=words):
            scenario_from_text(_scenario(extra=bad))


# ---------------------------------------------------------------------------- a small solve
def test_default_penalty_puts_every_agent_of_a_small_flock_inside():
    """9 agents into a 2.1 m square (their own spacing, 0.7 m) in 30 steps: all inside with the defaults,
    while the seed's penalty (no margin, no fill) converges with agents parked just outside an edge."""
    flock = models.Flock(9, seed=2)
    x0, v0 = flock.initial_state(velocity=(0.5, 0.0))
    square = np.array([[2.0, -1.05], [4.1, -1.05], [4.1, 1.05], [2.0, 1.05]])
    outside = {}
    for name, options in (("default", {}), ("seed", {"fill": 0.0, "margin": 0.0})):
        problem = ocp.KeyframeProblem(flock, x0, v0, 30, 0.1, [ocp.ShapeKeyframe(30, square, **options)],
                                      alpha=1e-3)
        sol = ocp.solve(problem, ocp.LBFGS(max_iter=150, codegen=False))
        assert sol.status is ocp.Status.CONVERGED
        outside[name] = problem.keyframes[0].distance(sol.x[30])
    assert np.max(outside["default"]) == 0.0
    assert 0.0 < np.max(outside["seed"]) < 0.1


def test_the_reported_error_is_the_distance_outside_the_shape_as_drawn():
    """keyframe_errors of a shape: RMS over the agents of the distance outside the region itself,
    whatever the margin and the fill term that φ adds (0 with every agent inside)."""
    model = models.FreeParticles(4, 2)
    kf = ocp.ShapeKeyframe(1, polygon=[[-1, -1], [1, -1], [1, 1], [-1, 1]], margin=0.2, fill=1.0)
    problem = ocp.KeyframeProblem(model, np.zeros((4, 2)), np.zeros((4, 2)), 1, 0.1, [kf])
    inside = np.array([[0.95, 0.0], [-0.95, 0.5], [0.0, 0.9], [0.3, -0.99]])   # inside, within δ of the edge
    x = np.stack([inside, inside])
    traj = ocp.Trajectory(x=x, v=np.zeros_like(x), dt=0.1)
    assert problem.keyframe_errors(trajectory=traj)[0] == 0.0
    outside = inside.copy()
    outside[0] = [1.5, 0.0]     # 0.5 m outside the right edge
    outside[1] = [-1.0, 1.3]    # 0.3 m above the top edge, on the corner's line
    x = np.stack([outside, outside])
    traj = ocp.Trajectory(x=x, v=np.zeros_like(x), dt=0.1)
    assert problem.keyframe_errors(trajectory=traj)[0] == pytest.approx(np.sqrt((0.5**2 + 0.3**2) / 4), rel=1e-9)
