"""The lean L-BFGS's fused passes (``ocp/solvers/lbfgs_passes.py``) and its allocation-free iteration.

The fused path must give the iterates of a plain L-BFGS (the two-loop recursion on
a list of pairs, whole-vector numpy operations, the same line search without any of
its shortcuts) to round-off, reach the closed-form optimum of the LQ problem, and
allocate nothing of size n per iteration once its buffers exist.
"""

from __future__ import annotations

import math
import tracemalloc

import helpers
import numpy as np
import pytest

import ocp
from ocp.solvers import lbfgs_passes
from ocp.solvers.lbfgs import minimise_lean
from ocp.solvers.lbfgs_memory import CURVATURE_EPS, Memory
from ocp.solvers.line_search import MAX_LINE_SEARCH, LineSearch
from ocp.solvers.tracking import Tracker


@pytest.fixture
def small_blocks(monkeypatch):
    """Blocks of 7 entries, so that the small test problems span several blocks and a remainder."""
    monkeypatch.setattr(lbfgs_passes, "BLOCK", 7)


# ---------------------------------------------------------------------------- a plain reference
def two_loop(g, pairs, gamma):
    """−H g by N&W Alg. 7.4 on a list of (s, y), oldest first, H⁰ = γ I."""
    q = g.copy()
    alphas = []
    for s, y in reversed(pairs):
        a = (s @ q) / (s @ y)
        alphas.append(a)
        q -= a * y
    r = gamma * q
    for (s, y), a in zip(pairs, reversed(alphas), strict=True):
        b = (y @ r) / (s @ y)
        r += (a - b) * s
    return -r


def plain_lbfgs(fun, u0, m, max_iter, gtol, ftol):
    """The lean method written plainly: the iterates x_1 … x_K (the same tests and line search)."""
    x = np.array(u0, float)
    f, g = fun(x)
    pairs, gamma, iterates = [], None, []

    def evaluate(u, out=None, check=None):
        fu, gu = fun(u)
        return fu, gu, bool(np.isfinite(fu) and np.all(np.isfinite(gu)))

    for _ in range(max_iter):
        d = two_loop(g, pairs, 1.0 if gamma is None else gamma)
        slope0 = g @ d
        t1 = 1.0 if gamma is not None else 1.0 / math.sqrt(-slope0)
        search = LineSearch(evaluate, x, d, f, slope0, MAX_LINE_SEARCH, np.empty_like(x))
        t, f_new, g_new, kind = search.search(t1)
        assert kind in ("wolfe", "armijo"), kind
        s, y = t * d, g_new - g
        if s @ y > CURVATURE_EPS * math.sqrt((s @ s) * (y @ y)):
            pairs = (pairs + [(s, y)])[-m:]
            gamma = (s @ y) / (y @ y)
        x, f_old, f, g = x + t * d, f, f_new, g_new
        iterates.append(x.copy())
        if np.max(np.abs(g)) <= gtol or (f_old - f) <= ftol * max(abs(f_old), abs(f), 1.0):
            break
    return iterates


@pytest.mark.usefixtures("small_blocks")
def test_fused_iterates_are_those_of_a_plain_two_loop_lbfgs_and_reach_the_closed_form():
    problem, u_star, phi_star = helpers.lq()
    seen = []
    sol = ocp.solve(problem, ocp.LBFGS(method="lean", codegen=False, history_length=3, gtol=1e-12,
                                       ftol=1e-15, callback=lambda it: seen.append(it.u.ravel())))
    assert sol.status is ocp.Status.CONVERGED
    assert sol.objective == pytest.approx(phi_star, rel=1e-10)
    np.testing.assert_allclose(sol.u, u_star, atol=1e-7 * np.max(np.abs(u_star)))
    ref = plain_lbfgs(lambda u: problem.objective_and_gradient(u), np.zeros(problem.n_controls),
                      m=3, max_iter=12, gtol=0.0, ftol=0.0)
    scale = np.max(np.abs(u_star))
    # m = 3 < the iterations compared, so the ring buffer wraps; before the iterates reach the
    # optimum's round-off, the two differ only by the order of the partial sums
    for k, x_ref in enumerate(ref, start=1):
        assert np.max(np.abs(seen[k] - x_ref)) <= 1e-13 * scale, k      # observed: <= 7e-15
    assert np.max(np.abs(ref[-1] - u_star.ravel())) > 1e-6 * scale     # still far from converged


# ---------------------------------------------------------------------------- the passes themselves
@pytest.mark.usefixtures("small_blocks")
def test_pair_pass_is_the_separate_operations():
    rng = np.random.default_rng(1)
    n = 45                                              # 6 blocks of 7 and one of 3
    g_new, g, d = rng.normal(size=(3, n))
    g_new[17] = -9.0                                    # the largest entry, in the third block
    s, y = np.empty(n), np.empty(n)
    slope, sy, yy, ss, gmax = lbfgs_passes.pair_pass(lbfgs_passes.blocks(n), g_new, g, d, 0.3, s, y)
    np.testing.assert_array_equal(s, d * 0.3)           # elementwise: bit for bit
    np.testing.assert_array_equal(y, g_new - g)
    for got, want in ((slope, g_new @ d), (sy, s @ y), (yy, y @ y), (ss, s @ s)):
        assert got == pytest.approx(want, rel=1e-14, abs=1e-14)
    assert gmax == 9.0


