"""The lean L-BFGS method (``LBFGS(method="lean")``, alias "two-loop"): ``ocp/solvers/lbfgs.py``,
its memory (``ocp/solvers/lbfgs_memory.py``) and line search (``ocp/solvers/line_search.py``).

It must reach the same optima as scipy's L-BFGS-B on unbounded problems, back
off from NaN trials, honour every limit through the shared Tracker, and never
run on a problem with bounds.
"""

from __future__ import annotations

import dataclasses
import io
import math
import warnings

import helpers
import numpy as np
import pytest
from helpers import log_spring as log_spring_problem
from helpers import slow_flock as slow_problem
from helpers import square_flock as small_flock

import ocp
from ocp.solvers import StopSolve, lbfgs_memory, line_search
from ocp.solvers.lbfgs import minimise_lean
from ocp.solvers.progress import Column, ProgressPrinter

TWO_LOOP = ocp.LBFGS(method="two-loop", codegen=False)


@pytest.fixture(scope="module")
def lq():
    """(problem, u*, φ*): the LQ problem with its closed-form optimum."""
    return helpers.lq()


# ---------------------------------------------------------------------------- optima
@pytest.mark.parametrize("method", ["two-loop", "auto"])
def test_two_loop_reaches_the_closed_form_optimum(lq, method):
    problem, u_star, phi_star = lq
    sol = ocp.solve(problem, ocp.LBFGS(gtol=1e-12, ftol=1e-15, codegen=False, method=method))
    assert sol.stats["method"] == "two-loop"            # "auto" without bounds picks it
    assert sol.status is ocp.Status.CONVERGED, sol.stats["message"]
    assert sol.objective == pytest.approx(phi_star, rel=1e-10)
    np.testing.assert_allclose(sol.u, u_star, atol=1e-7 * np.max(np.abs(u_star)))
    assert np.max(np.abs(problem.gradient(sol.u))) <= 1e-8             # round-off of this φ: ~2e-9
    assert sol.history[0] == pytest.approx(problem.objective(np.zeros(problem.n_controls)))
    assert len(sol.history) == sol.iterations + 1
    assert np.all(np.diff(sol.history) < 0)             # every accepted step decreases φ
    assert sol.stats["time_evaluation"] + sol.stats["time_optimizer"] == pytest.approx(sol.wall_time, rel=1e-6)


def test_a_warm_start_next_to_the_optimum_needs_few_evaluations(lq):
    # ‖∇φ‖ is tiny there, so the first (unit-length) trial along −g is ~10⁵ times too
    # long: the zoom must come back in a few steps, not bisect its 20 evaluations away
    problem, u_star, phi_star = lq
    u0 = u_star + 1e-6 * np.random.default_rng(0).normal(size=u_star.shape)
    sol = ocp.solve(problem, ocp.LBFGS(codegen=False, method="two-loop", max_iter=1), u0=u0)
    assert sol.iterations == 1 and sol.n_evaluations <= 6     # L-BFGS-B: 4; bisection-prone zoom: 8+
    assert sol.objective - phi_star < 0.5 * (problem.objective(u0) - phi_star)


@pytest.mark.parametrize("dim", [2, 3])
def test_two_loop_and_scipy_agree_on_a_small_flock(dim):
    problem = small_flock(dim)
    a = ocp.solve(problem, ocp.LBFGS(gtol=1e-10, ftol=1e-15, codegen=False, method="two-loop"))
    b = ocp.solve(problem, ocp.LBFGS(gtol=1e-10, ftol=1e-15, codegen=False, method="scipy"))
    assert (a.stats["method"], b.stats["method"]) == ("two-loop", "scipy")
    assert a.status is ocp.Status.CONVERGED, a.stats["message"]
    assert a.objective == pytest.approx(b.objective, rel=1e-6)
    np.testing.assert_allclose(a.u, b.u, atol=1e-4 * np.max(np.abs(b.u)))
    assert a.iterations <= 2 * b.iterations + 10         # not markedly slower to converge


