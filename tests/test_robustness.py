"""Damaged input, sizes, time limits and the end of a run (issue 15 part B).

Every damaged input is one clear ValueError/TypeError naming the field (from the CLI: one line and exit 1);
sizes that cannot fit are refused before any work; finite but absurd rollouts are divergence; keyframes of
one kind are packed into one term with the same φ and gradient; IPOPT's NLP build honours the time limit
and Ctrl-C; a run never loses its controls at the end.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from helpers import keyframe_table, scenario_text
from helpers import slow_build_flock as _slow_build_problem

import models
import ocp
from ocp import _files
from ocp import objective as objective_module
from ocp import scenario as sc
from ocp.solvers import ipopt_setup

ROOT = Path(__file__).resolve().parents[1]

FLOCK = scenario_text(keyframe_table("center_of_mass", 5, target=[1.0, 0.0]), n_steps=10, initial_state="",
                      tables=('[solver]\nname = "lbfgs"\nmax_iter = 3', "[output]\nfps = 12"), spaced=True)

CLOTH = scenario_text(keyframe_table("center_of_mass", 5, target=[0.5, 0.0, 0.5]), name="sheet", n_steps=5, dt=0.01,
                      model='type = "cloth"\nrows = 3\ncols = 3', initial_state="", spaced=True)


def _error(text, *patterns):
    with pytest.raises(ValueError) as info:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sc.scenario_from_text(text, source="bad.toml", smoke=False)
    msg = str(info.value)
    for pattern in patterns:
        assert re.search(pattern, msg), msg
    assert msg.startswith("bad.toml"), msg
    return msg


def _with(text, old, new):
    assert old in text
    return text.replace(old, new, 1)


# ---------------------------------------------------------------------------- scenario values
def test_a_utf8_bom_is_accepted_and_gives_the_same_scenario():
    plain = sc.scenario_from_text(FLOCK, smoke=False)
    bom = sc.scenario_from_text("\ufeff" + FLOCK, smoke=False)
    assert bom.name == plain.name and bom.text == plain.text
    np.testing.assert_array_equal(bom.problem.parameters, plain.problem.parameters)


def test_a_scenario_file_with_a_bom_loads(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + FLOCK.encode())
    assert sc.load_scenario(path, smoke=False).name == "tiny"


BAD_VALUES = {
    "fps nan": (("fps = 12", "fps = nan"), [r"fps must be finite"], "fps = nan"),
    "fps inf": (("fps = 12", "fps = inf"), [r"fps must be finite"]),
    "start_frame nan": (("fps = 12", "fps = 12\nstart_frame = nan"), [r"start_frame must be finite"],
                        "start_frame = nan"),
    "time inf": (("step = 5\n", "time = inf\n"), [r"time must be finite"], "time = inf"),
    "time nan": (("step = 5\n", "time = nan\n"), [r"time must be finite"]),
    "dt inf": (("dt = 0.1", "dt = inf"), [r"dt must be finite"], "dt = inf"),
    "type list": (('type = "center_of_mass"', 'type = ["a"]'), [r"unknown keyframe type \['a'\]"]),
    "model type list": (('type = "flock"', "type = [1]"), [r"unknown model type"]),
    "jitter nan": (("[initial_state]", "[initial_state]\njitter = nan"), [r"jitter must be finite"]),
    "jitter huge": (("[initial_state]", "[initial_state]\njitter = 1e308"), [r"jitter .*<= 1000"]),
    "codegen string": (('name = "lbfgs"', 'name = "lbfgs"\ncodegen = "no"'),
                       [r"codegen must be true or false"], "codegen ="),
    "ipopt codegen string": (("max_iter = 3", "max_iter = 3\n\n[solver.ipopt]\ncodegen = 0"),
                             [r"codegen must be true or false"]),
    "lower = upper": (("[[keyframes]]", "[controls]\nlower = 1.0\nupper = 1.0\n\n[[keyframes]]"),
                      [r"lower = upper = 1.0 fixes every control.*lower < upper"], "lower = 1.0"),
    "lower = inf": (("[[keyframes]]", "[controls]\nlower = inf\n\n[[keyframes]]"), [r"lower = inf"]),
    "upper = -inf": (("[[keyframes]]", "[controls]\nupper = -inf\n\n[[keyframes]]"), [r"upper = -inf"]),
    "lower nan": (("[[keyframes]]", "[controls]\nlower = nan\n\n[[keyframes]]"), [r"lower must be a number"]),
    "n_agents huge": (("n_agents = 4", "n_agents = 10000000"), [r"Flock\(n_agents=10000000\) needs about .* PB "
                                                                r"of memory and this machine has .* available"]),
    "n_steps huge": (("n_steps = 10", "n_steps = 1000000000"), [r"n_steps = 1000000000.* needs about .* TB",
                                                                 r"fewer steps"]),
    "wander_modes huge": (("n_agents = 4", "n_agents = 4\nwander_modes = 100000000"), [r"wander_modes must be <="]),
    "circle sides huge": (("target = [1.0, 0.0]", "circle = [0.0, 0.0, 1.0]\nsides = 100000000"),
                          [r"sides must be in 3\.\.1024"]),
}


@pytest.mark.parametrize("case", BAD_VALUES, ids=list(BAD_VALUES))
def test_a_damaged_scenario_value_is_one_located_error(case):
    (old, new), patterns, *at = BAD_VALUES[case]
    text = FLOCK
    if case == "circle sides huge":
        text = _with(text, 'type = "center_of_mass"', 'type = "shape"')
    text = _with(text, old, new)
    msg = _error(text, *patterns)
    if at:  # the error names the line of the bad key
        line = next(i for i, t in enumerate(text.splitlines(), start=1) if t.startswith(at[0]))
        assert msg.startswith(f"bad.toml, line {line}:"), msg


def test_lower_minus_inf_and_upper_inf_are_no_bound():
    s = sc.scenario_from_text(_with(FLOCK, "[[keyframes]]", "[controls]\nlower = -inf\nupper = inf\n\n[[keyframes]]"),
                              smoke=False)
    assert s.problem.u_bounds is None
    s = sc.scenario_from_text(_with(FLOCK, "[[keyframes]]", "[controls]\nlower = -inf\nupper = 2.0\n\n[[keyframes]]"),
                              smoke=False)
    assert np.all(s.problem.u_bounds[0] == -np.inf) and np.all(s.problem.u_bounds[1] == 2.0)


def test_fractional_pinned_indices_are_refused_not_truncated():
    _error(_with(CLOTH, "cols = 3", "cols = 3\npinned = [0.5]"), r"pinned must hold integer particle indices")
    s = sc.scenario_from_text(_with(CLOTH, "cols = 3", "cols = 3\npinned = [0, 2.0]"), smoke=False)
    assert s.model.pinned.tolist() == [0, 2]


def test_huge_free_particle_counts_are_refused_before_anything_is_built():
    with pytest.raises(ValueError, match=r"FreeParticles\(n_particles=100000000, dim=2\) needs about 1\.8 TB"):
        models.FreeParticles(10**8, 2)


def test_a_huge_cloth_is_refused_before_anything_is_allocated():
    _error(_with(CLOTH, "rows = 3\ncols = 3", "rows = 100000\ncols = 100000"),
           r"Cloth.grid\(rows=100000, cols=100000\) needs about .* TB of memory", r"fewer rows and cols")


# ---------------------------------------------------------------------------- files that are not files
def test_a_scenario_path_that_is_a_fifo_or_a_folder_is_refused(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match=r"is a FIFO \(named pipe\), not a regular file"):
        sc.load_scenario(fifo)
    with pytest.raises(ValueError, match=r"is a folder, not a regular file"):
        sc.load_scenario(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"does not exist"):
        sc.load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(FLOCK.replace("tiny", "t\xefny").encode("latin-1"))
    with pytest.raises(ValueError, match=r"is not UTF-8 text"):
        sc.load_scenario(bad)


def _cli(*args, cwd, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OCP_SMOKE="1", MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "ocp", *map(str, args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_the_cli_refuses_fifos_and_unusable_output_folders_in_one_line_before_solving(tmp_path):
    (tmp_path / "s.toml").write_text(FLOCK)
    os.mkfifo(tmp_path / "pipe.toml")
    os.mkfifo(tmp_path / "pipe.npz")
    (tmp_path / "file").write_text("x")
    cases = [("run", "pipe.toml"), ("simulate", "pipe.npz"), ("export", "pipe.npz", "--format", "pc2"),
             ("resume", "pipe.npz"), ("run", "s.toml", "--out", "file/sub"), ("run", "s.toml", "--out", "file")]
    for args in cases:
        proc = _cli(*args, "--no-pictures" if args[0] == "run" else "--quiet", cwd=tmp_path, timeout=600) \
            if args[0] in ("run", "resume") else _cli(*args, cwd=tmp_path, timeout=600)
        assert proc.returncode == 1, (args, proc.stderr)
        lines = [line for line in proc.stderr.strip().splitlines() if line.startswith("keyframe:")]
        assert len(lines) == 1 and lines[0].startswith("keyframe: error:"), (args, proc.stderr)
        assert "Traceback" not in proc.stderr, (args, proc.stderr)
        assert "solving" not in proc.stderr


def test_a_failed_save_falls_back_to_a_printed_path(tmp_path):
    (tmp_path / "s.toml").write_text(FLOCK.replace('name = "lbfgs"', 'name = "lbfgs"\ncodegen = false'))
    (tmp_path / "out" / "result.npz").mkdir(parents=True)  # the result's name is taken by a folder
    proc = _cli("run", "s.toml", "--out", "out", "--no-pictures", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    m = re.search(r"could not save the result to out/result.npz \(.*\); saved it to (\S+\.npz) instead",
                  proc.stderr)
    assert m, proc.stderr
    saved = ocp.load_result(m.group(1))
    assert f"result: {m.group(1)}" in proc.stdout
    assert saved.status in ("CONVERGED", "MAX_ITERATIONS") and saved.u.shape == (10, 4, 2)
    os.unlink(m.group(1))
    os.unlink(Path(m.group(1)).with_suffix(".json"))


def test_concurrent_runs_with_pictures_into_one_folder_all_succeed(tmp_path):
    (tmp_path / "s.toml").write_text(FLOCK.replace('name = "lbfgs"', 'name = "lbfgs"\ncodegen = false'))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OCP_SMOKE="1", MPLBACKEND="Agg")
    procs = [subprocess.Popen([sys.executable, "-m", "ocp", "run", "s.toml", "--out", "same", "--quiet"],
                              cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
        assert "gif: same/result.gif" in out
    assert ocp.load_result(tmp_path / "same" / "result.npz").u.shape == (10, 4, 2)
    leftovers = [p.name for p in (tmp_path / "same").iterdir() if ".tmp" in p.name]
    assert leftovers == []


def test_stale_temporaries_of_dead_processes_are_removed_and_live_ones_kept(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f".result.{dead}.abcd_123.tmp.npz"
    live = tmp_path / f".result.{os.getpid()}.abcd_123.tmp.npz"
    other = tmp_path / ".result.notapid.tmp.npz"
    for p in (stale, live, other):
        p.write_bytes(b"half a file")
    assert _files.clean_stale_temporaries(tmp_path) == [stale]
    assert not stale.exists() and live.exists() and other.exists()
    # a writer's temporary carries its pid, so that a killed writer's leftovers are recognised
    with _files.atomic_write(tmp_path / "x.npz") as f:
        names = [p.name for p in tmp_path.iterdir() if ".tmp" in p.name and "abcd" not in p.name
                 and "notapid" not in p.name]
        assert len(names) == 1 and re.fullmatch(rf"\.x\.{os.getpid()}\.\w{{8}}\.tmp\.npz", names[0]), names
        f.write(b"ok")
    assert (tmp_path / "x.npz").read_bytes() == b"ok"


# ---------------------------------------------------------------------------- the Python API
@pytest.mark.parametrize("field,value,pattern", [
    ("x0", np.ones((2, 2)) * (1 + 1j), r"x0 must be real, got a complex array"),
    ("x0", [["0.0", "1.0"], ["1.0", "0.0"]], r"x0 must be numeric, got an array of strings"),
    ("v0", "0", r"v0 must be numeric"),
    ("u_bounds", (np.array(-1 + 0j), 1.0), r"u_bounds lower must be real"),
    ("u_bounds", (1.0, 1.0), r"lower = upper = 1 .* give lower < upper"),
    ("u_bounds", (np.inf, np.inf), r"lower = inf or upper = -inf"),
    ("base", 10**9, r"base must be <= 1000"),
])
def test_damaged_api_input_is_a_clear_error(field, value, pattern):
    args = dict(model=models.FreeParticles(2, 2), x0=np.zeros((2, 2)), v0=np.zeros((2, 2)), n_steps=4, dt=0.1,
                keyframes=[ocp.StateKeyframe(4, x=np.ones((2, 2)))])
    args[field] = value
    with pytest.raises((TypeError, ValueError), match=pattern):
        ocp.KeyframeProblem(**args)


@pytest.mark.parametrize("make", [ocp.LBFGS, ocp.Ipopt], ids=["lbfgs", "ipopt"])
def test_solver_booleans_refuse_strings(make):
    for field in ("codegen", "verbose"):
        with pytest.raises(TypeError, match=rf"\.{field} must be True or False, got str 'no'"):
            make(**{field: "no"})
    assert not make(codegen=np.bool_(False)).codegen  # a numpy bool is a bool


def test_complex_or_string_controls_and_targets_are_refused():
    problem = ocp.KeyframeProblem(models.FreeParticles(2, 2), np.zeros((2, 2)), np.zeros((2, 2)), 4, 0.1,
                                  [ocp.StateKeyframe(4, x=np.ones((2, 2)))])
    with pytest.raises(TypeError, match=r"u must be real"):
        problem.objective(np.zeros(problem.n_controls) + 1j)
    with pytest.raises(TypeError, match=r"u must be numeric"):
        problem.objective("0")
    with pytest.raises(TypeError, match=r"u must be numeric, got an array of strings"):
        ocp.solve(problem, ocp.LBFGS(codegen=False), u0=np.array(["0"] * problem.n_controls))
    with pytest.raises(TypeError, match=r"StateKeyframe.x must be real"):
        ocp.StateKeyframe(4, x=np.ones((2, 2)) * 1j)
    with pytest.raises(TypeError, match=r"CenterOfMassKeyframe.target must be numeric"):
        ocp.CenterOfMassKeyframe(4, ["a", "b"])


def test_a_3d_shape_plane_axis_of_any_nonzero_length_is_the_same_plane_and_zero_is_refused():
    flock = models.Flock(3, dim=3, seed=2)
    x0, v0 = flock.initial_state()
    square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]

    def phi(plane):
        kf = ocp.ShapeKeyframe(5, square, plane=plane)
        return ocp.KeyframeProblem(flock, x0, v0, 5, 0.1, [kf]).objective(None)

    unit = phi(([0, 0, 0.5], [1, 0, 0], [0, 1, 0]))
    assert np.isfinite(unit)
    assert phi(([0, 0, 0.5], [1e-200, 0, 0], [0, 3e5, 0])) == pytest.approx(unit, rel=1e-14)
    for axes in (([0, 0, 0], [0, 1, 0]), ([1, 0, 0], [0, 0, 0])):
        with pytest.raises(ValueError, match=r"ShapeKeyframe.plane\[[12]\] is the zero vector"):
            ocp.ShapeKeyframe(5, square, plane=([0, 0, 0], *axes))
    with pytest.raises(ValueError, match=r"axes are parallel"):
        ocp.ShapeKeyframe(5, square, plane=([0, 0, 0], [1, 0, 0], [1e-200, 0, 0]))


def test_a_problem_larger_than_the_memory_is_refused_and_a_large_one_warned(monkeypatch):
    model = models.FreeParticles(10, 3)
    args = (model, np.zeros((10, 3)), np.zeros((10, 3)), 1000, 0.01, [ocp.CenterOfMassKeyframe(1000, [0, 0, 0])])
    need = ocp.problem.memory_estimate(model.n_state, 1000, 1000 * 30)
    assert need == 8 * (4 * 60 * 1001 + 32 * 30000)  # the documented copies of Q and u
    monkeypatch.setenv("OCP_MEMORY_LIMIT", str(int(need) - 1))
    with pytest.raises(ValueError, match=r"needs about 9\.2 MB of memory and this machine has 9\.2 MB available"):
        ocp.KeyframeProblem(*args)
    monkeypatch.setenv("OCP_MEMORY_LIMIT", str(int(need * 1.5)))
    with pytest.warns(ocp.SizeWarning, match=r"more than half"):
        ocp.KeyframeProblem(*args)
    monkeypatch.setenv("OCP_MEMORY_LIMIT", str(int(need * 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ocp.KeyframeProblem(*args)


# ---------------------------------------------------------------------------- divergence that stays finite
def _unstable_cloth(n_steps):
    model = models.Cloth.grid(4, 4)
    x0, v0 = model.initial_state()
    with pytest.warns(ocp.StabilityWarning):
        return ocp.KeyframeProblem(model, x0, v0, n_steps, 4.5 * model.max_stable_dt(),
                                   [ocp.StateKeyframe(n_steps, x=x0 + [0.0, 0.2, 0.0])], alpha=1e-4)


def test_a_finite_blow_up_is_divergence_named_where_it_starts():
    problem = _unstable_cloth(60)
    Q = np.asarray(problem.functions.simulate(np.zeros(problem.n_controls), problem.parameters)).T
    assert np.all(np.isfinite(Q)) and np.abs(Q).max() > 1e90  # finite, absurd
    size = np.abs(Q[:, :48] - Q[0, :48].reshape(16, 3).mean(axis=0).tolist() * 16).max(axis=1)
    onset = int(np.argmax(size > 10.0))  # first step more than 10 L (L = 1 m) from the centroid
    with pytest.raises(ocp.DivergenceError, match=rf"from step {onset} .* beyond 1e\+06") as info:
        problem.simulate()
    assert info.value.step == onset < 10
    sol = ocp.solve(problem, ocp.LBFGS(codegen=False, max_iter=10))
    assert sol.status is ocp.Status.NONFINITE  # never CONVERGED with a 1e99 m keyframe error
    assert sol.stats["first_nonfinite_step"] == onset
    assert f"from step {onset}" in sol.stats["message"]


def test_a_moderate_excursion_is_not_divergence():
    model = models.FreeParticles(1, 2)
    problem = ocp.KeyframeProblem(model, [[0.0, 0.0]], [[100.0, 0.0]], 100, 0.1,
                                  [ocp.StateKeyframe(100, x=[[1000.0, 0.0]])])
    assert problem.simulate().x[-1, 0, 0] == pytest.approx(1000.0)  # 1000 L away, at 100 L per step: fine


def test_a_nan_run_from_the_cli_is_saved_with_its_diagnosis(tmp_path):
    text = scenario_text(keyframe_table("center_of_mass", 200, target=[0.5, 0.2, 0.5]), name="stiff", n_steps=200,
                         dt=0.081, model='type = "cloth"\nrows = 4\ncols = 4', initial_state="",
                         tables=("[solver]\nmax_iter = 3\ncodegen = false",))
    (tmp_path / "stiff.toml").write_text(text)
    proc = _cli("run", "stiff.toml", "--out", "out", "--no-pictures", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "JSON" not in proc.stderr + proc.stdout and "Traceback" not in proc.stderr
    assert re.search(r"NONFINITE .*\n  the rollout diverged from step \d+", proc.stdout), proc.stdout
    saved = ocp.load_result(tmp_path / "out" / "result.npz")
    assert saved.status == "NONFINITE" and np.isnan(saved.objective) and np.all(np.isfinite(saved.u))
    assert "diverged from step" in saved.stats["message"]


# ---------------------------------------------------------------------------- keyframe packing
def _many_keyframes(k, n_steps=10):
    flock = models.Flock(4, seed=1)
    x0, v0 = flock.initial_state()
    rng = np.random.default_rng(0)
    square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    kfs = []
    for i in range(k):  # interleaved kinds, so packing must put the costs back in keyframe order
        step = 1 + i % n_steps
        kfs.append(ocp.CenterOfMassKeyframe(step, rng.normal(size=2), weight=1.0 + i % 3,
                                            velocity=rng.normal(size=2) if i % 4 == 0 else None))
        kfs.append(ocp.StateKeyframe(step, x=rng.normal(size=(1, 2)), particles=[i % 2]))
        if i % 5 == 0:  # two shapes of one structure (packed together), one of another
            kfs.append(ocp.ShapeKeyframe(step, square if i % 10 else [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
                                         weight=0.5, fill=0.3 if i % 10 else 0.0))
    return ocp.KeyframeProblem(flock, x0, v0, n_steps, 0.1, kfs)


def test_packed_keyframes_give_the_same_objective_gradient_and_errors(monkeypatch):
    packed = _many_keyframes(20)
    monkeypatch.setattr(objective_module, "PACK_MIN", 10**9)
    plain = _many_keyframes(20)
    u = np.random.default_rng(3).normal(size=packed.n_controls)
    f1, g1 = packed.objective_and_gradient(u)
    f0, g0 = plain.objective_and_gradient(u)
    assert f1 == pytest.approx(f0, rel=1e-13)
    np.testing.assert_allclose(g1, g0, rtol=1e-11, atol=1e-13 * np.abs(g0).max())
    np.testing.assert_allclose(packed.keyframe_errors(u), plain.keyframe_errors(u), rtol=1e-13)


def test_packed_keyframes_keep_the_generated_code_small():
    sizes = {k: len(ocp.codegen.generate_source(_many_keyframes(k))) for k in (10, 100)}
    # 10x the keyframes: the constant tables grow, the code does not (unpacked it grew ~10x)
    assert sizes[100] < 2.5 * sizes[10], sizes


def test_generated_code_too_large_to_compile_falls_back_and_large_code_warns(monkeypatch, tmp_path):
    from ocp.codegen import compile as compile_module

    problem = _many_keyframes(3)
    size = len(ocp.codegen.generate_source(problem))
    monkeypatch.setattr(compile_module, "SOURCE_FALLBACK_BYTES", size - 1)
    with pytest.warns(ocp.CodegenWarning, match=r"the generated C is .* MB, more than .*virtual machine"):
        fallen = problem.compile(cache_dir=tmp_path)
    assert not fallen.compile_info.compiled
    u = np.full(problem.n_controls, 0.1)
    assert fallen.objective(u) == problem.objective(u)
    monkeypatch.setattr(compile_module, "SOURCE_FALLBACK_BYTES", 1 << 30)
    monkeypatch.setattr(compile_module, "SOURCE_WARN_BYTES", size - 1)
    with pytest.warns(ocp.CodegenWarning, match=r"compiling it may take minutes"):
        compiled = problem.compile(cache_dir=tmp_path)
    assert compiled.compile_info.compiled
    assert compiled.objective(u) == pytest.approx(problem.objective(u), rel=1e-14)


# ---------------------------------------------------------------------------- IPOPT's set-up


def _held_build(monkeypatch, on_start=None, hold=True):
    """Watch IPOPT's NLP build (``casadi.nlpsol``, run by ``build_interruptibly`` in its worker
    thread): (started, release) events. ``on_start`` runs first, inside the guarded build. With
    ``hold`` the build does not end until ``release`` is set (then it returns None, never a
    solver): a stand-in for the exact-Hessian build of minutes, whatever the machine's speed
    or load. Without it the real build follows."""
    release = threading.Event()
    started = threading.Event()
    real = ca.nlpsol

    def held(*args, **kwargs):
        started.set()
        if on_start is not None:
            on_start()
        if not hold:
            return real(*args, **kwargs)
        release.wait(600)  # a hang guard only: the test sets it as soon as the solve returns
        return None

    monkeypatch.setattr(ca, "nlpsol", held)
    return started, release


def test_the_multiple_shooting_build_honours_the_time_limit(monkeypatch):
    started, release = _held_build(monkeypatch)
    try:
        sol = ocp.solve(_slow_build_problem(20), ocp.Ipopt(transcription="multiple_shooting", codegen=False,
                                                           time_limit=0.2))
    finally:
        release.set()
    assert started.is_set()  # the build had begun: the limit stopped it, not anything before it
    assert sol.status is ocp.Status.TIME_LIMIT and sol.iterations == 0
    assert "while IPOPT built the NLP" in sol.stats["message"] and "limited-memory" in sol.stats["message"]
    assert np.all(sol.u == 0)  # the warm start, nothing lost and nothing invented


def test_the_multiple_shooting_build_honours_ctrl_c(monkeypatch):
    if threading.current_thread() is not threading.main_thread():
        raise AssertionError("this test needs the main thread to receive SIGINT")
    # Ctrl-C arrives from inside the build (the guarded phase), never on a timer racing the work:
    # the process sends SIGINT to itself once the real build has begun, and the build goes on
    # (in the worker thread, CasADi releasing the GIL) while the main thread takes the signal
    before = signal.getsignal(signal.SIGINT)
    started, _ = _held_build(monkeypatch, on_start=lambda: os.kill(os.getpid(), signal.SIGINT), hold=False)
    sol = ocp.solve(_slow_build_problem(80), ocp.Ipopt(transcription="multiple_shooting", codegen=False))
    assert started.is_set()
    assert sol.status is ocp.Status.INTERRUPTED and sol.iterations == 0
    assert "while IPOPT built the NLP" in sol.stats["message"]
    assert signal.getsignal(signal.SIGINT) is before  # the build's handler was put back


def test_a_failed_ipopt_setup_counts_zero_iterations():
    problem = ocp.KeyframeProblem(models.FreeParticles(1, 1), [[0.0]], [[0.0]], 5, 0.1,
                                  [ocp.StateKeyframe(5, x=[[1.0]])])
    try:
        solver = ocp.Ipopt(codegen=False, options={"linear_solver": "ma27"})  # HSL is not installed here
    except ValueError:  # an option allow-list may refuse it up front: then there is no set-up to fail
        solver = None
    if solver is not None:
        sol = ocp.solve(problem, solver)
        assert sol.status is ocp.Status.FAILED
        assert sol.iterations == 0 and sol.stats["iter_count"] == 0
    # the rule itself: IPOPT's count is kept only when the callback saw as many iterations
    assert ipopt_setup.iteration_count({"iter_count": 1684369006}, 0) == 0
    assert ipopt_setup.iteration_count({"iter_count": 727320196}, 1) == 0
    assert ipopt_setup.iteration_count({"iter_count": 7}, 8) == 7
    assert ipopt_setup.iteration_count({}, 5) == 4


def test_a_costly_exact_hessian_build_is_warned_and_one_that_cannot_fit_refused(monkeypatch):
    problem = _slow_build_problem()  # x = nnz(∂f/∂q) · N = 1200 · 80
    assert problem.step_function.sparsity_jac(0, 0).nnz() * problem.n_steps == 96_000
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ipopt_setup.check_build_cost(problem)  # about 2.4 s: no warning
    big = problem.replace(n_steps=4000, keyframes=[ocp.CenterOfMassKeyframe(4000, [2.0, 1.0])])
    with pytest.warns(ocp.SizeWarning, match=r"estimated to take about \d+ s .*limited-memory"):
        ipopt_setup.check_build_cost(big)
    monkeypatch.setenv("OCP_MEMORY_LIMIT", str(10**6))
    with pytest.raises(ValueError, match=r"IPOPT's exact-Hessian NLP build needs about .* and this machine has "
                                         r"976\.6 KB available"):
        ocp.solve(problem, ocp.Ipopt(transcription="multiple_shooting", codegen=False))
