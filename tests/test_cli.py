"""The command line, run for real: ``python -m ocp ...`` in subprocesses with OCP_SMOKE=1."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import keyframe_table, needs_blender, read_blend, scenario_text
from PIL import Image, ImageSequence, ImageStat

import ocp
from ocp import cli

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"
COMMANDS = ["run", "compare", "simulate", "export", "codegen", "resume", "blend"]


def _env(**extra):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["OCP_SMOKE"] = "1"
    env["MPLBACKEND"] = "Agg"
    env.update(extra)
    return env


def keyframe(*args, cwd, timeout=600, check=True):
    """Run ``python -m ocp ARGS`` and return the CompletedProcess."""
    proc = subprocess.run([sys.executable, "-m", "ocp", *map(str, args)], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


def _scenario(name):
    return SCENARIOS / f"{name}.toml"


def assert_picture(path: Path):
    """The file exists, decodes, and is not blank (pixel variance > 0 in some frame)."""
    assert path.exists() and path.stat().st_size > 0, path
    with Image.open(path) as im:
        im.load()
        variances = [max(ImageStat.Stat(frame.convert("RGB")).var) for frame in ImageSequence.Iterator(im)]
    assert max(variances) > 0, path
    return len(variances)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """One smoke solve of flock_path (no pictures), shared by simulate/export/resume tests."""
    out = tmp_path_factory.mktemp("solved")
    keyframe("run", SCENARIOS / "flock_path.toml", "--out", out, "--no-pictures", "--quiet", cwd=out)
    return out / "result.npz"


# ---------------------------------------------------------------------------- help
@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_help_shows_an_example(command, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main([command, "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert "example" in text and f"python -m ocp {command}" in text


def test_module_entry_point_help(tmp_path):
    proc = keyframe("--help", cwd=tmp_path)
    for command in COMMANDS:
        assert command in proc.stdout
    assert "exit codes" in proc.stdout


@pytest.mark.skipif(shutil.which("keyframe") is None, reason="console script not installed (pip install -e .)")
def test_console_script(tmp_path):
    proc = subprocess.run(["keyframe", "export", "--help"], cwd=tmp_path, env=_env(),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0 and "--format" in proc.stdout


# ---------------------------------------------------------------------------- run
@pytest.mark.parametrize("name", ["flock_path", "flock_shapes", "cloth_ring", "cloth_free_edge"])
def test_run_every_shipped_scenario_in_smoke_size(name, tmp_path):
    path = _scenario(name)
    proc = keyframe("run", path, "--out", tmp_path, "--no-pictures", cwd=tmp_path)
    result = ocp.load_result(tmp_path / "result.npz")
    assert result.scenario["smoke"] is True
    assert result.status in ("CONVERGED", "MAX_ITERATIONS", "LINE_SEARCH_FAILED")
    assert np.all(np.isfinite(result.u)) and result.objective < result.history[0]
    assert (tmp_path / "result.json").exists()
    assert "iter" in proc.stderr and "objective" in proc.stderr  # live progress
    assert "result:" in proc.stdout


@pytest.mark.parametrize("name", ["flock_path", "cloth_ring"])
def test_run_writes_pictures(name, tmp_path):
    keyframe("run", _scenario(name), "--out", tmp_path, "--quiet", cwd=tmp_path)
    frames = assert_picture(tmp_path / "result.gif")
    assert frames > 5
    for png in ("result_keyframe_errors.png", "result_convergence.png", "result_storyboard.png",
                "result_effort.png"):
        assert_picture(tmp_path / png)
    if ocp.plotting.mp4_available():
        data = (tmp_path / "result.mp4").read_bytes()
        assert data[4:8] == b"ftyp" and len(data) > 1000
    else:
        assert not (tmp_path / "result.mp4").exists()


def test_quiet_turns_progress_off(tmp_path):
    proc = keyframe("run", SCENARIOS / "flock_shapes.toml", "--out", tmp_path, "--no-pictures",
                    "--quiet", "--solver", "ipopt", "--max-iter", "3", cwd=tmp_path)
    assert "[ipopt]" not in proc.stderr and "objective" not in proc.stderr
    result = ocp.load_result(tmp_path / "result.npz")
    assert result.solver == "ipopt" and result.iterations <= 3


def test_errors_are_one_message_and_exit_1(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((SCENARIOS / "flock_path.toml").read_text().replace("alpha =", "alpah ="))
    proc = keyframe("run", bad, cwd=tmp_path, check=False)
    assert proc.returncode == 1
    line = next(i for i, text in enumerate(bad.read_text().splitlines(), 1) if "alpah" in text)
    assert f"bad.toml, line {line}: unknown key 'alpah'" in proc.stderr
    assert "did you mean 'alpha'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = keyframe("export", tmp_path / "missing.npz", "--format", "pc2", cwd=tmp_path, check=False)
    assert proc.returncode == 1 and "does not exist" in proc.stderr
    proc = keyframe("run", bad, "--solver", cwd=tmp_path, check=False)
    assert proc.returncode == 2  # argparse usage error


# ---------------------------------------------------------------------------- compare
def test_compare_prints_a_table_and_writes_a_convergence_plot(tmp_path):
    proc = keyframe("compare", SCENARIOS / "flock_shapes.toml", "--out", tmp_path, "--quiet",
                    "--max-iter", 5, cwd=tmp_path)
    lines = proc.stdout.splitlines()
    header = lines[0].split()
    for column in ("solver", "iterations", "evaluations", "wall", "objective", "keyframe"):
        assert column in header
    solvers = ocp.scenario.available_solvers()
    rows = {line.split()[0]: line.split() for line in lines[2:2 + len(solvers)]}
    assert set(rows) == set(solvers)
    for name in solvers:
        result = ocp.load_result(tmp_path / "compare" / f"{name}.npz")
        assert result.solver == name and result.iterations <= 5
        assert int(rows[name][2]) == result.iterations
        assert float(rows[name][5]) == pytest.approx(result.objective, rel=1e-5)
    assert_picture(tmp_path / "compare" / "convergence.png")


# ---------------------------------------------------------------------------- simulate
def test_simulate_without_and_with_controls(tmp_path, solved):
    free = keyframe("simulate", SCENARIOS / "flock_path.toml", "--out", tmp_path / "free", cwd=tmp_path)
    assert "no control" in free.stdout
    uncontrolled = ocp.load_result(tmp_path / "free" / "simulation.npz")
    assert uncontrolled.status == "SIMULATED" and not np.any(uncontrolled.u)
    assert_picture(tmp_path / "free" / "simulation.gif")
    assert_picture(tmp_path / "free" / "simulation_keyframe_errors.png")

    keyframe("simulate", solved, "--out", tmp_path / "again", "--no-pictures", cwd=tmp_path)
    keyframe("simulate", SCENARIOS / "flock_path.toml", "--controls", solved, "--out", tmp_path / "ctl",
             "--no-pictures", cwd=tmp_path)
    saved = ocp.load_result(solved)
    for folder in ("again", "ctl"):
        replay = ocp.load_result(tmp_path / folder / "simulation.npz")
        np.testing.assert_allclose(replay.x, saved.x, atol=1e-12)
        assert replay.objective == pytest.approx(saved.objective, rel=1e-9)
    assert uncontrolled.objective > saved.objective


def test_simulate_refuses_controls_of_another_size(tmp_path, solved):
    proc = keyframe("simulate", SCENARIOS / "flock_shapes.toml", "--controls", solved, "--no-pictures",
                    cwd=tmp_path)
    assert proc.returncode == 0  # same smoke sizes: fine
    other = tmp_path / "big.toml"
    other.write_text((SCENARIOS / "flock_path.toml").read_text().replace("n_agents = 16", "n_agents = 9"))
    proc = keyframe("simulate", other, "--controls", solved, "--no-pictures", cwd=tmp_path, check=False)
    assert proc.returncode == 1 and "have shape" in proc.stderr


# ---------------------------------------------------------------------------- export
def test_export_every_format(tmp_path, solved):
    result = ocp.load_result(solved)
    for fmt in ("pc2", "mdd", "npz"):
        proc = keyframe("export", solved, "--format", fmt, "--fps", 24, "--out", tmp_path, cwd=tmp_path)
        path = tmp_path / f"flock_path.{fmt}"
        assert path.exists() and str(path) in proc.stdout
    assert (tmp_path / "flock_path.pc2").read_bytes()[:12] == b"POINTCACHE2\0"
    keyframe("export", solved, "--format", "obj", "--steps-per-frame", 10, "--out", tmp_path, cwd=tmp_path)
    objs = sorted((tmp_path / "flock_path_obj").glob("*.obj"))
    assert len(objs) == result.n_steps // 10 + 1


# ---------------------------------------------------------------------------- resume
def test_resume_continues_from_saved_controls(tmp_path, solved):
    copy = tmp_path / "result.npz"
    shutil.copy(solved, copy)
    before = ocp.load_result(copy)
    proc = keyframe("resume", copy, "--max-iter", 5, "--no-pictures", cwd=tmp_path)
    assert "resuming" in proc.stderr
    after = ocp.load_result(copy)
    assert after.iterations > before.iterations
    assert after.history.size > before.history.size
    np.testing.assert_array_equal(after.history[:before.history.size], before.history)
    assert after.objective <= before.objective + 1e-12
    assert len(after.sessions) == 2


# ---------------------------------------------------------------------------- codegen
def test_codegen_writes_standalone_c(tmp_path):
    proc = keyframe("codegen", SCENARIOS / "flock_path.toml", tmp_path / "c", cwd=tmp_path)
    assert "keyframe.c" in proc.stdout
    assert (tmp_path / "c" / "keyframe.c").stat().st_size > 0
    assert (tmp_path / "c" / "keyframe.h").exists()


# ---------------------------------------------------------------------------- Ctrl-C and periodic saves
LONG = scenario_text(
    keyframe_table("shape", 30, rectangles=[[4.0, 0.0, 3.0, 3.0]]),
    keyframe_table("shape", 60, rectangles=[[4.0, 5.0, 5.0, 1.5], [4.0, 5.0, 1.5, 5.0]]),
    name="long", n_steps=60, model='type = "flock"\nn_agents = 30',
    tables=("[solver]\nmax_iter = 1000000", "[solver.lbfgs]\ngtol = 0.0\nftol = 0.0", "[solver.ipopt]\ntol = 1e-30"))


@pytest.mark.parametrize("solver", ["lbfgs", "ipopt"])
def test_ctrl_c_saves_the_best_iterate(tmp_path, solver):
    scenario = tmp_path / "long.toml"
    scenario.write_text(LONG)
    proc = subprocess.Popen([sys.executable, "-m", "ocp", "run", str(scenario), "--solver", solver,
                             "--out", str(tmp_path), "--no-pictures", "--save-every", "0.2"],
                            cwd=tmp_path, env=_env(OCP_SMOKE="0"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    result_path = tmp_path / "result.npz"
    deadline = time.monotonic() + 600  # a hang guard: the signal waits for the markers below, not the clock
    periodic = None
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            iterations = [line for line in lines if line.startswith(f"[{solver}]") and line.split()[1][0].isdigit()]
            if len(iterations) >= 5 and result_path.exists():
                periodic = ocp.load_result(result_path)
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the solve ended before it could be interrupted"
        assert periodic is not None, "no periodic save appeared:\n" + "".join(lines)
        # the solve is under way (5 iterations printed, a periodic save written) and cannot end
        # by itself (max_iter 10⁶, tolerances 0): the signal lands inside the guarded solve
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=600)  # returns at EOF; a hang guard only
    err = "".join(lines)
    assert periodic.status == "RUNNING" and not periodic.complete
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "INTERRUPTED" in out
    final = ocp.load_result(result_path)
    assert final.status == "INTERRUPTED" and final.solver == solver
    assert np.all(np.isfinite(final.u)) and np.any(final.u != 0)
    assert final.objective < final.history[0]
    assert final.objective <= periodic.objective + 1e-12
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary files left


# ---------------------------------------------------------------------------- never silent
def test_run_announces_set_up_explains_columns_and_numbers_keyframes(tmp_path):
    """Default output folder of a smoke run is out/<name>-smoke; every phase says what it did and how long."""
    proc = keyframe("run", SCENARIOS / "flock_shapes.toml", "--max-iter", "3", cwd=tmp_path)
    err = proc.stderr
    assert "loaded" in err and "built the problem in" in err
    assert "C ready in" in err
    assert "first iterate after" in err
    assert "columns: iter = iteration/limit" in err and "'~': not recomputed" in err
    assert "writing pictures" in err and "pictures written in" in err
    assert "keyframe errors: #1 (step 20, 2 s)" in proc.stdout and "#2 (step 40, 4 s)" in proc.stdout
    assert (tmp_path / "out" / "flock_shapes-smoke" / "result.npz").exists()
    assert not (tmp_path / "out" / "flock_shapes").exists()  # never over a full result
    assert (tmp_path / "out" / "flock_shapes-smoke" / "result_storyboard.png").exists()


def test_ipopt_progress_columns_are_all_filled(tmp_path):
    proc = keyframe("run", SCENARIOS / "flock_path.toml", "--solver", "ipopt", "--max-iter", "4", "--no-pictures",
                    "--out", tmp_path, cwd=tmp_path)
    lines = [ln.split() for ln in proc.stderr.splitlines() if ln.startswith("[ipopt]") and ln.split()[1][0].isdigit()]
    assert len(lines) >= 3
    header = next(ln for ln in proc.stderr.splitlines() if ln.startswith("[ipopt]") and "s/iter" in ln
                  and "columns:" not in ln).split()
    assert header[-2:] == ["s/iter", "elapsed"]
    times = [float(ln[-2]) for ln in lines[1:]]
    assert all(t > 0 for t in times)  # the time of each iteration, not IPOPT's missing evaluation split


def test_no_pictures_removes_the_pictures_of_an_earlier_run(tmp_path):
    keyframe("run", SCENARIOS / "flock_path.toml", "--max-iter", "3", "--out", tmp_path, "--quiet", cwd=tmp_path)
    assert (tmp_path / "result.gif").exists() and (tmp_path / "result_storyboard.png").exists()
    proc = keyframe("run", SCENARIOS / "flock_path.toml", "--max-iter", "2", "--out", tmp_path, "--no-pictures",
                    cwd=tmp_path)
    assert "removed" in proc.stderr and "earlier run" in proc.stderr
    assert not list(tmp_path.glob("result*.png")) and not (tmp_path / "result.gif").exists()
    assert (tmp_path / "result.npz").exists()


@pytest.mark.parametrize("args, needle", [
    (["run", "{folder}"], "run needs a scenario .toml file"),
    (["resume", str(SCENARIOS / "flock_path.toml")], "resume continues a saved result"),
    (["export", str(SCENARIOS / "flock_path.toml"), "--format", "pc2"], "is a scenario, not a saved result"),
])
def test_wrong_kind_of_file_is_one_line_with_the_fix(tmp_path, args, needle):
    args = [a.format(folder=tmp_path) for a in args]
    proc = keyframe(*args, cwd=tmp_path, check=False)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "keyframe " in lines[0], proc.stderr
    assert "pickle" not in proc.stderr and "Traceback" not in proc.stderr


def test_a_local_models_py_is_one_line_with_the_fix(tmp_path):
    (tmp_path / "models.py").write_text("x = 1\n")
    proc = subprocess.run([sys.executable, "-m", "ocp", "run", str(SCENARIOS / "flock_path.toml")], cwd=tmp_path,
                          env=_env(PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "shadows it" in lines[0] and str(tmp_path / "models.py") in lines[0], proc.stderr


#: ``python -m ocp`` with the pictures held open: ``plotting.save_pictures`` says that it has begun
#: (inside the CLI's Ctrl-C guard) and waits for the Ctrl-C, so that the second signal cannot arrive
#: after the pictures are done, however fast the machine or however slow the test's process.
HELD_PICTURES = """
import runpy, sys, time
import ocp.plotting

