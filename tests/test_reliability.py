"""Reliability: solver faults and divergence end in a Solution with a clear status
and the best iterate found, never an exception that loses the controls; the same
problem gives bitwise-identical results across runs and processes.

One documented test per case of the reliability issue (files and the codegen
cache are covered in test_results.py and test_codegen.py).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
from helpers import log_spring as log_spring_problem
from helpers import slow_flock as slow_problem

import models
import ocp


@pytest.mark.parametrize("solver", [ocp.LBFGS(codegen=False, max_iter=300), ocp.Ipopt(codegen=False, max_iter=300)],
                         ids=["lbfgs", "ipopt"])
def test_nan_inside_the_line_search_keeps_the_best_finite_iterate(solver):
    # the target x = -5 lies past the singularity at x = -1: trial steps overshoot into NaN
    problem = log_spring_problem(target=-5.0)
    seen = []
    sol = ocp.solve(problem, dataclasses.replace(solver, callback=lambda it: seen.append(it.objective)))
    if isinstance(solver, ocp.LBFGS):
        assert sol.stats["n_nonfinite"] >= 1  # the case really happened
    assert sol.status in (ocp.Status.CONVERGED, ocp.Status.MAX_ITERATIONS)
    assert np.all(np.isfinite(sol.u)) and np.isfinite(sol.objective)
    assert sol.objective < 0.05 * problem.objective(None)
    assert sol.objective <= min(seen) + 1e-9


def test_divergent_rollout_names_the_first_bad_step_and_the_fix():
    model = models.FreeParticles(1, 1, drag=30.0)
    with pytest.warns(ocp.StabilityWarning, match=r"exceeds FreeParticles.max_stable_dt\(\)"):
        problem = ocp.KeyframeProblem(model, [[0.0]], [[1.0]], 800, 0.2, [ocp.StateKeyframe(800, x=[[1.0]])])
    # v_{n+1} = (1 − dt·drag) v_n = −5 v_n, x_{n+1} = x_n + dt v_{n+1}: x = 0, −1, 4, −21, … m passes
    # 10 L = 10 m at step 3 and overflows to inf only at step 440; the error names step 3, where it starts.
    with pytest.raises(ocp.DivergenceError, match=r"from step 3 .* smaller dt .* implicit") as info:
        problem.simulate()
    assert info.value.step == 3
    sol = ocp.solve(problem, ocp.LBFGS(codegen=False))
    assert sol.status is ocp.Status.NONFINITE
    assert sol.stats["first_nonfinite_step"] == 3
    assert "smaller dt" in sol.stats["message"]


def test_stable_dt_gives_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ocp.KeyframeProblem(models.Flock(4), np.zeros((4, 2)) + np.arange(4)[:, None], np.zeros((4, 2)), 5, 0.1,
                            [ocp.CenterOfMassKeyframe(5, [0.0, 0.0])])


@pytest.mark.parametrize("solver", [ocp.LBFGS(codegen=False, max_iter=3), ocp.Ipopt(codegen=False, max_iter=3)],
                         ids=["lbfgs", "ipopt"])
def test_iteration_limit_returns_the_best_iterate(solver):
    problem = log_spring_problem(target=-0.5)
    sol = ocp.solve(problem, solver)
    assert sol.status is ocp.Status.MAX_ITERATIONS
    assert sol.iterations == 3
    assert np.isfinite(sol.objective) and sol.objective < problem.objective(None)


@pytest.mark.parametrize("solver", [ocp.LBFGS(codegen=False, time_limit=1.0, max_iter=100000, gtol=0, ftol=0),
                                    ocp.Ipopt(codegen=False, time_limit=1.0, max_iter=100000, tol=1e-30)],
                         ids=["lbfgs", "ipopt"])
def test_time_limit_stops_with_the_best_iterate(solver):
    # no bound on the wall time (a loaded machine stretches it): the properties are that the
    # solver's own limit stopped it, that it did not iterate on past the limit, and that the
    # best iterate came back
    problem = slow_problem()
    seen = []
    sol = ocp.solve(problem, dataclasses.replace(solver, callback=seen.append))
    assert sol.status is ocp.Status.TIME_LIMIT
    if isinstance(solver, ocp.LBFGS):
        # the tracker checks its clock after each iterate: only the last one may be past the limit
        assert sum(it.time > solver.time_limit for it in seen) <= 1
    elif sol.iterations > 0:
        # IPOPT's own max_wall_time stopped it (once per iteration), not the tracker's backstop
        assert sol.stats["return_status"] == "Maximum_WallTime_Exceeded", sol.stats["message"]
    assert sol.objective == pytest.approx(min(it.objective for it in seen), rel=1e-12)
    assert sol.objective <= problem.objective(None)
    if isinstance(solver, ocp.LBFGS) and sol.iterations > 0:
        assert sol.objective < seen[0].objective  # a descent method: every iteration lowers φ


def test_ipopt_failure_is_a_status_not_an_exception():
    # an option value IPOPT rejects makes it fail at start-up
    problem = log_spring_problem(target=-0.5)
    # (nlp_lower_bound_inf above nlp_upper_bound_inf)
    sol = ocp.solve(problem, ocp.Ipopt(codegen=False, options={"nlp_lower_bound_inf": 1e30}))
    assert sol.status is ocp.Status.FAILED
    assert np.all(np.isfinite(sol.u))
    assert sol.stats["return_status"]


def test_same_problem_gives_bitwise_identical_controls_in_one_process():
    a = ocp.solve(slow_problem(), ocp.LBFGS(codegen=False, max_iter=15))
    b = ocp.solve(slow_problem(), ocp.LBFGS(codegen=False, max_iter=15))
    assert a.u.tobytes() == b.u.tobytes()
    assert a.x.tobytes() == b.x.tobytes()


SCRIPT = textwrap.dedent("""
    import hashlib, models, ocp
    import numpy as np
    flock = models.Flock(30, seed=4, wander="space")
    x0, v0 = flock.initial_state()
    square = np.array([[3.0, 3.0], [6.0, 3.0], [6.0, 6.0], [3.0, 6.0]])
    problem = ocp.KeyframeProblem(flock, x0, v0, 80, 0.1, [ocp.CenterOfMassKeyframe(40, [2.0, 4.0]),
                                                           ocp.ShapeKeyframe(80, square, fill=0.5)])
    sol = ocp.solve(problem, ocp.LBFGS(codegen={codegen}, max_iter=15))
    print(hashlib.sha256(sol.u.tobytes() + sol.x.tobytes()).hexdigest())
