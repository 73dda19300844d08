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

from models import capabilities

from .. import codegen, plotting
from .._checks import suggest
from .._files import check_regular_file, clean_stale_temporaries, safe_name
from ..export import Result, export_plan, export_result, load_result, save_result
from ..scenario import carry_controls, load_scenario, scenario_from_text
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
    result_path = out / "result.npz"
    solver_name = args.solver or scenario.solver_name
    u0, stopped = _run_stages(args, scenario, solver_name, out)
    if stopped:  # Ctrl-C in a stage: the warm start so far is the result
        result = Result.from_controls(scenario.problem, u0, status="INTERRUPTED", solver=solver_name,
                                      **provenance(scenario))
        save_result(result, result_path)
        _report(result, result_path, {}, scenario.problem)
        return EXIT_INTERRUPTED
    session = _session(args, scenario, solver_name, result_path)
    result, interrupted = session.run(u0)
    result_path = session.result_path
    pictures = _pictures_or_not(args, session, scenario, result, out, "result")
    _report(result, result_path, pictures, scenario.problem)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def cmd_resume(args) -> int:
    """``resume RESULT``: warm-start from a saved result's controls and update that result.

    The result is loaded and checked first (checksum over arrays and metadata, every
    field validated); then only its stored scenario text is run again, through the
    same loader as a scenario file (so its solver options pass the IPOPT allow-list).
    """
    source = _result_source(args.result)
    if source.suffix == ".toml":
        raise ValueError(f"resume continues a saved result (result.npz or its folder), and {source} is a "
                         f"scenario: solve it with `keyframe run {source}`")
    previous = load_result(source)
    if source.is_dir():
        source = source / "result.npz"
    scenario = _scenario_from_result(previous, source)
    u0 = _check_controls(scenario, previous.u, str(source))
    solver_name = args.solver or previous.solver or scenario.solver_name
    out = Path(args.out) if args.out else source.parent
    result_path = out / "result.npz" if args.out else source.with_suffix(".npz")
    _prepare_out(out)
    if not args.quiet:
        origin = (previous.scenario or {}).get("path") or "no file (made from text)"
        say(f"resuming {source}: scenario {scenario.name!r} (originally from {origin}; run again from the "
            f"text stored in the result{', smoke sizes' if scenario.smoke else ''}), {previous.status}, "
            f"objective {previous.objective:.6g}, {previous.iterations} iterations so far, "
            f"solver {solver_name}", file=sys.stderr)
    session = _session(args, scenario, solver_name, result_path, previous=previous)
    result, interrupted = session.run(u0)
    result_path = session.result_path
    pictures = _pictures_or_not(args, session, scenario, result, out, result_path.stem)
    _report(result, result_path, pictures, scenario.problem)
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
        scenario = _scenario_from_result(saved, source)
        u, origin = saved.u, f"the controls of {source}"
    else:
        scenario = load_scenario(source, smoke=True if args.smoke else None)
        if args.controls:
            u = load_saved(args.controls).u
            origin = f"the controls of {args.controls}"
    if u is not None:
        u = _check_controls(scenario, u, origin)
    out = _prepare_out(_out_dir(args, scenario))
    t = time.perf_counter()
    result = Result.from_controls(scenario.problem, u, status="SIMULATED", **provenance(scenario))
    wall = time.perf_counter() - t
    path = save_result(result, out / "simulation.npz")
    if args.no_pictures:
        pictures = {}
        if plotting.remove_pictures(out, "simulation"):
            warn(f"removed the pictures of an earlier simulation in {out}")
    else:
        pictures = _pictures(scenario, result, out, "simulation", convergence=False)
    say(f"simulated {scenario.name} ({scenario.problem.n_steps} steps, {origin}) in {wall:.2f} s; "
        f"{_outcome(result)}")
    say(_keyframe_line(scenario.problem, result.keyframe_errors))
    _paths(path, pictures)
    return EXIT_OK


