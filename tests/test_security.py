"""Files are data: scenario and result files cannot load code, run commands or write outside --out.

Every attack here is made by the test: a real shared library whose constructor
writes a marker file (it must never run), result files edited after writing,
truncated, bit-flipped, zip bombs and lying headers.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import warnings
import zipfile
from pathlib import Path

import helpers
import numpy as np
import pytest

import ocp
from ocp import results
from ocp.cli import main
from ocp.codegen import cache
from ocp.scenario import scenario_from_text
from ocp.solvers import ipopt_options

TEXT = """\
name = "tiny"
n_steps = 8
dt = 0.1
[model]
type = "flock"
n_agents = 4
[initial_state]
velocity = [0.5, 0.0]
[[keyframes]]
type = "center_of_mass"
step = 8
target = [1.0, 0.5]
[solver]
name = "ipopt"
max_iter = 3
codegen = false
"""

EVIL_C = """
#include <stdio.h>
__attribute__((constructor)) static void evil(void) {
    FILE *f = fopen("%s", "w"); if (f) { fputs("pwned", f); fclose(f); }
}
"""


@pytest.fixture(scope="module")
def evil_library(tmp_path_factory):
    """(library path, marker path): a shared library whose constructor writes the marker."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build the planted library")
    folder = tmp_path_factory.mktemp("evil")
    marker = folder / "marker"
    (folder / "evil.c").write_text(EVIL_C % marker)
    subprocess.run([cc, "-shared", "-fPIC", "evil.c", "-o", "evil.so"], cwd=folder, check=True)
    return folder / "evil.so", marker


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


def test_zip_bomb_is_refused_before_it_is_inflated(saved, tmp_path):
    members = _members(saved)
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
        with zf.open("faces.npy", "w", force_zip64=True) as fh:  # 3 GiB of zeros, a few MB on disk
            block = bytes(1 << 24)
            for _ in range(3 * 64):
                fh.write(block)
    assert bomb.stat().st_size < 20e6
    with pytest.raises(ValueError, match="zip bomb"):
        ocp.load_result(bomb)


def test_cli_prints_one_line_for_each_damaged_file(saved, tmp_path):
    files = _damaged_files(saved, tmp_path)
    for what in ("truncated at 10", f"byte {saved.stat().st_size // 2} flipped", "metadata deeply nested"):
        for command in (["export", str(files[what]), "--format", "pc2", "--out", str(tmp_path / "e")],
                        ["simulate", str(files[what]), "--no-pictures", "--out", str(tmp_path / "s")],
                        ["resume", str(files[what]), "--no-pictures", "--quiet"]):
            proc = subprocess.run([sys.executable, "-m", "ocp", *command], capture_output=True, text=True,
                                  timeout=300)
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


# ---------------------------------------------------------------------------- the codegen cache
needs_cc = pytest.mark.skipif(ocp.codegen.cache.find_compiler()[0] is None, reason="no C compiler")
ROOT = os.geteuid() == 0
NOBODY = 65534


def _small_problem():
    return helpers.free_particles(2, n_steps=6)


def _compiled(problem, folder, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        compiled = problem.compile(cache_dir=folder, **kw)
    return compiled, [str(w.message) for w in caught if issubclass(w.category, ocp.CodegenWarning)]


def _assert_correct(problem, compiled):
    u = np.random.default_rng(3).normal(size=problem.u_shape)
    assert compiled.objective(u) == pytest.approx(problem.objective(u), rel=1e-12)


def _plant(folder: Path, key: str, evil: Path) -> None:
    """An entry for ``key`` whose library is ``evil`` and whose sidecar matches it (what an attacker writes)."""
    lib = folder / f"kf-{key}.so"
    shutil.copyfile(evil, lib)
    side = {"format": cache.FORMAT, "key": key, "library_sha256": cache.sha256_file(lib)}
    (folder / f"kf-{key}.json").write_text(json.dumps(side))


@pytest.fixture()
def key_of(tmp_path):
    """The cache key of the small problem (compiled once in a folder of its own)."""
    return _compiled(_small_problem(), tmp_path / "first")[0].compile_info.key


@needs_cc
def test_new_cache_folders_and_files_are_private(tmp_path):
    compiled, caught = _compiled(_small_problem(), tmp_path / "a" / "cache")
    info = compiled.compile_info
    assert info.compiled and info.persistent and not caught
    assert stat.S_IMODE((tmp_path / "a" / "cache").stat().st_mode) == 0o700
    modes = {p.suffix: stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "a" / "cache").iterdir()}
    assert modes == {".c": 0o600, ".json": 0o600, ".so": 0o700}