""")


@pytest.mark.parametrize("codegen", [False, True], ids=["vm", "compiled"])
def test_same_problem_gives_bitwise_identical_results_across_processes(codegen, tmp_path, monkeypatch):
    monkeypatch.setenv("OCP_CACHE_DIR", str(tmp_path / "cache"))
    digests = {subprocess.run([sys.executable, "-c", SCRIPT.format(codegen=codegen)], check=True,
                              capture_output=True, text=True).stdout.strip() for _ in range(2)}
    assert len(digests) == 1
    inproc = ocp.solve(slow_problem(), ocp.LBFGS(codegen=False, max_iter=15))
    import hashlib

    if not codegen:
        assert digests == {hashlib.sha256(inproc.u.tobytes() + inproc.x.tobytes()).hexdigest()}


def test_two_processes_solving_the_same_scenario_at_once_both_succeed(tmp_path):
    # same scenario, same output folder, same (empty) codegen cache: atomic writes and
    # atomic cache entries let both finish, and the result left behind is whole
    scenario = str(__import__("pathlib").Path(__file__).parents[1] / "examples" / "scenarios" / "flock_path.toml")
    env = dict(__import__("os").environ, OCP_SMOKE="1", OCP_CACHE_DIR=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-m", "ocp", "run", scenario, "--quiet", "--no-pictures",
                               "--out", str(tmp_path / "out")], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    result = ocp.load_result(tmp_path / "out" / "result.npz")
    assert np.all(np.isfinite(result.u)) and result.u.shape == (40, 16, 2)


@pytest.mark.parametrize("solver", [ocp.LBFGS(codegen=False, max_iter=100000, gtol=0, ftol=0),
                                    ocp.Ipopt(codegen=False, max_iter=100000, tol=1e-30)],
                         ids=["lbfgs", "ipopt"])
def test_ctrl_c_returns_the_best_iterate_with_status_interrupted(solver):
    import os
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        raise AssertionError("this test needs the main thread to receive SIGINT")
    problem = slow_problem()
    half = 0.5 * problem.objective(None)
    sent = []

    def ctrl_c_once_halved(it):
        # Ctrl-C at a known point, from inside the solve: the iterate that first halves φ,
        # not after a delay that races the work (a loaded machine may not get there in time)
        if not sent and it.objective < half:
            sent.append(it.iteration)
            os.kill(os.getpid(), signal.SIGINT)

    # φ halves within a few iterations (3 for L-BFGS, 1 for IPOPT); max_iter only ends a failure
    sol = ocp.solve(problem, dataclasses.replace(solver, callback=ctrl_c_once_halved, max_iter=200))
    assert sent, "φ never halved"
    assert sol.status is ocp.Status.INTERRUPTED
    assert sol.iterations <= sent[0] + 1  # it stopped at the interrupt, not at some later point
    assert np.all(np.isfinite(sol.u)) and sol.objective < half


def test_ipopt_restoration_failure_keeps_the_warm_start():
    # forcing IPOPT into its restoration phase with no iterations allowed there makes
    # the restoration fail at once; the solution holds the best point seen, the warm start
    problem = log_spring_problem(target=-0.5)
    u0 = np.full(problem.n_controls, 0.3)
    sol = ocp.solve(problem, ocp.Ipopt(codegen=False, transcription="multiple_shooting",
                                       options={"start_with_resto": "yes", "max_resto_iter": 0}), u0=u0)
    assert sol.status is ocp.Status.FAILED
    assert sol.stats["return_status"] in ("Error_In_Step_Computation", "Restoration_Failed")
    assert sol.objective <= problem.objective(u0)
    assert np.all(np.isfinite(sol.u))