def test_two_loop_is_deterministic():
    a = ocp.solve(slow_problem(), dataclasses.replace(TWO_LOOP, max_iter=10))
    b = ocp.solve(slow_problem(), dataclasses.replace(TWO_LOOP, max_iter=10))
    assert a.u.tobytes() == b.u.tobytes() and a.n_evaluations == b.n_evaluations


# ---------------------------------------------------------------------------- the L-BFGS matrix
def lbfgs_matrix(pairs, gamma, n):
    """H from γI by the BFGS inverse update over the pairs, oldest first (N&W eq. 7.19)."""
    H = gamma * np.eye(n)
    for s, y in pairs:
        rho = 1.0 / (s @ y)
        V = np.eye(n) - rho * np.outer(y, s)
        H = V.T @ H @ V + rho * np.outer(s, s)
    return H


def test_compact_product_is_the_two_loop_recursion_and_the_lbfgs_matrix():
    rng = np.random.default_rng(3)
    n, m = 30, 4
    A = rng.normal(size=(n, n))
    B = A @ A.T + np.eye(n)                              # a convex quadratic's Hessian
    mem = lbfgs_memory.Memory(m, n)
    kept = []
    x, g = rng.normal(size=n), None
    g = B @ x
    d, d_ref = np.empty(n), np.empty(n)
    for k in range(11):                                  # wraps the ring buffer twice
        mem.direction(g, d)
        mem.two_loop(g, d_ref)
        np.testing.assert_allclose(d, d_ref, rtol=0, atol=1e-12 * np.max(np.abs(d_ref)))
        if kept:
            H = lbfgs_matrix(kept[-m:], mem.gamma, n)
            np.testing.assert_allclose(d, -H @ g, rtol=0, atol=1e-10 * np.max(np.abs(d)))
        alpha = 0.5 + rng.random()
        x_new = x + alpha * d
        if k == 5:                                       # a pair with sᵀy < 0 is skipped, keeps the rest
            g_new = g - 0.1 * (B @ (x_new - x))
            assert not mem.push(alpha, d, g_new, g)
        else:
            g_new = B @ x_new
            assert mem.push(alpha, d, g_new, g)
            kept.append((alpha * d, g_new - g))
        x, g = x_new, g_new
    assert mem.count == m


# ---------------------------------------------------------------------------- NaN trials
def test_nan_trials_make_the_line_search_back_off():
    # the target x = -5 lies past the singularity of LogSpring at x = -1: long steps give NaN
    problem = log_spring_problem(target=-5.0)
    seen = []
    sol = ocp.solve(problem, dataclasses.replace(TWO_LOOP, max_iter=300,
                                                 callback=lambda it: seen.append(it.objective)))
    assert sol.stats["method"] == "two-loop"
    assert sol.stats["n_nonfinite"] >= 1                 # the case really happened
    assert sol.status in (ocp.Status.CONVERGED, ocp.Status.MAX_ITERATIONS), sol.stats["message"]
    assert np.all(np.isfinite(sol.u)) and np.isfinite(sol.objective)
    assert np.all(np.isfinite(seen))                     # no iterate was ever non-finite
    assert sol.objective < 0.05 * problem.objective(None)
    assert sol.objective <= min(seen) + 1e-9


class FakeTracker:
    """The part of ocp.solvers.tracking.Tracker the lean path uses, around a plain function."""

    def __init__(self, fun):
        self.fun, self.n_evaluations, self.history, self.points = fun, 0, [], []

    def evaluate(self, u, out=None, check=None, borrowed=False):
        self.n_evaluations += 1
        f, g = self.fun(np.array(u))
        if out is not None:
            out[:] = g
            g = out
        finite = bool(np.isfinite(f)) and (bool(np.all(np.isfinite(g))) if check is None else check(g))
        return f, g, finite

    def release(self, u):
        pass                                             # keeps no reference to an evaluated u

    def record(self, f, g=None, u=None, grad_norm=None):
        self.history.append(f)
        self.points.append(np.array(u))


def rosenbrock(u):
    x, y = u
    f = (1 - x) ** 2 + 100 * (y - x * x) ** 2
    return f, np.array([-2 * (1 - x) - 400 * x * (y - x * x), 200 * (y - x * x)])


