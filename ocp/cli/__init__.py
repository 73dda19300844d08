"""The command line: ``python -m ocp COMMAND ...`` or the console script ``keyframe``.

Commands: run, compare, simulate, export, codegen, resume, batch, blend (``--help`` on each
shows an example). Exit codes: 0 done (converged or stopped at a limit), 1 an
error (a message, no traceback), 2 bad usage, 130 interrupted by Ctrl-C after
saving the best iterate.

parser.py builds the argparse parser; solving.py (run, resume, compare) and
replay.py (simulate, export, codegen) hold the commands, inputs.py what they read
and report.py what they print, write and return; session.py runs one solve
(progress, periodic saves, Ctrl-C), progress.py prints its progress lines,
batch.py is ``keyframe batch`` (:mod:`ocp.batch`) and blend.py writes a Blender scene.
"""

from __future__ import annotations

import contextlib
import os
import sys

from ..errors import CompileError
from .parser import build_parser
from .report import EXIT_ERROR, EXIT_INTERRUPTED, EXIT_OK
from .session import warn

__all__ = ["main", "build_parser"]


def main(argv=None, prog: str = "keyframe") -> int:
    """Entry point of ``keyframe`` and ``python -m ocp``; returns the exit code.

    argv : the arguments (default ``sys.argv[1:]``).  prog : the name in usage lines.
    """
    try:
        args = build_parser(prog).parse_args(argv)
        return args.func(args)
    except KeyboardInterrupt:
        warn("interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `keyframe compare ... | head`: the reader left; not an error
        with contextlib.suppress(OSError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    except (ValueError, TypeError, FileNotFoundError, ImportError, CompileError) as exc:
        warn(f"error: {exc}")
        return EXIT_ERROR
    except MemoryError:
        warn("error: out of memory; use a smaller problem (fewer steps or particles, or the [smoke] sizes)")
        return EXIT_ERROR
    except OSError as exc:  # a file or folder the run needs: one line, not a traceback
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        warn(f"error: {exc.strerror or exc}{where}")
        return EXIT_ERROR
