"""Scenario files: the shipped experiments load, sizes and smoke overrides apply, and every
mistake gives one ValueError naming the file, the line and the key (with a suggestion)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import keyframe_table, scenario_text

import ocp
from ocp import scenario as sc

SCENARIOS = Path(__file__).resolve().parents[1] / "examples" / "scenarios"
SHIPPED = ["flock_path", "flock_shapes", "cloth_ring", "cloth_free_edge"]


def _shipped(name):
    return SCENARIOS / f"{name}.toml"


FLOCK = scenario_text(
    keyframe_table("center_of_mass", 5, target=[1.0, 0.0]),
    keyframe_table("shape", 10, weight=2.0, rectangles=[[1.0, 0.0, 1.0, 1.0]]),
    n_steps=10, settings="alpha = 1e-3", spaced=True,
    tables=('[solver]\nname = "lbfgs"\nmax_iter = 7', "[solver.lbfgs]\ngtol = 1e-6", "[solver.ipopt]\ntol = 1e-5",
            "[output]\nfps = 12\nsteps_per_frame = 2", "[smoke]\nn_agents = 3\nn_steps = 4\nmax_iter = 2"))


def _error(text, match=None) -> str:
    with pytest.raises(ValueError) as info:
        sc.scenario_from_text(text, source="bad.toml", smoke=False)
    msg = str(info.value)
    if match is not None:
        assert re.search(match, msg), msg
    return msg


def _line_of(text: str, needle: str, occurrence: int = 1) -> int:
    seen = 0
    for i, line in enumerate(text.splitlines(), start=1):
        if needle in line:
            seen += 1
            if seen == occurrence:
                return i
    raise AssertionError(f"{needle!r} not in text")


# ---------------------------------------------------------------------------- shipped files
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_full_and_smoke(name):
    path = _shipped(name)
    full = ocp.load_scenario(path, smoke=False)
    smoke = ocp.load_scenario(path, smoke=True)
    assert full.name == smoke.name == name
    assert smoke.problem.n_controls < full.problem.n_controls / 2
    assert smoke.problem.n_steps < full.problem.n_steps
    assert len(full.problem.keyframes) == len(smoke.problem.keyframes) >= 1
    assert smoke.solver().max_iter <= 60
    assert full.output.fps > 0 and full.output.steps_per_frame >= 1
    # keyframes keep their place in the horizon (unless the file says scale_keyframes = false)
    if "scale_keyframes = false" not in path.read_text():
        for kf_full, kf_smoke in zip(full.problem.keyframes, smoke.problem.keyframes):
            frac_full = kf_full.step / full.problem.n_steps
            frac_smoke = kf_smoke.step / smoke.problem.n_steps
            assert abs(frac_full - frac_smoke) <= 1.0 / smoke.problem.n_steps


def test_environment_variable_selects_smoke(monkeypatch):
    monkeypatch.setenv("OCP_SMOKE", "1")
    assert ocp.load_scenario(SCENARIOS / "flock_path.toml").smoke
    monkeypatch.setenv("OCP_SMOKE", "0")
    assert not ocp.load_scenario(SCENARIOS / "flock_path.toml").smoke


def test_flock_scenarios_mirror_the_seed():
    path = ocp.load_scenario(SCENARIOS / "flock_path.toml", smoke=False)
    assert path.model.n_agents == 100
    kfs = path.problem.keyframes
    assert len(kfs) >= 3 and all(isinstance(k, ocp.CenterOfMassKeyframe) for k in kfs)
    targets = np.array([k.target for k in kfs])
    assert np.ptp(targets[:, 1]) > 1.0  # the path curves
    shapes = ocp.load_scenario(SCENARIOS / "flock_shapes.toml", smoke=False)
    assert shapes.model.n_agents == 100
    square, cross = shapes.problem.keyframes
    assert isinstance(square, ocp.ShapeKeyframe) and len(square.polygons) == 1
    assert isinstance(cross, ocp.ShapeKeyframe) and len(cross.polygons) == 2  # union of two rectangles
    assert square.step < cross.step


def test_cloth_free_edge_selects_the_bottom_row():
    s = ocp.load_scenario(_shipped("cloth_free_edge"), smoke=True)
    rows, cols = s.model.grid_shape
    for kf in s.problem.keyframes:
        assert kf.selection(s.model) == list(range((rows - 1) * cols, rows * cols))
        assert kf.x.shape == (cols, 3)
    assert sorted(np.asarray(s.model.pinned).tolist()) == list(range(cols))  # pinned = {rows = [0]}
    assert s.faces is not None and s.faces.shape[1] == 3


@pytest.mark.parametrize("smoke", [True, False])
def test_cloth_free_edge_draws_a_sine_wave_then_a_v(smoke):
    s = ocp.load_scenario(_shipped("cloth_free_edge"), smoke=smoke)
    x0, (sine, vee) = s.problem.x0, s.problem.keyframes
    assert 0 < sine.step < vee.step == s.problem.n_steps
    edge = sine.selection(s.model)
    u = np.linspace(0.0, 1.0, len(edge))  # 0..1 along the edge
    for kf, y in ((sine, 0.15 * np.sin(2 * np.pi * u)), (vee, 0.15 * (4 * np.abs(u - 0.5) - 1))):
        want = x0[edge].copy()
        want[:, 1] = y
        np.testing.assert_allclose(kf.x, want, atol=1e-12)


def test_cloth_ring_builds_obstacles_and_smoke_overrides():
    full = ocp.load_scenario(_shipped("cloth_ring"), smoke=False)
    s = ocp.load_scenario(_shipped("cloth_ring"), smoke=True)
    assert sorted(type(o).__name__ for o in s.model.obstacles) == ["Ground", "Torus"]
    np.testing.assert_allclose([o.stiffness for o in s.model.obstacles], 3e4 * s.model.masses[0])
    np.testing.assert_allclose([o.stiffness for o in full.model.obstacles], 3e4 * full.model.masses[0])
    np.testing.assert_allclose(s.model.masses.sum(), 0.3)  # [smoke.model] mass
    np.testing.assert_allclose(full.model.masses.sum(), 0.3)
    n = s.problem.n_steps
    assert [k.step for k in s.problem.keyframes] == [25, n, n]  # scale_keyframes = false, step = -1
    middle = s.problem.keyframes[-1]
    rows, cols = s.model.grid_shape
    k = rows // 2
    assert middle.selection(s.model) == [(k - 1) * cols + k - 1, (k - 1) * cols + k, k * cols + k - 1, k * cols + k]
    np.testing.assert_allclose(middle.x.mean(axis=0), [0.0, 0.0, 0.38], atol=1e-12)


# ---------------------------------------------------------------------------- building
def test_tables_become_model_problem_solver_and_output():
    s = sc.scenario_from_text(FLOCK, smoke=False)
    p = s.problem
    assert (p.n_steps, p.dt, p.alpha) == (10, 0.1, 1e-3)
    assert p.model.n_agents == 4
    np.testing.assert_allclose(p.v0.mean(axis=0), [0.5, 0.0], atol=0.1)
    com, shape = p.keyframes
    np.testing.assert_allclose(com.target, [1.0, 0.0])
    assert shape.weight == 2.0 and shape.step == 10
    lbfgs = s.solver()
    assert isinstance(lbfgs, ocp.LBFGS) and lbfgs.max_iter == 7 and lbfgs.gtol == 1e-6
    ipopt = s.solver("ipopt")
    assert isinstance(ipopt, ocp.Ipopt) and ipopt.max_iter == 7 and ipopt.tol == 1e-5
    assert s.solver("ipopt", max_iter=3).max_iter == 3
    assert s.output == sc.Output(fps=12.0, steps_per_frame=2, start_frame=1.0)


def test_smoke_overrides_sizes_and_scales_steps():
    s = sc.scenario_from_text(FLOCK, smoke=True)
    assert s.model.n_agents == 3 and s.problem.n_steps == 4
    assert [k.step for k in s.problem.keyframes] == [2, 4]
    assert s.solver().max_iter == 2 and s.solver("ipopt").max_iter == 2


def test_defaults_fps_is_real_time():
    text = FLOCK.replace("fps = 12\n", "")
    s = sc.scenario_from_text(text, smoke=False)
    assert s.output.fps == pytest.approx(1.0 / (0.1 * 2))


def test_state_keyframe_targets_path_offset_and_broadcast():
    text = """\