def run(fun, u0, **kw):
    tracker = FakeTracker(fun)
    f0, g0, _ = tracker.evaluate(u0)
    tracker.record(f0, g0, u0)
    options = dict(history_length=5, gtol=1e-10, ftol=0.0, max_iter=500, max_evaluations=5000) | kw
    status, message, iterations = minimise_lean(tracker, np.array(u0, float), f0, g0, **options)
    return tracker, status, message, iterations


def test_rosenbrock_converges_and_every_step_decreases():
    tracker, status, message, iterations = run(rosenbrock, [-1.2, 1.0])
    assert status is ocp.Status.CONVERGED, message
    np.testing.assert_allclose(tracker.points[-1], [1.0, 1.0], atol=1e-8)
    assert len(tracker.history) == iterations + 1
    assert np.all(np.diff(tracker.history) < 0)
    assert iterations < 100 and tracker.n_evaluations < 1.5 * iterations + 20


def test_a_wall_of_nan_is_never_accepted():
    # φ = ½‖u − 3‖² is NaN beyond u_0 > 1: the optimum lies behind the wall, so the
    # iterates must creep up to it from the finite side
    def walled(u):
        if u[0] > 1.0:
            return math.nan, np.full_like(u, math.nan)
        return 0.5 * float(np.sum((u - 3.0) ** 2)), u - 3.0

    tracker, status, message, iterations = run(walled, [0.0, 0.0], max_iter=40)
    points = np.array(tracker.points)
    assert np.all(points[:, 0] <= 1.0) and np.all(np.isfinite(tracker.history))
    assert points[-1, 0] > 0.99                          # pressed against the wall
    # −∇φ points into the wall ever after: the solve ends when every trial along it is NaN
    assert status is ocp.Status.NONFINITE and "non-finite" in message


def test_all_nan_directions_end_with_nonfinite_status():
    def nowhere(u):
        if np.any(u != 0.0):
            return math.nan, np.full_like(u, math.nan)
        return 1.0, np.ones_like(u)

    tracker, status, message, iterations = run(nowhere, [0.0, 0.0])
    assert status is ocp.Status.NONFINITE and iterations == 0
    assert tracker.history == [1.0]


def test_steps_satisfy_the_strong_wolfe_conditions_on_a_quadratic():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(30, 30))
    H = A @ A.T + np.eye(30)
    b = rng.normal(size=30)
    evaluated = []

    def quad(u):
        evaluated.append(u.copy())
        return 0.5 * u @ H @ u - b @ u, H @ u - b

    tracker, status, message, iterations = run(quad, np.zeros(30), gtol=1e-9)
    assert status is ocp.Status.CONVERGED
    # φ's round-off (~1e-16 |φ|) limits x to ~1e-8 here: either test may stop the solve
    np.testing.assert_allclose(tracker.points[-1], np.linalg.solve(H, b), atol=1e-6)
    for x, x_new in zip(tracker.points[:-1], tracker.points[1:], strict=True):
        d = x_new - x
        f0, g0 = quad(x)[0], H @ x - b
        f1, g1 = quad(x_new)[0], H @ x_new - b
        # with α folded into d: φ(1) <= φ(0) + c₁ φ'(0) and |φ'(1)| <= c₂ |φ'(0)|
        assert f1 <= f0 + line_search.C1 * (g0 @ d) + 1e-12 * abs(f0)
        assert abs(g1 @ d) <= line_search.C2 * abs(g0 @ d) + 1e-12


# ---------------------------------------------------------------------------- limits
def test_iteration_limit():
    problem = log_spring_problem(target=-0.5)
    sol = ocp.solve(problem, dataclasses.replace(TWO_LOOP, max_iter=3))
    assert sol.status is ocp.Status.MAX_ITERATIONS and sol.iterations == 3
    assert len(sol.history) == 4
    assert np.isfinite(sol.objective) and sol.objective < problem.objective(None)


def test_zero_iterations_returns_the_start():
    problem = log_spring_problem(target=-0.5)
    sol = ocp.solve(problem, dataclasses.replace(TWO_LOOP, max_iter=0))
    assert sol.status is ocp.Status.MAX_ITERATIONS and sol.iterations == 0 and sol.n_evaluations == 1


