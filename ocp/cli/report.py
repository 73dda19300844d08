"""What a command leaves for the user: its exit code, the lines it prints and the pictures it writes."""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path

from models import capabilities

from .. import plotting
from ..export import Result
from ..solution import outcome, summary_line
from .session import say, warn

__all__ = ["EXIT_ERROR", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_USAGE", "keyframe_line", "outcome_line",
           "pictures_or_not", "print_paths", "report", "table", "write_pictures"]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


# ---------------------------------------------------------------------------- pictures
def pictures_or_not(args, session, scenario, result: Result, out: Path, stem: str) -> dict:
    """The pictures of a solve; with --no-pictures (or after a second Ctrl-C) none, and stale ones removed."""
    if not (args.no_pictures or session.skip_pictures):
        return write_pictures(scenario, result, out, stem, convergence=True, quiet=args.quiet)
    if session.skip_pictures and not args.no_pictures:
        warn("pictures skipped (Ctrl-C twice)")
    removed = plotting.remove_pictures(out, stem)
    if removed:
        warn(f"removed {len(removed)} picture(s) of an earlier run of {out / stem} (they showed another result)")
    return {}


def write_pictures(scenario, result: Result, out: Path, stem: str, *, convergence: bool, quiet: bool = False) -> dict:
    """Every picture of ``result`` (:func:`ocp.plotting.save_pictures`); {kind: path}, {} when skipped."""
    t = time.perf_counter()
    if not quiet:
        say("writing pictures (animation, storyboard, plots; Ctrl-C skips them) ...", file=sys.stderr)
    with contextlib.suppress(KeyboardInterrupt):
        try:
            pictures = _save_pictures(scenario, result, out, stem, convergence=convergence)
        except OSError as exc:
            warn(f"pictures not written ({exc.strerror or exc}); the result is saved")
            return {}
        if not quiet:
            say(f"pictures written in {time.perf_counter() - t:.1f} s", file=sys.stderr)
        return pictures
    warn("pictures skipped (interrupted)")
    return {}


def _save_pictures(scenario, result: Result, out: Path, stem: str, *, convergence: bool) -> dict:
    return plotting.save_pictures(scenario.problem, result, out, stem, fps=scenario.output.fps,
                                  steps_per_frame=scenario.output.steps_per_frame,
                                  faces=scenario.faces, convergence=convergence,
                                  obstacles=capabilities(scenario.model).obstacles)


# ---------------------------------------------------------------------------- printing
def outcome_line(result: Result) -> str:
    return outcome(result.objective, result.keyframe_errors)


def _status_line(result: Result) -> str:
    """The format of :meth:`ocp.Solution.summary`, for a result."""
    return summary_line(result.solver or "simulation", result.status, result.iterations, result.n_evaluations,
                        result.wall_time, result.objective, result.keyframe_errors)


def report(result: Result, path: Path, pictures: dict, problem=None) -> None:
    say(_status_line(result))
    message = (result.stats or {}).get("message")
    if result.status in _EXPLAINED and message:
        say(f"  {message}")  # e.g. where the rollout diverged
    if problem is not None and len(result.keyframe_errors):
        say(keyframe_line(problem, result.keyframe_errors))
    print_paths(path, pictures)


# Statuses whose solver message is printed under the status line.
_EXPLAINED = ("NONFINITE", "FAILED", "LINE_SEARCH_FAILED")


def keyframe_line(problem, errors) -> str:
    """"keyframe errors: #1 (step 20, 2 s) 0.094 m, …": numbered as in every picture."""
    parts = [f"{plotting.keyframe_label(k, kf, problem.dt)} {e:.3g} {plotting.keyframe_unit(kf)}"
             for k, (kf, e) in enumerate(zip(problem.keyframes, errors, strict=True))]
    return "keyframe errors: " + ", ".join(parts)


def print_paths(path: Path, pictures: dict) -> None:
    say(f"result: {path}")
    for kind, p in pictures.items():
        say(f"{kind}: {p}")


def table(results: dict) -> str:
    n_kf = max((len(r.keyframe_errors) for r in results.values()), default=0)
    numbers = " ".join(plotting.keyframe_number(k) for k in range(n_kf))
    rows = [("solver", "status", "iterations", "evaluations", "wall [s]", "objective", f"keyframe errors {numbers}")]
    for name, r in results.items():
        rows.append((name, r.status, str(r.iterations), str(r.n_evaluations), f"{r.wall_time:.2f}",
                     f"{r.objective:.6g}", " ".join(f"{e:.3g}" for e in r.keyframe_errors)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i in (0, 1, 6) else c.rjust(w)
                       for i, (c, w) in enumerate(zip(row, widths, strict=True))).rstrip()
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
