"""Shared fixtures: a loader for the example scripts and a seeded random generator (problems: tests/helpers.py)."""

from __future__ import annotations

import importlib.util
import os
import signal
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

# Single-threaded BLAS in tests: the problems are small and the machine is shared.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# A shell that starts pytest in the background (`pytest &` in a script) makes it ignore SIGINT,
# and children inherit that: the Ctrl-C tests (in this process and in `keyframe run`
# subprocesses) need Ctrl-C delivered, so an ignored SIGINT gets Python's usual handler back.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def load_example(name: str):
    """Import ``examples/<name>.py`` as a module (examples are importable scripts)."""
    path = ROOT / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"example_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
