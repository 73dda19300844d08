"""Generated C (ocp.codegen): equality with the virtual machine, the cache, fallbacks, the export.

Every test builds in a temporary cache folder (``OCP_CACHE_DIR``), never in the
user's cache. Problems are small so each compile takes well under a second.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import helpers
import numpy as np
import pytest
from helpers import offset_flock as flock_problem

import ocp
from ocp import codegen
from ocp.codegen import cache as _cache

REPO = Path(__file__).resolve().parents[1]
HAVE_CC = _cache.find_compiler()[0] is not None
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler (cc, gcc, clang or $CC)")
RTOL = 1e-12  # the default flags keep the VM's operation order; observed differences are exactly zero


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory):
    """One cache folder for the tests that do not care about its state (saves compiles)."""
    return tmp_path_factory.mktemp("codegen-cache")


@pytest.fixture(autouse=True)
def _isolated_cache(shared_cache, monkeypatch):
    monkeypatch.setenv(codegen.CACHE_ENV, str(shared_cache))


def free_problem():
    return helpers.free_particles(3)


def cloth_problem(**params):
    return helpers.cloth(3, 10, **params)


def codegen_functions():
    return ("simulate", "objective", "objective_gradient", "keyframe_errors")


def random_u(problem, seed=0, scale=0.5):
    return scale * np.random.default_rng(seed).normal(size=problem.u_shape)


def assert_same_numbers(a, b, u, rtol=RTOL):
    """a and b evaluate φ, dφ/du, the rollout and the keyframe errors alike."""
    fa, ga = a.objective_and_gradient(u)
    fb, gb = b.objective_and_gradient(u)
    np.testing.assert_allclose(fb, fa, rtol=rtol, atol=0)
    np.testing.assert_allclose(gb, ga, rtol=rtol, atol=rtol * np.max(np.abs(ga)))
    np.testing.assert_allclose(b.objective(u), a.objective(u), rtol=rtol, atol=0)
    ta, tb = a.simulate(u), b.simulate(u)
    np.testing.assert_allclose(tb.x, ta.x, rtol=rtol, atol=rtol * np.max(np.abs(ta.x)))
    np.testing.assert_allclose(tb.v, ta.v, rtol=rtol, atol=rtol * np.max(np.abs(ta.v)))
    np.testing.assert_allclose(b.keyframe_errors(u), a.keyframe_errors(u), rtol=rtol, atol=1e-15)


def forbid_compiler(monkeypatch):
    def build(*args, **kwargs):
        raise AssertionError("the compiler was invoked")

    monkeypatch.setattr(_cache.Entry, "build", build)


def copy_entry(info, folder: Path):
    folder.mkdir(parents=True, exist_ok=True)
    for path in Path(info.library).parent.glob(f"kf-{info.key}.*"):
        shutil.copy2(path, folder / path.name)
    return folder / Path(info.library).name


# ---------------------------------------------------------------------------- equality
@needs_cc
@pytest.mark.parametrize("make", [free_problem, flock_problem, cloth_problem,
                                  lambda: cloth_problem(integrator="implicit_euler", linear_solver="ldl")],
                         ids=["free", "flock", "cloth", "cloth-implicit"])
def test_compiled_equals_interpreter(make):
    problem = make()
    compiled = problem.compile()
    assert compiled.compile_info.compiled
    assert all(getattr(compiled.functions, k).class_name() == "External" for k in codegen_functions())
    assert_same_numbers(problem, compiled, random_u(problem))
    assert_same_numbers(problem, compiled, np.zeros(problem.u_shape))


@needs_cc
def test_native_flags_agree_to_round_off_and_change_the_key():
    problem = flock_problem()
    default = problem.compile()
    native = problem.compile(flags="-O3 -march=native")
    assert native.compile_info.key != default.compile_info.key
    assert native.compile_info.flags[:2] == ("-O3", "-march=native")
    assert_same_numbers(problem, native, random_u(problem), rtol=1e-10)


# ---------------------------------------------------------------------------- parameters
@needs_cc
def test_parameters_are_inputs_not_constants(monkeypatch):
    a = flock_problem(target_offset=1.0)
    b = flock_problem(target_offset=-2.0).replace(alpha=0.5, x0=a.x0 + 0.3)
    assert codegen.generate_source(a) == codegen.generate_source(b)
    ca_ = a.compile()
    forbid_compiler(monkeypatch)
    cb = b.compile()
    assert cb.compile_info.cache_hit and cb.compile_info.key == ca_.compile_info.key
    u = random_u(a)
    assert_same_numbers(a, ca_, u)
    assert_same_numbers(b, cb, u)
    assert abs(ca_.objective(u) - cb.objective(u)) > 1e-3 * abs(ca_.objective(u))


def test_structure_changes_the_source():
    assert codegen.generate_source(flock_problem(n_steps=15)) != codegen.generate_source(flock_problem(n_steps=16))


# ---------------------------------------------------------------------------- cache
@needs_cc
def test_unchanged_problem_never_recompiles(tmp_path, monkeypatch):
    monkeypatch.setenv(codegen.CACHE_ENV, str(tmp_path))
    first = flock_problem().compile()
    assert not first.compile_info.cache_hit and first.compile_info.time_compile > 0
    lib = Path(first.compile_info.library)
    assert lib.parent == tmp_path
    stat = lib.stat()
    forbid_compiler(monkeypatch)
    again = flock_problem().compile()  # a new but identical problem
    assert again.compile_info.cache_hit and again.compile_info.time_compile == 0
    assert lib.stat().st_mtime_ns == stat.st_mtime_ns and lib.stat().st_ino == stat.st_ino
    assert again.compile() is again  # a compiled problem stays as it is
    assert again.compile(flags=codegen.DEFAULT_FLAGS).compile_info.cache_hit  # recompiled from its original: a hit
    meta = json.loads(lib.with_suffix(".json").read_text())
    assert meta["key"] == first.compile_info.key and meta["library_sha256"] == _cache.sha256_file(lib)


@needs_cc
def test_cache_dir_argument_and_xdg(tmp_path, monkeypatch):
    monkeypatch.delenv(codegen.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert codegen.default_cache_dir() == tmp_path / "xdg" / "keyframe-ocp" / "codegen"
    compiled = free_problem().compile(cache_dir=tmp_path / "explicit")
    assert Path(compiled.compile_info.library).parent == tmp_path / "explicit"


_WORKER = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    barrier = Path(sys.argv[1]) if sys.argv[1] else None
    import numpy as np, models, ocp
    from ocp.codegen import cache
    if barrier is not None:
        # a barrier the test controls: each process, once inside the build (it has missed the
        # cache and written the source), says so and waits until the other one is there too, so
        # that both compile into the same entry at once whatever the machine's load
        real = cache.run_compiler
        def run_compiler_together(*args, **kwargs):
            (barrier / f"ready-{os.getpid()}").touch()
            deadline = time.monotonic() + 300  # a hang guard only
            while len(list(barrier.glob("ready-*"))) < 2:
                if time.monotonic() > deadline:
                    sys.exit("the other process never reached the build")
                time.sleep(0.01)
            return real(*args, **kwargs)
        cache.run_compiler = run_compiler_together
    model = models.Flock(7)
    x0, v0 = model.initial_state()
    problem = ocp.KeyframeProblem(model, x0, v0, 13, 0.05, [ocp.StateKeyframe(step=13, x=x0 + 1)])
    compiled = problem.compile()
    u = np.linspace(-1, 1, problem.n_controls)
    assert abs(compiled.objective(u) - problem.objective(u)) <= 1e-12 * abs(problem.objective(u))
    print(compiled.compile_info.cache_hit, compiled.compile_info.key, repr(compiled.objective(u)))
""")


