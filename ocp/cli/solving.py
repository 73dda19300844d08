"""The commands that solve: run, resume and compare.

Each takes the parsed arguments and returns an exit code (``EXIT_*`` of
:mod:`ocp.cli.report`). Results go to stdout, progress and warnings to stderr.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .. import plotting
from .._checks import suggest
from ..export import Result, load_result, save_result
from ..scenario import carry_controls
from ..solvers import SOLVERS, available_solvers
from .inputs import check_controls, load_scenario_arg, out_dir, prepare_out, result_source, scenario_from_result
from .report import EXIT_INTERRUPTED, EXIT_OK, pictures_or_not, report, table
from .session import SolveSession, provenance, say, warn

__all__ = ["cmd_compare", "cmd_resume", "cmd_run"]


def cmd_run(args) -> int:
    """``run SCENARIO``: solve, save result.npz, write pictures."""
    scenario = load_scenario_arg(args)
    out = prepare_out(out_dir(args, scenario))
    result_path = out / "result.npz"
    solver_name = args.solver or scenario.solver_name
    u0, stopped = _run_stages(args, scenario, solver_name, out)
    if stopped:  # Ctrl-C in a stage: the warm start so far is the result
        result = Result.from_controls(scenario.problem, u0, status="INTERRUPTED", solver=solver_name,
                                      **provenance(scenario))
        save_result(result, result_path)
        report(result, result_path, {}, scenario.problem)
        return EXIT_INTERRUPTED
    session = _session(args, scenario, solver_name, result_path)
    result, interrupted = session.run(u0)
    result_path = session.result_path
    pictures = pictures_or_not(args, session, scenario, result, out, "result")
    report(result, result_path, pictures, scenario.problem)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def cmd_resume(args) -> int:
    """``resume RESULT``: warm-start from a saved result's controls and update that result.

    The result is loaded and checked first (checksum over arrays and metadata, every
    field validated); then only its stored scenario text is run again, through the
    same loader as a scenario file (so its solver options pass the IPOPT allow-list).
    """
    source = result_source(args.result)
    if source.suffix == ".toml":
        raise ValueError(f"resume continues a saved result (result.npz or its folder), and {source} is a "
                         f"scenario: solve it with `keyframe run {source}`")
    previous = load_result(source)
    if source.is_dir():
        source = source / "result.npz"
    scenario = scenario_from_result(previous, source)
    u0 = check_controls(scenario, previous.u, str(source))
    solver_name = args.solver or previous.solver or scenario.solver_name
    out = Path(args.out) if args.out else source.parent
    result_path = out / "result.npz" if args.out else source.with_suffix(".npz")
    prepare_out(out)
    if not args.quiet:
        origin = (previous.scenario or {}).get("path") or "no file (made from text)"
        say(f"resuming {source}: scenario {scenario.name!r} (originally from {origin}; run again from the "
            f"text stored in the result{', smoke sizes' if scenario.smoke else ''}), {previous.status}, "
            f"objective {previous.objective:.6g}, {previous.iterations} iterations so far, "
            f"solver {solver_name}", file=sys.stderr)
    session = _session(args, scenario, solver_name, result_path, previous=previous)
    result, interrupted = session.run(u0)
    result_path = session.result_path
    pictures = pictures_or_not(args, session, scenario, result, out, result_path.stem)
    report(result, result_path, pictures, scenario.problem)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK


def cmd_compare(args) -> int:
    """``compare SCENARIO``: solve with each solver, print a table, plot the convergence."""
    scenario = load_scenario_arg(args)
    out = prepare_out(out_dir(args, scenario) / "compare")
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
    say(table(results))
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



# ---------------------------------------------------------------------------- helpers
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
