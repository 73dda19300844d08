"""``python -m ocp``: the command line (see :mod:`ocp.cli`)."""

import sys

from .cli import main

sys.exit(main(prog="python -m ocp"))