def held_pictures(*args, **kwargs):
    print("test: pictures begun", file=sys.stderr, flush=True)
    time.sleep(600)  # a hang guard: Ctrl-C ends it
    return {}

ocp.plotting.save_pictures = held_pictures
sys.argv = ["python -m ocp", *sys.argv[1:]]
runpy.run_module("ocp", run_name="__main__")
"""


def test_ctrl_c_twice_says_so_saves_and_skips_the_pictures(tmp_path):
    scenario = tmp_path / "long.toml"
    scenario.write_text(LONG)
    proc = subprocess.Popen([sys.executable, "-c", HELD_PICTURES, "run", str(scenario), "--out", str(tmp_path)],
                            cwd=tmp_path, env=_env(OCP_SMOKE="0"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()

    def wait_for(text, seconds=600):  # a hang guard: each signal waits for its marker
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and proc.poll() is None:
            if any(text in line for line in lines):
                return True
            time.sleep(0.02)
        return False

    try:
        assert wait_for(" 5/1000000 "), "".join(lines)
        proc.send_signal(signal.SIGINT)
        assert wait_for("stopping after this iteration and saving"), "".join(lines)
        assert wait_for("writing pictures"), "".join(lines)
        assert wait_for("test: pictures begun"), "".join(lines)  # inside the guard, held until the signal
        proc.send_signal(signal.SIGINT)
        out, rest = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=600)  # returns at EOF; a hang guard only
    err = "".join(lines) + (rest or "")
    assert proc.returncode == 130, err
    assert "pictures skipped" in err and "Traceback" not in err
    assert "INTERRUPTED" in out
    assert ocp.load_result(tmp_path / "result.npz").status == "INTERRUPTED"


# ---------------------------------------------------------------------------- blend (a real Blender)
CHECK_BLEND = """\
scene = bpy.context.scene
obj = [o for o in scene.objects if o.type == "MESH" and o.modifiers][0]
mod = obj.modifiers[0]
frames = {}
for f in (scene.frame_start, scene.frame_start + 1, scene.frame_start + 7, scene.frame_end):
    scene.frame_set(f)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    frames[f] = [list(v.co) for v in ev.data.vertices]
