"""Property-based tests (hypothesis): random valid problems solve or report a
status, never crash; random bad inputs raise the documented error types
(ValueError for bad values, TypeError for bad types)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import models
import ocp

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
finite = st.floats(-3, 3, allow_nan=False, allow_infinity=False)


@st.composite
def valid_problems(draw):
    kind = draw(st.sampled_from(["free", "flock"]))
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(1, 5))
    n_steps = draw(st.integers(1, 8))
    dt = draw(st.floats(0.01, 0.1))
    if kind == "free":
        model = models.FreeParticles(n, dim, mass=draw(st.floats(0.1, 10)), drag=draw(st.floats(0, 1)))
        x0 = np.array(draw(st.lists(finite, min_size=n * dim, max_size=n * dim))).reshape(n, dim)
    else:
        model = models.Flock(n, dim=dim, seed=draw(st.integers(0, 2**16)))
        x0, _ = model.initial_state()
    v0 = np.array(draw(st.lists(finite, min_size=n * dim, max_size=n * dim))).reshape(n, dim)
    kfs = []
    for _ in range(draw(st.integers(1, 3))):
        step = draw(st.integers(0, n_steps))
        which = draw(st.sampled_from(["state", "com", "shape"] if dim in (2, 3) else ["state", "com"]))
        if which == "state":
            kfs.append(ocp.StateKeyframe(step, x=np.array(draw(st.lists(finite, min_size=n * dim, max_size=n * dim))
                                                         ).reshape(n, dim), weight=draw(st.floats(0, 5))))
        elif which == "com":
            kfs.append(ocp.CenterOfMassKeyframe(step, np.array(draw(st.lists(finite, min_size=dim, max_size=dim)))))
        else:
            c = np.array(draw(st.lists(finite, min_size=2, max_size=2)))
            s = draw(st.floats(0.2, 2))
            kfs.append(ocp.ShapeKeyframe(step, c + s * np.array([[0, 0], [1, 0], [1, 1], [0, 1]])))
    alpha = draw(st.floats(0, 1))
    return ocp.KeyframeProblem(model, x0, v0, n_steps, dt, kfs, alpha=alpha)


@SETTINGS
@given(problem=valid_problems(), which=st.sampled_from(["lbfgs", "ipopt"]))
def test_random_valid_problems_solve_or_report_a_status(problem, which):
    solver = ocp.LBFGS(max_iter=5, codegen=False) if which == "lbfgs" else ocp.Ipopt(max_iter=5, codegen=False)
    sol = ocp.solve(problem, solver)
    assert isinstance(sol.status, ocp.Status)
    assert sol.u.shape == problem.u_shape
    assert np.all(np.isfinite(sol.u))
    assert sol.objective <= problem.objective(None) + 1e-9 * (1 + abs(problem.objective(None)))


bad_scalar = st.one_of(st.just(0.0), st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False),
                       st.just(float("nan")), st.just(float("inf")))


@SETTINGS
@given(dt=bad_scalar)
def test_bad_dt_is_a_value_error(dt):
    with pytest.raises(ValueError, match="dt"):
        ocp.KeyframeProblem(models.FreeParticles(1, 2), [[0, 0]], [[0, 0]], 3, dt,
                            [ocp.CenterOfMassKeyframe(3, [0, 0])])


@SETTINGS
@given(mass=bad_scalar)
def test_bad_mass_is_a_value_error(mass):
    with pytest.raises(ValueError, match="mass"):
        models.FreeParticles(2, 2, mass=mass)


@SETTINGS
@given(n_steps=st.integers(-5, 20), step=st.integers(-5, 30))
def test_keyframe_steps_outside_the_horizon_are_value_errors(n_steps, step):
    def make():
        return ocp.KeyframeProblem(models.FreeParticles(1, 2), [[0, 0]], [[0, 0]], n_steps, 0.1,
                                   [ocp.CenterOfMassKeyframe(step, [0, 0])])
    if n_steps >= 1 and 0 <= step <= n_steps:
        make()
    else:
        with pytest.raises(ValueError, match="step"):
            make()


@SETTINGS
@given(shape=st.lists(st.integers(0, 4), min_size=1, max_size=3), poison=st.sampled_from([None, np.nan, np.inf]))
def test_bad_initial_states_are_value_errors(shape, poison):
    x0 = np.zeros(shape)
    if poison is not None and x0.size:
        x0.flat[0] = poison
    valid = tuple(shape) == (2, 2) and poison is None
    def make():
        return ocp.KeyframeProblem(models.FreeParticles(2, 2), x0, np.zeros((2, 2)), 3, 0.1,
                                   [ocp.CenterOfMassKeyframe(3, [0, 0])])
    if valid:
        make()
    else:
        with pytest.raises(ValueError, match="x0"):
            make()


@SETTINGS
@given(value=st.one_of(st.text(max_size=3), st.none(), st.booleans(), st.floats(0.5, 3)))
def test_wrong_types_for_integers_are_type_errors(value):
    with pytest.raises(TypeError, match="n_steps"):
        ocp.KeyframeProblem(models.FreeParticles(1, 2), [[0, 0]], [[0, 0]], value, 0.1,
                            [ocp.CenterOfMassKeyframe(1, [0, 0])])


@SETTINGS
@given(size=st.integers(0, 40).filter(lambda s: s != 12))
def test_controls_of_the_wrong_size_are_value_errors(size):
    problem = ocp.KeyframeProblem(models.FreeParticles(2, 2), np.zeros((2, 2)), np.zeros((2, 2)), 3, 0.1,
                                  [ocp.CenterOfMassKeyframe(3, [1, 0])])
    with pytest.raises(ValueError, match="u has"):
        problem.gradient(np.zeros(size))
