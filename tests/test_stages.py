"""Staged solves in scenario files: [[stages]] build the right problems, warm-start each other, and
`keyframe run` gives what the Python API gives."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest
from helpers import keyframe_table, scenario_text

import ocp
from ocp import scenario as sc

FLOCK = scenario_text(
    keyframe_table("center_of_mass", 6, target=[1.0, 0.5]),
    keyframe_table("state", 12, particles=[0, 1], offset=[2.0, 0.0]),
    name="staged", n_steps=12, settings="alpha = 1e-3", model='type = "flock"\nn_agents = 5', initial_state=None,
    tables=('[[stages]]\nname = "first"\nkeyframes = [1]\nweights = [3.0]\nalpha = 1e-2\nsmoothness = 0.5\n'
            "max_iter = 5\nsmoke = { max_iter = 2 }",
            "[[stages]]\nkeyframes = [2, 1]\nmax_iter = 4",
            '[solver]\nname = "lbfgs"\nmax_iter = 6\ncodegen = false'), spaced=True)

CLOTH = scenario_text(
    keyframe_table("state", 10, particles="{ rows = [-1] }          # the free bottom row at any resolution",
             offset=[0.0, 0.2, 0.1]),
    name="staged_cloth", n_steps=10, dt=0.01, settings="alpha = 1e-4",
    model='type = "cloth"\nrows = 5\ncols = 5\nintegrator = "implicit_euler"', initial_state=None,
    tables=('[[stages]]\nname = "coarse"\nrows = 3\ncols = 3\nn_steps = 5\nmax_iter = 5',
            '[solver]\nname = "lbfgs"\nmax_iter = 5\ncodegen = false'), spaced=True)


def _error(text, match):
    with pytest.raises(ValueError) as info:
        sc.scenario_from_text(text, source="bad.toml", smoke=False)
    assert re.search(match, str(info.value)), str(info.value)
    return str(info.value)


def test_stages_choose_keyframes_weights_alpha_and_budgets():
    s = sc.scenario_from_text(FLOCK, smoke=False)
    first, second = s.stages
    assert (first.name, first.keyframes, first.max_iter) == ("first", (1,), 5)
    assert second.name == "stage 2" and second.keyframes == (2, 1) and second.max_iter == 4
    assert first.problem.alpha == 1e-2 and second.problem.alpha == s.problem.alpha
    assert first.problem.smoothness == 0.5 and second.problem.smoothness == s.problem.smoothness == 0.0
    # β is a parameter: the stage's p carries it, so φ differs by exactly ½ β Σ‖C_{n+1}u − C_n u‖²
    u = np.random.default_rng(0).normal(size=first.problem.n_controls)
    rough = first.problem.replace(smoothness=0.0)
    forces = np.asarray(first.problem.controls.apply(u, first.problem.n_steps, first.problem.model.n_particles, 2))
    assert first.problem.objective(u) - rough.objective(u) == pytest.approx(
        0.25 * np.sum(np.diff(forces, axis=0) ** 2), rel=1e-9)
    assert [kf.weight for kf in first.problem.keyframes] == [3.0]
    assert first.problem.keyframes[0].step == s.problem.keyframes[0].step
    assert [type(kf) for kf in second.problem.keyframes] == [type(s.problem.keyframes[1]), type(s.problem.keyframes[0])]
    assert first.problem.model is s.problem.model                      # same resolution: the same model
    assert sc.scenario_from_text(FLOCK, smoke=True).stages[0].max_iter == 2   # its smoke table


def test_solve_stages_is_the_sequence_of_warm_started_solves():
    s = sc.scenario_from_text(FLOCK, smoke=False)
    stages, u0 = sc.solve_stages(s)
    a = ocp.solve(s.stages[0].problem, s.solver(max_iter=5))
    b = ocp.solve(s.stages[1].problem, s.solver(max_iter=4), u0=a.u)
    np.testing.assert_array_equal(stages[0].u, a.u)
    np.testing.assert_array_equal(stages[1].u, b.u)
    np.testing.assert_array_equal(u0, b.u)
    assert [st.iterations for st in stages] == [a.iterations, b.iterations]
    # the warm start helps the full problem: it starts far below the cold start
    assert s.problem.objective(u0) < 0.5 * s.problem.objective(None)


def test_a_coarse_stage_is_transferred_to_the_full_resolution():
    s = sc.scenario_from_text(CLOTH, smoke=False)
    (coarse,) = s.stages
    assert coarse.problem.model.grid_shape == (3, 3) and coarse.problem.n_steps == 5
    assert coarse.problem.keyframes[0].step == 5                        # keyframe steps follow n_steps
    assert s.problem.model.grid_shape == (5, 5)
    stages, u0 = sc.solve_stages(s)
    assert u0.shape == s.problem.u_shape
    np.testing.assert_array_equal(u0, ocp.transfer_controls(coarse.problem, stages[0].u, s.problem))
    assert s.problem.objective(u0) < s.problem.objective(None)


@pytest.mark.parametrize("stage, match", [
    ("keyframes = [0]", r"\[\[stages\]\] #1: keyframes must list distinct keyframe numbers 1..2"),
    ("keyframes = [1, 1]", r"distinct keyframe numbers"),
    ("keyframes = [1]\nweights = [1.0, 2.0]", r"one number >= 0 per chosen keyframe \(1\)"),
    ("max_iter = -1", r"max_iter must be >= 0"),
    ("alpha = -1.0", r"alpha must be >= 0"),
    ("smoothness = -0.5", r"\[\[stages\]\] #1: smoothness must be >= 0"),
    ("smoothness = \"high\"", r"smoothness"),
    ("max_iters = 3", r"max_iters.*did you mean 'max_iter'"),
    ("rows = 3", r"stage's problem could not be built|rows"),
])
def test_stage_mistakes_name_the_line_and_the_fix(stage, match):
    text = FLOCK.split("[[stages]]")[0] + "[[stages]]\n" + stage + "\n\n[solver]\nname = \"lbfgs\"\n"
    msg = _error(text, match)
    assert "bad.toml" in msg


def test_keyframe_run_solves_the_stages_then_the_problem(tmp_path):
    path = tmp_path / "staged.toml"
    path.write_text(FLOCK)
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "ocp", "run", str(path), "--out", str(out), "--no-pictures"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "stage 1/2 (first)" in run.stderr and "stage 2/2 (stage 2)" in run.stderr
    assert (out / "stage-1.npz").exists() and (out / "stage-2.npz").exists()
    result = ocp.load_result(out / "result.npz")
    s = sc.scenario_from_text(FLOCK, smoke=False)
    _, u0 = sc.solve_stages(s)
    expected = ocp.solve(s.problem, s.solver(), u0=u0)
    np.testing.assert_array_equal(result.u, expected.u)                  # the command line = the Python API
    assert result.objective == expected.objective


@pytest.mark.parametrize("key, value", [("cg_tolerance", "-1.0"), ("compression", '"bad"'),
                                        ("preconditioner", '"bad"')])
def test_a_bad_stage_model_key_names_the_stage_line(key, value):
    """A key set in [stages.model] is reported at its own line, not at the top-level [model]'s."""
    stage = f'n_steps = 5\nmax_iter = 5\n\n[stages.model]\n{key} = {value}\n'
    text = CLOTH.replace('n_steps = 5\nmax_iter = 5\n', stage)
    if key == "cg_tolerance":       # also in the top-level table: the two lines differ
        text = text.replace('integrator = "implicit_euler"\n', 'integrator = "implicit_euler"\ncg_tolerance = 1e-10\n')
    line = 1 + text.splitlines().index(f"{key} = {value}")
    msg = _error(text, key)
    assert f"bad.toml, line {line}:" in msg, msg
