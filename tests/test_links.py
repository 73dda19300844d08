"""A line-linked model's links (``edges``) in every output: result files, OBJ, npz, USD, pictures, the .blend."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import helpers
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from mpl_toolkits.mplot3d.art3d import Line3DCollection

import models
import ocp
from ocp.export import load_result, polylines, save_result, write_obj_sequence
from ocp.plotting import plot_storyboard, plot_trajectories
from ocp.plotting.links import with_links

ROOT = Path(__file__).resolve().parents[1]
N = 6  # particles of the test chain: 5 links


@pytest.fixture(scope="module")
def chain_run():
    """(problem, result) of a 6-particle chain swinging for 20 steps under a few control forces."""
    chain = models.Chain(n_particles=N, length=0.5)
    x0, v0 = chain.initial_state()
    problem = ocp.KeyframeProblem(chain, x0, v0, 20, 0.01, [ocp.StateKeyframe(step=20, x=[[0.3, 0.0, 0.8]],
                                                                               particles=[N - 1])])
    u = np.random.default_rng(0).normal(0.0, 0.2, problem.u_shape)
    result = ocp.Result.from_controls(problem, u, edges=models.capabilities(chain).edges)
    return problem, result


def _obj_lines(path: Path, kind: str) -> list[list[int]]:
    return [[int(i) for i in line.split()[1:]] for line in path.read_text().splitlines() if line.startswith(kind + " ")]


# ---------------------------------------------------------------------------- runs of links
@pytest.mark.parametrize("edges, runs", [
    ([[0, 1], [1, 2], [2, 3]], [[0, 1, 2, 3]]),                                   # a chain: one run
    ([[2, 3], [0, 1], [1, 2]], [[0, 1, 2, 3]]),                                   # in any order
    ([[0, 1], [1, 2], [2, 0]], [[0, 1, 2, 0]]),                                   # a loop comes back
    ([[0, 1], [0, 2], [0, 3], [3, 4]], [[0, 1], [0, 2], [0, 3, 4]]),              # a junction splits
    ([], []),
])
def test_polylines_hold_every_link_once(edges, runs):
    got = polylines(np.array(edges, dtype=int).reshape(-1, 2))
    assert [r.tolist() for r in got] == runs
    pairs = sorted(tuple(sorted(p)) for r in got for p in zip(r[:-1], r[1:]))
    assert pairs == sorted(tuple(sorted(e)) for e in edges)


# ---------------------------------------------------------------------------- result files and exports
def test_a_result_keeps_its_links_and_refuses_bad_ones(tmp_path, chain_run):
    _, result = chain_run
    path = save_result(result, tmp_path / "result.npz")
    assert load_result(path).edges.tolist() == [[i, i + 1] for i in range(N - 1)]
    bad = ocp.Result(**{**result.__dict__, "edges": np.array([[0, N]])})
    with pytest.raises(ValueError, match="edges"):
        load_result(save_result(bad, tmp_path / "bad.npz"))


def test_obj_frames_carry_the_chain_as_one_polyline(tmp_path, chain_run):
    _, result = chain_run
    paths = ocp.export_result(result, "obj", tmp_path, name="rope", fps=50)
    assert len(paths) == 11                                         # 0.2 s at 50 fps, both ends
    for path in (paths[0], paths[-1]):
        assert _obj_lines(path, "l") == [list(range(1, N + 1))]      # 1-based, particle order
        assert _obj_lines(path, "p") == [] and _obj_lines(path, "f") == []
        assert sum(line.startswith("v ") for line in path.read_text().splitlines()) == N
    cloth = write_obj_sequence(tmp_path / "both", np.zeros((1, 4, 3)), [[0, 1, 2]], edges=[[2, 3]], name="c")
    assert _obj_lines(cloth[0], "f") == [[1, 2, 3]] and _obj_lines(cloth[0], "l") == [[3, 4]]
    with pytest.raises(ValueError, match="edges"):
        write_obj_sequence(tmp_path / "bad", np.zeros((1, 4, 3)), edges=[[0, 4]])


def test_npz_export_holds_the_links(tmp_path, chain_run):
    _, result = chain_run
    (path,) = ocp.export_result(result, "npz", tmp_path, name="rope")
    with np.load(path, allow_pickle=False) as data:
        assert data["edges"].tolist() == [[i, i + 1] for i in range(N - 1)] and "faces" not in data


def test_usd_export_is_linear_basis_curves_in_particle_order(tmp_path, chain_run):
    import pxr  # noqa: F401  (usd-core is in the test extra)
    from pxr import Usd, UsdGeom
    _, result = chain_run
    (path,) = ocp.export_result(result, "usd", tmp_path, name="rope", steps_per_frame=1, fps=100)
    stage = Usd.Stage.Open(str(path))                                # kept: its prims expire with it
    prim = stage.GetPrimAtPath("/Root/rope")
    assert prim.GetTypeName() == "BasisCurves"
    curves = UsdGeom.BasisCurves(prim)
    assert curves.GetTypeAttr().Get() == "linear" and list(curves.GetCurveVertexCountsAttr().Get()) == [N]
    assert len(curves.GetWidthsAttr().Get()) == N
    for k in (0, 7, 20):                                             # frame k shows step k; frame 1 is step 0
        np.testing.assert_allclose(np.array(curves.GetPointsAttr().Get(1 + k)), result.x[k], atol=1e-6)


# ---------------------------------------------------------------------------- pictures
def _link_collections(fig, kind):
    return [c for ax in fig.axes for c in ax.collections if type(c) is kind]


def test_storyboard_panels_draw_the_links(chain_run):
    problem, result = chain_run
    fig = plot_storyboard(problem, result, edges=result.edges)
    FigureCanvasAgg(fig).draw()                                      # a 3-D collection has its 2-D segments once drawn
    links = _link_collections(fig, Line3DCollection)
    assert len(links) == 2 * 2                                       # each panel: the motion and the uncontrolled
    assert all(len(c.get_segments()) == N - 1 for c in links)
    assert not _link_collections(plot_storyboard(problem, result), Line3DCollection)


def test_trajectories_draw_the_links_at_the_start_and_the_keyframes(chain_run):
    problem, result = chain_run
    fig = plot_trajectories(result.x[:, :, [0, 2]], problem.keyframes, edges=result.edges)   # a 2-D view
    (start, at_keyframe) = _link_collections(fig, LineCollection)
    np.testing.assert_allclose(start.get_segments()[2], result.x[0, 2:4][:, [0, 2]])
    np.testing.assert_allclose(at_keyframe.get_segments()[-1], result.x[20, N - 2:][:, [0, 2]])


def test_animation_frames_move_the_links(chain_run):
    from matplotlib.figure import Figure
    _, result = chain_run
    ax = Figure().add_subplot(111)
    moved = []
    move = with_links(ax, result.x[:, :, :2], result.edges, moved.append)
    move(12)
    (links,) = _link_collections(ax.figure, LineCollection)
    assert moved == [12]
    np.testing.assert_allclose(links.get_segments()[0], result.x[12, :2, :2])


# ---------------------------------------------------------------------------- the .blend
ROPE = helpers.rope_text(None)

FAKE_BLENDER = """#!{python}
import json, sys
job = json.load(open(sys.argv[sys.argv.index("--") + 1]))
open(job["blend"], "wb").write(b"BLENDER")
print("Blender 0.0 (a stand-in)")
"""


def _keyframe(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OCP_SMOKE="1", MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "ocp", *map(str, args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    return proc


@pytest.fixture(scope="module")
def rope_simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("rope")
    (out / "rope.toml").write_text(ROPE)
    _keyframe("simulate", out / "rope.toml", "--out", out / "sim", "--no-pictures", cwd=out)
    return out / "sim" / "simulation.npz"


def test_the_blend_job_makes_the_links_mesh_edges(tmp_path, rope_simulated):
    fake = tmp_path / "fake-blender"
    fake.write_text(FAKE_BLENDER.format(python=sys.executable))
    fake.chmod(0o755)
    _keyframe("blend", rope_simulated, "--out", tmp_path / "rope.blend", "--blender", fake, cwd=tmp_path)
    job = json.loads((tmp_path / "rope.blend.json").read_text())
    assert job["mesh"]["edges"] == [[i, i + 1] for i in range(N - 1)] and job["mesh"]["faces"] == []
    assert len(job["mesh"]["vertices"]) == N


CHECK_EDGES = """\
obj = [o for o in bpy.context.scene.objects if o.type == "MESH" and o.modifiers][0]
json.dump({"edges": [list(e.vertices) for e in obj.data.edges],
           "faces": len(obj.data.polygons), "vertices": len(obj.data.vertices)}, open(out, "w"))
"""


@helpers.needs_blender
def test_blender_reads_the_chain_as_a_mesh_of_edges(tmp_path, rope_simulated):
    blend = tmp_path / "rope.blend"
    _keyframe("blend", rope_simulated, "--out", blend, cwd=tmp_path)
    got = helpers.read_blend(blend, CHECK_EDGES, tmp_path)
    assert sorted(sorted(e) for e in got["edges"]) == [[i, i + 1] for i in range(N - 1)]
    assert got["faces"] == 0 and got["vertices"] == N