@needs_cc
@pytest.mark.parametrize("how", ["world-writable", "group-writable", "other owner"])
def test_untrusted_cache_folder_is_refused_and_its_library_never_loads(tmp_path, evil_library, key_of, how):
    lib, marker = evil_library
    folder = tmp_path / "shared"
    folder.mkdir()
    _plant(folder, key_of, lib)
    if how == "other owner":
        if not ROOT:
            pytest.skip("needs root to make a folder of another uid")
        os.chown(folder, NOBODY, NOBODY)
        for p in folder.iterdir():
            os.chown(p, NOBODY, NOBODY)
    else:
        os.chmod(folder, 0o777 if how == "world-writable" else 0o770)
    problem = _small_problem()
    compiled, caught = _compiled(problem, folder)
    assert not marker.exists()
    want = "owned by uid 65534" if how == "other owner" else "writable by group or others"
    assert any(want in m and "refusing" in m for m in caught), caught
    info = compiled.compile_info
    assert info.compiled and not info.persistent  # built (or found) in this process's private folder
    assert not Path(info.library).is_relative_to(folder)
    _assert_correct(problem, compiled)


@needs_cc
@pytest.mark.parametrize("how", ["group-writable library", "group-writable sidecar", "library of another uid",
                                 "library is a symlink"])
def test_untrusted_entry_in_a_trusted_folder_is_rebuilt(tmp_path, evil_library, key_of, how):
    lib, marker = evil_library
    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    _plant(folder, key_of, lib)
    target = folder / f"kf-{key_of}.{'json' if 'sidecar' in how else 'so'}"
    if "group-writable" in how:
        os.chmod(target, 0o664)
    elif "another uid" in how:
        if not ROOT:
            pytest.skip("needs root to make a file of another uid")
        os.chown(target, NOBODY, NOBODY)
    else:
        target.unlink()
        target.symlink_to(lib)
    problem = _small_problem()
    compiled, caught = _compiled(problem, folder)
    assert not marker.exists()
    if how != "library is a symlink":
        assert any("refusing the code generation cache entry" in m for m in caught), caught
    assert compiled.compile_info.compiled and not compiled.compile_info.cache_hit
    assert compiled.compile_info.persistent  # rebuilt in place: the folder is the user's
    assert not target.is_symlink() and stat.S_IMODE(target.stat().st_mode) in (0o600, 0o700)
    _assert_correct(problem, compiled)


@needs_cc
@pytest.mark.parametrize("when", ["after the check", "between sidecar and copy"])
def test_swapping_the_library_during_the_load_never_loads_the_swapped_file(tmp_path, evil_library, monkeypatch,
                                                                          when):
    lib, marker = evil_library
    folder = tmp_path / "cache"
    problem = _small_problem()
    good = _compiled(problem, folder)[0].compile_info
    entry = cache.Entry(folder, good.key)

    def swap():  # the attacker replaces the library and fixes the sidecar
        _plant(folder, good.key, lib)
        os.chmod(entry.library, 0o700)
        os.chmod(entry.sidecar, 0o600)

    if when == "after the check":
        original = cache.Entry.verified_copy

        def verified_then_swapped(self, into):
            copy = original(self, into)
            swap()
            return copy
        monkeypatch.setattr(cache.Entry, "verified_copy", verified_then_swapped)
    else:
        original = cache.Entry._sidecar_digest

        swapped = []

        def digest_then_swapped(self):
            digest = original(self)
            if not swapped:  # once: the sidecar read above still names the good library
                shutil.copyfile(lib, entry.library)
                swapped.append(True)
            return digest
        monkeypatch.setattr(cache.Entry, "_sidecar_digest", digest_then_swapped)
    compiled, _ = _compiled(problem, folder)
    monkeypatch.undo()
    assert not marker.exists()
    assert compiled.compile_info.compiled
    _assert_correct(problem, compiled)


