"""The six commands: run, resume, compare, simulate, export, codegen.

Each takes the parsed arguments and returns an exit code (``EXIT_*``). Results go
to stdout, progress and warnings to stderr.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import codegen, plotting
from .._checks import suggest
from .._files import check_regular_file, clean_stale_temporaries
from ..export import export_result
from ..results import Result, load_result, save_result
from ..scenario import load_scenario, scenario_from_text
from ..solution import outcome, summary_line
from ..solvers import SOLVERS, available_solvers
from .session import SolveSession, provenance, say, warn

__all__ = ["EXIT_ERROR", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_USAGE", "cmd_codegen", "cmd_compare", "cmd_export",
           "cmd_resume", "cmd_run", "cmd_simulate"]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


# ---------------------------------------------------------------------------- commands
def cmd_run(args) -> int:
    """``run SCENARIO``: solve, save result.npz, write pictures."""
    scenario = _load(args)
    out = _prepare_out(_out_dir(args, scenario))
    session = _session(args, scenario, args.solver or scenario.solver_name, out / "result.npz")
    result, interrupted = session.run()
    result_path = session.result_path
    pictures = {} if args.no_pictures else _pictures(scenario, result, out, "result", convergence=True)
    _report(result, result_path, pictures)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def cmd_resume(args) -> int:
    """``resume RESULT``: warm-start from a saved result's controls and update that result."""
    source = _result_source(args.result)
    previous = load_result(source)
    if source.is_dir():
        source = source / "result.npz"
    scenario = _scenario_from_result(previous)
    u0 = _check_controls(scenario, previous.u, str(source))
    solver_name = args.solver or previous.solver or scenario.solver_name
    out = Path(args.out) if args.out else source.parent
    result_path = out / "result.npz" if args.out else source.with_suffix(".npz")
    _prepare_out(out)
    if not args.quiet:
        say(f"resuming {source} ({previous.status}, objective {previous.objective:.6g}, "
            f"{previous.iterations} iterations so far)", file=sys.stderr)
    session = _session(args, scenario, solver_name, result_path, previous=previous)
    result, interrupted = session.run(u0)
    result_path = session.result_path
    pictures = {} if args.no_pictures else _pictures(scenario, result, out, result_path.stem, convergence=True)
    _report(result, result_path, pictures)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def cmd_compare(args) -> int:
    """``compare SCENARIO``: solve with each solver, print a table, plot the convergence."""
    scenario = _load(args)
    out = _prepare_out(_out_dir(args, scenario) / "compare")
    names = args.solvers.split(",") if args.solvers else available_solvers()
    for name in names:
        if name not in SOLVERS:
            raise ValueError(f"unknown solver {name!r}{suggest(name, SOLVERS)}")
    results, paths, interrupted = {}, {}, False
    for name in names:
        session = _session(args, scenario, name, out / f"{name}.npz", label=name)
        result, interrupted = session.run()
        results[name], paths[name] = result, session.result_path
        if interrupted:
            warn(f"interrupted during {name}; comparing the solvers run so far")
            break
    say(_table(results))
    if results:
        path = out / "convergence.png"
        try:
            plotting.plot_convergence(results, path)
            say(f"convergence plot: {path}")
        except OSError as exc:
            warn(f"convergence plot not written ({exc.strerror or exc})")
        for name in results:
            say(f"result ({name}): {paths[name]}")
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def cmd_simulate(args) -> int:
    """``simulate SCENARIO|RESULT``: forward simulation, uncontrolled or under saved controls."""
    source = Path(args.source)
    u, origin = None, "no control"
    if source.suffix == ".npz" or source.is_dir():
        source = _result_source(source)
        if args.controls:
            raise ValueError("give either a result file or a scenario with --controls, not both")
        saved = load_result(source)
        scenario = _scenario_from_result(saved)
        u, origin = saved.u, f"the controls of {source}"
    else:
        scenario = load_scenario(source, smoke=True if args.smoke else None)
        if args.controls:
            u = load_result(_result_source(args.controls)).u
            origin = f"the controls of {args.controls}"
    if u is not None:
        u = _check_controls(scenario, u, origin)
    out = _prepare_out(_out_dir(args, scenario))
    t = time.perf_counter()
    result = Result.from_controls(scenario.problem, u, status="SIMULATED", **provenance(scenario))
    wall = time.perf_counter() - t
    path = save_result(result, out / "simulation.npz")
    pictures = {} if args.no_pictures else _pictures(scenario, result, out, "simulation", convergence=False)
    say(f"simulated {scenario.name} ({scenario.problem.n_steps} steps, {origin}) in {wall:.2f} s; "
        f"{_outcome(result)}")
    _paths(path, pictures)
    return EXIT_OK


def cmd_export(args) -> int:
    """``export RESULT --format F``: write the trajectory for animation packages."""
    source = _result_source(args.result)
    result = load_result(source)
    base = source if source.is_dir() else source.parent
    out = Path(args.out) if args.out else base / "export"
    paths = export_result(result, args.format, out, fps=args.fps, steps_per_frame=args.steps_per_frame,
                          start_frame=args.start_frame)
    if len(paths) == 1:
        say(f"wrote {paths[0]}")
    else:
        say(f"wrote {len(paths)} files: {paths[0]} ... {paths[-1]}")
    return EXIT_OK