@pytest.mark.usefixtures("small_blocks")
@pytest.mark.parametrize("with_pairs", [False, True])
def test_direction_pass_is_the_product_and_the_first_trial(with_pairs):
    rng = np.random.default_rng(2)
    n = 30
    Z, coef = rng.normal(size=(4, n)), rng.normal(size=4)
    g, x = rng.normal(size=(2, n))
    out, trial = np.empty(n), np.empty(n)
    slope = lbfgs_passes.direction_pass(lbfgs_passes.blocks(n), Z, coef if with_pairs else None, g, 0.7,
                                        out, x, trial, 0.5)
    want = -0.7 * g + (Z.T @ coef if with_pairs else 0.0)
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-14 * np.max(np.abs(want)))
    np.testing.assert_allclose(trial, x + 0.5 * out, rtol=0, atol=1e-15 * np.max(np.abs(x)))
    assert slope == pytest.approx(g @ out, rel=1e-14)


@pytest.mark.usefixtures("small_blocks")
def test_a_non_finite_pair_is_refused_and_leaves_the_memory_finite():
    rng = np.random.default_rng(3)
    n = 20
    mem = Memory(2, n)
    B = np.diag(rng.uniform(1, 5, n))                  # a convex quadratic: every pair is kept
    x = rng.normal(size=n)
    g, d = B @ x, np.empty(n)
    for _ in range(4):                                  # fills the ring and its spare slot
        mem.direction(g, d)
        x_new = x + 0.5 * d
        assert mem.push(0.5, d, B @ x_new, g)
        assert mem.gradient_norm == np.max(np.abs(B @ x_new))
        x, g = x_new, B @ x_new
    before = np.empty(n)
    mem.direction(g, before)
    bad = B @ (x + before)
    bad[3] = np.nan
    assert math.isnan(lbfgs_passes.finite_slope(bad, before))   # the slope is the finite test
    assert not mem.push(1.0, before, bad, g) and mem.count == 2
    r = mem.spare
    assert np.all(mem.S[r] == 0.0) and np.all(mem.Y[r] == 0.0)
    after = np.empty(n)
    mem.direction(g, after)
    np.testing.assert_array_equal(after, before)         # no NaN leaked through a zero coefficient


def test_gradient_pool_never_hands_out_a_buffer_in_use():
    made = []
    pool = lbfgs_passes.GradientPool(5, lambda n: made.append(np.empty(n)) or made[-1])
    a = pool.take()
    b = pool.take(a)
    assert b is not a and len(made) == 2
    assert pool.take(b) is a and pool.take(a) is b       # reused, nothing new
    c = pool.take(a[:], b.reshape(5))                     # views of both: their bases count as in use
    assert c is not a and c is not b and len(made) == 3


# ---------------------------------------------------------------------------- the tracker lends
def test_a_lent_best_point_is_copied_only_when_released():
    problem = helpers.path_flock()
    tracker = Tracker(problem, keep_last_u=False)
    u = 0.01 * np.ones(problem.n_controls)
    f, _, finite = tracker.evaluate(u, borrowed=True)
    assert finite and tracker.best_u is u                  # kept by reference, not copied
    kept = u.copy()
    tracker.release(u)
    u[:] = 5.0                                             # the solver reuses its buffer
    assert tracker.best_u is not u
    np.testing.assert_array_equal(tracker.best_u, kept)
    assert tracker.solution(ocp.Status.CONVERGED, 0).objective == f


# ---------------------------------------------------------------------------- no allocation
class WatchedTracker(Tracker):
    """A Tracker that measures, for every iteration after the fifth, how far the memory traced
    by tracemalloc rose above its level at the iteration's start (its peak minus that level)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.rises, self.level = [], 0

    def record(self, f, g=None, u=None, grad_norm=None):
        super().record(f, g, u, grad_norm)
        k = len(self.history) - 1
        if k == 5:
            tracemalloc.start()
        elif k > 5:
            current, peak = tracemalloc.get_traced_memory()
            self.rises.append(peak - self.level)
            self.level = current
            tracemalloc.reset_peak()


def test_no_array_of_size_n_is_allocated_per_iteration():
    problem = helpers.cloth(n=10, n_steps=80)              # n = 24,000 controls: 192 KB a vector
    n = problem.n_controls
    tracker = WatchedTracker(problem, keep_last_u=False)
    u0 = np.zeros(n)
    f0, g0, _ = tracker.evaluate(u0)
    tracker.record(f0, g0, u0)
    try:
        status, message, iterations = minimise_lean(tracker, u0, f0, g0, history_length=10, gtol=0.0,
                                                    ftol=0.0, max_iter=25, max_evaluations=1000)
    finally:
        tracemalloc.stop()
    assert iterations == 25, message
    assert tracker.n_evaluations > 26                        # some line searches took several trials
    # the old loop allocated a fresh gradient per evaluation (one n-vector every iteration)
    assert len(tracker.rises) == 20 and max(tracker.rises) < 0.2 * n * 8, (n, tracker.rises)
