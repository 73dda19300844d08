"""The solvers' Tracker: copies only what it must, and reports the same numbers as before.

The lean L-BFGS path runs with ``keep_last_u=False``: u is copied only when an
evaluation is the best so far (into one reused buffer), φ of the returned point
comes from that evaluation instead of a further rollout, and ‖g‖∞ of each iterate
from the solver's own pass. Each test would fail if one of these shortcuts
changed a number: the reported objective is compared bit for bit with a fresh
evaluation, the callbacks' gradient norms with the gradient at their u, and the
best iterate with an independent record of every evaluation.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import cloth, log_spring, path_flock

import ocp
from ocp.solvers.tracking import Tracker


@pytest.mark.parametrize("method", ["lean", "scipy"])
@pytest.mark.parametrize("make", [path_flock, cloth], ids=["flock", "cloth"])
def test_reported_objective_is_the_objective_of_the_returned_controls(make, method):
    problem = make()
    sol = ocp.solve(problem, ocp.LBFGS(max_iter=15, method=method, codegen=False))
    assert sol.objective == problem.objective(sol.u)            # bit for bit, not approximately
    assert sol.objective == float(np.min(sol.history))          # the best iterate is returned


def test_iterate_gradient_norm_is_that_of_the_gradient_at_its_controls():
    problem = path_flock()
    seen = []
    ocp.solve(problem, ocp.LBFGS(max_iter=8, method="lean", codegen=False, callback=seen.append))
    assert len(seen) == 9
    for it in seen:
        f, g = problem.objective_and_gradient(it.u)
        assert it.objective == f
        assert it.grad_norm == float(np.max(np.abs(g)))


def test_best_iterate_without_copies_matches_a_full_record():
    """keep_last_u=False keeps the best u in one reused buffer; a record of every
    evaluation (with copies) must find the same best point and value."""
    problem = path_flock()
    tracker = Tracker(problem, keep_last_u=False)
    rng = np.random.default_rng(3)
    record = []
    trial = np.empty(problem.n_controls)               # the caller's buffer, overwritten every time
    for scale in (0.5, 0.1, 2.0, 0.05, 0.3, 0.01, 1.0):
        trial[:] = scale * rng.normal(size=problem.n_controls)
        f, g, finite = tracker.evaluate(trial)
        assert finite and tracker.last.u is None           # no copy of a finite evaluation
        record.append((f, trial.copy()))
    f_best, u_best = min(record, key=lambda r: r[0])
    assert tracker.best_objective == f_best
    assert np.array_equal(tracker.best_u, u_best)
    assert tracker.best_u is not trial
    sol = tracker.solution(ocp.Status.MAX_ITERATIONS, 0)
    assert sol.objective == problem.objective(u_best)
    assert np.array_equal(sol.u.reshape(-1), u_best)


def test_nonfinite_trial_is_kept_for_the_divergence_diagnosis():
    problem = log_spring()
    tracker = Tracker(problem, keep_last_u=False)
    tracker.evaluate(np.zeros(problem.n_controls))
    bad = np.full(problem.n_controls, -200.0)          # drives x past −1: log(1 + x) is NaN
    f, g, finite = tracker.evaluate(bad)
    assert not finite and tracker.n_nonfinite == 1
    assert np.array_equal(tracker.last.u, bad) and tracker.last.u is not bad
    step = problem.first_nonfinite_step(tracker.last.u)
    assert step is not None and 0 < step <= problem.n_steps


def test_tracker_reuses_the_problems_buffers():
    """Two solves of one problem evaluate through the same zero-copy callers (one work vector)."""
    problem = path_flock()
    a, b = Tracker(problem), Tracker(problem)
    assert a._objective_gradient is b._objective_gradient
    assert a._objective is b._objective
