"""The two entry points: :func:`run_batch` (tasks → result folders and a summary) and :func:`solve_many`."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from ..export import load_result, save_result
from ..problem import KeyframeProblem
from ..scenario import Scenario
from ..solvers import AbstractSolver
from .engine import connect, run_tasks, verified_record
from .inputs import expand
from .summary import plot_overview, summary, write_summary
from .tasks import Task, safe_name

__all__ = ["run_batch", "solve_many"]


def run_batch(tasks, out, *, client=None, scheduler: str | None = None, workers: int | None = None,
              resume: bool = True, quiet: bool = False, picture: bool = True,
              on_connect=None) -> tuple[dict, bool]:
    """Solve every task on Dask, one task each; return (the summary document, interrupted).

    tasks : :class:`~ocp.batch.tasks.Task` list (:func:`~ocp.batch.tasks.expand`).
    out : the output folder: ``OUT/<task>/result.npz`` per task (as ``keyframe run``
        writes it), ``OUT/<group>/result.npz`` a copy of the best start of each
        multi-start group, ``OUT/batch.json`` (rewritten as tasks finish) and
        ``OUT/batch.png``, the overview picture.
    client : a ``distributed.Client`` to use (left open); else :func:`~ocp.batch.engine.connect`
        with ``scheduler`` / ``workers``.
    resume : skip tasks whose saved result verifies; failed and missing ones run again
        (when every task verifies, no cluster is started).
    on_connect : called with the client once connected (e.g. to print the dashboard address).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if client is None and resume and all(verified_record(t, out) is not None for t in tasks):
        return _run(None, tasks, out, t0, resume, quiet, picture, None)  # nothing to solve: no cluster
    if client is None:
        with connect(scheduler, workers) as own:
            return _run(own, tasks, out, t0, resume, quiet, picture, on_connect)
    return _run(client, tasks, out, t0, resume, quiet, picture, on_connect)


def _run(client, tasks, out: Path, t0: float, resume: bool, quiet: bool, picture: bool, on_connect):
    if on_connect is not None:
        on_connect(client)
    where = "" if client is None else str(getattr(client.scheduler, "address", ""))
    seen: list[dict] = []

    def save_so_far(record):
        seen.append(record)
        write_summary(summary(seen, wall_time=time.perf_counter() - t0, where=where), out / "batch.json")

    records, interrupted = run_tasks(client, tasks, out, resume=resume, quiet=quiet, on_record=save_so_far)
    doc = summary(records, interrupted=interrupted, wall_time=time.perf_counter() - t0, where=where)
    for name, group in doc["groups"].items():
        if group["starts"] > 1 and group["best"]:
            best = next(r for r in records if r["task"] == group["best"])
            group["best_result"] = str(save_result(load_result(best["result"]), out / name / "result.npz"))
    write_summary(doc, out / "batch.json")
    if picture and records:
        plot_overview(records, out / "batch.png")
    return doc, interrupted


def solve_many(scenarios_or_problems, solver=None, client=None, *, smoke: bool | None = None,
               errors: str = "raise") -> list:
    """Solve many scenarios on Dask, one task each; return their :class:`ocp.Solution` in order.

    A sweep file among the paths gives one solution per case and start, in its order.

    scenarios_or_problems : :class:`ocp.Scenario` objects, scenario file paths, or
        :class:`~ocp.batch.tasks.Task` objects. A task sends the scenario's TOML *text*;
        a built :class:`ocp.KeyframeProblem` is refused (TypeError), since CasADi
        objects are never pickled to workers: pass its Scenario instead.
    solver : a solver name ("lbfgs", "ipopt", ...), or None for each scenario's own
        solver with its options. A solver object (``ocp.LBFGS(max_iter=20)``) is refused:
        give its name and set the options in the scenario.
    client : a ``distributed.Client`` (e.g. a notebook's own); by default the current
        default client, else a LocalCluster started for this call.
    smoke : for file paths, apply their ``[smoke]`` sizes (default ``OCP_SMOKE=1``);
        a Scenario keeps its own setting.
    errors : "raise" re-raises the first failure once every task has finished;
        "return" puts the exception in place of that solution.
    """
    from .worker import solve_task

    if errors not in ("raise", "return"):
        raise ValueError(f"errors must be 'raise' or 'return', got {errors!r}")
    if isinstance(solver, AbstractSolver):
        raise TypeError("solve_many takes a solver name (e.g. 'lbfgs'), not a solver object: set its options "
                        "in the scenario's [solver] table, or build Tasks with max_iter / time_limit")
    if solver is not None and not isinstance(solver, str):
        raise TypeError(f"solver must be a solver name or None, got {type(solver).__name__}")
    if isinstance(scenarios_or_problems, (str, Path, Scenario, Task, KeyframeProblem)):
        scenarios_or_problems = [scenarios_or_problems]
    tasks = [t for i, item in enumerate(scenarios_or_problems) for t in _as_tasks(item, solver, smoke, i)]
    if client is None:
        client = _default_client()
    if client is None:
        with connect() as own:
            return _gather(own, solve_task, tasks, errors)
    return _gather(client, solve_task, tasks, errors)


def _default_client():
    try:
        from distributed import default_client
    except ImportError:
        return None
    try:
        return default_client()
    except ValueError:
        return None


def _gather(client, fn, tasks, errors: str) -> list:
    futures = client.map(fn, tasks, pure=False)
    results, first = [], None
    for future in futures:  # every task finishes before the first failure is raised
        try:
            results.append(future.result())
        except Exception as exc:
            results.append(exc)
            first = first or exc
    if first is not None and errors == "raise":
        raise first
    return results


def _as_tasks(item, solver, smoke, index: int) -> list[Task]:
    """The tasks of one item: one, or one per case and start of a sweep file."""
    if isinstance(item, Task):
        return [item if solver is None else dataclasses.replace(item, solver=solver)]
    if isinstance(item, KeyframeProblem):
        raise TypeError(f"item {index} is a KeyframeProblem: solve_many sends scenario text to the workers, never "
                        "a built problem; pass the ocp.Scenario (ocp.load_scenario(path)) or its file path")
    if isinstance(item, Scenario):
        path = None if item.path is None else str(item.path)
        return [Task(name=safe_name(item.name), group=item.name, text=item.text, source=path or item.name,
                     path=path, smoke=item.smoke, solver=solver)]
    if isinstance(item, (str, Path)):
        return expand([item], solver=solver, smoke=_smoke(smoke))
    raise TypeError(f"item {index}: expected an ocp.Scenario, a scenario file path or a Task, "
                    f"got {type(item).__name__}")


def _smoke(smoke) -> bool:
    from ..scenario import smoke_enabled

    return smoke_enabled() if smoke is None else bool(smoke)

