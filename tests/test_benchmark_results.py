"""benchmarks/run.py rewrites only its own sections of results.md and keeps the others."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run_module():
    sys.path.insert(0, str(ROOT / "benchmarks"))          # run.py imports its sibling peak_memory.py
    try:
        spec = importlib.util.spec_from_file_location("benchmark_run", ROOT / "benchmarks" / "run.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return module


def test_a_rerun_keeps_the_sections_it_does_not_write():
    run = _run_module()
    old = ("# Benchmark results\n\nWritten by x.\n\n## Results\n\nold table\n\n## Targets\n\nold\n\n"
           "## Issue 12: long horizons\n\nkept 1\n\n### a subsection\n\nkept 2\n\n## Machine\n\nold machine\n\n"
           "## Implicit cloth (issue 11)\n\nkept 3\n")
    new = "## Results\n\nnew table\n\n## Targets\n\nnew\n\n## Machine\n\nnew machine\n"
    kept = run.kept_sections(old, new)
    assert "old" not in kept
    assert kept.index("## Issue 12: long horizons") < kept.index("### a subsection") < kept.index("kept 2") \
        < kept.index("## Implicit cloth (issue 11)") < kept.index("kept 3")
    assert kept.startswith("\n## Issue 12") and kept.endswith("kept 3\n")
    # a re-run with --implicit writes that section itself: the old one is not kept twice
    assert "Implicit cloth" not in run.kept_sections(old, new + "\n## Implicit cloth (issue 11)\n\nnew\n")
    assert run.kept_sections("", new) == "" and run.kept_sections(old, old) == ""
