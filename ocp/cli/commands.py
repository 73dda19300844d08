"""The command line: ``python -m ocp COMMAND ...`` or the console script ``keyframe``.

Commands: run, compare, simulate, export, codegen, resume (``--help`` on each
shows an example). Exit codes: 0 done (converged or stopped at a limit), 1 an
error (a message, no traceback), 2 bad usage, 130 interrupted by Ctrl-C after
saving the best iterate.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


# ---------------------------------------------------------------------------- helpers
def _say(*parts, file=None) -> None:
    print(*parts, file=file or sys.stdout, flush=True)


def _warn(message: str) -> None:
    print(f"keyframe: {message}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _hold_interrupts():
    """Defer Ctrl-C while a result is written; re-raise it afterwards (list of signals seen)."""
    seen: list[int] = []

    def handler(signum, frame):
        seen.append(signum)
        _warn("saving the result; please wait")

    try:
        old = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: nothing to defer
        yield seen
        return
    try:
        yield seen
    finally:
        signal.signal(signal.SIGINT, old)
    if seen:
        raise KeyboardInterrupt


@contextlib.contextmanager
def _watch_interrupts(seen: list[int]):
    """Note Ctrl-C during a solve in ``seen``; the solver's callback stops the solve.

    The handler only records the signal: a KeyboardInterrupt raised at an arbitrary
    point can land inside a CasADi call, which swallows it and goes on. The progress
    callback, plain Python run once per iteration, raises it instead, and every
    solver turns that into status INTERRUPTED with the best iterate. A second
    Ctrl-C raises at once.
    """

    def handler(signum, frame):
        seen.append(signum)
        if len(seen) > 1:
            raise KeyboardInterrupt

    try:
        old = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread
        yield seen
        return
    try:
        yield seen
    finally:
        signal.signal(signal.SIGINT, old)


def _scenario_from_result(result):
    from ..scenario import scenario_from_text

    record = result.scenario or {}
    if "text" not in record:
        raise ValueError("the result file does not hold its scenario; it cannot be resumed")
    return scenario_from_text(record["text"], source=f"{record.get('name', 'scenario')} (saved in the result)",
                              smoke=bool(record.get("smoke", False)), name=record.get("name"))


def _check_controls(scenario, u, source: str):
    shape = tuple(scenario.problem.u_shape)
    if tuple(np.shape(u)) != shape:
        raise ValueError(f"the controls in {source} have shape {tuple(np.shape(u))}, but scenario "
                         f"{scenario.name!r} needs {shape} (a different size or smoke setting?)")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"the controls in {source} contain NaN or inf")
    return u


def _out_dir(args, scenario) -> Path:
    return Path(args.out) if args.out else Path("out") / scenario.name


def _solve(scenario, solver_name: str, args, result_path: Path, *, u0=None, previous=None, label=None):
    """Solve with live progress and periodic saves; save the final result. Returns (result, interrupted)."""
    from .. import solve
    from .progress import Progress
    from ..results import Result, save_result

    solver_probe = scenario.solver(solver_name, max_iter=args.max_iter, time_limit=args.time_limit)
    if getattr(solver_probe, "codegen", False):
        # Compile once (cached on disk) so that progress lines and periodic saves, which
        # simulate the best iterate, run as fast as the solver's own evaluations.
        scenario = scenario.with_problem(scenario.problem.compile())
    problem = scenario.problem

    def periodic(progress):
        partial = Result.from_controls(scenario, progress.best_u, status="RUNNING", solver=solver_name,
                                       history=progress.history, history_time=progress.history_time,
                                       iterations=max(len(progress.history) - 1, 0),
                                       wall_time=progress.history_time[-1] if progress.history_time else 0.0,
                                       previous=previous)
        save_result(partial, result_path)

    progress = Progress(problem, label=label if label is not None else solver_name, quiet=args.quiet,
                        max_iter=getattr(solver_probe, "max_iter", None),
                        save_every=args.save_every if args.save_every and args.save_every > 0 else None,
                        on_save=periodic)
    stopped: list[int] = []

    def callback(iterate):
        progress(iterate)
        if stopped:
            raise KeyboardInterrupt

    solver = scenario.solver(solver_name, max_iter=args.max_iter, time_limit=args.time_limit,
                             callback=callback)
    if not args.quiet:
        _say(f"{scenario.name}: solving {problem!r} with {solver_name} "
             f"(Ctrl-C stops and saves the best iterate)", file=sys.stderr)
    try:
        with _watch_interrupts(stopped):
            solution = solve(problem, solver, u0=u0)
    except KeyboardInterrupt:
        # Interrupted outside the solver's own handling (e.g. while it finished up).
        if progress.best_u is None:
            raise
        with _hold_interrupts():
            result = Result.from_controls(scenario, progress.best_u, status="INTERRUPTED",
                                          solver=solver_name, history=progress.history,
                                          history_time=progress.history_time,
                                          iterations=max(len(progress.history) - 1, 0),
                                          previous=previous)
            save_result(result, result_path)
        return result, True
    with _hold_interrupts() as seen:
        result = Result.from_solution(scenario, solution, previous=previous)
        if stopped and result.status != "INTERRUPTED":
            sessions = result.sessions[:-1] + (dict(result.sessions[-1], status="INTERRUPTED"),)
            result = dataclasses.replace(result, status="INTERRUPTED", sessions=sessions,
                                         stats=dict(result.stats, solver_status=result.status))
        save_result(result, result_path)
    return result, bool(stopped) or result.status == "INTERRUPTED" or bool(seen)


def _pictures(scenario, result, out: Path, stem: str, *, convergence: bool) -> dict:
    from .. import plotting

    with contextlib.suppress(KeyboardInterrupt):
        return plotting.save_pictures(scenario.problem, result, out, stem, fps=scenario.output.fps,
                                      steps_per_frame=scenario.output.steps_per_frame,
                                      faces=scenario.faces, convergence=convergence,
                                      obstacles=getattr(scenario.model, "obstacles", ()))
    _warn("pictures skipped (interrupted)")
    return {}


def _report(result, path: Path, pictures: dict) -> None:
    errs = ", ".join(f"{e:.3g}" for e in result.keyframe_errors)
    _say(f"{result.solver or 'simulation'}: {result.status} after {result.iterations} iterations "
         f"({result.n_evaluations} evaluations, {result.wall_time:.2f} s); objective "
         f"{result.objective:.6g}; keyframe errors [{errs}]")
    _say(f"result: {path}")
    for kind, p in pictures.items():
        _say(f"{kind}: {p}")


# ---------------------------------------------------------------------------- commands
def cmd_run(args) -> int:
    from ..scenario import load_scenario

    scenario = load_scenario(args.scenario, smoke=True if args.smoke else None)
    out = _out_dir(args, scenario)
    solver_name = args.solver or scenario.solver_name
    result_path = out / "result.npz"
    result, interrupted = _solve(scenario, solver_name, args, result_path)
    pictures = {} if args.no_pictures else _pictures(scenario, result, out, "result", convergence=True)
    _report(result, result_path, pictures)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def cmd_resume(args) -> int:
    from ..results import load_result

    source = Path(args.result)
    previous = load_result(source)
    if source.is_dir():
        source = source / "result.npz"
    scenario = _scenario_from_result(previous)
    u0 = _check_controls(scenario, previous.u, str(source))
    solver_name = args.solver or previous.solver or scenario.solver_name
    out = Path(args.out) if args.out else source.parent
    result_path = out / "result.npz" if args.out else source.with_suffix(".npz")
    if not args.quiet:
        _say(f"resuming {source} ({previous.status}, objective {previous.objective:.6g}, "
             f"{previous.iterations} iterations so far)", file=sys.stderr)
    result, interrupted = _solve(scenario, solver_name, args, result_path, u0=u0, previous=previous)
    stem = result_path.stem
    pictures = {} if args.no_pictures else _pictures(scenario, result, out, stem, convergence=True)
    _report(result, result_path, pictures)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def cmd_compare(args) -> int:
    from .. import plotting
    from ..scenario import SOLVERS, available_solvers, load_scenario

    scenario = load_scenario(args.scenario, smoke=True if args.smoke else None)
    out = _out_dir(args, scenario) / "compare"
    names = args.solvers.split(",") if args.solvers else available_solvers()
    for name in names:
        if name not in SOLVERS:
            from .._checks import suggest
            raise ValueError(f"unknown solver {name!r}{suggest(name, SOLVERS)}")
    results, interrupted = {}, False
    for name in names:
        result, interrupted = _solve(scenario, name, args, out / f"{name}.npz", label=name)
        results[name] = result
        if interrupted:
            _warn(f"interrupted during {name}; comparing the solvers run so far")
            break
    _say(_table(results))
    if len(results):
        path = out / "convergence.png"
        plotting.plot_convergence(results, path)
        _say(f"convergence plot: {path}")
        for name in results:
            _say(f"result ({name}): {out / f'{name}.npz'}")
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def _table(results: dict) -> str:
    rows = [("solver", "status", "iterations", "evaluations", "wall [s]", "objective", "keyframe errors [m]")]
    for name, r in results.items():
        rows.append((name, r.status, str(r.iterations), str(r.n_evaluations), f"{r.wall_time:.2f}",
                     f"{r.objective:.6g}", " ".join(f"{e:.3g}" for e in r.keyframe_errors)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i in (0, 1, 6) else c.rjust(w)
                       for i, (c, w) in enumerate(zip(row, widths))).rstrip()
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def cmd_simulate(args) -> int:
    from ..results import Result, load_result, save_result
    from ..scenario import load_scenario

    source = Path(args.source)
    u, origin = None, "no control"
    if source.suffix == ".npz" or source.is_dir():
        if args.controls:
            raise ValueError("give either a result file or a scenario with --controls, not both")
        saved = load_result(source)
        scenario = _scenario_from_result(saved)
        u, origin = saved.u, f"the controls of {source}"
    else:
        scenario = load_scenario(source, smoke=True if args.smoke else None)
        if args.controls:
            u = load_result(args.controls).u
            origin = f"the controls of {args.controls}"
    if u is not None:
        u = _check_controls(scenario, u, origin)
    out = _out_dir(args, scenario)
    t = time.perf_counter()
    result = Result.from_controls(scenario, u, status="SIMULATED")
    wall = time.perf_counter() - t
    path = save_result(result, out / "simulation.npz")
    pictures = {} if args.no_pictures else _pictures(scenario, result, out, "simulation", convergence=False)
    errs = ", ".join(f"{e:.3g}" for e in result.keyframe_errors)
    _say(f"simulated {scenario.name} ({scenario.problem.n_steps} steps, {origin}) in {wall:.2f} s; "
         f"objective {result.objective:.6g}; keyframe errors [{errs}]")
    _say(f"result: {path}")
    for kind, p in pictures.items():
        _say(f"{kind}: {p}")
    return EXIT_OK


def cmd_export(args) -> int:
    from ..export import export_result
    from ..results import load_result

    source = Path(args.result)
    result = load_result(source)
    base = source if source.is_dir() else source.parent
    out = Path(args.out) if args.out else base / "export"
    paths = export_result(result, args.format, out, fps=args.fps, steps_per_frame=args.steps_per_frame,
                          start_frame=args.start_frame)
    if len(paths) == 1:
        _say(f"wrote {paths[0]}")
    else:
        _say(f"wrote {len(paths)} files: {paths[0]} ... {paths[-1]}")
    return EXIT_OK


def cmd_codegen(args) -> int:
    from ..scenario import load_scenario

    scenario = load_scenario(args.scenario, smoke=True if args.smoke else None)
    try:
        from .. import codegen
    except ImportError as exc:
        raise ValueError(f"the C export (ocp.codegen) is not available in this installation: {exc}") from None
    written = codegen.export(scenario.problem, args.dir)
    _say(f"wrote the standalone C export of {scenario.name} to {args.dir}")
    if isinstance(written, dict):
        for role, p in written.items():
            _say(f"  {role}: {p}")
    elif isinstance(written, (list, tuple)):
        for p in written:
            _say(f"  {p}")
    elif written is not None:
        _say(f"  {written}")
    return EXIT_OK


# ---------------------------------------------------------------------------- parser
_EPILOG_MAIN = """\
examples:
  OCP_SMOKE=1 python -m ocp run examples/scenarios/flock_path.toml
  keyframe compare examples/scenarios/flock_shapes.toml --smoke
  keyframe export out/flock_path/result.npz --format pc2 --fps 24

