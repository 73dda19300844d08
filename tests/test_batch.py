"""Batches on Dask (ocp.batch, ``keyframe batch``): a real LocalCluster of 2 worker processes and a
separately started ``dask scheduler`` + ``dask worker`` on 127.0.0.1.

The numbers a worker saves are checked against the same task solved in this
process (same scenario text, solver and start, so the same iterates); resume is
checked on verified, damaged and changed results; Ctrl-C cancels the pending tasks.
Only loopback addresses are used, and every process started here is stopped.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed", reason="the batch extra (dask[distributed]) is part of the test extra")

from distributed import Client, LocalCluster  # noqa: E402

from ocp import load_result, load_scenario, solve  # noqa: E402
from ocp.batch import (  # noqa: E402
    Task,
    dumps,
    expand,
    groups,
    initial_controls,
    read_sweep,
    run_batch,
    safe_name,
    solve_many,
    tasks_for,
)
from ocp.batch.engine import run_tasks  # noqa: E402
from ocp.batch.tasks import Case  # noqa: E402
from ocp.batch.worker import build  # noqa: E402
from ocp.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"
FLOCK = SCENARIOS / "flock_path.toml"
SHAPES = SCENARIOS / "flock_shapes.toml"
MAX_ITER = 6


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """A LocalCluster of 2 one-thread worker processes on 127.0.0.1, for the whole module."""
    with pytest.MonkeyPatch.context() as mp:
        if "OCP_CACHE_DIR" not in os.environ:  # the workers inherit it: keep them off the user's cache
            mp.setenv("OCP_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        yield from _cluster()


def _cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=":0", silence_logs=40) as cluster, Client(cluster) as c:
        yield c


def _local(task):
    """The task solved in this process: the reference a worker's numbers must match."""
    scenario, solver, u0 = build(task)
    return solve(scenario.problem, solver, u0=u0)


# ---------------------------------------------------------------------------- names, sweeps, starts
@pytest.mark.parametrize("name", ["a/b", "../../etc", "..", ".hidden", "x\\y", "a b:c", "é" * 3, "q" * 300])
def test_safe_names_stay_inside_the_output_folder(tmp_path, name):
    safe = safe_name(name)
    assert re.fullmatch(r"[A-Za-z0-9._-]+", safe) and ".." not in safe and not safe.startswith(".")
    assert len(safe) <= 120
    assert (tmp_path / safe).resolve().parent == tmp_path.resolve()
    assert safe_name("q" * 300) != safe_name("q" * 299 + "r")  # shortened names stay distinct
    with pytest.raises(ValueError, match="non-empty"):
        safe_name("  ")


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_toml_writer_round_trips_every_example_scenario(path):
    data = tomllib.loads(path.read_text())
    assert tomllib.loads(dumps(data)) == data


def test_rewritten_scenario_builds_the_same_problem():
    scenario = load_scenario(FLOCK, smoke=True)
    from ocp.scenario import scenario_from_text

    again = scenario_from_text(dumps(tomllib.loads(scenario.text)), smoke=True, name="flock_path")
    u = np.random.default_rng(3).standard_normal(scenario.problem.u_shape)
    assert again.problem.objective(u) == pytest.approx(scenario.problem.objective(u), rel=1e-14)


