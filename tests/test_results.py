"""Result files: round trip, no pickle, checksum and version checks, atomic writes."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import scenario_text

import ocp
from ocp._files import atomic_write, to_json
from ocp.export import results
from ocp.scenario import scenario_from_text

TEXT = scenario_text(tables=("[solver]\nmax_iter = 5", "[output]\nfps = 10"))


@pytest.fixture(scope="module")
def scenario():
    return scenario_from_text(TEXT, smoke=False)


@pytest.fixture(scope="module")
def solution(scenario):
    return ocp.solve(scenario.problem, scenario.solver())


def _from_solution(scenario, solution, previous=None):
    return ocp.Result.from_solution(solution, dt=scenario.problem.dt, metadata=scenario.record(),
                                    faces=scenario.faces, previous=previous)


def test_round_trip(tmp_path, scenario, solution):
    r = _from_solution(scenario, solution)
    path = ocp.save_result(r, tmp_path / "result")
    assert path == tmp_path / "result.npz" and path.exists()
    back = ocp.load_result(path)
    for name in ("u", "x", "v", "keyframe_errors", "history", "history_time"):
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name))
    assert back.u.shape == scenario.problem.u_shape
    assert back.objective == pytest.approx(solution.objective)
    assert back.status == solution.status.name and back.solver == "lbfgs"
    assert back.iterations == solution.iterations and back.n_evaluations == solution.n_evaluations
    assert back.dt == 0.1 and back.faces is None
    assert back.scenario["text"] == TEXT and back.scenario["name"] == "tiny"
    assert back.output == {"fps": 10.0, "steps_per_frame": 1, "start_frame": 1.0}
    assert back.sessions[0]["solver"] == "lbfgs"
    assert back.stats["message"]
    # the rebuilt scenario gives the same problem
    again = scenario_from_text(back.scenario["text"], smoke=back.scenario["smoke"])
    np.testing.assert_array_equal(again.problem.parameters, scenario.problem.parameters)


def test_file_holds_no_pickle_and_json_metadata(tmp_path, scenario, solution):
    path = ocp.save_result(_from_solution(scenario, solution), tmp_path / "r.npz")
    with np.load(path, allow_pickle=False) as data:
        kinds = {k: data[k].dtype.kind for k in data.files}
        meta = json.loads(str(data["metadata"]))
    assert "O" not in kinds.values()
    assert meta["format"] == "keyframe-ocp-result" and meta["version"] == results.FORMAT_VERSION
    assert meta["checksum"].startswith("sha256:")
    side = json.loads((tmp_path / "r.json").read_text())
    assert side == meta
    with zipfile.ZipFile(path) as z:
        assert all(not n.endswith(".pkl") for n in z.namelist())


def _rewrite(path: Path, change):
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    change(arrays)
    np.savez(path, **arrays)


def test_damaged_array_is_detected(tmp_path, scenario, solution):
    path = ocp.save_result(_from_solution(scenario, solution), tmp_path / "r.npz")

    def flip(arrays):
        arrays["u"] = arrays["u"].copy()
        arrays["u"].flat[3] += 1e-9

    _rewrite(path, flip)
    with pytest.raises(ValueError, match="checksum mismatch"):
        ocp.load_result(path)


def test_newer_version_and_foreign_files_are_refused(tmp_path, scenario, solution):
    path = ocp.save_result(_from_solution(scenario, solution), tmp_path / "r.npz")

    def bump(arrays):
        meta = json.loads(str(arrays["metadata"]))
        meta["version"] = results.FORMAT_VERSION + 1
        arrays["metadata"] = np.array(json.dumps(meta))

    _rewrite(path, bump)
    with pytest.raises(ValueError, match="newer than this library reads"):
        ocp.load_result(path)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match="not a keyframe result file"):
        ocp.load_result(other)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable result file"):
        ocp.load_result(garbage)
    with pytest.raises(FileNotFoundError):
        ocp.load_result(tmp_path / "missing.npz")


def test_pickled_object_arrays_are_not_loaded(tmp_path):
    bad = tmp_path / "evil.npz"
    np.savez(bad, metadata=np.array([{"format": "keyframe-ocp-result"}], dtype=object))
    with pytest.raises(ValueError):
        ocp.load_result(bad)


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "f.bin"
    target.write_bytes(b"old")
    for exc in (RuntimeError("disk full"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with atomic_write(target) as f:
                f.write(b"partial new content")
                raise exc
        assert target.read_bytes() == b"old"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bin"]  # no temporary left
    with atomic_write(target) as f:
        f.write(b"new")
    assert target.read_bytes() == b"new"


def test_interrupted_save_leaves_previous_result(tmp_path, scenario, solution, monkeypatch):
    r = _from_solution(scenario, solution)
    path = ocp.save_result(r, tmp_path / "r.npz")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(results.np, "savez_compressed", boom)
    with pytest.raises(KeyboardInterrupt):
        ocp.save_result(r, path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "r.npz"]


def test_resumed_result_adds_up(scenario, solution):
    first = _from_solution(scenario, solution)
    again = ocp.solve(scenario.problem, scenario.solver(max_iter=3), u0=first.u)
    both = _from_solution(scenario, again, previous=first)
    assert both.iterations == first.iterations + again.iterations
    assert both.history.size == first.history.size + again.history.size - 1
    assert np.all(np.diff(both.history_time) >= 0)
    assert len(both.sessions) == 2
    assert both.objective <= first.objective + 1e-12


def test_from_controls_simulates(scenario):
    r = ocp.Result.from_controls(scenario.problem, None, metadata=scenario.record(), faces=scenario.faces)
    assert r.status == "SIMULATED" and r.iterations == 0
    np.testing.assert_array_equal(r.u, np.zeros(scenario.problem.u_shape))
    np.testing.assert_allclose(r.x, scenario.problem.simulate().x)
    assert r.objective == pytest.approx(scenario.problem.objective(np.zeros(scenario.problem.u_shape)))


def test_json_clean_handles_numpy_and_nonfinite():
    clean = to_json({"a": np.float32(1.5), "b": np.int64(3), "c": np.array([1, 2]),
                     "d": float("inf"), "e": object(), "f": (np.bool_(True),)})
    assert clean == {"a": 1.5, "b": 3, "c": [1, 2], "d": "inf", "f": [True]}
    json.dumps(clean, allow_nan=False)
