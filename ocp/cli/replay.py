"""The commands that use a scenario or a result without solving: simulate, export and codegen.

Each takes the parsed arguments and returns an exit code (``EXIT_*`` of
:mod:`ocp.cli.report`). Results go to stdout, warnings to stderr.
"""

from __future__ import annotations

import time
from pathlib import Path

from models import capabilities

from .. import codegen, plotting
from ..export import Result, export_plan, export_result, load_result, save_result
from ..scenario import load_scenario
from .inputs import (
    check_controls,
    load_saved,
    load_scenario_arg,
    out_dir,
    prepare_out,
    result_source,
    scenario_from_result,
)
from .report import EXIT_OK, keyframe_line, outcome_line, print_paths, write_pictures
from .session import provenance, say, warn

__all__ = ["cmd_codegen", "cmd_export", "cmd_simulate"]


def cmd_simulate(args) -> int:
    """``simulate SCENARIO|RESULT``: forward simulation, uncontrolled or under saved controls."""
    source = Path(args.source)
    u, origin = None, "no control"
    if source.suffix == ".npz" or source.is_dir():
        source = result_source(source)
        if args.controls:
            raise ValueError("give either a result file or a scenario with --controls, not both")
        saved = load_result(source)
        scenario = scenario_from_result(saved, source)
        u, origin = saved.u, f"the controls of {source}"
    else:
        scenario = load_scenario(source, smoke=True if args.smoke else None)
        if args.controls:
            u = load_saved(args.controls).u
            origin = f"the controls of {args.controls}"
    if u is not None:
        u = check_controls(scenario, u, origin)
    out = prepare_out(out_dir(args, scenario))
    t = time.perf_counter()
    result = Result.from_controls(scenario.problem, u, status="SIMULATED", **provenance(scenario))
    wall = time.perf_counter() - t
    path = save_result(result, out / "simulation.npz")
    if args.no_pictures:
        pictures = {}
        if plotting.remove_pictures(out, "simulation"):
            warn(f"removed the pictures of an earlier simulation in {out}")
    else:
        pictures = write_pictures(scenario, result, out, "simulation", convergence=False)
    say(f"simulated {scenario.name} ({scenario.problem.n_steps} steps, {origin}) in {wall:.2f} s; "
        f"{outcome_line(result)}")
    say(keyframe_line(scenario.problem, result.keyframe_errors))
    print_paths(path, pictures)
    return EXIT_OK


def cmd_export(args) -> int:
    """``export RESULT --format F``: write the trajectory for animation packages."""
    source = result_source(args.result)
    result = load_saved(source)
    base = source if source.is_dir() else source.parent
    out = Path(args.out) if args.out else base / "export"
    options = {"fps": args.fps, "steps_per_frame": args.steps_per_frame, "start_frame": args.start_frame}
    obstacles = ()
    if args.format == "usd" and isinstance((result.scenario or {}).get("text"), str):
        obstacles = capabilities(scenario_from_result(result, source).model).obstacles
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
    scenario = load_scenario_arg(args)
    written = codegen.export(scenario.problem, args.dir)
    say(f"wrote the standalone C export of {scenario.name} to {args.dir}")
    for role, path in written.items():
        say(f"  {role}: {path}")
    return EXIT_OK