def _sweep(tmp_path, body: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(f'base = "{FLOCK.as_posix()}"\n' + body)
    return path


def test_sweep_expands_product_cases_and_starts(tmp_path):
    path = _sweep(tmp_path, 'name = "s"\nstarts = 2\nseed = 5\n[sweep]\nalpha = [1e-3, 1e-2]\n'
                            '"model.seed" = [1, 2]\n[[sweep.cases]]\n"keyframes.4.weight" = 2.0\n'
                            '[[sweep.cases]]\nkeyframes.4.weight = 4.0\n')
    cases = read_sweep(path)
    assert len(cases) == 8
    assert cases[0].name == "s_alpha-0.001_model.seed-1_keyframes.4.weight-2"
    tasks = tasks_for(cases, smoke=True)
    assert len(tasks) == 16 and len({t.name for t in tasks}) == 16
    assert tasks[1].name == cases[0].name + "_start-1" and tasks[1].group == cases[0].name
    doc = tomllib.loads(cases[7].text)
    assert (doc["alpha"], doc["model"]["seed"], doc["keyframes"][4]["weight"]) == (1e-2, 2, 4.0)
    assert doc["name"] == cases[7].name and doc["keyframes"][3] == tomllib.loads(FLOCK.read_text())["keyframes"][3]
    scenario, _, _ = build(tasks[-1])
    assert scenario.problem.alpha == 1e-2 and scenario.name == cases[7].name


@pytest.mark.parametrize("body, message", [
    ("[sweep]\nalfa = 1\n", "must be a non-empty list"),
    ("strats = 2\n[sweep]\nalpha = [1]\n", "unknown key 'strats'.*starts"),
    ('[sweep]\n"keyframes.9.weight" = [1.0]\n', "not an index"),
    ("starts = 0\n[sweep]\nalpha = [1]\n", "starts must be >= 1"),
])
def test_bad_sweep_files_name_the_key(tmp_path, body, message):
    with pytest.raises(ValueError, match=message):
        expand([_sweep(tmp_path, body)])


def test_duplicate_task_names_are_refused(tmp_path):
    (tmp_path / "a.toml").write_text(FLOCK.read_text())
    with pytest.raises(ValueError, match="both named 'flock_path'"):
        expand([FLOCK, tmp_path / "a.toml"])
    with pytest.raises(FileNotFoundError, match="no file matches"):
        expand([str(tmp_path / "nothing*.toml")])


def test_perturbed_starts_are_seeded_and_inside_the_bounds():
    problem = load_scenario(FLOCK, smoke=True).problem
    case = Case(name="c", text="", source="", starts=3, seed=4, perturbation=0.5)
    t0, t1, t2 = tasks_for([case])
    assert initial_controls(problem, t0) is None
    u1, u1_again, u2 = initial_controls(problem, t1), initial_controls(problem, t1), initial_controls(problem, t2)
    assert np.array_equal(u1, u1_again) and not np.allclose(u1, u2)
    assert u1.shape == tuple(problem.u_shape) and np.std(u1) == pytest.approx(0.5, rel=0.1)
    bounded = problem.replace(u_bounds=(-0.2, 0.3))
    u = initial_controls(bounded, t1)
    assert u.min() >= -0.2 and u.max() <= 0.3 and np.any(u == 0.3)


# ---------------------------------------------------------------------------- on a LocalCluster
def test_batch_on_a_local_cluster_matches_local_solves_and_resumes(client, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(FLOCK.read_text().replace("n_agents = 100", "n_agnets = 100").replace("\"flock_path\"", "\"bad\""))
    tasks = expand([FLOCK, SHAPES, bad], smoke=True, max_iter=MAX_ITER, pictures=False, starts=2)
    out = tmp_path / "out"
    doc, interrupted = run_batch(tasks, out, client=client, quiet=True)
    assert not interrupted and doc["counts"] == {"tasks": 6, "finished": 4, "failed": 2, "cancelled": 0,
                                                 "skipped": 0}
    by_name = {r["task"]: r for r in doc["tasks"]}
    failed = by_name["bad_start-0"]
    assert failed["status"] == "FAILED" and "n_agnets" in failed["error"] and "n_agents" in failed["error"]
    for task in tasks[:4]:
        saved = load_result(out / task.name / "result.npz")
        reference = _local(task)
        assert saved.objective == pytest.approx(reference.objective, rel=1e-9)
        np.testing.assert_allclose(saved.u, reference.u, rtol=1e-9, atol=1e-12)
        assert saved.stats["batch"]["start"] == task.start and by_name[task.name]["objective"] == saved.objective
    # The best start of each multi-start group is the lowest objective, and its result is copied.
    for name, group in doc["groups"].items():
        if group["finished"]:
            objectives = {t: by_name[t]["objective"] for t in group["tasks"]}
            assert group["best"] == min(objectives, key=objectives.get)
            assert group["objective"]["max"] == max(objectives.values())
            assert load_result(out / name / "result.npz").objective == objectives[group["best"]]
    assert json.loads((out / "batch.json").read_text())["counts"]["failed"] == 2
    assert (out / "batch.png").stat().st_size > 10_000

    # Resume: verified results are skipped; a damaged one and the failed ones run again.
    damaged = out / tasks[1].name / "result.npz"
    damaged.write_bytes(damaged.read_bytes()[:-100])
    doc2, _ = run_batch(tasks, out, client=client, quiet=True)
    skipped = {r["task"] for r in doc2["tasks"] if r.get("skipped")}
    assert skipped == {tasks[0].name, tasks[2].name, tasks[3].name}
    assert load_result(damaged).objective == pytest.approx(by_name[tasks[1].name]["objective"], rel=1e-9)
    # A changed setting (max_iter) is a different task: nothing is skipped.
    changed = expand([FLOCK], smoke=True, max_iter=MAX_ITER + 1, pictures=False, starts=2)
    doc3, _ = run_batch(changed, out, client=client, quiet=True)
    assert doc3["counts"]["skipped"] == 0 and doc3["counts"]["finished"] == 2


def test_ctrl_c_cancels_the_pending_tasks_and_keeps_finished_results(client, tmp_path):
    tasks = expand([FLOCK], smoke=True, max_iter=MAX_ITER, pictures=False, starts=6)
    out = tmp_path / "out"

    def interrupt(record):
        raise KeyboardInterrupt

    records, interrupted = run_tasks(client, tasks, out, quiet=True, on_record=interrupt)
    assert interrupted
    statuses = [r["status"] for r in records]
    assert "CANCELLED" in statuses and statuses.count("CANCELLED") < len(tasks)
    finished = [r for r in records if r["status"] != "CANCELLED"]
    for r in finished:
        assert load_result(r["result"]).objective == r["objective"]
    # a cancelled task may still be running on a worker (a thread cannot be stopped) and write its
    # saves: wait until no worker executes anything, a state the cluster reports, not a delay
    deadline = time.monotonic() + 600  # a hang guard only
    while any(client.run(lambda dask_worker: len(dask_worker.state.executing)).values()):
        assert time.monotonic() < deadline, "a cancelled task never ended on its worker"
        time.sleep(0.05)
    records2, interrupted2 = run_tasks(client, tasks, out, quiet=True)
    assert not interrupted2 and all(r["status"] != "CANCELLED" for r in records2)
    assert {r["task"] for r in records2 if r.get("skipped")} >= {r["task"] for r in finished}


def test_solve_many_returns_solutions_in_order(client):
    scenarios = [load_scenario(SHAPES, smoke=True), load_scenario(FLOCK, smoke=True)]
    solutions = solve_many([*scenarios, str(FLOCK)], "lbfgs", client=client, smoke=True)
    for scenario, solution in zip([*scenarios, scenarios[1]], solutions, strict=True):
        reference = solve(scenario.problem, scenario.solver("lbfgs"))
        assert solution.objective == pytest.approx(reference.objective, rel=1e-9)
        assert solution.u.shape == tuple(scenario.problem.u_shape)
    with pytest.raises(TypeError, match="never a built problem"):
        solve_many([scenarios[0].problem], client=client)
    bad = Task(name="bad", group="bad", text="n_steps = [", source="bad.toml")
    results = solve_many([bad, scenarios[0]], client=client, errors="return")
    assert isinstance(results[0], ValueError) and results[1].objective == pytest.approx(solutions[0].objective)


# ---------------------------------------------------------------------------- a separately started cluster
def _dask(*args) -> list[str]:
    exe = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    return [exe, *args] if exe else [sys.executable, "-m", "distributed.cli.dask_" + args[0], *args[1:]]


def test_cli_batch_on_a_separately_started_scheduler_and_worker(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
               OCP_CACHE_DIR=os.environ.get("OCP_CACHE_DIR", str(tmp_path / "cache")))
    sched_file = tmp_path / "scheduler.json"
    logs = [open(tmp_path / name, "w") for name in ("scheduler.log", "worker.log")]
    procs = [subprocess.Popen(_dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                    "--scheduler-file", str(sched_file)), env=env, stdout=logs[0], stderr=logs[0])]
    try:
        deadline = time.monotonic() + 600  # a hang guard: the scheduler file is the marker
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen(_dask("worker", address, "--nthreads", "1", "--nworkers", "1",
                                            "--no-dashboard", "--host", "127.0.0.1"),
                                      env=env, stdout=logs[1], stderr=logs[1], cwd=tmp_path))
        with Client(address, timeout="300s") as c:
            c.wait_for_workers(1, timeout=600)
        out = tmp_path / "out"
        argv = ["batch", str(FLOCK), str(SHAPES), "--smoke", "--max-iter", str(MAX_ITER), "--no-pictures",
                "--scheduler", address, "--out", str(out), "--quiet"]
        assert main(argv) == 0
        doc = json.loads((out / "batch.json").read_text())
        assert doc["where"] == address and doc["counts"]["finished"] == 2
        worker_pids = {r["worker"].rsplit(":", 1)[1] for r in doc["tasks"]}
        assert str(os.getpid()) not in worker_pids  # solved in the worker process, not here
        task = expand([FLOCK], smoke=True, max_iter=MAX_ITER)[0]
        assert load_result(out / "flock_path").objective == pytest.approx(_local(task).objective, rel=1e-9)
        assert main(argv) == 0  # resumed: both verified, nothing solved again
        assert json.loads((out / "batch.json").read_text())["counts"]["skipped"] == 2
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for log in logs:
            log.close()


