"""Running tasks on Dask: the client, resume, submission, progress and Ctrl-C.

Where tasks run (:func:`connect`): with a scheduler address (an argument or
``DASK_SCHEDULER_ADDRESS``) the user's existing cluster; otherwise a
``LocalCluster`` of worker processes on 127.0.0.1, one thread each, started for the
batch and closed after it. The local scheduler retries a task whose worker died
once (``distributed.scheduler.allowed-failures = 1``); a second death fails the task.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import zipfile
from pathlib import Path

from ..export import load_result
from .worker import FAILED, result_record, run_task

__all__ = ["connect", "run_tasks", "verified_record", "SCHEDULER_ENV", "CANCELLED", "Progress"]

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
CANCELLED = "CANCELLED"


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ImportError("batches run on Dask: pip install 'keyframe-ocp[batch]' (dask[distributed])") from None
    return distributed


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client``: to ``scheduler`` (or ``$DASK_SCHEDULER_ADDRESS``), else a new LocalCluster.

    workers : LocalCluster worker processes (default the number of cores); not
        allowed with a scheduler, whose workers are the cluster's.
    A local cluster listens on 127.0.0.1 only, its scheduler's HTTP endpoints (and the
    dashboard, when bokeh is installed: ``client.dashboard_link``) on a free port.
    """
    distributed = _distributed()
    scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if scheduler:
        if workers is not None:
            raise ValueError("--workers sets the size of a local cluster; with --scheduler the cluster's "
                             "own workers run the tasks (drop one of the two)")
        with distributed.Client(scheduler, timeout="20s") as client:
            yield client
        return
    n = (os.cpu_count() or 1) if workers is None else int(workers)
    if n < 1:
        raise ValueError(f"--workers must be at least 1, got {n}")
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                           dashboard_address=":0", silence_logs=40)
    try:
        with distributed.Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def verified_record(task, out) -> dict | None:
    """The record of this task's saved result if it exists, verifies and was made by this very task, else None.

    Verifies: the checksum (``ocp.load_result``), a finished status (not RUNNING or
    INTERRUPTED), the same scenario text and smoke setting, and the same solver
    settings and start (``stats["batch"]``).
    """
    path = Path(out) / task.name / "result.npz"
    if not path.exists():
        return None
    try:
        result = load_result(path)
    except (ValueError, OSError, KeyError, EOFError, zipfile.BadZipFile):  # damaged: solve it again
        return None
    scenario = result.scenario or {}
    same = (result.complete and result.status != "INTERRUPTED" and scenario.get("text") == task.text
            and bool(scenario.get("smoke")) == bool(task.smoke) and result.stats.get("batch") == task.identity())
    if not same:
        return None
    return {"task": task.name, "group": task.group, "start": task.start, "values": task.values,
            **result_record(result), "result": str(path), "error": "", "skipped": True}


class Progress:
    """One live line per batch on stderr: done/running/failed, elapsed, estimated remaining.

    On a terminal the line is redrawn in place; otherwise one line is printed per finished task.
    """

    def __init__(self, total: int, skipped: int, *, quiet: bool = False, stream=None):
        self.total, self.skipped, self.quiet = total, skipped, quiet
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.done = self.failed = self.running = 0
        self._last = ""

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        finished = self.done + self.failed
        left = self.total - self.skipped - finished
        eta = f", ~{elapsed / finished * left:.0f} s left" if finished and left else ""
        skipped = f", {self.skipped} skipped" if self.skipped else ""
        return (f"batch: {finished + self.skipped}/{self.total} done, {self.running} running, "
                f"{self.failed} failed{skipped}; {elapsed:.1f} s elapsed{eta}")

    def update(self, *, finished: bool) -> None:
        if self.quiet:
            return
        text = self.line()
        if self.tty:
            print("\r" + text.ljust(len(self._last)), end="", file=self.stream, flush=True)
        elif finished and text != self._last:
            print(text, file=self.stream, flush=True)
        self._last = text

    def close(self) -> None:
        if self.tty and not self.quiet and self._last:
            print(file=self.stream, flush=True)


def run_tasks(client, tasks, out, *, resume: bool = True, quiet: bool = False, on_record=None,
              poll: float = 0.25) -> tuple[list[dict], bool]:
    """Run ``tasks`` on ``client``; return (records in task order, interrupted).

    resume : skip tasks whose result verifies (:func:`verified_record`).
    on_record : called with each record as it arrives (e.g. to save the summary so far).
    A task that raised or whose worker died twice gets status "FAILED" with the
    message; on Ctrl-C the tasks not yet finished are cancelled (status "CANCELLED")
    and the finished results stay in place.
    """
    out = str(Path(out).resolve())
    records: dict[str, dict] = {}
    todo = []
    for task in tasks:
        record = verified_record(task, out) if resume else None
        if record is None:
            todo.append(task)
        else:
            records[task.name] = record
    progress = Progress(len(tasks), len(tasks) - len(todo), quiet=quiet)
    futures = {client.submit(run_task, task, out, key=f"keyframe-batch-{task.name}-{os.urandom(4).hex()}",
                             pure=False, retries=0): task for task in todo}
    submitted = {f.key: time.perf_counter() for f in futures}
    pending = set(futures)
    interrupted = False
    last_poll = 0.0
    try:
        while pending:
            finished = [f for f in pending if f.done()]
            for future in finished:
                pending.discard(future)
                task = futures[future]
                record = _collect(future, task)
                record["time_client"] = time.perf_counter() - submitted[future.key]
                records[task.name] = record
                if record["status"] == FAILED:
                    progress.failed += 1
                else:
                    progress.done += 1
                if on_record is not None:
                    on_record(record)
            now = time.perf_counter()
            if finished or now - last_poll > 1.0:
                progress.running = _running(client, pending)
                progress.update(finished=bool(finished))
                last_poll = now
            if pending:
                time.sleep(poll)
    except KeyboardInterrupt:
        interrupted = True
        client.cancel(list(pending))
        for future in pending:
            task = futures[future]
            records[task.name] = {"task": task.name, "group": task.group, "start": task.start,
                                  "values": task.values, "status": CANCELLED, "error": "cancelled by Ctrl-C"}
    finally:
        progress.close()
    return [records[t.name] for t in tasks if t.name in records], interrupted


def _collect(future, task) -> dict:
    try:
        return future.result()
    except Exception as exc:  # the task raised outside run_task's own handling, or its worker died
        return {"task": task.name, "group": task.group, "start": task.start, "values": task.values,
                "status": FAILED, "error": f"{type(exc).__name__}: {exc}"}


def _running(client, pending) -> int:
    """Tasks of ``pending`` being solved now; the scheduler's "processing" also lists the queued ones,
    so each worker counts at most its number of threads."""
    if not pending:
        return 0
    keys = {f.key for f in pending}
    try:
        processing = client.processing()
        nthreads = client.nthreads()
    except Exception:  # the scheduler did not answer this time; the count is only for display
        return 0
    return sum(min(sum(1 for k in ks if k in keys), nthreads.get(w, 1)) for w, ks in processing.items())