json.dump({"start": scene.frame_start, "end": scene.frame_end, "fps": scene.render.fps / scene.render.fps_base,
           "modifier": mod.type, "format": mod.cache_format, "mod_start": mod.frame_start,
           "faces": len(obj.data.polygons), "frames": frames,
           "targets": sorted(o.name for o in bpy.data.collections["keyframe targets"].objects),
           "markers": sorted((m.name, m.frame) for m in scene.timeline_markers)}, open(out, "w"))
"""


@needs_blender
def test_blend_writes_a_scene_that_plays_the_result_in_real_time(tmp_path, solved):
    blend = tmp_path / "scene.blend"
    proc = keyframe("blend", solved, "--out", blend, "--fps", 24, cwd=tmp_path, timeout=600)
    assert "wrote" in proc.stdout and "real time" in proc.stdout
    got = read_blend(blend, CHECK_BLEND, tmp_path)
    result = ocp.load_result(solved)
    plan = ocp.export.export_plan(result, fps=24)
    assert (got["start"], got["end"]) == (1, plan.last_frame) and got["fps"] == pytest.approx(24)
    assert got["modifier"] == "MESH_CACHE" and got["format"] == "PC2" and got["mod_start"] == 0  # defaults
    x = np.zeros(result.x.shape[:2] + (3,))
    x[:, :, :2] = result.x
    for frame, verts in got["frames"].items():
        t = (int(frame) - 1) / 24  # scene frame 1 is step 0, in real time
        want = ocp.export.sample_motion(x, result.dt, [t])[0]
        np.testing.assert_allclose(np.array(verts), want, atol=1e-5)
    n_kf = len(result.keyframe_errors)
    assert len(got["targets"]) == n_kf and got["targets"][0].startswith("#1 (step")
    assert [m[0] for m in got["markers"]] == sorted(f"#{k + 1}" for k in range(n_kf))


@pytest.fixture(scope="module")
def ring_solved(tmp_path_factory):
    """One smoke solve of cloth_ring (a torus and the ground), for the exports of obstacles."""
    out = tmp_path_factory.mktemp("ring")
    keyframe("run", SCENARIOS / "cloth_ring.toml", "--smoke", "--out", out, "--no-pictures", "--quiet", cwd=out,
             timeout=600)
    (result,) = out.rglob("result.npz")
    return result


def test_usd_export_of_the_ring_holds_its_obstacles(tmp_path, ring_solved):
    from pxr import Usd
    keyframe("export", ring_solved, "--format", "usd", "--out", tmp_path, cwd=tmp_path)
    (usd,) = tmp_path.glob("*.usd")
    stage = Usd.Stage.Open(str(usd))                    # kept: its prims expire with it
    names = [p.GetName() for p in stage.GetPrimAtPath("/Root/obstacles").GetChildren()]
    assert names == ["obstacle_1__Torus_", "obstacle_2__Ground_"]


def _signed_distances(obstacle, points):
    import casadi as ca
    x = ca.SX.sym("x", 3)
    phi = ca.Function("phi", [x], [obstacle.signed_distance(x)])
    return np.array([float(phi(p)) for p in points])


def test_blend_obstacles_are_meshes_on_their_surfaces():
    import models
    from ocp.cli.blend import obstacle_meshes
    torus = models.Torus(center=(0.0, 0.0, 0.5), major_radius=0.16, minor_radius=0.05)
    obstacles = (torus, models.Ground(height=0.0), models.Sphere(center=(1.0, 0.0, 0.3), radius=0.2))
    x = np.random.default_rng(0).uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], size=(4, 9, 3))  # (N+1, P, 3)
    meshes = obstacle_meshes(obstacles, x)
    assert [m["name"] for m in meshes] == ["obstacle 1 (Torus)", "obstacle 2 (Ground)", "obstacle 3 (Sphere)"]
    for ob, m in zip(obstacles, meshes):
        v, f = np.array(m["vertices"]), np.array(m["faces"])
        assert v.shape[1] == 3 and f.shape[1] == 4 and f.min() == 0 and f.max() == len(v) - 1
        np.testing.assert_allclose(_signed_distances(ob, v), 0.0, atol=1e-8)   # safe norms: ~2e-9
    ground = np.array(meshes[1]["vertices"])          # a patch centred on the motion, 0.6 of its size beyond
    pts = x.reshape(-1, 3)
    np.testing.assert_allclose(ground[:, :2].mean(axis=0), 0.5 * (pts.min(0) + pts.max(0))[:2])
    assert np.ptp(ground[:, 0]) == pytest.approx(1.2 * np.max(np.ptp(pts, axis=0)), rel=1e-6)
    assert obstacle_meshes((), x) == []


@needs_blender
def test_blend_of_the_ring_holds_its_obstacles(tmp_path, ring_solved):
    result = ring_solved
    blend = tmp_path / "ring.blend"
    proc = keyframe("blend", result, "--out", blend, cwd=tmp_path, timeout=600)
    assert "2 obstacle(s)" in proc.stdout
    got = read_blend(blend, "obs = bpy.data.collections['obstacles'].objects\n"
                                    "json.dump({o.name: [list(v.co) for v in o.data.vertices] for o in obs}, "
                                    "open(out, 'w'))\n", tmp_path)
    assert sorted(got) == ["obstacle 1 (Torus)", "obstacle 2 (Ground)"]
    torus = ocp.load_scenario(SCENARIOS / "cloth_ring.toml").model.obstacles[0]
    np.testing.assert_allclose(_signed_distances(torus, np.array(got["obstacle 1 (Torus)"])), 0.0, atol=1e-6)
    assert np.allclose(np.array(got["obstacle 2 (Ground)"])[:, 2], 0.0)


def test_blend_without_blender_says_how_to_install_it(tmp_path, solved):
    proc = subprocess.run([sys.executable, "-m", "ocp", "blend", str(solved), "--blender", "no-such-blender"],
                          cwd=tmp_path, env=_env(BLENDER="", PATH="/nonexistent"), capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 1
    assert "apt-get install blender" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