def test_cli_batch_reports_bad_inputs_in_one_line(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "missing.toml"), "--out", str(tmp_path)]) == 1
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["batch", str(FLOCK), "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"])
    assert exc.value.code == 2


def test_groups_spread_of_objective():
    records = [{"task": f"t{k}", "group": "g", "status": "CONVERGED", "objective": phi}
               for k, phi in enumerate([2.0, 1.0, 4.0])] + [{"task": "t3", "group": "g", "status": "FAILED"}]
    g = groups(records)["g"]
    assert g["best"] == "t1" and g["finished"] == 3 and g["starts"] == 4
    assert g["objective"] == {"min": 1.0, "median": 2.0, "max": 4.0, "relative_spread": 3.0}


def test_cli_batch_on_its_own_local_cluster(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    argv = ["batch", str(SCENARIOS / "flock_sh*.toml"), "--smoke", "--workers", "2", "--starts", "2",
            "--max-iter", str(MAX_ITER), "--no-pictures", "--out", str(out), "--dashboard"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "(2 workers)" in captured.err and "batch: 2/2 done, 0 running, 0 failed" in captured.err
    assert "dashboard: http://127.0.0.1:" in captured.err
    assert "flock_shapes_start-1" in captured.out and "multi-start" in captured.out
    doc = json.loads((out / "batch.json").read_text())
    assert doc["where"].startswith("tcp://127.0.0.1:") and doc["counts"]["finished"] == 2
    best = doc["groups"]["flock_shapes"]["best"]
    assert load_result(out / "flock_shapes").objective == load_result(out / best).objective
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:1")
    assert main(["batch", str(SHAPES), "--workers", "2", "--no-resume", "--out", str(out)]) == 1
    assert "--workers sets the size of a local cluster" in capsys.readouterr().err


def test_a_long_task_saves_its_best_iterate_while_running(tmp_path, monkeypatch):
    from ocp.batch import verified_record, worker

    monkeypatch.setattr(worker, "SAVE_EVERY", 0.0)  # save at every iteration
    task = expand([FLOCK], smoke=True, max_iter=MAX_ITER, pictures=False)[0]
    path = tmp_path / task.name / "result.npz"
    saver = worker._PeriodicSave(task, path)
    scenario, solver, u0 = build(task, callback=saver)
    saver.scenario = scenario
    solution = solve(scenario.problem, solver, u0=u0)
    running = load_result(path)  # the save after the last iteration: the best controls so far
    assert running.status == "RUNNING" and running.objective == pytest.approx(solution.objective, rel=1e-12)
    np.testing.assert_allclose(running.u, solution.u, rtol=1e-12)
    assert verified_record(task, tmp_path) is None  # a running save is solved again by a batch