def cmd_export(args) -> int:
    """``export RESULT --format F``: write the trajectory for animation packages."""
    source = _result_source(args.result)
    result = load_saved(source)
    base = source if source.is_dir() else source.parent
    out = Path(args.out) if args.out else base / "export"
    options = {"fps": args.fps, "steps_per_frame": args.steps_per_frame, "start_frame": args.start_frame}
    obstacles = ()
    if args.format == "usd" and isinstance((result.scenario or {}).get("text"), str):
        obstacles = capabilities(_scenario_from_result(result, source).model).obstacles
    paths = export_result(result, args.format, out, up=args.up, obstacles=obstacles, **options)
    if len(paths) == 1:
        say(f"wrote {paths[0]}")
    else:
        say(f"wrote {len(paths)} files: {paths[0]} ... {paths[-1]}")
    plan = export_plan(result, **options)
    say(plan.describe())
    if args.format in ("pc2", "mdd"):
        say(f"Blender: Mesh Cache modifier, format {args.format.upper()}, its default settings; set the scene to "
            f"frames {plan.start_frame}–{plan.last_frame} at {plan.fps:g} fps (or use `keyframe blend`)")
    elif args.format == "obj":
        say(f"Blender: File > Import > Wavefront (.obj) with Forward {'-Z' if args.up == 'y' else 'Y'}, "
            f"Up {args.up.upper()} keeps the simulation's axes")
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
def load_saved(path) -> Result:
    """:func:`ocp.load_result`, refusing a scenario file, a FIFO or a device in one line with the fix."""
    if Path(path).suffix == ".toml":
        raise ValueError(f"{path} is a scenario, not a saved result (result.npz or its folder): solve it "
                         f"first with `keyframe run {path}`")
    return load_result(_result_source(path))


def _load(args):
    """The scenario of ``args.scenario``, announced with its loading time; a folder or a result is refused."""
    path = Path(args.scenario)
    command = getattr(args, "command", None) or "run"
    if path.is_dir() or path.suffix in (".npz", ".json"):
        what = "a folder" if path.is_dir() else "a result file"
        raise ValueError(f"{command} needs a scenario .toml file, and {path} is {what}: to continue a saved "
                         f"result use `keyframe resume {path}`, to replay it `keyframe simulate {path}`")
    t = time.perf_counter()
    scenario = load_scenario(path, smoke=True if args.smoke else None)
    if not getattr(args, "quiet", False):
        say(f"{scenario.name}: loaded {path}{' (smoke sizes)' if scenario.smoke else ''} and built the problem "
            f"in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    return scenario


def _out_dir(args, scenario) -> Path:
    """``--out``, else ``out/<name>``, or ``out/<name>-smoke`` for smoke sizes (never over a full result)."""
    if args.out:
        return Path(args.out)
    return Path("out") / safe_name(f"{scenario.name}-smoke" if scenario.smoke else scenario.name)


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


def _run_stages(args, scenario, solver_name: str, out: Path) -> tuple[np.ndarray | None, bool]:
    """Solve the scenario's [[stages]] in order (each saved as ``stage-K.npz``); the warm start of its problem.

    Returns (u0 for ``scenario.problem`` or None, True if Ctrl-C stopped a stage).
    """
    start, previous = None, None
    for k, stage in enumerate(scenario.stages, start=1):
        if not args.quiet:
            say(f"{scenario.name}: stage {k}/{len(scenario.stages)} ({stage.name}): keyframes "
                f"{', '.join(map(str, stage.keyframes))}, max_iter {stage.max_iter}", file=sys.stderr)
        session = SolveSession(scenario.with_problem(stage.problem), solver_name, out / f"stage-{k}.npz",
                               max_iter=stage.max_iter, time_limit=args.time_limit, quiet=args.quiet,
                               save_every=args.save_every, label=f"{solver_name}:{k}")
        u = None if start is None else carry_controls(previous.problem, start, stage.problem)
        result, interrupted = session.run(u)
        start, previous = result.u, stage
        if interrupted:
            return carry_controls(stage.problem, start, scenario.problem), True
    return (None if previous is None else carry_controls(previous.problem, start, scenario.problem)), False


def _scenario_from_result(result: Result, source) -> object:
    """The scenario a (loaded, checked) result was made from, rebuilt from its stored text.

    The text goes through the scenario loader like any file; the rebuilt problem must
    match the result (dt, steps, particles), else the file is refused.
    """
    record = result.scenario or {}
    if not isinstance(record.get("text"), str):
        raise ValueError(f"{source}: the result file does not hold its scenario; it cannot be resumed")
    name = safe_name(record.get("name"))
    scenario = scenario_from_text(record["text"], source=f"scenario {name!r} (saved in {source})",
                                  smoke=bool(record.get("smoke", False)), name=name)
    problem = scenario.problem
    if problem.dt != result.dt or (problem.n_steps + 1, *problem.x0.shape) != tuple(result.x.shape):
        raise ValueError(f"{source}: the stored scenario (dt {problem.dt}, {problem.n_steps} steps, "
                         f"{problem.x0.shape[0]} particles) does not match the saved trajectory "
                         f"(dt {result.dt}, shape {result.x.shape[:2]}); the file is damaged")
    return scenario


def _check_controls(scenario, u, source: str) -> np.ndarray:
    shape = tuple(scenario.problem.u_shape)
    if tuple(np.shape(u)) != shape:
        raise ValueError(f"the controls in {source} have shape {tuple(np.shape(u))}, but scenario "
                         f"{scenario.name!r} needs {shape} (a different size or smoke setting?)")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"the controls in {source} contain NaN or inf")
    return u


