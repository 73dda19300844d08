"""The argparse parser of ``keyframe`` / ``python -m ocp``: one sub-parser per command.

Each sub-parser sets ``func`` to its command (:mod:`ocp.cli.solving`,
:mod:`ocp.cli.replay`); its help ends with an example.
"""

from __future__ import annotations

import argparse

from ..export import FORMATS
from ..solvers import available_solvers
from .batch import add_batch
from .blend import add_blend_command
from .replay import cmd_codegen, cmd_export, cmd_simulate
from .solving import cmd_compare, cmd_resume, cmd_run

__all__ = ["build_parser"]

_RAW = argparse.RawDescriptionHelpFormatter

_EPILOG_MAIN = """\
examples:
  OCP_SMOKE=1 python -m ocp run examples/scenarios/flock_path.toml
  keyframe compare examples/scenarios/flock_shapes.toml --smoke
  keyframe export out/flock_path/result.npz --format pc2 --fps 24

exit codes: 0 done, 1 error, 2 bad usage, 130 interrupted (best iterate saved)
"""


def build_parser(prog: str = "keyframe") -> argparse.ArgumentParser:
    """The parser of every command; ``parse_args(...).func(args)`` runs one and returns its exit code."""
    parser = argparse.ArgumentParser(
        prog=prog, formatter_class=_RAW, epilog=_EPILOG_MAIN,
        description="Keyframe control of particle systems (Wojtan, Mucha & Turk 2006): solve, compare, "
                    "simulate and export scenarios described in TOML files.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    solvers = ", ".join(available_solvers())
    _add_run(sub, solvers)
    _add_compare(sub, solvers)
    _add_simulate(sub)
    _add_export(sub)
    _add_codegen(sub)
    _add_resume(sub)
    add_batch(sub)
    add_blend_command(sub, _RAW)
    return parser


# ---------------------------------------------------------------------------- shared options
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


# ---------------------------------------------------------------------------- one per command
def _add_run(sub, solvers: str) -> None:
    p = sub.add_parser("run", formatter_class=_RAW, help="solve a scenario, save the result, write pictures",
                       description="Solve a scenario with live progress; save result.npz (+ .json) and "
                                   "pictures (GIF, MP4 if ffmpeg exists, keyframe errors, convergence) "
                                   f"in the output folder. Solvers: {solvers}.",
                       epilog="example:\n  OCP_SMOKE=1 python -m ocp run examples/scenarios/flock_path.toml "
                              "--solver lbfgs --out out/flock_path")
    p.add_argument("scenario", help="scenario .toml file")
    _solve_options(p)
    _smoke_option(p)
    p.set_defaults(func=cmd_run)


def _add_compare(sub, solvers: str) -> None:
    p = sub.add_parser("compare", formatter_class=_RAW, help="solve with every solver and compare",
                       description="Solve with every available solver "
                                   f"({solvers}), print a side-by-side table and write "
                                   "compare/convergence.png (objective against iteration and wall time).",
                       epilog="example:\n  OCP_SMOKE=1 python -m ocp compare examples/scenarios/flock_shapes.toml")
    p.add_argument("scenario", help="scenario .toml file")
    p.add_argument("--solvers", metavar="A,B", help=f"comma-separated subset (default: all: {solvers})")
    _solve_options(p, solver=False)
    _smoke_option(p)
    p.set_defaults(func=cmd_compare, no_pictures=True)


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", formatter_class=_RAW,
                       help="forward simulation, uncontrolled or with saved controls",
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


def _add_export(sub) -> None:
    p = sub.add_parser("export", formatter_class=_RAW, help="export a result to PC2, MDD, OBJ, npz or USD",
                       description="Export a result's trajectory for animation packages: PC2 (Blender Mesh "
                                   "Cache, little-endian), MDD (big-endian), an OBJ sequence (cloth with "
                                   "faces, flock as points), npz or USD (pip install usd-core). The motion "
                                   "plays in real time at --fps; with --steps-per-frame K frame k is step k*K. "
                                   "The duration and playback speed are printed.",
                       epilog="example:\n  python -m ocp export out/flock_path/result.npz --format pc2 "
                              "--fps 24 --steps-per-frame 2 --out out/flock_path/export")
    p.add_argument("result", help="result .npz (or its folder)")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--fps", type=float, help="frames per second (default: the scenario's [output] fps)")
    p.add_argument("--steps-per-frame", type=int, metavar="K",
                   help="show every K-th step per frame instead of real time (plays K*dt*fps times faster)")
    p.add_argument("--start-frame", type=int, metavar="F", help="scene frame that shows step 0 (default 1)")
    p.add_argument("--up", choices=("y", "z"), default="y",
                   help="up axis of OBJ files (default y, Blender's OBJ import default)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: <result folder>/export)")
    p.set_defaults(func=cmd_export)


def _add_codegen(sub) -> None:
    p = sub.add_parser("codegen", formatter_class=_RAW, help="standalone C export of a scenario's problem",
                       description="Write the scenario's objective, gradient and simulation as standalone "
                                   "C (ocp.codegen.export) into DIR.",
                       epilog="example:\n  OCP_SMOKE=1 python -m ocp codegen examples/scenarios/flock_path.toml "
                              "out/flock_path/c")
    p.add_argument("scenario", help="scenario .toml file")
    p.add_argument("dir", metavar="DIR", help="output folder")
    _smoke_option(p)
    p.set_defaults(func=cmd_codegen)


def _add_resume(sub) -> None:
    p = sub.add_parser("resume", formatter_class=_RAW, help="continue a solve from its saved controls",
                       description="Warm-start a new solve from a saved result's controls (interrupted or "
                                   "finished) and update that result (history and counts add up).",
                       epilog="example:\n  python -m ocp resume out/flock_path/result.npz --max-iter 50")
    p.add_argument("result", help="result .npz (or its folder)")
    _solve_options(p)
    p.set_defaults(func=cmd_resume)