def cmd_codegen(args) -> int:
    """``codegen SCENARIO DIR``: the standalone C export of the scenario's problem."""
    scenario = _load(args)
    written = codegen.export(scenario.problem, args.dir)
    say(f"wrote the standalone C export of {scenario.name} to {args.dir}")
    for role, path in written.items():
        say(f"  {role}: {path}")
    return EXIT_OK


# ---------------------------------------------------------------------------- helpers
def _load(args):
    return load_scenario(args.scenario, smoke=True if args.smoke else None)


def _out_dir(args, scenario) -> Path:
    return Path(args.out) if args.out else Path("out") / scenario.name


def _prepare_out(out: Path) -> Path:
    """Make sure the output folder exists and can be written, before any solve (ValueError if not).

    Also removes the temporaries that killed runs (``kill -9``) left in it.
    """
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ValueError(f"the output path {str(out)!r} exists and is not a folder; choose another --out") from None
    except OSError as exc:
        raise ValueError(f"cannot create the output folder {str(out)!r}: {exc.strerror or exc}; "
                         "choose another --out (or a shorter scenario name)") from None
    if not out.is_dir():
        raise ValueError(f"the output path {str(out)!r} is not a folder; choose another --out")
    try:
        fd, probe = tempfile.mkstemp(dir=out, prefix=".keyframe-write-test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"the output folder {str(out)!r} is not writable ({exc.strerror or exc}); choose "
                         "another --out or fix its permissions") from None
    clean_stale_temporaries(out)
    return out


def _result_source(path) -> Path:
    """A result path as given: a folder (its result.npz is read) or a regular file, never a FIFO or device."""
    path = Path(path)
    if path.is_dir():
        check_regular_file(path / "result.npz", "result file")
        return path
    if path.exists() or path.is_symlink():
        check_regular_file(path, "result file")
    return path


def _session(args, scenario, solver_name: str, result_path: Path, **options) -> SolveSession:
    return SolveSession(scenario, solver_name, result_path, max_iter=args.max_iter, time_limit=args.time_limit,
                        quiet=args.quiet, save_every=args.save_every, **options)


def _scenario_from_result(result: Result):
    record = result.scenario or {}
    if "text" not in record:
        raise ValueError("the result file does not hold its scenario; it cannot be resumed")
    return scenario_from_text(record["text"], source=f"{record.get('name', 'scenario')} (saved in the result)",
                              smoke=bool(record.get("smoke", False)), name=record.get("name"))


def _check_controls(scenario, u, source: str) -> np.ndarray:
    shape = tuple(scenario.problem.u_shape)
    if tuple(np.shape(u)) != shape:
        raise ValueError(f"the controls in {source} have shape {tuple(np.shape(u))}, but scenario "
                         f"{scenario.name!r} needs {shape} (a different size or smoke setting?)")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"the controls in {source} contain NaN or inf")
    return u


def _pictures(scenario, result: Result, out: Path, stem: str, *, convergence: bool) -> dict:
    with contextlib.suppress(KeyboardInterrupt):
        try:
            return _save_pictures(scenario, result, out, stem, convergence=convergence)
        except OSError as exc:
            warn(f"pictures not written ({exc.strerror or exc}); the result is saved")
            return {}
    warn("pictures skipped (interrupted)")
    return {}


def _save_pictures(scenario, result: Result, out: Path, stem: str, *, convergence: bool) -> dict:
    return plotting.save_pictures(scenario.problem, result, out, stem, fps=scenario.output.fps,
                                  steps_per_frame=scenario.output.steps_per_frame,
                                  faces=scenario.faces, convergence=convergence,
                                  obstacles=getattr(scenario.model, "obstacles", ()))


# ---------------------------------------------------------------------------- printing
def _outcome(result: Result) -> str:
    return outcome(result.objective, result.keyframe_errors)


def _status_line(result: Result) -> str:
    """The format of :meth:`ocp.Solution.summary`, for a result."""
    return summary_line(result.solver or "simulation", result.status, result.iterations, result.n_evaluations,
                        result.wall_time, result.objective, result.keyframe_errors)


def _report(result: Result, path: Path, pictures: dict) -> None:
    say(_status_line(result))
    message = (result.stats or {}).get("message")
    if result.status in _EXPLAINED and message:
        say(f"  {message}")  # e.g. where the rollout diverged
    _paths(path, pictures)


# Statuses whose solver message is printed under the status line.
_EXPLAINED = ("NONFINITE", "FAILED", "LINE_SEARCH_FAILED")


def _paths(path: Path, pictures: dict) -> None:
    say(f"result: {path}")
    for kind, p in pictures.items():
        say(f"{kind}: {p}")


def _table(results: dict) -> str:
    rows = [("solver", "status", "iterations", "evaluations", "wall [s]", "objective", "keyframe errors [m]")]
    for name, r in results.items():
        rows.append((name, r.status, str(r.iterations), str(r.n_evaluations), f"{r.wall_time:.2f}",
                     f"{r.objective:.6g}", " ".join(f"{e:.3g}" for e in r.keyframe_errors)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i in (0, 1, 6) else c.rjust(w)
                       for i, (c, w) in enumerate(zip(row, widths, strict=True))).rstrip()
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
