"""Files are data: scenario and result files cannot load code, run commands or write outside --out.

Every attack here is made by the test: a real shared library whose constructor
writes a marker file (it must never run), result files edited after writing,
truncated, bit-flipped, zip bombs and lying headers.
"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import helpers
import numpy as np
import pytest
from helpers import scenario_text

import ocp
from ocp.cli import main
from ocp.export import result_file, results
from ocp.scenario import scenario_from_text
from ocp.solvers import ipopt_options

TEXT = scenario_text(tables=('[solver]\nname = "ipopt"\nmax_iter = 3\ncodegen = false',))

@pytest.fixture(scope="module")
def evil_library(tmp_path_factory):
    """(library path, marker path): a shared library whose constructor writes the marker."""
    return helpers.planted_library(tmp_path_factory.mktemp("evil"))


def _with_ipopt_options(options: str) -> str:
    return TEXT + f"[solver.ipopt]\noptions = {options}\n"


# ---------------------------------------------------------------------------- IPOPT options
@pytest.mark.parametrize("key", ["hsllib", "pardisolib", "output_file", "option_file_name"])
def test_scenario_cannot_set_dangerous_ipopt_options(tmp_path, evil_library, key):
    lib, marker = evil_library
    value = str(lib) if key.endswith("lib") else str(tmp_path / "victim")
    text = _with_ipopt_options(f'{{ linear_solver = "mumps", {key} = "{value}" }}')
    with pytest.raises(ValueError, match=rf"line 18: solver 'ipopt'.*{key}.*not allowed"):
        scenario_from_text(text)
    assert not marker.exists() and not (tmp_path / "victim").exists()


@pytest.mark.parametrize("options, word", [
    ({"casadi.jit": True}, "CasADi's nlpsol options"),
    ({"jit": True}, "not on the list"),
    ({"ipopt.hsllib": "/x.so"}, "native code"),
    ({"linear_solver": "ma27"}, "must be one of"),
    ({"some_new_option": 1}, "not on the list"),
    ({"tol": "1e-3"}, "a real > 0"),
    ({"tol": float("nan")}, "a real > 0"),
    ({"max_iter": 2.5}, "an integer"),
    ({"max_iter": True}, "an integer"),
    ({"mu_strategy": "fast"}, "must be one of"),
])
def test_api_refuses_what_is_not_on_the_allow_list(options, word):
    key = next(iter(options)).rpartition(".")[2]
    with pytest.raises((ValueError, TypeError), match=key) as info:
        ocp.Ipopt(options=options)
    assert word in str(info.value)


def test_allowed_options_reach_ipopt_and_both_shipped_linear_solvers_agree():
    problem = scenario_from_text(TEXT).problem
    sols = {ls: ocp.solve(problem, ocp.Ipopt(codegen=False, max_iter=50, tol=1e-10,
                                             options={"linear_solver": ls, "mu_strategy": "adaptive",
                                                      "ipopt.acceptable_iter": 5}))
            for ls in ipopt_options.LINEAR_SOLVERS}
    assert all(s.status is ocp.Status.CONVERGED for s in sols.values())
    np.testing.assert_allclose(sols["mumps"].u, sols["spral"].u, rtol=1e-6, atol=1e-8)
    # the option really reached IPOPT: an iteration limit from options stops it
    capped = ocp.solve(problem, ocp.Ipopt(codegen=False, max_iter=50, options={"max_iter": 1}))
    assert capped.status is ocp.Status.MAX_ITERATIONS and capped.iterations == 1


def test_resume_of_a_result_whose_scenario_sets_hsllib_loads_nothing(tmp_path, evil_library):
    lib, marker = evil_library
    scenario = scenario_from_text(TEXT)
    record = scenario.record()
    # an attacker who writes the file can recompute the checksum: the allow-list must still hold
    record["scenario"]["text"] = _with_ipopt_options(f'{{ linear_solver = "ma27", hsllib = "{lib}" }}')
    result = ocp.Result.from_controls(scenario.problem, None, metadata=record, solver="ipopt")
    path = ocp.save_result(result, tmp_path / "shared.npz")
    assert main(["resume", str(path), "--quiet", "--no-pictures"]) == 1
    assert not marker.exists()


# ---------------------------------------------------------------------------- result files
@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    scenario = scenario_from_text(TEXT)
    result = ocp.Result.from_controls(scenario.problem, np.full(scenario.problem.u_shape, 0.1),
                                      metadata=scenario.record(), solver="ipopt")
    return ocp.save_result(result, tmp_path_factory.mktemp("saved") / "result.npz")


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


def _write(path: Path, members: dict[str, bytes], compression=zipfile.ZIP_DEFLATED) -> Path:
    with zipfile.ZipFile(path, "w", compression) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _npy(array) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _edit(saved: Path, out: Path, change, *, rehash: bool = False) -> Path:
    """A copy of ``saved`` with its metadata changed by ``change(meta)`` (checksum recomputed if rehash)."""
    members = _members(saved)
    meta = json.loads(str(np.load(io.BytesIO(members["metadata.npy"]))))
    arrays = {k[:-4]: np.load(io.BytesIO(v)) for k, v in members.items() if k != "metadata.npy"}
    change(meta, arrays)
    if rehash:
        meta["checksum"] = results.checksum(arrays, meta)
    members = {f"{k}.npy": _npy(v) for k, v in arrays.items()}
    members["metadata.npy"] = _npy(np.array(json.dumps(meta)))
    return _write(out, members)


@pytest.mark.parametrize("field, value", [
    ("dt", 0.2), ("status", "CONVERGED"), ("objective", 0.0), ("solver", "lbfgs"),
    ("scenario.name", "../../../x"), ("scenario.text", TEXT.replace("dt = 0.1", "dt = 0.05")),
    ("output.fps", 99.0),
])
def test_any_edited_metadata_is_refused(saved, tmp_path, field, value):
    def change(meta, arrays):
        *outer, key = field.split(".")
        (meta[outer[0]] if outer else meta)[key] = value
    path = _edit(saved, tmp_path / "t.npz", change)
    with pytest.raises(ValueError, match="checksum mismatch.*tampered"):
        ocp.load_result(path)


@pytest.mark.parametrize("field, value, message", [
    ("dt", "nan", "dt must be"), ("dt", -1.0, "dt must be"), ("dt", 0, "dt must be"),
    ("status", "HACKED", "status must be one of"), ("version", True, "version must be a positive integer"),
    ("iterations", -3, "iterations must be"), ("scenario", [1], "scenario must be"),
    ("output", "x", "output must be"), ("dt", None, "dt must be"),
])
def test_rehashed_metadata_is_still_validated(saved, tmp_path, field, value, message):
    def change(meta, arrays):
        meta[field] = value
    path = _edit(saved, tmp_path / "t.npz", change, rehash=True)
    with pytest.raises(ValueError, match=message):
        ocp.load_result(path)


@pytest.mark.parametrize("key", ["dt", "objective", "status", "solver", "iterations"])
def test_missing_metadata_keys_are_named(saved, tmp_path, key):
    path = _edit(saved, tmp_path / "t.npz", lambda meta, arrays: meta.pop(key), rehash=True)
    with pytest.raises(ValueError, match=f"missing keys.*{key}"):
        ocp.load_result(path)


@pytest.mark.parametrize("change, message", [
    (lambda a: a.update(u=a["u"].astype(complex)), "'u' must hold real floats"),
    (lambda a: a.update(u=a["u"] > 0), "'u' must hold real floats"),
    (lambda a: a.update(v=a["v"][:-1]), "must have the same shape"),
    (lambda a: a.update(x=a["x"][:, :2], v=a["v"][:, :2]), "does not match the arrays"),
    (lambda a: a.update(keyframe_errors=np.zeros(5)), "keyframe_errors"),
    (lambda a: a.update(history_time=np.zeros(7)), "same length"),
    (lambda a: a.pop("x"), "lacks arrays"),
])
def test_inconsistent_arrays_are_refused(saved, tmp_path, change, message):
    path = _edit(saved, tmp_path / "t.npz", lambda meta, arrays: change(arrays), rehash=True)
    with pytest.raises(ValueError, match=message):
        ocp.load_result(path)


def _damaged_files(saved: Path, folder: Path) -> dict[str, Path]:
    data = saved.read_bytes()
    files = {}
    for cut in (10, len(data) // 2, len(data) - 1, len(data) - 22):
        files[f"truncated at {cut}"] = folder / f"cut{cut}.npz"
        files[f"truncated at {cut}"].write_bytes(data[:cut])
    for at in (40, len(data) // 3, len(data) // 2, len(data) - 30):
        flipped = bytearray(data)
        flipped[at] ^= 0xFF
        files[f"byte {at} flipped"] = folder / f"flip{at}.npz"
        files[f"byte {at} flipped"].write_bytes(bytes(flipped))
    members = _members(saved)
    header = _npy(np.zeros(1))
    lying = header.replace(b"(1,)", b"(1000000000000,)".ljust(len(b"(1,)")))  # a header claiming 10^12
    members_lying = dict(members, **{"u.npy": header[:10] + lying[10:]})
    files["header claiming 10^12 elements"] = _write(folder / "lying.npz", members_lying)
    files["metadata not JSON"] = _write(folder / "nojson.npz", dict(members, **{"metadata.npy": _npy(np.array("{x"))}))
    files["metadata a list"] = _write(folder / "list.npz", dict(members, **{"metadata.npy": _npy(np.array("[1]"))}))
    files["metadata deeply nested"] = _write(folder / "deep.npz", dict(
        members, **{"metadata.npy": _npy(np.array("[" * 200000 + "]" * 200000))}))
    files["metadata 100 levels"] = _write(folder / "deep100.npz", dict(
        members, **{"metadata.npy": _npy(np.array('{"a":' * 100 + "1" + "}" * 100))}))
    files["metadata a number array"] = _write(folder / "num.npz", dict(members, **{"metadata.npy": _npy(np.zeros(2))}))
    files["a directory"] = folder / "dir.npz"
    files["a directory"].mkdir()
    (files["a directory"] / "result.npz").mkdir()
    files["a foreign member"] = _write(folder / "foreign.npz", dict(members, **{"evil.sh": b"rm -rf /"}))
    return files


def test_damaged_files_give_one_clear_value_error(saved, tmp_path):
    for what, path in _damaged_files(saved, tmp_path).items():
        with pytest.raises(ValueError) as info:
            ocp.load_result(path)
        assert str(path) in str(info.value), what


def test_zip_bomb_is_refused_before_it_is_inflated(saved, tmp_path, monkeypatch):
    members = _members(saved)
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
        with zf.open("faces.npy", "w", force_zip64=True) as fh:  # 320 MiB of zeros in under 2 MB
            block = bytes(1 << 24)
            for _ in range(20):
                fh.write(block)
    assert bomb.stat().st_size < 2e6
    # the same mechanism refuses a 4 GiB bomb under the default 2 GiB limit; a small limit keeps the test quick
    monkeypatch.setenv(result_file.MAX_RESULT_BYTES_ENV, str(256 << 20))
    with pytest.raises(ValueError, match="zip bomb"):
        ocp.load_result(bomb)
    monkeypatch.setenv(result_file.MAX_RESULT_BYTES_ENV, "many")
    with pytest.raises(ValueError, match="OCP_MAX_RESULT_BYTES"):
        ocp.load_result(bomb)


def test_cli_prints_one_line_for_each_damaged_file(saved, tmp_path):
    files = _damaged_files(saved, tmp_path)
    cases = [("truncated at 10", ["export", "--format", "pc2", "--out", str(tmp_path / "e")]),
             (f"byte {saved.stat().st_size // 2} flipped", ["simulate", "--no-pictures", "--out", str(tmp_path / "s")]),
             ("metadata deeply nested", ["resume", "--no-pictures", "--quiet"])]
    for what, (command, *options) in cases:
        proc = subprocess.run([sys.executable, "-m", "ocp", command, str(files[what]), *options],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 1, (what, command, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "error: " in lines[0] and str(files[what]) in lines[0], proc.stderr


def test_version_1_files_still_load(saved, tmp_path):
    def to_v1(meta, arrays):
        meta["version"] = 1
        meta["checksum"] = results.checksum(arrays)  # version 1: arrays only
    back = ocp.load_result(_edit(saved, tmp_path / "v1.npz", to_v1))
    np.testing.assert_array_equal(back.u, ocp.load_result(saved).u)
    assert back.dt == 0.1
    # … and are validated like any other
    with pytest.raises(ValueError, match="status must be"):
        ocp.load_result(_edit(saved, tmp_path / "v1bad.npz",
                              lambda meta, arrays: (to_v1(meta, arrays), meta.update(status="HACKED"))))


# ---------------------------------------------------------------------------- names become paths
@pytest.mark.parametrize("name", ["../../../x", "/tmp/abs", "..", ".", "a/b", "x" * 300, "", "a\\b\0c"])
def test_names_from_files_never_escape_the_output_folder(saved, tmp_path, name):
    path = _edit(saved, tmp_path / "n.npz", lambda meta, arrays: meta["scenario"].update(name=name), rehash=True)
    result = ocp.load_result(path)
    out = tmp_path / "deep" / "out"
    for fmt in ocp.export.FORMATS:
        for written in ocp.export.export_result(result, fmt, out):
            assert written.resolve().parent in (out.resolve(), *out.resolve().glob("*_obj"))
            assert written.resolve().is_relative_to(out.resolve()), written
            assert len(written.name) < 200
    assert sorted(p.name for p in tmp_path.iterdir()) == ["deep", "n.npz"]


def test_resume_names_the_scenario_it_continues_and_refuses_a_mismatched_one(saved, tmp_path):
    target = tmp_path / "r.npz"
    shutil.copy(saved, target)
    proc = subprocess.run([sys.executable, "-m", "ocp", "resume", str(target), "--no-pictures", "--max-iter", "1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "scenario 'tiny'" in proc.stderr and "run again from the text stored in the result" in proc.stderr
    # the stored text says dt = 0.05, the trajectory was made with dt = 0.1: a forged file
    forged = _edit(saved, tmp_path / "f.npz", lambda meta, arrays: meta["scenario"].update(
        text=TEXT.replace("dt = 0.1", "dt = 0.05")), rehash=True)
    assert main(["resume", str(forged), "--quiet", "--no-pictures"]) == 1
