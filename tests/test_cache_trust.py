"""The codegen cache trusts no one but the user: owner and mode checks, private files, the
library loaded from a verified private copy, read-only caches, broken entries and a hanging
compiler. The planted library (tests/helpers.py) writes a marker file if it is ever loaded."""

from __future__ import annotations

import json
import os
import shutil
import stat
import tempfile
import warnings
from pathlib import Path

import helpers
import numpy as np
import pytest

import ocp
from ocp.codegen import cache


@pytest.fixture(scope="module")
def evil_library(tmp_path_factory):
    """(library path, marker path): a shared library whose constructor writes the marker."""
    return helpers.planted_library(tmp_path_factory.mktemp("evil"))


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


@needs_cc
def test_a_compiler_writing_garbage_is_named(tmp_path, monkeypatch):
    fake = tmp_path / "garbagecc"
    real = shutil.which("cc") or shutil.which("gcc")
    # answers --version like a compiler, then writes text where the library should be
    fake.write_text(f'#!/bin/sh\nif [ "$1" = "--version" ]; then exec {real} --version; fi\n'
                    'while [ "$1" != "-o" ]; do shift; done; echo "not a library" > "$2"\n')
    fake.chmod(0o700)
    monkeypatch.setenv("CC", str(fake))
    with pytest.raises(ocp.codegen.CompileError, match="not a loadable library"):
        _small_problem().compile(cache_dir=tmp_path / "cache")


@needs_cc
def test_missing_parent_folders_are_created_private(tmp_path):
    compiled, _ = _compiled(_small_problem(), tmp_path / "p" / "q" / "cache")
    assert compiled.compile_info.persistent
    for folder in (tmp_path / "p", tmp_path / "p" / "q", tmp_path / "p" / "q" / "cache"):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700
