"""``keyframe batch``: many scenarios, sweep cases and random starts on Dask (:mod:`ocp.batch`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..batch import expand, run_batch, table
from .session import say, warn

__all__ = ["add_batch", "cmd_batch"]

EXIT_OK, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 130

_EPILOG = """\
examples:
  keyframe batch examples/scenarios --smoke --workers 2 --no-pictures --out out/batch
  keyframe batch examples/sweeps/flock_alpha.toml --smoke --out out/sweep
  dask scheduler --host 127.0.0.1 &  dask worker tcp://127.0.0.1:8786 --nthreads 1 &
  keyframe batch 'examples/scenarios/flock_*.toml' --smoke --scheduler tcp://127.0.0.1:8786

Re-running the same command skips the tasks whose result exists and verifies.
exit codes: 0 every task finished, 1 a task failed (the others still ran), 130 Ctrl-C
"""


def add_batch(sub) -> None:
    """Add the ``batch`` sub-parser to ``sub`` (the parser's sub-parsers)."""
    p = sub.add_parser("batch", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_EPILOG,
                       help="solve many scenarios, sweeps and random starts on Dask",
                       description="Solve scenario files, folders, globs and sweep files (TOML with a [sweep] "
                                   "table) as one Dask task each: on a local cluster of worker processes, or on "
                                   "the cluster at --scheduler / $DASK_SCHEDULER_ADDRESS. Each task writes "
                                   "OUT/<task>/result.npz as `keyframe run` does; OUT/batch.json and "
                                   "OUT/batch.png summarise the batch.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="scenario .toml, folder, glob or sweep file")
    p.add_argument("--out", metavar="DIR", default="out/batch", help="output folder (default out/batch)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: the cores)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786 (default $DASK_SCHEDULER_ADDRESS)")
    p.add_argument("--solver", help="solver name for every task (default: each scenario's [solver] name)")
    p.add_argument("--max-iter", type=int, metavar="N", help="override the iteration limit")
    p.add_argument("--time-limit", type=float, metavar="SECONDS", help="stop each solve after this long")
    p.add_argument("--starts", type=int, metavar="K",
                   help="K starts per scenario: 0 from zero controls, 1..K-1 seeded perturbations (keeps the best)")
    p.add_argument("--smoke", action="store_true", help="use the scenarios' [smoke] sizes (as OCP_SMOKE=1)")
    p.add_argument("--no-pictures", action="store_true", help="skip each task's GIF/MP4 and plots")
    p.add_argument("--no-resume", action="store_true", help="solve every task again, even those already saved")
    p.add_argument("--dashboard", action="store_true", help="print the Dask dashboard address (it needs bokeh)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_batch)


def cmd_batch(args) -> int:
    """``batch INPUT...``: expand, solve on Dask, print the table, write batch.json and batch.png."""
    from ..scenario import smoke_enabled

    if args.max_iter is not None and args.max_iter < 0:
        raise ValueError(f"--max-iter must be >= 0, got {args.max_iter}")
    tasks = expand(args.inputs, smoke=bool(args.smoke) or smoke_enabled(), solver=args.solver,
                   max_iter=args.max_iter, time_limit=args.time_limit, pictures=not args.no_pictures,
                   starts=args.starts)
    out = Path(args.out)

    def connected(client):
        if args.quiet:
            return
        workers = len(client.scheduler_info().get("workers", {}))
        say(f"batch: {len(tasks)} tasks on {client.scheduler.address} ({workers} workers); results in {out}",
            file=sys.stderr)
        if args.dashboard:
            say(f"dashboard: {client.dashboard_link}", file=sys.stderr)

    doc, interrupted = run_batch(tasks, out, scheduler=args.scheduler, workers=args.workers,
                                 resume=not args.no_resume, quiet=args.quiet,
                                 on_connect=connected)
    records = doc["tasks"]
    say(table(records))
    say(f"summary: {out / 'batch.json'}")
    if records:
        say(f"overview: {out / 'batch.png'}")
    for name, group in doc["groups"].items():
        if group.get("best_result"):
            say(f"best of {name}: {group['best']} -> {group['best_result']}")
    if interrupted:
        warn("interrupted: pending tasks cancelled, finished results kept; run the same command to resume")
        return EXIT_INTERRUPTED
    failed = doc["counts"]["failed"]
    if failed:
        warn(f"{failed} of {len(records)} tasks failed (see the table and {out / 'batch.json'})")
        return EXIT_ERROR
    return EXIT_OK
