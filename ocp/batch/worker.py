"""What runs on a Dask worker: build the scenario from its text, solve one start, save the result.

Each function here is a Dask task: its arguments are a :class:`~ocp.batch.tasks.Task`
(scenario text and settings, plain values) and the output folder; it returns plain
values (a record dict, or an :class:`ocp.Solution` of numpy arrays). Nothing
CasADi-made crosses the wire. BLAS is held to one thread around the whole task
(threadpoolctl), as the workers run one thread each. Generated C is compiled into
the worker's own per-user cache (``$OCP_CACHE_DIR`` or the user cache folder of
the account the worker runs as), shared by the starts and sweep cases of one
problem structure.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
import traceback
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from models import capabilities

from ..errors import DivergenceError
from ..export import Result, save_result
from ..plotting import save_pictures
from ..scenario import scenario_from_text
from ..solve import solve

__all__ = ["build", "initial_controls", "run_task", "solve_task", "FAILED", "SAVE_EVERY"]

FAILED = "FAILED"


#: Seconds between saves of the best iterate during a long task (status RUNNING, as ``keyframe run``).
SAVE_EVERY = 30.0


def build(task, callback=None):
    """(scenario, solver, u0) of a task; the problem compiled first when the solver uses generated C.

    callback : the solver's per-iteration callback (an :class:`ocp.Iterate` each), or None;
        with max_iter and time_limit one of the settings every registered solver takes
        (:data:`ocp.solvers.RUN_SETTINGS`).
    """
    scenario = scenario_from_text(task.text, source=task.source, path=None if task.path is None else Path(task.path),
                                  smoke=task.smoke, name=task.group)
    solver = scenario.solver(task.solver, max_iter=task.max_iter, time_limit=task.time_limit, callback=callback)
    if solver.codegen:
        scenario = scenario.with_problem(scenario.problem.compile())
    return scenario, solver, initial_controls(scenario.problem, task)


def initial_controls(problem, task) -> np.ndarray | None:
    """u0 of the task's start: None (zeros) for start 0, else perturbation · N(0, 1) inside the bounds.

    Shape ``problem.u_shape``; drawn with ``numpy.random.default_rng([seed, start])``, so
    a start's u0 is the same on every machine and every run.
    """
    if task.start == 0:
        return None
    rng = np.random.default_rng([int(task.seed), int(task.start)])
    u0 = float(task.perturbation) * rng.standard_normal(tuple(problem.u_shape))
    if problem.u_bounds is not None:
        lower, upper = (np.reshape(b, problem.u_shape) for b in problem.u_bounds)
        u0 = np.clip(u0, lower, upper)
    return u0


def solve_task(task):
    """Solve one task and return its :class:`ocp.Solution` (for :func:`ocp.batch.solve_many`)."""
    with threadpool_limits(limits=1):
        scenario, solver, u0 = build(task)
        return solve(scenario.problem, solver, u0=u0)


def run_task(task, out: str) -> dict:
    """Solve one task, write ``out/<task.name>/result.npz`` (+ pictures) and return its record.

    Never raises for a bad scenario or a failed solve: the record then has status
    "FAILED" and the message (``error``). Record keys: task, group, start, status,
    objective, keyframe_errors [m or m/s], iterations, n_evaluations, wall_time (the
    solver's) and time_task (the whole task) [s], time_build, time_compile,
    time_save [s], cache_hit, result (path), worker (host:pid), error.
    """
    t0 = time.perf_counter()
    record = {"task": task.name, "group": task.group, "start": task.start, "values": task.values,
              "worker": f"{platform.node()}:{os.getpid()}", "status": FAILED, "error": ""}
    try:
        with threadpool_limits(limits=1):
            saver = _PeriodicSave(task, Path(out) / task.name / "result.npz")
            scenario, solver, u0 = build(task, callback=saver)
            saver.scenario = scenario
            info = scenario.problem.functions.compile_info
            record.update(time_build=time.perf_counter() - t0, cache_hit=getattr(info, "cache_hit", None),
                          time_compile=float(getattr(info, "time_compile", 0.0) or 0.0))
            solution = solve(scenario.problem, solver, u0=u0)
            t_save = time.perf_counter()
            result = Result.from_solution(solution, metadata=scenario.record(), faces=scenario.faces,
                                          edges=scenario.edges)
            result = dataclasses.replace(result, stats=dict(result.stats, batch=task.identity()))
            folder = Path(out) / task.name
            path = save_result(result, folder / "result.npz")
            if task.pictures:
                save_pictures(scenario.problem, result, folder, "result", fps=scenario.output.fps,
                              steps_per_frame=scenario.output.steps_per_frame, faces=scenario.faces,
                              convergence=True, obstacles=capabilities(scenario.model).obstacles)
        record.update(result_record(result), result=str(path), time_save=time.perf_counter() - t_save)
    except (ValueError, TypeError, FileNotFoundError, DivergenceError, ArithmeticError, RuntimeError) as exc:
        record["error"] = f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # an unexpected failure: keep its origin for the report
        lines = traceback.format_exception(exc)
        record["error"] = f"{type(exc).__name__}: {exc} ({lines[-2].strip() if len(lines) > 1 else ''})"
    record["time_task"] = time.perf_counter() - t0
    return record


class _PeriodicSave:
    """The solver callback of a task: keeps the best iterate and saves it every SAVE_EVERY seconds.

    The save has status RUNNING, so a task whose worker is lost or cancelled leaves its
    best controls for ``keyframe resume``; a batch re-runs such a task (it does not verify).
    """

    def __init__(self, task, path: Path):
        self.task, self.path, self.scenario = task, path, None
        self.best_u, self.best = None, np.inf
        self.history, self.times, self.last = [], [], time.perf_counter()

    def __call__(self, iterate) -> None:
        self.history.append(float(iterate.objective))
        self.times.append(float(iterate.time))
        if iterate.u is not None and iterate.objective < self.best:
            self.best, self.best_u = float(iterate.objective), np.array(iterate.u)
        if self.best_u is not None and time.perf_counter() - self.last > SAVE_EVERY:
            scenario = self.scenario
            result = Result.from_controls(scenario.problem, self.best_u, status="RUNNING",
                                          solver=self.task.solver or scenario.solver_name, history=self.history,
                                          history_time=self.times, iterations=max(len(self.history) - 1, 0),
                                          wall_time=self.times[-1], stats={"batch": self.task.identity()},
                                          metadata=scenario.record(), faces=scenario.faces,
                                          edges=scenario.edges)
            save_result(result, self.path)
            self.last = time.perf_counter()


def result_record(result: Result) -> dict:
    """The figures of a saved result that a batch record holds."""
    return {"status": result.status, "objective": float(result.objective),
            "keyframe_errors": [float(e) for e in result.keyframe_errors], "iterations": int(result.iterations),
            "n_evaluations": int(result.n_evaluations), "wall_time": float(result.wall_time)}
