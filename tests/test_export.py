"""Exports read back by readers written here from each format's specification
(not with the writer's code), checked against the trajectory."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from helpers import keyframe_table, scenario_text

import ocp
from ocp import export
from ocp.scenario import scenario_from_text

FLOCK = scenario_text(name="flock4", n_steps=9, model='type = "flock"\nn_agents = 5',
                      initial_state="velocity = [0.5, 0.2]", tables=("[output]\nfps = 30\nsteps_per_frame = 2",))

CLOTH = scenario_text(keyframe_table("state", 6, particles="{ rows = [-1] }", offset=[0.0, 0.1, 0.0]),
                      name="cloth3", n_steps=6, dt=0.01, model='type = "cloth"\nrows = 3\ncols = 4', initial_state=None)


# ---------------------------------------------------------------------------- readers (from the specs)
def read_pc2(path: Path):
    """PC2: char[12] 'POINTCACHE2\\0', int32 version, int32 points, float32 start frame,
    float32 sample rate, int32 samples; then float32 xyz per point per sample, little-endian."""
    data = path.read_bytes()
    magic, version, points, start, rate, samples = struct.unpack_from("<12siiffi", data, 0)
    body = struct.unpack_from(f"<{samples * points * 3}f", data, 32)
    assert len(data) == 32 + 4 * samples * points * 3
    return dict(magic=magic, version=version, points=points, start=start, rate=rate, samples=samples,
                positions=np.array(body).reshape(samples, points, 3))


def read_mdd(path: Path):
    """MDD: int32 frames, int32 points, float32 time per frame, then float32 xyz per point per
    frame, all big-endian."""
    data = path.read_bytes()
    frames, points = struct.unpack_from(">ii", data, 0)
    times = struct.unpack_from(f">{frames}f", data, 8)
    body = struct.unpack_from(f">{frames * points * 3}f", data, 8 + 4 * frames)
    assert len(data) == 8 + 4 * frames + 4 * frames * points * 3
    return dict(frames=frames, points=points, times=np.array(times),
                positions=np.array(body).reshape(frames, points, 3))


def read_obj(path: Path):
    """OBJ: 'v x y z' vertices; 'f a b c' faces and 'p i j ...' points, indices 1-based."""
    verts, faces, points = [], [], []
    for line in path.read_text().splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] == "v":
            verts.append([float(t) for t in parts[1:4]])
        elif parts[0] == "f":
            faces.append([int(t.split("/")[0]) for t in parts[1:]])
        elif parts[0] == "p":
            points += [int(t) for t in parts[1:]]
    return np.array(verts), np.array(faces, dtype=int).reshape(-1, 3), np.array(points, dtype=int)


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def flock_result():
    s = scenario_from_text(FLOCK, smoke=False)
    rng = np.random.default_rng(1)
    return ocp.Result.from_controls(s.problem, 0.3 * rng.normal(size=s.problem.u_shape), metadata=s.record(),
                                    faces=s.faces)


@pytest.fixture(scope="module")
def cloth_result():
    s = scenario_from_text(CLOTH, smoke=False)
    return ocp.Result.from_controls(s.problem, None, metadata=s.record(), faces=s.faces)


def _frames(x, spf, pad=0):
    """Frame k is step k·spf; 2-D gets z = 0 (written by the test, independent of the exporter).

    pad : copies of the first frame in front (Blender reads sample F at scene frame F).
    """
    steps = [0] * pad + list(range(0, x.shape[0], spf))
    out = np.zeros((len(steps), x.shape[1], 3))
    out[:, :, :x.shape[2]] = x[steps]
    return out


def _y_up(frames):
    """(x, y, z) -> (x, z, -y): the OBJ convention Blender's importer assumes."""
    return np.stack([frames[..., 0], frames[..., 2], -frames[..., 1]], axis=-1)


# ---------------------------------------------------------------------------- tests
def test_pc2_header_and_positions(tmp_path, flock_result):
    (path,) = ocp.export_result(flock_result, "pc2", tmp_path, steps_per_frame=2)
    assert path.suffix == ".pc2"
    got = read_pc2(path)
    assert got["magic"] == b"POINTCACHE2\0"
    assert path.read_bytes()[12:16] == b"\x01\x00\x00\x00"  # int32 1, little-endian
    assert got["version"] == 1 and got["points"] == 5
    assert got["start"] == 0.0 and got["rate"] == 1.0  # sample F is scene frame F
    want = _frames(flock_result.x, 2, pad=1)  # step 0 at frames 0 and 1, then steps 2, 4, 6, 8
    assert got["samples"] == want.shape[0] == 6
    np.testing.assert_allclose(got["positions"], want, rtol=1e-6, atol=1e-6)
    assert np.all(got["positions"][:, :, 2] == 0)


def test_mdd_header_times_and_positions(tmp_path, flock_result):
    (path,) = ocp.export_result(flock_result, "mdd", tmp_path, fps=24, steps_per_frame=3)
    got = read_mdd(path)
    want = _frames(flock_result.x, 3, pad=1)
    assert path.read_bytes()[:4] == struct.pack(">i", want.shape[0])  # big-endian
    assert got["frames"] == want.shape[0] == 5 and got["points"] == 5
    np.testing.assert_allclose(got["times"], np.arange(5) / 24, rtol=1e-6)
    np.testing.assert_allclose(got["positions"], want, rtol=1e-6, atol=1e-6)