def test_evaluation_limit():
    sol = ocp.solve(slow_problem(), dataclasses.replace(TWO_LOOP, max_evaluations=7, gtol=0, ftol=0))
    assert sol.status is ocp.Status.MAX_ITERATIONS
    assert sol.n_evaluations <= 7 + 1                    # the budget, plus none beyond it
    assert sol.objective < slow_problem().objective(None)


def test_time_limit_stops_with_the_best_iterate():
    # no bound on the wall time (a loaded machine stretches it): the solver stops at its own clock's
    # limit, does not iterate on past it, and returns the best iterate
    problem = slow_problem()
    seen = []
    sol = ocp.solve(problem, dataclasses.replace(TWO_LOOP, time_limit=1.0, max_iter=100000, gtol=0, ftol=0,
                                                 callback=seen.append))
    assert sol.status is ocp.Status.TIME_LIMIT
    assert sum(it.time > 1.0 for it in seen) <= 1     # the clock is checked after each iterate
    assert sol.objective == pytest.approx(min(it.objective for it in seen), rel=1e-12)
    assert sol.objective <= problem.objective(None) and (sol.iterations == 0 or sol.objective < seen[0].objective)
    assert sol.stats["method"] == "two-loop" and "n_restarts" in sol.stats


def test_callback_sees_every_iteration_and_can_stop_the_solve():
    problem = slow_problem()
    seen = []

    def callback(it):
        seen.append((it.iteration, it.objective, it.grad_norm))
        if it.iteration == 5:
            raise StopSolve(ocp.Status.INTERRUPTED)

    sol = ocp.solve(problem, dataclasses.replace(TWO_LOOP, callback=callback))
    assert [s[0] for s in seen] == list(range(6))
    assert sol.status is ocp.Status.INTERRUPTED and sol.iterations == 5
    assert np.all(np.isfinite([s[2] for s in seen]))    # the gradient is passed to every record
    assert sol.objective == pytest.approx(min(s[1] for s in seen))


def test_keyboard_interrupt_returns_the_best_iterate():
    def callback(it):
        if it.iteration == 3:
            raise KeyboardInterrupt

    problem = slow_problem()
    sol = ocp.solve(problem, dataclasses.replace(TWO_LOOP, callback=callback))
    assert sol.status is ocp.Status.INTERRUPTED and sol.iterations == 3
    assert sol.objective < problem.objective(None)


# ---------------------------------------------------------------------------- choosing the method
def test_auto_picks_scipy_when_the_problem_has_bounds(lq):
    problem, u_star, _ = lq
    cap = 0.5 * np.max(np.abs(u_star))
    bounded = problem.replace(u_bounds=(-cap, cap))
    sol = ocp.solve(bounded, ocp.LBFGS(codegen=False))
    assert sol.stats["method"] == "scipy"
    assert np.max(np.abs(sol.u)) <= cap * (1 + 1e-8)
    assert ocp.solve(problem, ocp.LBFGS(codegen=False)).stats["method"] == "two-loop"
    assert ocp.solve(problem, ocp.LBFGS(codegen=False, method="scipy")).stats["method"] == "scipy"


def test_two_loop_refuses_bounds_and_names_the_fix(lq):
    problem, u_star, _ = lq
    bounded = problem.replace(u_bounds=(-1.0, 1.0))
    with pytest.raises(ValueError, match=r"without bounds.*method='auto'.*method='scipy'"):
        ocp.solve(bounded, ocp.LBFGS(codegen=False, method="two-loop"))


@pytest.mark.parametrize("bad, hint", [("two_loop", "did you mean 'two-loop'"), ("scipi", "did you mean 'scipy'"),
                                       ("newton", "valid names: auto, scipy, two-loop")])
def test_unknown_method_suggests_the_nearest(bad, hint):
    with pytest.raises(ValueError, match=f"unknown LBFGS.method {bad!r}.*{hint}"):
        ocp.LBFGS(method=bad)


