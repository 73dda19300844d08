"""One motion interface: a Trajectory, a Solution and a Result are each an ocp.Motion (x, v, dt,
n_steps, times), so pictures and exports take any of them and never need dt again."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import free_particles

import ocp


@pytest.fixture(scope="module")
def motions():
    problem = free_particles(n_steps=8)
    solution = ocp.solve(problem, ocp.LBFGS(max_iter=5, codegen=False))
    result = ocp.Result.from_solution(solution)                 # no dt=: the Solution has its own
    return problem, {"trajectory": problem.simulate(solution.u), "solution": solution, "result": result}


def test_a_trajectory_a_solution_and_a_result_are_the_same_motion(motions):
    problem, values = motions
    for value in values.values():
        assert isinstance(value, ocp.Motion)
        assert value.dt == problem.dt and value.n_steps == problem.n_steps
        assert value.x.shape == value.v.shape == (problem.n_steps + 1, 3, 2)
        np.testing.assert_allclose(value.times, np.arange(problem.n_steps + 1) * problem.dt)
        traj = value.trajectory()
        assert isinstance(traj, ocp.Trajectory)
        np.testing.assert_allclose(traj.x, values["trajectory"].x, rtol=1e-12, atol=1e-12)
    assert values["trajectory"].trajectory() is values["trajectory"]


def test_result_from_solution_checks_a_given_dt_and_a_solution_without_dt_names_the_fix(motions):
    problem, values = motions
    solution = values["solution"]
    assert ocp.Result.from_solution(solution, dt=problem.dt).dt == problem.dt     # the old call still works
    with pytest.raises(ValueError, match="differs from the Solution's own dt"):
        ocp.Result.from_solution(solution, dt=2 * problem.dt)
    by_hand = dataclasses.replace(solution, dt=None)
    with pytest.raises(ValueError, match=r"no dt .*dataclasses.replace\(solution, dt=problem.dt\)"):
        by_hand.trajectory()
    with pytest.raises(ValueError, match="give dt=problem.dt"):
        ocp.Result.from_solution(by_hand)


def test_the_pictures_take_any_motion_without_dt(motions, tmp_path):
    problem, values = motions
    fig = ocp.plotting.plot_keyframe_errors(problem, values)
    assert len(fig.axes[0].get_lines()) >= 3 * len(problem.keyframes)
    for name, value in values.items():
        ocp.plotting.plot_storyboard(problem, value, tmp_path / f"{name}.png")
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    ocp.plotting.plot_effort(problem, values["solution"])
    ocp.plotting.plot_convergence({"lbfgs": values["solution"], "saved": values["result"]})
    with pytest.raises(ValueError, match="needs controls"):
        ocp.plotting.plot_effort(problem, values["trajectory"])


def test_the_exports_take_any_motion(motions, tmp_path):
    _, values = motions
    written = {name: np.load(ocp.export_result(value, "npz", tmp_path / name, name="m")[0])
               for name, value in values.items()}
    for name in ("trajectory", "solution"):
        for key in ("x", "v", "times", "dt"):
            np.testing.assert_allclose(written[name][key], written["result"][key], rtol=1e-12, atol=1e-12)
    assert len(ocp.export_result(values["solution"], "obj", tmp_path / "obj")) == values["solution"].n_steps + 1
