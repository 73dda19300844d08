"""Bad input raises a ValueError (or TypeError for wrong types) that says what is wrong."""

from __future__ import annotations

import numpy as np
import pytest

import models
import ocp

MODEL = models.FreeParticles(2, 2)
X0 = np.zeros((2, 2))
KF = ocp.CenterOfMassKeyframe(5, [1.0, 1.0])


def make(**kw):
    args = dict(model=MODEL, x0=X0, v0=X0, n_steps=5, dt=0.1, keyframes=[KF])
    args.update(kw)
    return ocp.KeyframeProblem(**args)


@pytest.mark.parametrize("kw, match", [
    (dict(keyframes=[ocp.CenterOfMassKeyframe(6, [1.0, 1.0])]), r"step = 6 lies outside 0..n_steps = 0..5"),
    (dict(keyframes=[ocp.CenterOfMassKeyframe(2, [1.0, 1.0, 1.0])]), r"target has shape \(3,\); expected \(2,\)"),
    (dict(keyframes=[ocp.StateKeyframe(2, x=np.zeros((3, 2)))]), r"x has shape \(3, 2\); expected \(2, 2\)"),
    (dict(keyframes=[ocp.StateKeyframe(2, x=np.zeros((1, 3)), particles=[0])]), r"expected \(1, 2\)"),
    (dict(x0=np.array([[0.0, np.nan], [0.0, 0.0]])), r"x0 contains NaN or inf"),
    (dict(v0=np.array([[0.0, np.inf], [0.0, 0.0]])), r"v0 contains NaN or inf"),
    (dict(x0=np.zeros((3, 2))), r"x0 must have shape \(2, 2\)"),
    (dict(dt=0.0), r"dt must be > 0"),
    (dict(dt=-0.1), r"dt must be > 0"),
    (dict(dt=float("nan")), r"dt must be finite"),
    (dict(n_steps=0), r"n_steps must be >= 1"),
    (dict(keyframes=[]), r"keyframes is empty"),
    (dict(alpha=-1.0), r"alpha must be >= 0"),
    (dict(u_bounds=(1.0, -1.0)), r"lower exceeds upper"),
])
def test_problem_rejects_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        make(**kw)


@pytest.mark.parametrize("make_kf, match", [
    (lambda: ocp.CenterOfMassKeyframe(1, [np.nan, 0.0]), r"target contains NaN or inf"),
    (lambda: ocp.StateKeyframe(1, x=[[np.inf, 0.0]]), r"x contains NaN or inf"),
    (lambda: ocp.StateKeyframe(1), r"needs a target"),
    (lambda: ocp.StateKeyframe(-1, x=[[0.0, 0.0]]), r"step must be >= 0"),
    (lambda: ocp.CenterOfMassKeyframe(1, [0.0, 0.0], weight=-1.0), r"weight must be >= 0"),
    (lambda: ocp.ShapeKeyframe(1, [[0, 0], [1, 0]]), r"k >= 3 vertices"),
    (lambda: ocp.ShapeKeyframe(1, [[0, 0], [2, 0], [1, 0.2], [1, 2]]), r"not convex"),
    (lambda: ocp.ShapeKeyframe(1, [[0, 0], [1, 1], [2, 2]]), r"degenerate"),
])
def test_keyframes_reject_bad_input(make_kf, match):
    with pytest.raises(ValueError, match=match):
        make_kf()


def test_particles_out_of_range():
    with pytest.raises(ValueError, match=r"particles holds index 7, outside 0..1"):
        make(keyframes=[ocp.StateKeyframe(1, x=[[0.0, 0.0]], particles=[7])])


@pytest.mark.parametrize("mass", [0.0, -1.0, [1.0, 0.0]])
def test_non_positive_mass(mass):
    with pytest.raises(ValueError, match=r"mass must be > 0"):
        models.FreeParticles(2, 2, mass=mass)
    with pytest.raises(ValueError, match=r"mass must be > 0"):
        models.Flock(2, mass=mass)


def test_model_whose_masses_are_non_positive_is_rejected_by_the_problem():
    class Bad:
        n_particles, dim, n_state = 2, 2, 8
        masses = np.array([1.0, -1.0])

        def step_function(self, dt):
            return MODEL.step_function(dt)

    with pytest.raises(ValueError, match=r"non-positive mass"):
        make(model=Bad())


@pytest.mark.parametrize("u, match", [
    (np.zeros(19), r"u has 19 entries"),
    (np.zeros((5, 2, 3)), r"u has 30 entries"),
    (np.zeros((10, 2, 1)), r"u has shape \(10, 2, 1\)"),
    (np.full(20, np.nan), r"u contains NaN or inf"),
])
def test_u_of_the_wrong_size(u, match):
    problem = make()
    with pytest.raises(ValueError, match=match):
        problem.objective(u)
    with pytest.raises(ValueError, match=match):
        ocp.solve(problem, ocp.LBFGS(codegen=False), u0=u)


def test_wrong_types_are_type_errors():
    with pytest.raises(TypeError, match=r"n_steps must be an integer"):
        make(n_steps=5.0)
    with pytest.raises(TypeError, match=r"model must meet the model protocol"):
        make(model=object())
    with pytest.raises(TypeError, match=r"solver must be an ocp solver"):
        ocp.solve(make(), "lbfgs")
    with pytest.raises(TypeError, match=r"problem must be an ocp.KeyframeProblem"):
        ocp.solve(None, ocp.LBFGS())


def test_solver_settings_are_checked():
    with pytest.raises(ValueError, match=r"LBFGS.max_iter must be >= 0"):
        ocp.LBFGS(max_iter=-1)
    with pytest.raises(ValueError, match=r"Ipopt.hessian must be"):
        ocp.Ipopt(hessian="bfgs")


def test_replace_suggests_the_nearest_argument():
    with pytest.raises(ValueError, match=r"did you mean 'keyframes'"):
        make().replace(keyframe=[KF])
