"""Exports read back by readers written here from each format's specification
(not with the writer's code), checked against the trajectory."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

import ocp
from ocp import export
from ocp.scenario import scenario_from_text

FLOCK = """\
name = "flock4"
n_steps = 9
dt = 0.1
[model]
type = "flock"
n_agents = 5
[initial_state]
velocity = [0.5, 0.2]
[[keyframes]]
type = "center_of_mass"
step = 9
target = [1.0, 0.5]
[output]
fps = 30
steps_per_frame = 2
"""

CLOTH = """\
name = "cloth3"
n_steps = 6
dt = 0.01
[model]
type = "cloth"
rows = 3
cols = 4
[[keyframes]]
type = "state"
step = 6
particles = { rows = [-1] }
offset = [0.0, 0.1, 0.0]
"""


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


def _frames(x, spf):
    """Frame k is step k·spf; 2-D gets z = 0 (written by the test, independent of the exporter)."""
    steps = list(range(0, x.shape[0], spf))
    out = np.zeros((len(steps), x.shape[1], 3))
    out[:, :, :x.shape[2]] = x[steps]
    return out


# ---------------------------------------------------------------------------- tests
def test_pc2_header_and_positions(tmp_path, flock_result):
    (path,) = ocp.export_result(flock_result, "pc2", tmp_path)
    assert path.suffix == ".pc2"
    got = read_pc2(path)
    assert got["magic"] == b"POINTCACHE2\0"
    assert path.read_bytes()[12:16] == b"\x01\x00\x00\x00"  # int32 1, little-endian
    assert got["version"] == 1 and got["points"] == 5
    assert got["start"] == 1.0 and got["rate"] == 1.0
    want = _frames(flock_result.x, 2)  # steps_per_frame = 2 from [output]
    assert got["samples"] == want.shape[0] == 5  # steps 0, 2, 4, 6, 8
    np.testing.assert_allclose(got["positions"], want, rtol=1e-6, atol=1e-6)
    assert np.all(got["positions"][:, :, 2] == 0)


def test_mdd_header_times_and_positions(tmp_path, flock_result):
    (path,) = ocp.export_result(flock_result, "mdd", tmp_path, fps=24, steps_per_frame=3)
    got = read_mdd(path)
    want = _frames(flock_result.x, 3)
    assert path.read_bytes()[:4] == struct.pack(">i", want.shape[0])  # big-endian
    assert got["frames"] == want.shape[0] == 4 and got["points"] == 5
    np.testing.assert_allclose(got["times"], np.arange(4) / 24, rtol=1e-6)
    np.testing.assert_allclose(got["positions"], want, rtol=1e-6, atol=1e-6)


def test_obj_sequence_of_a_flock_is_points(tmp_path, flock_result):
    paths = ocp.export_result(flock_result, "obj", tmp_path, steps_per_frame=1)
    want = _frames(flock_result.x, 1)
    assert len(paths) == want.shape[0] == 10
    assert [p.name for p in paths[:2]] == ["flock4_0001.obj", "flock4_0002.obj"]
    for k, path in enumerate(paths):
        verts, faces, points = read_obj(path)
        np.testing.assert_allclose(verts, want[k], rtol=1e-6, atol=1e-6)
        assert faces.size == 0
        np.testing.assert_array_equal(points, np.arange(1, 6))


def test_obj_sequence_of_a_cloth_has_its_faces(tmp_path, cloth_result):
    paths = ocp.export_result(cloth_result, "obj", tmp_path, steps_per_frame=2, start_frame=0)
    want = _frames(cloth_result.x, 2)
    assert len(paths) == want.shape[0] == 4 and paths[0].name == "cloth3_0000.obj"
    for k, path in enumerate(paths):
        verts, faces, points = read_obj(path)
        np.testing.assert_allclose(verts, want[k], rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(faces - 1, cloth_result.faces)
        assert points.size == 0


def test_pc2_and_mdd_of_a_cloth(tmp_path, cloth_result):
    want = _frames(cloth_result.x, 1)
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
        np.testing.assert_array_equal(d["faces"], cloth_result.faces)
        assert float(d["fps"]) == 10 and float(d["dt"]) == 0.01


def test_default_fps_is_the_scenarios(tmp_path, flock_result):
    got = read_mdd(ocp.export_result(flock_result, "mdd", tmp_path)[0])
    np.testing.assert_allclose(got["times"][1], 1 / 30, rtol=1e-6)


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
