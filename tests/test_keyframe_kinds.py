"""A keyframe kind is one class: a new kind, defined here and nowhere in the package, gets everything.

:class:`MidpointKeyframe` puts the midpoint of two particles at a target position.
It gives its own cost, curvatures (for the Jacobi control scaling), error unit
and target marks (a "point" target and the pair's midpoint as its measure), and
without any change to ``ocp`` it builds a problem with an exact gradient, scales
the controls by its curvature, is labelled in its unit, is drawn in the
storyboard, the animation and 3-D axes, and is a target in the Blender job (and,
when Blender is installed, in the real .blend).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest
from helpers import central_difference, needs_blender, read_blend
from matplotlib.figure import Figure
from PIL import Image

import models
import ocp
from ocp.cli.blend import blend_job, blend_targets, run_blender
from ocp.export import Result, export_plan
from ocp.keyframes import Measure, TargetMark
from ocp.plotting import animation
from ocp.plotting.draw import draw_targets_3d

RED = (0.8392156862745098, 0.15294117647058825, 0.1568627450980392, 1.0)  # "tab:red"


@dataclass(frozen=True)
class MidpointKeyframe(ocp.Keyframe):
    """The midpoint of particles ``pair`` = (i, j) at ``target`` (dim,) [m]: c_n = ‖(x_i + x_j)/2 − p*‖²."""

    step: int
    pair: tuple = (0, 1)
    target: tuple = (0.0, 0.0)
    weight: float = 1.0

    def selection(self, model):
        return list(self.pair)

    def count(self, model):
        return 1  # one midpoint: the error is its distance to the target

    def target_vector(self, model):
        return np.asarray(self.target, float)

    def cost(self, X, V, target, masses, sel):
        return ca.sumsqr((X[:, sel[0]] + X[:, sel[1]]) / 2 - target)

    def curvatures(self, masses, model):
        a = np.zeros(len(masses))
        a[list(self.pair)] = 0.25  # r = (x_i + x_j)/2 − p*: ∂r/∂x_i = 1/2
        return a, np.zeros(len(masses))

    @property
    def error_unit(self):
        return "m"

    def target_marks(self, dim):
        i, j = self.pair
        midpoint = Measure("midpoint of the pair", lambda x: (x[..., i, :] + x[..., j, :]) / 2)
        return (TargetMark("point", np.asarray(self.target, float)[None, :dim], "target midpoint",
                           measure=midpoint),)


N_STEPS, DT, ALPHA, MASSES = 12, 0.1, 1e-2, (1.0, 2.0, 0.5)
MID = MidpointKeyframe(8, pair=(0, 2), target=(1.0, -0.5), weight=2.0)


def _problem(dim=2):
    rng = np.random.default_rng(5)
    model = models.FreeParticles(3, dim, mass=list(MASSES), gravity=-9.81 * np.eye(dim)[-1], drag=0.3)
    target = (1.0, -0.5) if dim == 2 else (1.0, -0.5, 0.25)
    kfs = [MidpointKeyframe(8, pair=(0, 2), target=target, weight=2.0),
           ocp.StateKeyframe(N_STEPS, v=np.zeros((3, dim)))]
    return ocp.KeyframeProblem(model, rng.normal(size=(3, dim)), rng.normal(size=(3, dim)), N_STEPS, DT, kfs,
                               alpha=ALPHA)


def _u(problem):
    return 0.5 * np.random.default_rng(1).normal(size=problem.n_controls)


def test_a_kind_that_leaves_out_its_curvatures_cannot_be_built():
    @dataclass(frozen=True)
    class NoCurvature(ocp.Keyframe):
        step: int
        weight: float = 1.0

        def target_vector(self, model):
            return np.zeros(0)

        def cost(self, X, V, target, masses, sel):
            return 0

        error_unit = "m"

        def target_marks(self, dim):
            return ()

    with pytest.raises(TypeError, match="curvatures"):
        NoCurvature(0)


def test_new_kind_builds_a_problem_with_its_cost_error_and_exact_gradient():
    problem = _problem()
    u = _u(problem)
    traj = problem.simulate(u)
    x8 = traj.x[8]
    miss = np.sum(((x8[0] + x8[2]) / 2 - [1.0, -0.5]) ** 2)
    assert problem.keyframe_errors(u)[0] == pytest.approx(np.sqrt(miss), rel=1e-12)
    effort = 0.5 * ALPHA * np.sum(u**2)
    phi = effort + 0.5 * 2.0**2 * miss + 0.5 * np.sum(traj.v[N_STEPS] ** 2)
    assert problem.objective(u) == pytest.approx(phi, rel=1e-10)
    g = problem.gradient(u)
    np.testing.assert_allclose(g, central_difference(problem.objective, u), rtol=1e-6, atol=1e-8)


def test_jacobi_scaling_uses_the_kinds_curvature():
    s = _problem().replace(control_scale="jacobi").scale.reshape(N_STEPS, 3, 2)
    w, m = 2.0, np.asarray(MASSES)
    # H_jj = α + w²(√a dt²(k − n)/m_i)² for the midpoint at k = 8 (a = 1/4 for particles 0 and 2, 0 for 1)
    #      + (dt/m_i)² for the velocities at k = 12 (b = 1, weight 1), for controls at steps n before them
    h_00 = ALPHA + (w * 0.5 * DT**2 * 8 / m[0]) ** 2 + (DT / m[0]) ** 2
    h_01 = ALPHA + (DT / m[1]) ** 2
    h_22 = ALPHA + (w * 0.5 * DT**2 * (8 - 2) / m[2]) ** 2 + (DT / m[2]) ** 2
    h_92 = ALPHA + (DT / m[2]) ** 2
    assert s[0, 0, 0] == pytest.approx(1 / np.sqrt(h_00), rel=1e-12)
    assert s[0, 1, 1] == pytest.approx(1 / np.sqrt(h_01), rel=1e-12)  # the midpoint ignores particle 1
    assert s[2, 2, 0] == pytest.approx(1 / np.sqrt(h_22), rel=1e-12)
    assert s[9, 2, 1] == pytest.approx(1 / np.sqrt(h_92), rel=1e-12)
    # 1/√0.0264 = 6.1546 (a position curvature of 1 instead of 1/4 would give 1/√0.0456 = 4.683)
    assert s[0, 0, 0] == pytest.approx(6.1546, abs=1e-4) and s[0, 1, 1] == pytest.approx(8.9443, abs=1e-4)


def test_labels_use_the_kinds_unit():
    problem = _problem()
    assert [ocp.plotting.keyframe_unit(kf) for kf in problem.keyframes] == ["m", "m/s"]
    traj = problem.simulate(_u(problem))
    fig = ocp.plotting.plot_keyframe_errors(problem, {"controlled": traj})
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["controlled: #1 (step 8, 0.8 s) [m]", "controlled: #2 (step 12, 1.2 s) [m/s]"]


def _lines(ax, marker):
    return [ln for ln in ax.lines if ln.get_marker() == marker]


def test_storyboard_draws_the_target_and_the_measured_midpoint(tmp_path):
    problem = _problem()
    traj = problem.simulate(_u(problem))
    path = tmp_path / "story.png"
    fig = ocp.plotting.plot_storyboard(problem, traj, path)
    panel = next(ax for ax in fig.axes if ax.get_title().startswith("#1"))
    error = problem.keyframe_errors(trajectory=traj)[0]
    assert f"#1 error {error:.3g} m" in panel.get_title()
    (cross,) = _lines(panel, "x")                                    # the target, a red cross at p*
    np.testing.assert_array_equal(np.column_stack(cross.get_data()), [[1.0, -0.5]])
    assert cross.get_color() == "tab:red"
    (plus,) = _lines(panel, "+")                                     # the pair's midpoint at step 8
    np.testing.assert_allclose(np.column_stack(plus.get_data())[0], (traj.x[8, 0] + traj.x[8, 2]) / 2)
    lo, hi = panel.get_xlim(), panel.get_ylim()                      # the target lies in the view
    assert lo[0] < 1.0 < lo[1] and hi[0] < -0.5 < hi[1]
    for other in fig.axes[:-1]:
        if other is not panel:
            assert not _lines(other, "x") and not _lines(other, "+")
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "target midpoint" in legend and "midpoint of the pair" in legend
    assert Image.open(path).size[0] > 500


def test_animation_and_3d_axes_draw_the_target():
    problem = _problem()
    x = problem.simulate(_u(problem)).x
    _, ax, artists, move = animation._layout_2d(x, problem.keyframes, None)
    assert [k for k, _ in artists] == [0]
    np.testing.assert_array_equal(np.column_stack(artists[0][1].get_data()), [[1.0, -0.5]])
    move(5)
    (plus,) = _lines(ax, "+")
    np.testing.assert_allclose(np.column_stack(plus.get_data())[0], (x[5, 0] + x[5, 2]) / 2)
    problem3 = _problem(3)
    ax3 = Figure().add_subplot(projection="3d")
    ((k, scatter),) = draw_targets_3d(ax3, problem3.keyframes)
    assert k == 0 and scatter.get_facecolor()[0].tolist() == pytest.approx(RED)
    np.testing.assert_array_equal(np.column_stack(scatter._offsets3d), [[1.0, -0.5, 0.25]])


def _result(problem):
    return Result.from_controls(problem, _u(problem))


def test_blend_job_holds_the_target(tmp_path):
    problem = _problem()
    result = _result(problem)
    plan = export_plan(result, fps=24)
    (entry,) = blend_targets(problem.keyframes, 2, problem.dt, plan)
    assert entry == {"name": "#1 (step 8, 0.8 s) target", "frame": 1 + round(8 * 0.1 * 24), "kind": "point",
                     "points": [[1.0, -0.5, 0.0]]}
    job, _ = blend_job(result, problem.keyframes, tmp_path / "mid.blend", name="midpoint", dim=2, fps=24)
    assert json.loads(json.dumps(job))["targets"] == [entry]
    assert (tmp_path / "mid.pc2").exists()


CHECK_TARGETS = """\
objs = bpy.data.collections["keyframe targets"].objects
json.dump({"targets": {o.name: [o.type, o.empty_display_type if o.type == "EMPTY" else "", list(o.location)]
                       for o in objs},
           "markers": sorted((m.name, m.frame) for m in bpy.context.scene.timeline_markers)}, open(out, "w"))
"""


@needs_blender
def test_real_blender_shows_the_new_kinds_target(tmp_path):
    problem = _problem(3)
    job, _ = blend_job(_result(problem), problem.keyframes, tmp_path / "mid.blend", name="midpoint", dim=3,
                       fps=24)
    run_blender(shutil.which("blender"), job)
    got = read_blend(tmp_path / "mid.blend", CHECK_TARGETS, tmp_path)
    ((kind, display, location),) = got["targets"].values()
    assert list(got["targets"]) == ["#1 (step 8, 0.8 s) target"] and (kind, display) == ("EMPTY", "PLAIN_AXES")
    np.testing.assert_allclose(location, [1.0, -0.5, 0.25])
    assert got["markers"] == [["#1", 20]]