def test_obj_sequence_of_a_flock_is_points(tmp_path, flock_result):
    paths = ocp.export_result(flock_result, "obj", tmp_path, steps_per_frame=1)
    want = _y_up(_frames(flock_result.x, 1))
    assert len(paths) == want.shape[0] == 10
    assert [p.name for p in paths[:2]] == ["flock4_0001.obj", "flock4_0002.obj"]
    for k, path in enumerate(paths):
        verts, faces, points = read_obj(path)
        np.testing.assert_allclose(verts, want[k], rtol=1e-6, atol=1e-6)
        assert faces.size == 0
        np.testing.assert_array_equal(points, np.arange(1, 6))


def test_obj_sequence_of_a_cloth_has_its_faces(tmp_path, cloth_result):
    paths = ocp.export_result(cloth_result, "obj", tmp_path, steps_per_frame=2, start_frame=0, up="z")
    want = _frames(cloth_result.x, 2)
    assert len(paths) == want.shape[0] == 4 and paths[0].name == "cloth3_0000.obj"
    for k, path in enumerate(paths):
        verts, faces, points = read_obj(path)
        np.testing.assert_allclose(verts, want[k], rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(faces - 1, cloth_result.faces)
        assert points.size == 0


def test_pc2_and_mdd_of_a_cloth(tmp_path, cloth_result):
    want = _frames(cloth_result.x, 1, pad=1)  # no [output]: fps = 1/dt, a frame per step
    pc2 = read_pc2(ocp.export_result(cloth_result, "pc2", tmp_path)[0])
    mdd = read_mdd(ocp.export_result(cloth_result, "mdd", tmp_path)[0])
    assert pc2["points"] == mdd["points"] == 12
    np.testing.assert_allclose(pc2["positions"], want, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(mdd["positions"], want, rtol=1e-6, atol=1e-6)
    assert np.ptp(want[:, :, 2]) > 0  # it falls: a real 3-D motion


def test_npz_export(tmp_path, cloth_result):
    (path,) = ocp.export_result(cloth_result, "npz", tmp_path, fps=10, steps_per_frame=3)
    with np.load(path, allow_pickle=False) as d:
        np.testing.assert_array_equal(d["steps"], [0, 3, 6])
        np.testing.assert_array_equal(d["x"], cloth_result.x[[0, 3, 6]])
        np.testing.assert_array_equal(d["v"], cloth_result.v[[0, 3, 6]])
        np.testing.assert_allclose(d["times"], [0, 0.1, 0.2])
        np.testing.assert_allclose(d["sim_times"], [0, 0.03, 0.06])
        assert float(d["speed"]) == pytest.approx(3 * 0.01 * 10)
        np.testing.assert_array_equal(d["faces"], cloth_result.faces)
        assert float(d["fps"]) == 10 and float(d["dt"]) == 0.01


def test_default_fps_is_the_scenarios(tmp_path, flock_result):
    got = read_mdd(ocp.export_result(flock_result, "mdd", tmp_path)[0])
    np.testing.assert_allclose(got["times"][1], 1 / 30, rtol=1e-6)
    assert got["frames"] == 1 + 28  # 0.9 s in real time at 30 fps: frames at 0, 1/30, …, 27/30 s


def test_bad_arguments(tmp_path, flock_result):
    with pytest.raises(ValueError, match="did you mean 'pc2'"):
        ocp.export_result(flock_result, "pc3", tmp_path)
    with pytest.raises(ValueError, match="steps_per_frame"):
        ocp.export_result(flock_result, "pc2", tmp_path, steps_per_frame=0)
    with pytest.raises(ValueError, match="fps"):
        ocp.export_result(flock_result, "mdd", tmp_path, fps=-1)
    with pytest.raises(ValueError, match="NaN"):
        export.write_pc2(tmp_path / "x.pc2", np.full((2, 3, 3), np.nan))
    assert not (tmp_path / "x.pc2").exists()


def test_frame_steps():
    np.testing.assert_array_equal(export.frame_steps(10, 3), [0, 3, 6, 9])
    np.testing.assert_array_equal(export.frame_steps(9, 3), [0, 3, 6, 9])
    np.testing.assert_array_equal(export.frame_steps(4, 1), [0, 1, 2, 3, 4])


# ---------------------------------------------------------------------------- real time, Blender, USD
def test_default_export_plays_in_real_time(tmp_path, flock_result):
    """dt = 0.1 s at 30 fps: frame k shows t = k/30 s, linear between steps; exact at every third frame."""
    got = read_pc2(ocp.export_result(flock_result, "pc2", tmp_path)[0])["positions"][1:]  # drop the Blender pad
    x = flock_result.x
    assert got.shape[0] == 28
    for k in range(28):
        s = k / 3.0
        n = min(int(np.floor(s + 1e-9)), 8)
        w = s - n
        want = (1 - w) * x[n] + w * x[n + 1]
        np.testing.assert_allclose(got[k, :, :2], want, atol=2e-6)
    np.testing.assert_allclose(got[::3, :, :2], x[:10], atol=1e-6)
    plan = export.export_plan(flock_result)
    assert plan.speed == 1.0 and plan.duration == pytest.approx(0.9) and plan.last_frame == 28
    assert plan.describe() == "frames 1–28 at 30 fps: 0.9 s of playback for 0.9 s simulated (real time)"
    fast = export.export_plan(flock_result, fps=24, steps_per_frame=1)
    assert fast.speed == pytest.approx(2.4) and "2.4x real time" in fast.describe()


def test_obj_up_axis(tmp_path, cloth_result):
    y_up = ocp.export_result(cloth_result, "obj", tmp_path / "y", steps_per_frame=6)
    z_up = ocp.export_result(cloth_result, "obj", tmp_path / "z", steps_per_frame=6, up="z")
    for a, b in zip(y_up, z_up, strict=True):
        vy, vz = read_obj(a)[0], read_obj(b)[0]
        np.testing.assert_allclose(vy, _y_up(vz), atol=1e-6)
    with pytest.raises(ValueError, match="up must be one of y, z"):
        ocp.export_result(cloth_result, "obj", tmp_path, up="x")


@pytest.mark.parametrize("which", ["cloth", "flock"])
def test_usd_reads_back_with_pxr(tmp_path, which, cloth_result, flock_result):
    from pxr import Usd, UsdGeom
    result = cloth_result if which == "cloth" else flock_result
    fps = 500 if which == "cloth" else 24  # 0.06 s of cloth, 0.9 s of flock
    (path,) = ocp.export_result(result, "usd", tmp_path, fps=fps, start_frame=1)
    plan = export.export_plan(result, fps=fps, start_frame=1)
    assert plan.n_frames > 10
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == fps and stage.GetFramesPerSecond() == fps
    assert stage.GetStartTimeCode() == 1 and stage.GetEndTimeCode() == plan.last_frame
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    prim = stage.GetPrimAtPath(f"/Root/{result.scenario['name']}")
    geom = UsdGeom.Mesh(prim) if which == "cloth" else UsdGeom.Points(prim)
    assert prim.IsA(UsdGeom.Mesh if which == "cloth" else UsdGeom.Points)
    x = np.zeros(result.x.shape[:2] + (3,))
    x[:, :, :result.x.shape[2]] = result.x
    for frame in (1, 4, plan.last_frame):
        t = (frame - 1) / fps  # simulation time shown at this frame [s]
        s = min(t / result.dt, result.n_steps)
        n = min(int(np.floor(s + 1e-9)), result.n_steps - 1)
        want = (1 - (s - n)) * x[n] + (s - n) * x[n + 1]
        got = np.array(geom.GetPointsAttr().Get(Usd.TimeCode(frame)))
        np.testing.assert_allclose(got, want, atol=1e-6)  # float32
    if which == "cloth":
        np.testing.assert_array_equal(np.array(geom.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), result.faces)
        assert set(geom.GetFaceVertexCountsAttr().Get()) == {3}
    else:
        widths = np.array(geom.GetWidthsAttr().Get())
        assert widths.shape == (result.x.shape[1],) and np.all(widths > 0)


def test_usd_holds_the_obstacles_as_static_meshes(tmp_path, cloth_result):
    import casadi as ca
    from pxr import Usd, UsdGeom

    import models
    torus = models.Torus(center=(0.5, 0.0, 0.4), major_radius=0.2, minor_radius=0.05)
    obstacles = (torus, models.Ground(height=-0.1))
    (path,) = ocp.export_result(cloth_result, "usd", tmp_path, fps=100, obstacles=obstacles)
    stage = Usd.Stage.Open(str(path))
    children = [p.GetName() for p in stage.GetPrimAtPath("/Root/obstacles").GetChildren()]
    assert children == ["obstacle_1__Torus_", "obstacle_2__Ground_"]
    ring = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/obstacles/obstacle_1__Torus_"))
    pts = np.array(ring.GetPointsAttr().Get(), dtype=float)
    x = ca.SX.sym("x", 3)
    phi = ca.Function("phi", [x], [torus.signed_distance(x)])
    assert np.max(np.abs([float(phi(p)) for p in pts])) < 1e-6          # float32 points on the torus
    counts = np.array(ring.GetFaceVertexCountsAttr().Get())
    assert np.all(counts == 4) and len(ring.GetFaceVertexIndicesAttr().Get()) == 4 * counts.size
    ground = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Root/obstacles/obstacle_2__Ground_")).GetPointsAttr().Get())
    assert np.allclose(ground[:, 2], -0.1)
    # the motion is unchanged, and without obstacles there is no obstacles scope
    (plain,) = ocp.export_result(cloth_result, "usd", tmp_path / "plain", fps=100)
    assert not Usd.Stage.Open(str(plain)).GetPrimAtPath("/Root/obstacles").IsValid()