def _pictures_or_not(args, session, scenario, result: Result, out: Path, stem: str) -> dict:
    """The pictures of a solve; with --no-pictures (or after a second Ctrl-C) none, and stale ones removed."""
    if not (args.no_pictures or session.skip_pictures):
        return _pictures(scenario, result, out, stem, convergence=True, quiet=args.quiet)
    if session.skip_pictures and not args.no_pictures:
        warn("pictures skipped (Ctrl-C twice)")
    removed = plotting.remove_pictures(out, stem)
    if removed:
        warn(f"removed {len(removed)} picture(s) of an earlier run of {out / stem} (they showed another result)")
    return {}


def _pictures(scenario, result: Result, out: Path, stem: str, *, convergence: bool, quiet: bool = False) -> dict:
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
def _outcome(result: Result) -> str:
    return outcome(result.objective, result.keyframe_errors)


def _status_line(result: Result) -> str:
    """The format of :meth:`ocp.Solution.summary`, for a result."""
    return summary_line(result.solver or "simulation", result.status, result.iterations, result.n_evaluations,
                        result.wall_time, result.objective, result.keyframe_errors)


def _report(result: Result, path: Path, pictures: dict, problem=None) -> None:
    say(_status_line(result))
    message = (result.stats or {}).get("message")
    if result.status in _EXPLAINED and message:
        say(f"  {message}")  # e.g. where the rollout diverged
    if problem is not None and len(result.keyframe_errors):
        say(_keyframe_line(problem, result.keyframe_errors))
    _paths(path, pictures)


# Statuses whose solver message is printed under the status line.
_EXPLAINED = ("NONFINITE", "FAILED", "LINE_SEARCH_FAILED")


def _keyframe_line(problem, errors) -> str:
    """"keyframe errors: #1 (step 20, 2 s) 0.094 m, …": numbered as in every picture."""
    parts = [f"{plotting.keyframe_label(k, kf, problem.dt)} {e:.3g} {plotting.keyframe_unit(kf)}"
             for k, (kf, e) in enumerate(zip(problem.keyframes, errors, strict=True))]
    return "keyframe errors: " + ", ".join(parts)


def _paths(path: Path, pictures: dict) -> None:
    say(f"result: {path}")
    for kind, p in pictures.items():
        say(f"{kind}: {p}")


def _table(results: dict) -> str:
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