def test_method_must_be_a_string():
    with pytest.raises(TypeError, match="LBFGS.method must be a string"):
        ocp.LBFGS(method=None)


def test_lean_is_the_two_loop_method_under_its_own_name(lq):
    problem, _, _ = lq
    a = ocp.solve(problem, ocp.LBFGS(codegen=False, method="lean", max_iter=5))
    b = ocp.solve(problem, ocp.LBFGS(codegen=False, method="two-loop", max_iter=5))
    assert a.stats["method"] == b.stats["method"] == "two-loop"       # the label results have always had
    assert a.u.tobytes() == b.u.tobytes() and a.n_evaluations == b.n_evaluations
    assert ocp.LBFGS(method="lean").method_for(problem) == "lean"
    with pytest.raises(ValueError, match=r"method='lean'.*without bounds"):
        ocp.solve(problem.replace(u_bounds=(-1.0, 1.0)), ocp.LBFGS(codegen=False, method="lean"))


# ---------------------------------------------------------------------------- renamed settings
@pytest.mark.parametrize("cls", [ocp.LBFGS, ocp.Ipopt])
def test_history_is_the_deprecated_name_of_history_length(cls):
    with pytest.warns(DeprecationWarning, match="history_length"):
        solver = cls(history=3)
    assert solver.history_length == 3 and solver == cls(history_length=3)
    with pytest.warns(DeprecationWarning):
        assert solver.history == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert dataclasses.replace(solver, max_iter=2).history_length == 3
    with pytest.raises(TypeError, match="history_length"):
        cls(history=3, history_length=4)


def test_scenario_options_still_accept_history():
    assert {"history", "history_length"} <= ocp.solvers.SOLVERS["lbfgs"].options
    assert {"history", "history_length"} <= ocp.solvers.SOLVERS["ipopt-ms"].options


# ---------------------------------------------------------------------------- workspace and progress
def test_workspace_finds_numpys_huge_page_switch_and_restores_it():
    # private numpy API: if a numpy release moves it, the buffers silently get huge pages again
    switch = lbfgs_memory._SET_MADVISE_HUGEPAGE
    assert switch is not None, "numpy's _set_madvise_hugepage moved: update ocp/solvers/lbfgs_memory.py"
    before = switch(True)
    switch(before)
    a = lbfgs_memory.workspace(3, 5)
    assert a.shape == (3, 5) and a.dtype == np.float64
    assert switch(before) == before                      # the setting is restored


def test_verbose_prints_a_header_and_one_line_per_iteration(lq, capsys):
    problem, _, _ = lq
    sol = ocp.solve(problem, dataclasses.replace(TWO_LOOP, verbose=True, max_iter=3))
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["lbfgs", "iter", "objective", "|grad|inf", "time", "[s]", "s/eval"]
    assert len(lines) == sol.iterations + 2
    assert [int(line.split()[0]) for line in lines[1:]] == list(range(sol.iterations + 1))
    assert float(lines[-1].split()[1]) == pytest.approx(sol.history[-1], rel=1e-6)


def test_progress_printer_takes_a_stream_and_extra_columns():
    stream = io.StringIO()
    printer = ProgressPrinter("x", stream, extra_columns=[Column("evals", 6, lambda it: f"{it.n_evaluations}")])
    for k in range(2):
        printer(ocp.Iterate(k, 1.0 / (k + 1), 0.5, 0.1 * k, 1e-3, None, time_evaluation=0.05 * k, n_evaluations=k))
    header, first, second = stream.getvalue().splitlines()
    assert header.endswith(" evals") and len(header) == len(first) == len(second)
    assert second.split()[-1] == "1"


def test_iterates_carry_the_evaluation_time(lq):
    problem, _, _ = lq
    seen = []
    sol = ocp.solve(problem, dataclasses.replace(TWO_LOOP, max_iter=4, callback=seen.append))
    assert [it.n_evaluations for it in seen] == sorted(it.n_evaluations for it in seen)
    assert seen[-1].n_evaluations == sol.n_evaluations
    assert all(0.0 <= it.time_evaluation <= it.time and it.time_optimizer >= 0.0 for it in seen)
