"""Zero-copy evaluation and the checkpointed (memory-bounded) gradient.

* The public evaluation methods call their Functions through ``Function.buffer``
  (ocp/_buffers.py): the numbers must be those of the plain CasADi call, bit
  for bit, for the interpreted graph and for compiled C, from one thread or many.
* ``KeyframeProblem(..., checkpoints=K)`` stores K segment-end states and
  recomputes each segment in the backward sweep: the gradient must equal the
  stored sweep's to round-off, stay one graph that code-generates, and be
  chosen by ``checkpoints="auto"`` only when the stored sweep exceeds the budget.
"""

from __future__ import annotations

import threading

import casadi as ca
import helpers
import numpy as np
import pytest

import models
import ocp
from ocp._buffers import BufferedFunction
from ocp.rollout import stored_sweep_bytes


def _controls(problem, seed=0, scale=0.01):
    return scale * np.random.default_rng(seed).normal(size=problem.n_controls)


def _plain(problem, u):
    """φ, dφ/du, Q (N+1, n_state) and keyframe errors by the plain numpy → DM call of each Function."""
    fns, p = problem.functions, problem.parameters
    f, g = fns.objective_gradient(u, p)
    Q = np.asarray(fns.simulate(u, p))
    errors = np.asarray(fns.keyframe_errors(Q, p)).ravel()
    return float(f), np.asarray(g).ravel(), Q.T, errors, float(fns.objective(u, p))


@pytest.fixture(scope="module")
def flock_problems():
    problem = helpers.shape_flock()
    return problem, problem.compile()


@pytest.mark.parametrize("which", ["graph", "compiled"])
def test_buffered_methods_equal_the_plain_calls_bitwise(flock_problems, which):
    problem = flock_problems[0] if which == "graph" else flock_problems[1]
    u = _controls(problem, scale=0.3)
    f, g, Q, errors, phi = _plain(problem, u)
    f1, g1 = problem.objective_and_gradient(u)
    assert f1 == f and np.array_equal(g1, g)
    assert problem.objective(u) == phi
    assert np.array_equal(problem.gradient(problem.shaped_u(u)), g.reshape(problem.u_shape))
    assert np.array_equal(problem.simulate(u).q, Q)
    assert np.array_equal(problem.keyframe_errors(u), errors)
    # repeated calls reuse the buffers: a second call must not change the first result
    g_kept = g1.copy()
    problem.objective_and_gradient(2 * u)
    assert np.array_equal(g1, g_kept)


def test_buffered_function_reads_any_layout():
    """Non-contiguous, read-only and list inputs are read as the same numbers."""
    problem = helpers.free_particles()
    fn = problem.functions.objective_gradient
    call = BufferedFunction(fn)
    u = _controls(problem)
    ref = call(u, problem.parameters)
    strided = np.zeros(2 * u.size)
    strided[::2] = u
    readonly = u.copy()
    readonly.flags.writeable = False
    for variant in (strided[::2], readonly, list(u)):
        out = call(variant, problem.parameters)
        assert all(np.array_equal(a, b) for a, b in zip(out, ref))
    with pytest.raises(ValueError, match="entries"):
        call(u[:-1], problem.parameters)


def test_buffered_function_raises_evaluation_errors():
    x = ca.MX.sym("x", 2)
    fn = ca.Function("f", [x], [2 * x.attachAssert(ca.sum1(x) < 0, "sum must be negative")])
    call = BufferedFunction(fn)
    assert np.array_equal(call(np.array([-1.0, -2.0]))[0], [-2.0, -4.0])
    with pytest.raises(RuntimeError, match="sum must be negative"):
        call(np.ones(2))
    assert np.array_equal(call(np.array([-1.0, 0.0]))[0], [-2.0, 0.0])   # the buffer is still usable


def test_threads_give_the_serial_numbers(flock_problems):
    problem = flock_problems[1]
    us = [_controls(problem, seed=s, scale=0.3) for s in range(8)]
    serial = [problem.objective_and_gradient(u) for u in us]
    results = [None] * len(us)

    def work(i):
        for _ in range(5):
            results[i] = problem.objective_and_gradient(us[i])

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(us))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for (f, g), (f1, g1) in zip(serial, results):
        assert f1 == f and np.array_equal(g1, g)