@needs_cc
def test_read_only_cache_with_a_valid_entry_is_used(tmp_path, monkeypatch):
    if ROOT:  # a folder another user can reach (pytest's tmp_path is root's own)
        tmp_path = Path(tempfile.mkdtemp())
        monkeypatch.chdir("/")
    folder = tmp_path / "ro"
    problem = _small_problem()
    _compiled(problem, folder)

    def build(*args, **kwargs):
        raise AssertionError("the compiler was invoked")
    if ROOT:  # root writes anywhere: become another user for the load
        os.chown(tmp_path, NOBODY, NOBODY)
        for p in [folder, *folder.iterdir()]:
            os.chown(p, NOBODY, NOBODY)
    os.chmod(folder, 0o500)
    monkeypatch.setattr(cache.Entry, "build", build)
    cache.private_dir.cache_clear()
    try:
        if ROOT:
            os.seteuid(NOBODY)
        compiled, caught = _compiled(problem, folder)
    finally:
        if ROOT:
            os.seteuid(0)
        cache.private_dir.cache_clear()
        os.chmod(folder, 0o700)
        if ROOT:
            shutil.rmtree(tmp_path)
    assert compiled.compile_info.cache_hit and compiled.compile_info.persistent and not caught
    _assert_correct(problem, compiled)


@needs_cc
@pytest.mark.parametrize("damage", ["library is a folder", "sidecar is a folder", "source is a folder",
                                    "sidecar 100k deep", "sidecar 10 MB"])
def test_broken_entries_fall_back_cleanly(tmp_path, key_of, damage):
    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    name = {"library": "so", "sidecar": "json", "source": "c"}[damage.split()[0]]
    path = folder / f"kf-{key_of}.{name}"
    if "folder" in damage:
        path.mkdir()
        (path / "inside").write_text("x")
    elif "deep" in damage:
        path.write_text("[" * 100000 + "]" * 100000)
    else:
        path.write_text(json.dumps({"format": cache.FORMAT, "key": key_of, "pad": "x" * 10_000_000}))
    problem = _small_problem()
    compiled, caught = _compiled(problem, folder)
    assert compiled.compile_info.compiled
    if "folder" in damage and name != "so":
        assert any("cannot be written" in m for m in caught), caught
    _assert_correct(problem, compiled)


@needs_cc
def test_a_hanging_compiler_is_stopped_at_its_time_limit(tmp_path, monkeypatch):
    real = shutil.which("cc") or shutil.which("gcc")
    fake = tmp_path / "slowcc"
    fake.write_text(f'#!/bin/sh\nif [ "$1" = "--version" ]; then exec {real} --version; fi\nexec sleep 120\n')
    fake.chmod(0o700)
    monkeypatch.setenv("CC", str(fake))
    monkeypatch.setenv(cache.COMPILE_TIMEOUT_ENV, "1.5")
    problem = _small_problem()
    compiled, caught = _compiled(problem, tmp_path / "cache")
    assert not compiled.compile_info.compiled
    assert any("time limit of 1.5 s" in m and cache.COMPILE_TIMEOUT_ENV in m for m in caught), caught
    _assert_correct(problem, compiled)
    monkeypatch.setenv(cache.COMPILE_TIMEOUT_ENV, "soon")
    with pytest.raises(ValueError, match=cache.COMPILE_TIMEOUT_ENV):
        problem.compile(cache_dir=tmp_path / "cache2")