exit codes: 0 done, 1 error, 2 bad usage, 130 interrupted (best iterate saved)
"""


def _solve_options(p: argparse.ArgumentParser, *, solver: bool = True) -> None:
    if solver:
        p.add_argument("--solver", help="solver name (default: the scenario's [solver] name)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: out/<scenario name>)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--max-iter", type=int, metavar="N", help="override the iteration limit")
    p.add_argument("--time-limit", type=float, metavar="SECONDS", help="stop after this long (best iterate kept)")
    p.add_argument("--save-every", type=float, default=30.0, metavar="SECONDS",
                   help="save the best iterate this often during the solve (default 30; 0: never)")
    p.add_argument("--no-pictures", action="store_true", help="skip the GIF/MP4 and plots")


def _smoke_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--smoke", action="store_true", help="use the scenario's [smoke] sizes (as OCP_SMOKE=1)")


def build_parser(prog: str = "keyframe") -> argparse.ArgumentParser:
    from ..scenario import available_solvers

    raw = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(
        prog=prog, formatter_class=raw, epilog=_EPILOG_MAIN,
        description="Keyframe control of particle systems (Wojtan, Mucha & Turk 2006): solve, compare, "
                    "simulate and export scenarios described in TOML files.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    solvers = ", ".join(available_solvers())

    p = sub.add_parser("run", formatter_class=raw, help="solve a scenario, save the result, write pictures",
                       description="Solve a scenario with live progress; save result.npz (+ .json) and "
                                   "pictures (GIF, MP4 if ffmpeg exists, keyframe errors, convergence) "
                                   f"in the output folder. Solvers: {solvers}.",
                       epilog="example:\n  OCP_SMOKE=1 python -m ocp run examples/scenarios/flock_path.toml "
                              "--solver lbfgs --out out/flock_path")
    p.add_argument("scenario", help="scenario .toml file")
    _solve_options(p)
    _smoke_option(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("compare", formatter_class=raw, help="solve with every solver and compare",
                       description="Solve with every available solver "
                                   f"({solvers}), print a side-by-side table and write "
                                   "compare/convergence.png (objective against iteration and wall time).",
                       epilog="example:\n  OCP_SMOKE=1 python -m ocp compare examples/scenarios/flock_shapes.toml")
    p.add_argument("scenario", help="scenario .toml file")
    p.add_argument("--solvers", metavar="A,B", help=f"comma-separated subset (default: all: {solvers})")
    _solve_options(p, solver=False)
    _smoke_option(p)
    p.set_defaults(func=cmd_compare, no_pictures=True)

    p = sub.add_parser("simulate", formatter_class=raw, help="forward simulation, uncontrolled or with saved controls",
                       description="Simulate a scenario with no control, or with the controls of a saved "
                                   "result (give the result file itself, or a scenario and --controls). "
                                   "Writes simulation.npz and pictures.",
                       epilog="examples:\n  OCP_SMOKE=1 python -m ocp simulate examples/scenarios/flock_path.toml\n"
                              "  python -m ocp simulate out/flock_path/result.npz")
    p.add_argument("source", metavar="SCENARIO|RESULT", help="scenario .toml or result .npz")
    p.add_argument("--controls", metavar="RESULT", help="apply the controls of this result to SCENARIO")
    p.add_argument("--out", metavar="DIR", help="output folder (default: out/<scenario name>)")
    p.add_argument("--no-pictures", action="store_true", help="skip the GIF/MP4 and plots")
    _smoke_option(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("export", formatter_class=raw, help="export a result to PC2, MDD, OBJ or npz",
                       description="Export a result's trajectory for animation packages: PC2 (Blender Mesh "
                                   "Cache, little-endian), MDD (big-endian), an OBJ sequence (cloth with "
                                   "faces, flock as points) or npz. Frame k is step k * steps-per-frame.",
                       epilog="example:\n  python -m ocp export out/flock_path/result.npz --format pc2 "
                              "--fps 24 --steps-per-frame 2 --out out/flock_path/export")
    p.add_argument("result", help="result .npz (or its folder)")
    p.add_argument("--format", required=True, choices=["pc2", "mdd", "obj", "npz"])
    p.add_argument("--fps", type=float, help="frames per second (default: the scenario's [output] fps)")
    p.add_argument("--steps-per-frame", type=int, metavar="K",
                   help="simulation steps per frame (default: the scenario's [output] steps_per_frame)")
    p.add_argument("--start-frame", type=float, metavar="F", help="first frame number (default 1)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: <result folder>/export)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("codegen", formatter_class=raw, help="standalone C export of a scenario's problem",
                       description="Write the scenario's objective, gradient and simulation as standalone "
                                   "C (ocp.codegen.export) into DIR.",
                       epilog="example:\n  OCP_SMOKE=1 python -m ocp codegen examples/scenarios/flock_path.toml "
                              "out/flock_path/c")
    p.add_argument("scenario", help="scenario .toml file")
    p.add_argument("dir", metavar="DIR", help="output folder")
    _smoke_option(p)
    p.set_defaults(func=cmd_codegen)

    p = sub.add_parser("resume", formatter_class=raw, help="continue a solve from its saved controls",
                       description="Warm-start a new solve from a saved result's controls (interrupted or "
                                   "finished) and update that result (history and counts add up).",
                       epilog="example:\n  python -m ocp resume out/flock_path/result.npz --max-iter 50")
    p.add_argument("result", help="result .npz (or its folder)")
    _solve_options(p)
    p.set_defaults(func=cmd_resume)
    return parser


def main(argv=None, prog: str = "keyframe") -> int:
    """Entry point of ``keyframe`` and ``python -m ocp``; returns the exit code."""
    try:
        parser = build_parser(prog)
        args = parser.parse_args(argv)
        return args.func(args)
    except KeyboardInterrupt:
        _warn("interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `keyframe compare ... | head`: the reader left; not an error
        with contextlib.suppress(OSError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    except (ValueError, TypeError, FileNotFoundError, ImportError) as exc:
        _warn(f"error: {exc}")
        return EXIT_ERROR


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
