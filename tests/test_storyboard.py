"""Pictures an animator reads: storyboard panels, control effort, keyframe numbers and units, convergence.

Every check is on numbers the picture is made of (segment lengths of an outline,
forces recovered from the motion, panel titles equal to the problem's errors), and
every picture is written and opened as a PNG.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import free_particles, path_flock, shape_flock
from PIL import Image

import models
import ocp
from ocp.plotting import effort as effort_module
from ocp.plotting.draw import union_outline
from ocp.plotting.storyboard import storyboard_steps


def _rect(cx, cy, w, h):
    return np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2], [cx + w / 2, cy + h / 2],
                     [cx - w / 2, cy + h / 2]])


def _length(segments):
    return sum(float(np.linalg.norm(s[1] - s[0])) for s in segments)


# ---------------------------------------------------------------------------- the outline of a union
def test_union_outline_of_a_cross_is_its_perimeter():
    cross = [_rect(4, 6, 9, 3), _rect(4, 6, 3, 9)]
    segments = union_outline(cross)
    assert _length(segments) == pytest.approx(36.0)  # 12 edges of 3 m; the 4 inner pieces are gone
    assert len(segments) == 12
    centre = np.array([4.0, 6.0])
    for s in segments:  # no piece crosses the middle square
        mid = s.mean(axis=0)
        assert np.max(np.abs(mid - centre)) >= 1.5 - 1e-12


def test_union_outline_of_one_polygon_and_of_nested_polygons():
    assert _length(union_outline([_rect(0, 0, 2, 1)])) == pytest.approx(6.0)
    # a small square inside a big one adds nothing to the outline
    assert _length(union_outline([_rect(0, 0, 4, 4), _rect(0.5, 0, 1, 1)])) == pytest.approx(16.0)
    # two overlapping squares offset diagonally: 2 · 4·2 − 2·(1 + 1) = 12
    assert _length(union_outline([_rect(0, 0, 2, 2), _rect(1, 1, 2, 2)])) == pytest.approx(12.0)


# ---------------------------------------------------------------------------- numbers and units
def test_keyframes_are_numbered_from_one_with_their_units():
    problem = free_particles()
    kfs = problem.keyframes
    assert [ocp.plotting.keyframe_number(k) for k in range(len(kfs))] == ["#1", "#2", "#3", "#4"]
    assert [ocp.plotting.keyframe_unit(kf) for kf in kfs] == ["m", "m/s", "m", "m, m/s"]
    assert ocp.plotting.keyframe_label(0, kfs[0], problem.dt) == f"#1 (step {kfs[0].step}, 0.6 s)"
    assert ocp.plotting.keyframe_unit(path_flock().keyframes[1]) == "m, m/s"  # a velocity at rest too


def test_solver_titles_name_the_method_that_ran():
    assert ocp.plotting.solver_title("lbfgs", {"method": "two-loop"}) == "L-BFGS (two-loop, strong Wolfe)"
    assert ocp.plotting.solver_title("lbfgs", {"method": "scipy"}) == "L-BFGS-B (scipy)"
    assert ocp.plotting.solver_title("ipopt", {"transcription": "multiple_shooting"}) == "IPOPT (multiple shooting)"


# ---------------------------------------------------------------------------- the storyboard
def test_storyboard_has_a_panel_for_the_start_and_each_keyframe_step(tmp_path):
    problem = shape_flock()
    sol = ocp.solve(problem, ocp.LBFGS(max_iter=15))
    assert storyboard_steps(problem.keyframes) == [(0, []), (5, [0]), (8, [1]), (10, [2, 3])]
    fig = ocp.plotting.plot_storyboard(problem, sol, tmp_path / "story.png")
    titles = [ax.get_title() for ax in fig.axes]
    assert len(titles) == 4
    assert titles[0].startswith("start   step 0, t = 0 s")
    errors = problem.keyframe_errors(sol.u)
    free = problem.keyframe_errors()
    assert titles[1].startswith("#1   step 5, t = 0.5 s")
    assert f"#1 error {errors[0]:.3g} m (uncontrolled {free[0]:.3g} m)" in titles[1]
    assert titles[3].startswith("#3, #4   step 10")
    assert f"#4 error {errors[3]:.3g} m/s" in titles[3]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["start", "path since the previous panel", "at the step", "target region",
                      "target centre of mass", "centre of mass", "uncontrolled, same step"]
    with Image.open(tmp_path / "story.png") as im:
        assert im.width > 4 * 300 and im.height > 300


def test_storyboard_of_a_cloth_in_3d(tmp_path):
    from helpers import cloth
    problem = cloth()
    fig = ocp.plotting.plot_storyboard(problem, problem.simulate(), tmp_path / "cloth.png",
                                       faces=problem.model.faces)
    assert len(fig.axes) == len(storyboard_steps(problem.keyframes))
    assert "uncontrolled" not in " ".join(ax.get_title() for ax in fig.axes)  # the motion is the uncontrolled one
    with Image.open(tmp_path / "cloth.png") as im:
        assert im.width > 300


# ---------------------------------------------------------------------------- control effort
def test_control_forces_are_the_forces_that_move_the_particles():
    """Free particles without drag: m (v_{n+1} − v_n)/dt − m g is exactly the control force, for every map."""
    import models
    model = models.FreeParticles(3, 2, mass=[1.0, 2.0, 0.5], gravity=(0.0, -9.81))
    x0, v0 = np.zeros((3, 2)), np.zeros((3, 2))
    for controls in (ocp.PerParticleForces(), ocp.SplineForces(4), ocp.SharedForce(), ocp.SubsetForces([1])):
        problem = ocp.KeyframeProblem(model, x0, v0, 10, 0.1, [ocp.CenterOfMassKeyframe(10, (1.0, 1.0))],
                                      controls=controls)
        u = np.random.default_rng(0).normal(size=problem.n_controls)
        traj = problem.simulate(u)
        m = np.array([1.0, 2.0, 0.5])[None, :, None]
        recovered = m * np.diff(traj.v, axis=0) / 0.1 - m * np.array([0.0, -9.81])
        np.testing.assert_allclose(ocp.plotting.control_forces(problem, u), recovered, atol=1e-9)
        scale = effort_module.natural_forces(problem)
        np.testing.assert_allclose(scale["weight m·g (heaviest particle)"], 2.0 * 9.81)


def test_effort_plot_draws_max_and_rms_and_the_wander(tmp_path):
    problem = path_flock()
    sol = ocp.solve(problem, ocp.LBFGS(max_iter=10))
    fig = ocp.plotting.plot_effort(problem, sol, tmp_path / "effort.png")
    lines = {ln.get_label(): ln.get_ydata() for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")}
    norms = np.linalg.norm(np.asarray(sol.u), axis=2)
    np.testing.assert_allclose(lines["max over particles ‖C_n u‖"], norms.max(axis=1))
    np.testing.assert_allclose(lines["RMS over particles"], np.sqrt(np.mean(norms**2, axis=1)))
    wander = lines["exogenous e_n (RMS over particles)"]
    assert wander.shape == (problem.n_steps,) and np.all(wander > 0)
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == ["#1", "#2"]
    with Image.open(tmp_path / "effort.png") as im:
        assert im.width > 300


def test_effort_plot_gives_keyframes_sharing_a_step_one_label_inside_the_axes():
    model = models.FreeParticles(2, 2)
    kfs = [ocp.StateKeyframe(3, x=np.ones((2, 2))), ocp.StateKeyframe(6, x=np.zeros((2, 2))),
           ocp.CenterOfMassKeyframe(6, [0.5, 0.5])]
    problem = ocp.KeyframeProblem(model, np.zeros((2, 2)), np.zeros((2, 2)), 6, 0.1, kfs)
    fig = ocp.plotting.plot_effort(problem, ocp.solve(problem, ocp.LBFGS(max_iter=3)))
    texts = {t.get_text(): t.get_horizontalalignment() for t in fig.axes[0].texts}
    assert texts == {"#1": "center", "#2, #3": "right"}   # the last step's label ends at the right edge


# ---------------------------------------------------------------------------- convergence
def test_convergence_plot_draws_the_best_so_far_and_every_value_lighter():
    history = np.array([5.0, 3.0, 4.0, 2.0, 2.5, 1.0])  # rejected trial points are spikes
    run = ocp.Solution(u=np.zeros((1, 1, 2)), x=np.zeros((2, 1, 2)), v=np.zeros((2, 1, 2)), objective=1.0,
                       keyframe_errors=np.zeros(0), iterations=5, n_evaluations=6, wall_time=6.0,
                       status=ocp.Status.CONVERGED, history=history, history_time=np.arange(1.0, 7.0),
                       solver="lbfgs", stats={"method": "two-loop"}, dt=0.1)
    fig = ocp.plotting.plot_convergence({"lbfgs": run}, log_time=True)
    a1, a2 = fig.axes
    best = [ln for ln in a1.get_lines() if ln.get_linestyle() == "-"][0]
    dots = [ln for ln in a1.get_lines() if ln.get_linestyle() == "None"][0]
    np.testing.assert_allclose(best.get_ydata(), [5, 3, 3, 2, 2, 1])
    np.testing.assert_allclose(dots.get_ydata(), history)
    assert dots.get_alpha() < 0.5
    assert best.get_label() == "L-BFGS (two-loop, strong Wolfe)"
    assert a2.get_xscale() == "log"


# ---------------------------------------------------------------------------- save_pictures
def test_save_pictures_removes_pictures_this_result_does_not_have(tmp_path):
    problem = path_flock(n_steps=10)
    stale = tmp_path / "result_convergence.png"
    stale.write_bytes(b"old")
    old = tmp_path / "result_trajectories.png"
    old.write_bytes(b"old")
    keep = tmp_path / "result.npz"
    keep.write_bytes(b"not a picture")
    out = ocp.plotting.save_pictures(problem, problem.simulate(), tmp_path, mp4=False)
    assert set(out) == {"gif", "storyboard", "keyframe errors"}  # no controls: no effort, no convergence
    assert not stale.exists() and not old.exists() and keep.exists()


def test_a_negative_keyframe_step_in_the_api_names_the_fix():
    with pytest.raises(ValueError, match="for the last step give n_steps itself"):
        ocp.CenterOfMassKeyframe(-1, (0.0, 0.0))
