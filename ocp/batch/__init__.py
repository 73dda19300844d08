"""Batches and sweeps on Dask: many scenarios, sweep cases and random starts, one Dask task each.

A batch is a list of :class:`Task` (scenario TOML text plus solver settings and a
start); :func:`expand` makes them from scenario files, folders, globs and sweep
files (:mod:`ocp.batch.sweep`), :func:`run_batch` solves them on a
``distributed.Client`` (a LocalCluster of one-thread worker processes by default,
or the user's cluster) and writes ``OUT/<task>/result.npz`` per task plus
``OUT/batch.json`` and ``OUT/batch.png``. :func:`solve_many` returns the
:class:`ocp.Solution` objects in order, for a notebook with its own ``Client``.

Dask is an optional dependency (``pip install 'keyframe-ocp[batch]'``); it is
imported only when a batch runs.

* :mod:`.tasks`: Task, Case, safe_name, tasks_for.
* :mod:`.inputs`: expand (files, folders, globs, sweep files → tasks).
* :mod:`.sweep`: sweep files and the small TOML writer.
* :mod:`.worker`: what runs on a worker (run_task, solve_task).
* :mod:`.engine`: the client, resume, progress, Ctrl-C.
* :mod:`.summary`: batch.json, the table, the overview picture, the multi-start spread.
"""

from .api import run_batch, solve_many
from .engine import SCHEDULER_ENV, connect, verified_record
from .inputs import expand
from .summary import groups, plot_overview, table
from .sweep import dumps, read_sweep
from .tasks import Case, Task, safe_name, tasks_for
from .worker import initial_controls, run_task, solve_task

__all__ = ["Case", "SCHEDULER_ENV", "Task", "connect", "dumps", "expand", "groups", "initial_controls",
           "plot_overview", "read_sweep", "run_batch", "run_task", "safe_name", "solve_many", "solve_task",
           "table", "tasks_for", "verified_record"]
