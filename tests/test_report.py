"""benchmarks/report.py: the table of the seed's experiments, from real `keyframe run` commands.

The markers' replacement keeps the rest of the README byte for byte; a real run in smoke
sizes (a flock and a staged cloth) puts into the table what the result files hold; a
broken scenario is a row saying so while the others still run; bad arguments stop before
any work.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ocp

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "report.py"
SCENARIOS = ROOT / "examples" / "scenarios"


def _module():
    spec = importlib.util.spec_from_file_location("benchmark_report", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up
    spec.loader.exec_module(module)
    return module


report = _module()


def _run(*args, timeout=600):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def _table_rows(text):
    """{experiment: [cells]} of the markdown table in ``text``."""
    rows = {}
    for line in text.splitlines():
        match = re.match(r"\| `(\w+)` \|(.*)\|$", line)
        if match:
            rows[match.group(1)] = [c.strip() for c in match.group(2).split("|")]
    return rows


def test_markers_replace_only_the_block():
    text = f"# Title\n\nbefore\n{report.BEGIN}\nold table\n| a |\n{report.END}\nafter\n"
    new = report.replace_between_markers(text, "new table\n")
    assert new == f"# Title\n\nbefore\n{report.BEGIN}\nnew table\n{report.END}\nafter\n"
    assert report.replace_between_markers(new, "new table") == new   # idempotent


@pytest.mark.parametrize("text", ["no markers", f"{report.END} then {report.BEGIN}",
                                  f"{report.BEGIN} {report.BEGIN} {report.END}", f"only {report.BEGIN}"])
def test_bad_markers_are_refused_with_the_fix(text):
    with pytest.raises(ValueError, match="markers .* once each, in that order.*add them"):
        report.replace_between_markers(text, "table")


def test_the_readme_holds_the_markers():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert report.replace_between_markers(text, "x")  # exactly one pair, in order
    assert _table_rows(text.split(report.BEGIN)[1].split(report.END)[0]).keys() >= set(report.EXPERIMENTS)


def test_bad_arguments_stop_before_any_run(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    done = _run("--smoke", "--only", "flock_path", "--write-readme", readme, "--out", tmp_path / "out")
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0
    assert "error:" in done.stderr and "markers" in done.stderr
    assert readme.read_text() == "no markers here\n" and not (tmp_path / "out").exists()
    done = _run("--only", "flock_paths", "--out", tmp_path / "out")
    assert done.returncode == 2 and "unknown experiment" in done.stderr and "flock_path" in done.stderr


def test_a_real_smoke_run_writes_its_table_into_a_readme_copy(tmp_path):
    readme = tmp_path / "README.md"
    original = (ROOT / "README.md").read_text(encoding="utf-8")
    readme.write_text(original, encoding="utf-8")
    out = tmp_path / "out"
    done = _run("--smoke", "--only", "flock_path", "cloth_ring", "--write-readme", readme, "--out", out)
    assert done.returncode == 0, done.stderr

    new = readme.read_text(encoding="utf-8")
    head, rest = original.split(report.BEGIN)
    tail = rest.split(report.END)[1]
    assert new.startswith(head + report.BEGIN) and new.endswith(report.END + tail)  # nothing else changed
    block = new[len(head):len(new) - len(tail)]
    assert block.strip().removeprefix(report.BEGIN).removesuffix(report.END).strip() == done.stdout.strip()
    assert "Measured by `python benchmarks/report.py --smoke --only flock_path cloth_ring`" in block
    assert "load average" in block
    assert report.machine() in block

    rows = _table_rows(block)
    assert list(rows) == ["flock_path", "cloth_ring"]
    for name, cells in rows.items():
        size, iterations, wall, memory, errors, status = cells
        folder, = out.glob(f"{name}-*")
        scenario = ocp.load_scenario(SCENARIOS / f"{name}.toml", smoke=True)
        results = [ocp.load_result(folder / f"stage-{k}.npz") for k in range(1, len(scenario.stages) + 1)]
        results.append(ocp.load_result(folder / "result.npz"))
        # the iterations of each stage, then of the final solve: "20 → 40"
        assert [int(n) for n in re.findall(r"\d+", iterations)] == [r.iterations for r in results]
        assert ("→" in iterations) == bool(scenario.stages)
        assert status == results[-1].status
        assert f"{scenario.problem.x0.shape[0]} " in size and f"× {scenario.problem.n_steps} steps" in size
        # keyframe errors of the final result, two significant digits, numbered #1, #2, ...
        shown = [float(e) for e in re.findall(r"#\d+ ([0-9.e+-]+)", errors)]
        np.testing.assert_allclose(shown, results[-1].keyframe_errors, rtol=0.05)
        assert float(re.match(r"([0-9.]+) s", wall).group(1)) > 0
        assert float(memory.split()[0].replace(",", "")) > 50   # MiB: a Python process with CasADi loaded
    assert "stages at" not in rows["flock_path"][0]


def test_a_broken_scenario_is_a_row_and_the_others_still_run(tmp_path):
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "flock_path.toml").write_text((SCENARIOS / "flock_path.toml").read_text())
    (folder / "flock_shapes.toml").write_text('name = "broken"\nn_steps = "many"\n')
    done = _run("--smoke", "--only", "flock_shapes", "flock_path", "--scenarios", folder, "--out", tmp_path / "out")
    assert done.returncode == 1 and "not measured to the end: flock_shapes" in done.stderr
    rows = _table_rows(done.stdout)
    assert rows["flock_shapes"][-1].startswith("ERROR") and "n_steps" in rows["flock_shapes"][-1]
    assert rows["flock_path"][-1] in ("CONVERGED", "MAX_ITERATIONS")
