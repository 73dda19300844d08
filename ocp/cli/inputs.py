"""What the commands read: the scenario file, a saved result (and the scenario stored in it), the output folder.

Every check here runs before any solve, and each refusal is one ``ValueError``
naming the fix.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .._files import check_regular_file, clean_stale_temporaries, safe_name
from ..export import Result, load_result
from ..scenario import load_scenario, scenario_from_text
from .session import say

__all__ = ["check_controls", "load_saved", "load_scenario_arg", "out_dir", "prepare_out", "result_source",
           "scenario_from_result"]


def load_saved(path) -> Result:
    """:func:`ocp.load_result`, refusing a scenario file, a FIFO or a device in one line with the fix."""
    if Path(path).suffix == ".toml":
        raise ValueError(f"{path} is a scenario, not a saved result (result.npz or its folder): solve it "
                         f"first with `keyframe run {path}`")
    return load_result(result_source(path))


def load_scenario_arg(args):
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


def out_dir(args, scenario) -> Path:
    """``--out``, else ``out/<name>``, or ``out/<name>-smoke`` for smoke sizes (never over a full result)."""
    if args.out:
        return Path(args.out)
    return Path("out") / safe_name(f"{scenario.name}-smoke" if scenario.smoke else scenario.name)


def prepare_out(out: Path) -> Path:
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


def result_source(path) -> Path:
    """A result path as given: a folder (its result.npz is read) or a regular file, never a FIFO or device."""
    path = Path(path)
    if path.is_dir():
        check_regular_file(path / "result.npz", "result file")
        return path
    if path.exists() or path.is_symlink():
        check_regular_file(path, "result file")
    return path


def scenario_from_result(result: Result, source) -> object:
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


def check_controls(scenario, u, source: str) -> np.ndarray:
    shape = tuple(scenario.problem.u_shape)
    if tuple(np.shape(u)) != shape:
        raise ValueError(f"the controls in {source} have shape {tuple(np.shape(u))}, but scenario "
                         f"{scenario.name!r} needs {shape} (a different size or smoke setting?)")
    if not np.all(np.isfinite(u)):
        raise ValueError(f"the controls in {source} contain NaN or inf")
    return u