# ---------------------------------------------------------------------------- checkpointing
def _cloth_with_packed_keyframes():
    """Three state keyframes of one kind: their costs are one mapped Function over several columns."""
    cloth = models.Cloth.grid(4, 4)
    x0, v0 = cloth.initial_state()
    return ocp.KeyframeProblem(cloth, x0, v0, n_steps=12, dt=0.01, alpha=1e-6, keyframes=[
        ocp.StateKeyframe(6, x=x0 * 0.9), ocp.StateKeyframe(12, x=x0 + 0.1), ocp.StateKeyframe(9, x=x0 + 0.05)])


@pytest.mark.parametrize("make, k", [(lambda: helpers.cloth(n=4, n_steps=37), 6),
                                     (lambda: helpers.shape_flock(), 3),
                                     (lambda: helpers.path_flock(), 30),
                                     (lambda: helpers.path_flock(), 1),
                                     (_cloth_with_packed_keyframes, 3)])
def test_checkpointed_gradient_equals_the_stored_one(make, k):
    stored = make()
    checkpointed = stored.replace(checkpoints=k)
    assert stored.segments is None and checkpointed.segments[0] == 0
    assert checkpointed.segments[-1] == stored.n_steps
    assert {kf.step for kf in stored.keyframes if kf.step > 0} <= set(checkpointed.segments)
    u = _controls(stored, scale=0.2)
    f0, g0 = stored.objective_and_gradient(u)
    f1, g1 = checkpointed.objective_and_gradient(u)
    assert f1 == pytest.approx(f0, rel=1e-13, abs=1e-15)
    np.testing.assert_allclose(g1, g0, rtol=0, atol=1e-12 * np.max(np.abs(g0)))
    assert np.array_equal(checkpointed.simulate(u).q, stored.simulate(u).q)   # segment loops: same numbers
    # the stored sweep's work vector holds the whole trajectory; the checkpointed one does not
    n_state = stored.model.n_state
    if stored.n_steps >= 30 and k > 1:
        assert checkpointed.functions.objective_gradient.sz_w() < stored.functions.objective_gradient.sz_w() \
            - (stored.n_steps // 2) * n_state


def test_checkpointed_gradient_code_generates():
    stored = helpers.cloth(n=4, n_steps=37)
    compiled = stored.replace(checkpoints=6).compile()
    assert compiled.compile_info.compiled
    u = _controls(stored)
    f0, g0 = stored.objective_and_gradient(u)
    f1, g1 = compiled.objective_and_gradient(u)
    assert f1 == pytest.approx(f0, rel=1e-13)
    np.testing.assert_allclose(g1, g0, rtol=0, atol=1e-12 * np.max(np.abs(g0)))


def test_checkpointed_gradient_matches_finite_differences():
    problem = helpers.path_flock().replace(checkpoints=5)
    u = _controls(problem, scale=0.2)
    g = problem.gradient(u)
    rng = np.random.default_rng(3)
    for i in rng.choice(problem.n_controls, 5, replace=False):
        e = np.zeros(problem.n_controls)
        e[i] = 1.0
        fd = helpers.central_difference(lambda t, e=e: problem.objective(u + t[0] * e), np.zeros(1))[0]
        assert fd == pytest.approx(g[i], rel=1e-5, abs=1e-8)


def test_auto_checkpoints_follow_the_memory_budget():
    problem = helpers.path_flock()
    assert problem.checkpoints == "auto" and problem.segments is None      # fits the default budget
    estimate = stored_sweep_bytes(problem.model.n_state, problem.n_steps)
    assert 8 * problem.graph.objective_gradient.sz_w() <= estimate         # the estimate is on the safe side
    assert problem.replace(memory_budget=estimate).segments is None
    small = problem.replace(memory_budget=estimate - 1)
    assert small.segments is not None and len(small.segments) - 1 >= int(np.ceil(np.sqrt(problem.n_steps)))
    u = _controls(problem, scale=0.2)
    np.testing.assert_allclose(small.gradient(u), problem.gradient(u), rtol=0,
                               atol=1e-12 * np.max(np.abs(problem.gradient(u))))
    sol = ocp.solve(small, ocp.LBFGS(max_iter=15, codegen=False))
    ref = ocp.solve(problem, ocp.LBFGS(max_iter=15, codegen=False))
    assert sol.objective == pytest.approx(ref.objective, rel=1e-8)


@pytest.mark.parametrize("bad, match", [(dict(checkpoints=-1), "checkpoints"),
                                        (dict(checkpoints=10**6), "n_steps"),
                                        (dict(checkpoints="sqrt"), "auto"),
                                        (dict(memory_budget=0), "memory_budget")])
def test_bad_checkpoint_settings(bad, match):
    with pytest.raises(ValueError, match=match):
        helpers.path_flock().replace(**bad)