def _spawn(barrier, cache):
    env = dict(os.environ, **{codegen.CACHE_ENV: str(cache)})
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return subprocess.Popen([sys.executable, "-c", _WORKER, str(barrier or "")], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@needs_cc
def test_two_processes_compiling_at_once_both_succeed(tmp_path):
    cache_dir, barrier = tmp_path / "cache", tmp_path / "barrier"
    barrier.mkdir()
    procs = [_spawn(barrier, cache_dir) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err
    assert len(list(barrier.glob("ready-*"))) == 2  # both were inside the build at the same time
    lines = [out.split() for out, _ in outs]
    assert lines[0][1:] == lines[1][1:]  # same key, same objective
    assert (lines[0][0], lines[1][0]) == ("False", "False")  # both compiled, into the one entry
    key = lines[0][1]
    assert _cache.Entry(cache_dir, key).verified()
    assert not list(cache_dir.glob(".*.tmp*"))  # no temporary file left behind
    # and a third process now finds it
    out, err = _spawn(None, cache_dir).communicate(timeout=300)
    assert out.split()[0] == "True", err


@needs_cc
@pytest.mark.parametrize("damage", ["garbage", "truncated", "foreign", "sidecar", "no-sidecar"])
def test_damaged_entry_is_rebuilt_not_loaded(damage, tmp_path):
    problem = flock_problem()
    good = problem.compile().compile_info
    # damage a copy (a library already loaded in this process must not be overwritten in place)
    lib = copy_entry(good, tmp_path)
    sidecar = lib.with_suffix(".json")
    if damage == "garbage":
        lib.write_bytes(b"\x7fELF not really a library" * 100)
    elif damage == "truncated":
        lib.write_bytes(lib.read_bytes()[:1000])
    elif damage == "foreign":  # a valid library of another problem, same function names
        other = free_problem().compile().compile_info
        shutil.copyfile(other.library, lib)
    elif damage == "sidecar":
        sidecar.write_text("{not json")
    else:
        sidecar.unlink()
    compiled = problem.compile(cache_dir=tmp_path)
    assert not compiled.compile_info.cache_hit  # rebuilt
    assert _cache.Entry(tmp_path, good.key).verified()
    assert_same_numbers(problem, compiled, random_u(problem))


# ---------------------------------------------------------------------------- fallbacks and errors
def test_missing_compiler_warns_once_and_falls_back(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    problem = flock_problem()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fallback = problem.compile()
    messages = [w for w in caught if issubclass(w.category, codegen.CodegenWarning)]
    assert len(messages) == 1
    assert "no-such-cc" in str(messages[0].message) and "virtual machine" in str(messages[0].message)
    assert not fallback.compile_info.compiled and fallback.compile_info.reason
    assert_same_numbers(problem, fallback, random_u(problem))
    with pytest.warns(codegen.CodegenWarning):
        sol = ocp.solve(problem, ocp.LBFGS(codegen=True, max_iter=3))
    assert np.isfinite(sol.objective)


@needs_cc
def test_parts_without_c_code_fall_back_with_a_warning(tmp_path):
    problem = cloth_problem(integrator="implicit_euler", linear_solver="csparse")  # CSparse has no codegen
    with pytest.warns(codegen.CodegenWarning, match="cannot generate C"):
        fallback = problem.compile()
    assert not fallback.compile_info.compiled
    assert_same_numbers(problem, fallback, random_u(problem))
    with pytest.raises(ValueError, match="cannot generate C"):
        codegen.export(problem, tmp_path / "export")
    assert not (tmp_path / "export").exists()  # nothing written


@needs_cc
def test_unusable_cache_dir_warns_and_still_compiles(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    problem = free_problem()
    with pytest.warns(codegen.CodegenWarning, match="not usable"):
        compiled = problem.compile(cache_dir=blocker / "cache")
    assert compiled.compile_info.compiled and not compiled.compile_info.persistent
    assert_same_numbers(problem, compiled, random_u(problem))


@needs_cc
def test_compiler_failure_is_a_clear_error(tmp_path):
    with pytest.raises(codegen.CompileError, match="compiling the generated C failed"):
        free_problem().compile(flags=["--no-such-flag-xyz"], cache_dir=tmp_path)
    assert not list(tmp_path.glob("*.so")) and not list(tmp_path.glob(".*.tmp*"))


def test_bad_arguments():
    with pytest.raises(TypeError, match="flags"):
        free_problem().compile(flags=[3])
    with pytest.raises(TypeError, match="KeyframeProblem"):
        codegen.compile_problem(object())


# ---------------------------------------------------------------------------- solvers
@needs_cc
@pytest.mark.parametrize("solver", [ocp.LBFGS(max_iter=15), ocp.Ipopt(max_iter=10),
                                    ocp.Ipopt(max_iter=3, hessian="exact")], ids=["lbfgs", "ipopt", "ipopt-exact"])
def test_solvers_give_the_same_result_with_codegen(solver):
    import dataclasses

    problem = flock_problem(n_agents=4, n_steps=8)
    plain = ocp.solve(problem, solver)
    fast = ocp.solve(problem, dataclasses.replace(solver, codegen=True))
    np.testing.assert_allclose(fast.objective, plain.objective, rtol=1e-9)
    np.testing.assert_allclose(fast.u, plain.u, rtol=1e-7, atol=1e-9)


# ---------------------------------------------------------------------------- export
def _run_example(folder: Path, *data) -> dict[str, float]:
    run = subprocess.run(["./example", *map(str, data)], cwd=folder, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    return {k.strip(): float(v) for k, v in (line.split("=") for line in run.stdout.splitlines())}


def _expected(problem, u):
    f, g = problem.objective_and_gradient(u)
    g = np.asarray(g).ravel()
    return {"objective": f, "gradient[0]": g[0], "gradient[1]": g[1], "gradient[2]": g[2],
            f"gradient[{g.size - 1}]": g[-1], "gradient_norm": np.linalg.norm(g),
            "final_x0": problem.simulate(u).x[-1, 0, 0], "n_controls": g.size,
            "n_parameters": problem.parameters.size}


def _check(printed, expected):
    assert set(printed) == set(expected)
    for key, value in expected.items():
        assert printed[key] == pytest.approx(value, rel=1e-10, abs=1e-14), key


@needs_cc
def test_export_builds_and_matches_python(tmp_path):
    problem = flock_problem()
    u = random_u(problem, seed=5)
    files = codegen.export(problem, tmp_path / "out", u)
    folder = tmp_path / "out"
    assert {p.name for p in files.values()} == {"keyframe.c", "keyframe.h", "main.c", "keyframe_data.txt",
                                                "Makefile", "README.md"}
    assert all(p.exists() for p in files.values())
    readme = files["readme"].read_text()
    assert "cc -O2 -o example main.c keyframe.c -lm" in readme
    cc = _cache.find_compiler()[0]
    build = subprocess.run([*cc, "-O2", "-o", "example", "main.c", "keyframe.c", "-lm"], cwd=folder,
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    _check(_run_example(folder), _expected(problem, u))
    # new targets are new data, not new code: the same binary on another data file
    other = problem.replace(keyframes=[ocp.StateKeyframe(step=15, x=problem.x0 - 2.0, weight=3.0),
                                       ocp.CenterOfMassKeyframe(step=7, target=[1.0, -1.0])], alpha=0.2)
    codegen.export(other, tmp_path / "other", u)
    _check(_run_example(folder, tmp_path / "other" / "keyframe_data.txt"), _expected(other, u))


@needs_cc
@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_export_makefile(tmp_path):
    problem = free_problem()
    codegen.export(problem, tmp_path, name="particles")
    run = subprocess.run(["make", "example", "libparticles.so"], cwd=tmp_path, capture_output=True, text=True,
                         env=dict(os.environ, CC=" ".join(_cache.find_compiler()[0])))
    assert run.returncode == 0, run.stderr
    _check(_run_example(tmp_path, "particles_data.txt"), _expected(problem, np.zeros(problem.u_shape)))
    header = (tmp_path / "particles.h").read_text()
    for fn in ("particles_simulate", "particles_objective", "particles_objective_gradient",
               "particles_keyframe_errors"):
        assert f"int {fn}(" in header


def test_export_bad_arguments(tmp_path):
    problem = free_problem()
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        codegen.export(problem, afile)
    with pytest.raises(ValueError, match="cannot write"):
        codegen.export(problem, afile / "sub")
    with pytest.raises(ValueError, match="C identifier"):
        codegen.export(problem, tmp_path / "x", name="2bad-name")
    with pytest.raises(ValueError, match="expected shape"):
        codegen.export(problem, tmp_path / "x", u=np.zeros(3))