n_steps = 4
dt = 0.1
[model]
type = "free_particles"
n_particles = 3
[initial_state]
x = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
v = [0.0, 1.0]
[[keyframes]]
type = "state"
step = 2
particles = [0, -1]
offset = [0.0, 1.0]
[[keyframes]]
type = "state"
time = 0.4
path = [[0.0, 0.0], [0.0, 2.0]]
v = [0.0, 0.0]
[[keyframes]]
type = "state"
step = 1
x = [5.0, 5.0]
"""
    s = sc.scenario_from_text(text, smoke=False)
    np.testing.assert_allclose(s.problem.v0, [[0, 1]] * 3)
    off, path, point = s.problem.keyframes
    assert off.selection(s.model) == [0, 2]
    np.testing.assert_allclose(off.x, [[0.0, 1.0], [2.0, 1.0]])
    assert path.step == 4
    np.testing.assert_allclose(path.x, [[0, 0], [0, 1], [0, 2]])
    np.testing.assert_allclose(path.v, np.zeros((3, 2)))
    np.testing.assert_allclose(point.x, [[5, 5]] * 3)


def test_registered_solver_is_offered(monkeypatch):
    monkeypatch.setitem(sc.SOLVERS, "lbfgs-short", sc.SolverEntry(
        "lbfgs-short", lambda **kw: ocp.LBFGS(**{**kw, "history_length": 3}),
        frozenset({"max_iter", "time_limit", "callback"})))
    assert "lbfgs-short" in sc.available_solvers()
    s = sc.scenario_from_text(FLOCK + '\n', smoke=False)
    assert s.solver("lbfgs-short").history_length == 3
    text = FLOCK.replace('name = "lbfgs"', 'name = "lbfgs-short"')
    assert sc.scenario_from_text(text, smoke=False).solver().max_iter == 7


# ---------------------------------------------------------------------------- errors
@pytest.mark.parametrize("old, new, key, valid", [
    ("alpha = 1e-3", "alpah = 1e-3", "alpah", "alpha"),
    ("n_agents = 4", "n_agnets = 4", "n_agnets", "n_agents"),
    ("weight = 2.0", "wieght = 2.0", "wieght", "weight"),
    ("gtol = 1e-6", "gtoll = 1e-6", "gtoll", "gtol"),
    ("tol = 1e-5", "tool = 1e-5", "tool", "tol"),
    ("steps_per_frame = 2", "step_per_frame = 2", "step_per_frame", "steps_per_frame"),
    ("max_iter = 2\n", "max_iters = 2\n", "max_iters", "max_iter"),
    ("[initial_state]\nvelocity", "[initial_state]\nvelocty", "velocty", "velocity"),
])
def test_unknown_key_names_key_line_and_suggestion(old, new, key, valid):
    text = FLOCK.replace(old, new, 1)
    assert text != FLOCK
    msg = _error(text)
    assert f"unknown key {key!r}" in msg
    assert f"line {_line_of(text, key)}" in msg
    assert f"did you mean {valid!r}" in msg
    assert msg.startswith("bad.toml, line ")


def test_unknown_key_in_second_keyframe_points_at_that_table():
    text = FLOCK.replace("weight = 2.0", "weight = 2.0\ncolour = 1")
    msg = _error(text, r"unknown key 'colour' in \[\[keyframes\]\] #2")
    assert f"line {_line_of(text, 'colour')}" in msg


def test_same_key_in_two_tables_is_located_in_the_right_one():
    # 'step' appears in both keyframes; a wrong value in the second must point at the second.
    text = FLOCK.replace("step = 10", "step = 99")
    msg = _error(text, "outside 0..n_steps")
    assert f"line {_line_of(text, 'step = 99')}" in msg


def test_inline_table_key_is_located():
    text = FLOCK.replace('velocity = [0.5, 0.0]', 'velocity = [0.5, 0.0]').replace(
        "step = 5\n", "step = 5\nparticles = { rowz = [0] }\n", 1)
    text = text.replace('type = "center_of_mass"\nstep = 5', 'type = "shape"\nstep = 5')
    text = text.replace("target = [1.0, 0.0]\n", "rectangles = [[0.0, 0.0, 1.0, 1.0]]\n", 1)
    msg = _error(text, r"unknown key 'rowz'.*did you mean 'rows'")
    assert f"line {_line_of(text, 'rowz')}" in msg


def test_malformed_toml_gives_line():
    text = FLOCK.replace("dt = 0.1", "dt = = 0.1")
    msg = _error(text, "malformed TOML")
    assert f"line {_line_of(text, 'dt = = 0.1')}" in msg
    assert "dt = = 0.1" in msg  # the offending line is quoted


def test_one_error_only_even_with_several_mistakes():
    text = FLOCK.replace("alpha", "alpah").replace("n_agents", "n_agnets")
    msg = _error(text)
    assert msg.count("unknown key") == 1


@pytest.mark.parametrize("old, new, match", [
    ('type = "flock"', 'type = "flok"', r"unknown model type 'flok'; did you mean 'flock'"),
    ('type = "shape"', 'type = "shap"', r"unknown keyframe type 'shap'; did you mean 'shape'"),
    ('name = "lbfgs"', 'name = "lbgfs"', r"unknown solver 'lbgfs'; did you mean 'lbfgs'"),
    ("n_steps = 10", 'n_steps = "ten"', r"n_steps must be an integer"),
    ("n_agents = 4", "n_agents = 0", r"n_agents must be >= 1"),
    ("target = [1.0, 0.0]", "target = [1.0, 0.0, 2.0]", r"expected \(2,\)"),
    ("step = 5", "step = 5\ntime = 0.5", r"exactly one of step .* or time"),
    ("gtol = 1e-6", "gtol = -1.0", r"LBFGS.gtol must be >= 0"),
    ("fps = 12", "fps = 0", r"fps must be > 0"),
])
def test_bad_values_are_located(old, new, match):
    text = FLOCK.replace(old, new, 1)
    msg = _error(text, match)
    line = _line_of(text, new.splitlines()[-1])
    header = max([i for i, t in enumerate(text.splitlines()[:line], 1) if t.startswith("[")], default=0)
    assert re.match(rf"bad\.toml, line ({line}|{header}): ", msg), msg


def test_missing_required_keys():
    _error(FLOCK.replace("n_steps = 10\n", ""), r"needs the key 'n_steps'")
    _error(FLOCK.replace('type = "flock"\n', ""), r"\[model\] needs type")


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ocp.load_scenario("no/such/file.toml")


def test_scenario_is_frozen():
    s = sc.scenario_from_text(FLOCK, smoke=False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.name = "x"


NEAREST = '''[[keyframes]]
type = "state"
step = -2
particles = { nearest = [0.0, 0.0], count = 2 }
center = [3.0, 1.0]'''


def test_nearest_selection_center_target_and_negative_step():
    text = FLOCK.replace('[[keyframes]]\ntype = "center_of_mass"\nstep = 5\ntarget = [1.0, 0.0]', NEAREST)
    assert text != FLOCK
    s = sc.scenario_from_text(text, smoke=False)
    kf = s.problem.keyframes[0]
    assert kf.step == 9  # -2: one before the last step, 10
    x0 = s.problem.x0
    want = sorted(np.argsort(np.linalg.norm(x0, axis=1))[:2].tolist())
    assert kf.selection(s.model) == want
    np.testing.assert_allclose(kf.x.mean(axis=0), [3.0, 1.0])
    np.testing.assert_allclose(kf.x - kf.x.mean(axis=0), x0[want] - x0[want].mean(axis=0))
    assert sc.scenario_from_text(text, smoke=True).problem.keyframes[0].step == 3  # never scaled


SMOKE_TABLES = """scale_keyframes = false
[smoke.model]
separation_radius = 0.5
[smoke.solver.lbfgs]
gtol = 1e-3
"""


def test_smoke_subtables_merge_and_their_errors_point_at_smoke():
    text = (FLOCK + SMOKE_TABLES).replace("n_steps = 4\n", "n_steps = 10\n")
    s = sc.scenario_from_text(text, smoke=True)
    assert s.model.separation_radius == 0.5 and s.model.n_agents == 3
    assert s.solver().gtol == 1e-3 and s.solver().max_iter == 2
    assert [k.step for k in s.problem.keyframes] == [5, 10]
    full = sc.scenario_from_text(text, smoke=False)
    assert full.model.separation_radius != 0.5 and full.solver().gtol == 1e-6
    bad = text.replace("separation_radius = 0.5", "separation_raduis = 0.5")
    for smoke in (True, False):  # [smoke] is checked whichever size is loaded
        with pytest.raises(ValueError) as info:
            sc.scenario_from_text(bad, source="bad.toml", smoke=smoke)
        msg = str(info.value)
        assert f"line {_line_of(bad, 'separation_raduis')}:" in msg
        assert "did you mean 'separation_radius'" in msg
    bad = text.replace("separation_radius = 0.5", "separation_radius = -1.0")
    with pytest.raises(ValueError) as info:
        sc.scenario_from_text(bad, source="bad.toml", smoke=False)
    assert f"line {_line_of(bad, 'separation_radius = -1.0')}:" in str(info.value)
    bad = text.replace("n_agents = 3", "n_agents = 0")
    with pytest.raises(ValueError) as info:
        sc.scenario_from_text(bad, source="bad.toml", smoke=True)
    assert f"line {_line_of(bad, 'n_agents = 0')}:" in str(info.value)


@pytest.mark.parametrize("table, cls, shape", [
    ('type = "spline"\nn_knots = 4', "SplineForces", (4, 4, 2)),
    ('type = "shared"', "SharedForce", (10, 2)),
    ('type = "subset"\nparticles = [0, -1]\nn_knots = 3\ndegree = 1', "SubsetForces", (3, 2, 2)),
    ('type = "per_particle"\nlower = -1.0\nupper = 2.0', "PerParticleForces", (10, 4, 2)),
])
def test_controls_table_builds_the_control_map(table, cls, shape):
    text = FLOCK.replace("[[keyframes]]", f"[controls]\n{table}\n\n[[keyframes]]", 1)
    s = sc.scenario_from_text(text, smoke=False)
    assert type(s.problem.controls).__name__ == cls
    assert s.problem.u_shape == shape
    if cls == "SubsetForces":
        assert s.problem.controls.particles == (0, 3)
    if "lower" in table:
        lo, hi = s.problem.u_bounds
        assert np.all(lo == -1.0) and np.all(hi == 2.0)
    msg = _error(text.replace(table.splitlines()[0], 'type = "splne"'), r"did you mean 'spline'")
    assert msg.startswith("bad.toml, line ")


WAVE = """n_steps = 4
dt = 0.1
[model]
type = "free_particles"
n_particles = 5
[initial_state]
x = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 1.0]]
[[keyframes]]
type = "state"
step = 4
particles = [0, 1, 2, 3]
wave = { amplitude = [0.0, 0.5], periods = 0.5, phase = 0.25 }
"""


def test_wave_target_shifts_the_selection_along_a_sine():
    s = sc.scenario_from_text(WAVE, smoke=False)
    kf = s.problem.keyframes[0]
    phase = 2 * np.pi * 0.5 * np.array([0, 1, 2, 3]) / 3 + 0.25
    np.testing.assert_allclose(kf.x[:, 0], [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(kf.x[:, 1], 0.5 * np.sin(phase))
    assert kf.selection(s.model) == [0, 1, 2, 3]
    default = sc.scenario_from_text(WAVE.replace(", periods = 0.5, phase = 0.25", ""), smoke=False)
    np.testing.assert_allclose(default.problem.keyframes[0].x[:, 1],  # one period from phase 0
                               0.5 * np.sin(2 * np.pi * np.array([0, 1, 2, 3]) / 3), atol=1e-15)


@pytest.mark.parametrize("old, new, match", [
    ("periods = 0.5", "period = 0.5",
     r"unknown key 'period' in \[\[keyframes\]\] #1 wave.*did you mean 'periods'"),
    ("amplitude = [0.0, 0.5]", "amplitude = [0.0, 0.5, 1.0]", r"amplitude must have 2 entries"),
    ("phase = 0.25", "phase = inf", r"phase must be finite"),
    ("periods = 0.5", 'periods = "half"', r"periods must be a number"),
    ("particles = [0, 1, 2, 3]", "particles = [0, 1, 2, 3]\noffset = [1.0, 0.0]",
     r"give only one of x, path, offset, center and wave"),
])
def test_wave_target_errors_are_located(old, new, match):
    text = WAVE.replace(old, new, 1)
    assert text != WAVE
    msg = _error(text, match)
    assert msg.startswith(f"bad.toml, line {_line_of(text, 'wave =')}: "), msg  # every mistake: that line
