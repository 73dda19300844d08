"""The seed's four experiments, re-measured from the shipped scenario files through ``keyframe run``.

Run::

    python benchmarks/report.py                      # the four experiments at full size (a few minutes)
    python benchmarks/report.py --paper              # and the 50 × 50 cloths (examples/scenarios/*_50.toml)
    python benchmarks/report.py --paper --write-readme   # also replace the table in README.md
    python benchmarks/report.py --smoke --only flock_path  # the [smoke] sizes, one experiment: seconds

Exit status 0 when every experiment ran to the end (whatever its solver status), 1 when
one failed, timed out or was interrupted (the table still says which), 2 on bad arguments.

Each experiment is one ``python -m ocp run FILE --out OUT/<name>-XXXX --no-pictures --quiet``
(``--pictures``: with its pictures) in a fresh process, one after another: the numbers are
what a user gets from the command line (loading, compiling, every ``[[stages]]`` solve and
the final solve). The table is read back from the result files the command wrote (``stage-K.npz``, ``result.npz``):

* **size**: particles (agents) × steps of the scenario's problem, and the resolutions of
  its stages when they differ;
* **iterations**: of each stage, then of the final solve;
* **wall time**: the command's, start to exit, and the sum of its solves' own times;
* **peak memory**: the command's maximum resident set size (``wait4``'s ``ru_maxrss``);
* **keyframe errors**: RMS distances of the final result, numbered as in the pictures;
* **status**: of the final solve (a stage that ended NONFINITE or FAILED is named too).

A failed command, a time limit (``--timeout``: the command gets Ctrl-C, saves its best
iterate and ends INTERRUPTED) or a broken scenario file is a row saying so; the other
experiments still run. The markdown goes to stdout with a header naming the machine, its
load and the commit; ``--write-readme [PATH]`` puts it between the markers
``<!-- report:begin -->`` and ``<!-- report:end -->`` of README.md (atomically).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"
EXPERIMENTS = ("flock_path", "flock_shapes", "cloth_ring", "cloth_free_edge")
PAPER = ("cloth_ring_50", "cloth_free_edge_50")
BEGIN, END = "<!-- report:begin -->", "<!-- report:end -->"
KILL_GRACE = 120.0  # [s] after Ctrl-C on a timeout, before the command is killed


@dataclass
class Row:
    """One experiment's line of the table (strings ready to print, except the numbers kept for tests)."""

    name: str
    size: str = ""
    iterations: list[int] = field(default_factory=list)
    wall: float | None = None
    solve: float | None = None
    peak_mib: float | None = None
    errors: str = ""
    status: str = ""
    interrupted: bool = False


# ---------------------------------------------------------------------------- one experiment
def _environment(smoke: bool) -> dict:
    """The command's environment: this tree first on the path, OCP_SMOKE only for --smoke."""
    env = dict(os.environ)
    env.pop("OCP_SMOKE", None)
    if smoke:
        env["OCP_SMOKE"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def _run_command(cmd: list[str], env: dict, log: Path, timeout: float | None) -> tuple[int, float, float, str]:
    """Run ``cmd`` with its output in ``log``; (exit code, wall [s], peak RSS [MiB], how it was stopped).

    On ``timeout`` the command gets SIGINT (it saves its best iterate), then SIGKILL after
    KILL_GRACE seconds ("timeout"). Ctrl-C reaches the command too (same process group): the
    report waits for it to save and returns ("interrupted"). The exit status and peak memory
    come from ``os.wait4``.
    """
    timed_out = threading.Event()
    with open(log, "wb") as out:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)

        def stop():
            timed_out.set()
            proc.send_signal(signal.SIGINT)
            killer = threading.Timer(KILL_GRACE, proc.kill)
            killer.daemon = True
            killer.start()

        timer = threading.Timer(timeout, stop) if timeout else None
        if timer:
            timer.daemon = True
            timer.start()
        stopped = ""
        try:
            try:
                _, status, usage = os.wait4(proc.pid, 0)
            except KeyboardInterrupt:  # the command got it as well and is saving its best iterate
                stopped = "interrupted"
                _, status, usage = os.wait4(proc.pid, 0)
        finally:
            if timer:
                timer.cancel()
        wall = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, wall, usage.ru_maxrss / 1024.0, "timeout" if timed_out.is_set() else stopped


def _size(problem, model) -> str:
    n, steps = problem.x0.shape[0], problem.n_steps
    from models import capabilities

    grid = capabilities(model).grid_shape
    if grid is not None:
        return f"{n:,} particles ({grid[0]}×{grid[1]}) × {steps} steps"
    kind = "agents" if type(model).__name__ == "Flock" else "particles"
    return f"{n:,} {kind} × {steps} steps"


def _stage_sizes(scenario) -> str:
    """" (stages at 14×14, 26×26)": the resolutions of the stages that differ from the problem's."""
    from models import capabilities

    sizes = []
    for stage in scenario.stages:
        grid = capabilities(stage.problem.model).grid_shape
        label = f"{grid[0]}×{grid[1]}" if grid is not None else f"{stage.problem.x0.shape[0]}"
        if stage.problem.n_steps != scenario.problem.n_steps:
            label += f", {stage.problem.n_steps} steps"
        if stage.problem.model is not scenario.problem.model and label not in sizes:
            sizes.append(label)
    return f" (stages at {', '.join(sizes)})" if sizes else ""


def _errors(problem, errors) -> str:
    from ocp import plotting

    parts = []
    for k, (kf, e) in enumerate(zip(problem.keyframes, errors, strict=True)):
        unit = plotting.keyframe_unit(kf)
        parts.append(f"{plotting.keyframe_number(k)} {e:.2g}" + ("" if unit == "m" else f" ({unit})"))
    return ", ".join(parts)


def measure(name: str, *, smoke: bool, out: Path, timeout: float | None = None, quiet: bool = False,
            scenarios: Path = SCENARIOS, pictures: bool = False) -> Row:
    """Run ``<scenarios>/<name>.toml`` through ``keyframe run`` and read its results back."""
    import ocp

    row = Row(name)
    path = Path(scenarios) / f"{name}.toml"
    try:
        scenario = ocp.load_scenario(path, smoke=smoke)
    except (OSError, TypeError, ValueError) as exc:
        row.status = f"ERROR: {_one_line(exc)}"
        return row
    row.size = _size(scenario.problem, scenario.model) + _stage_sizes(scenario)
    folder = Path(tempfile.mkdtemp(prefix=f"{name}-", dir=out))  # fresh: no stale stage files
    cmd = [sys.executable, "-m", "ocp", "run", str(path), "--out", str(folder), "--quiet"]
    if not pictures:
        cmd.append("--no-pictures")
    if smoke:
        cmd.append("--smoke")
    if not quiet:
        print(f"report: {name}: {' '.join(cmd[1:])} (log {folder / 'run.log'})", file=sys.stderr, flush=True)
    code, row.wall, row.peak_mib, stopped = _run_command(cmd, _environment(smoke), folder / "run.log", timeout)
    results, stage_notes = [], []
    for k, stage in enumerate(scenario.stages, start=1):
        stage_file = folder / f"stage-{k}.npz"
        if stage_file.exists():
            result = ocp.load_result(stage_file)
            results.append(result)
            if result.status in ("NONFINITE", "FAILED", "LINE_SEARCH_FAILED"):
                stage_notes.append(f"stage {k} ({stage.name}) {result.status}")
    final = folder / "result.npz"
    if final.exists():
        result = ocp.load_result(final)
        results.append(result)
        row.errors = _errors(scenario.problem, result.keyframe_errors)
        row.status = result.status
    row.iterations = [r.iterations for r in results]
    row.solve = sum(r.wall_time for r in results) if results else None
    row.interrupted = stopped == "interrupted" or (code == 130 and stopped != "timeout")
    if stopped == "timeout":
        row.status = f"TIMEOUT after {timeout:g} s ({row.status or 'nothing saved'})"
    elif row.interrupted:
        row.status = ("INTERRUPTED (Ctrl-C; the best iterate so far)" if row.status == "INTERRUPTED"
                      else f"INTERRUPTED by Ctrl-C ({row.status or 'nothing saved'})")
    elif code != 0 or not final.exists():
        row.status = f"ERROR (exit {code}): {_last_line(folder / 'run.log')}"
    if stage_notes:
        row.status += "; " + ", ".join(stage_notes)
    if not quiet:
        print(f"report: {name}: {row.status}, {row.wall:.1f} s", file=sys.stderr, flush=True)
    return row


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300]


def _last_line(log: Path) -> str:
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "no log"
    return (lines[-1] if lines else "no output")[:300]


# ---------------------------------------------------------------------------- the table
def machine() -> str:
    """"Intel Xeon … (2 cores)": the processor's model name and the core count."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{' '.join(model.split())} ({os.cpu_count()} cores)"


def _commit() -> str:
    try:
        done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return done.stdout.strip() or "unknown"


def _load() -> str:
    try:
        return "/".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def _cell_time(row: Row) -> str:
    if row.wall is None:
        return "–"
    solve = "" if row.solve is None else f" (solves {_seconds(row.solve)})"
    return _seconds(row.wall) + solve


def _seconds(t: float) -> str:
    return f"{t:.0f} s" if t >= 10 else f"{t:.1f} s"


def _cell_iterations(row: Row) -> str:
    if not row.iterations:
        return "–"
    *stages, last = row.iterations
    return (" + ".join(map(str, stages)) + " → " if stages else "") + str(last)


def table(rows: list[Row], *, header: str) -> str:
    """The markdown: the header line, the table, and what its columns mean."""
    columns = ("experiment", "size", "iterations (stages → final)", "wall time", "peak memory",
               "keyframe errors [m]", "status")
    lines = [header, "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        memory = "–" if r.peak_mib is None else f"{r.peak_mib:,.0f} MiB"
        cells = [f"`{r.name}`", r.size or "–", _cell_iterations(r), _cell_time(r), memory, r.errors or "–",
                 r.status.replace("|", "/")]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Wall time is the command's, start to exit (loading, compiling, every stage); the solves' own "
                  "time in brackets. Errors are the final result's RMS distances, numbered as in the pictures."]
    return "\n".join(lines)


def header(*, smoke: bool, load_before: str, load_after: str, started: datetime.datetime, flags: str = "") -> str:
    import casadi

    size = "smoke sizes" if smoke else "full size"
    return (f"Measured by `python benchmarks/report.py{flags}` ({size}) on "
            f"{started:%Y-%m-%d %H:%M} UTC at commit {_commit()}: {machine()}, load average (1/5/15 min) "
            f"{load_before} at the start and {load_after} at the end; Python {platform.python_version()}, "
            f"CasADi {casadi.__version__}. One command at a time.")


def replace_between_markers(text: str, block: str, *, source: str = "README.md") -> str:
    """``text`` with everything between BEGIN and END replaced by ``block`` (the markers kept).

    ValueError naming the fix if the markers are missing, repeated or out of order.
    """
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"{source} must hold the markers {BEGIN} and {END} once each, in that order, around "
                         f"the report's table: add them where the table belongs")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{block.strip()}\n{END}{tail}"


def write_readme(path: Path, block: str) -> None:
    """Replace the table in ``path`` atomically (a temporary file in its folder, then rename)."""
    path = Path(path)
    new = replace_between_markers(path.read_text(encoding="utf-8"), block, source=str(path))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------------------- command line
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--paper", action="store_true", help="also the 50 × 50 cloths (slow: minutes each)")
    p.add_argument("--smoke", action="store_true", help="the scenarios' [smoke] sizes (seconds each)")
    p.add_argument("--only", nargs="+", metavar="NAME", help=f"only these experiments, of {EXPERIMENTS + PAPER}")
    p.add_argument("--scenarios", default=str(SCENARIOS), help="folder of the scenario files (default %(default)s)")
    p.add_argument("--out", default=str(ROOT / "out" / "report"), help="folder of the runs' results and logs")
    p.add_argument("--pictures", action="store_true", help="let each run write its pictures (timed with it)")
    p.add_argument("--timeout", type=float, default=None, help="seconds per experiment before Ctrl-C (default none)")
    p.add_argument("--write-readme", nargs="?", const=str(ROOT / "README.md"), default=None, metavar="PATH",
                   help="replace the table between the report markers of README.md (or PATH)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    names = list(EXPERIMENTS + PAPER if args.paper else EXPERIMENTS)
    try:
        if args.only:
            unknown = [n for n in args.only if n not in EXPERIMENTS + PAPER]
            if unknown:
                raise ValueError(f"--only: unknown experiment(s) {unknown}; choose from {list(EXPERIMENTS + PAPER)}")
            names = list(args.only)
        if args.timeout is not None and not args.timeout > 0:
            raise ValueError(f"--timeout must be > 0 seconds, got {args.timeout}")
        if args.write_readme:  # check the markers before minutes of work
            replace_between_markers(Path(args.write_readme).read_text(encoding="utf-8"), "", source=args.write_readme)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    started, load_before = datetime.datetime.now(datetime.UTC), _load()
    rows = []
    for name in names:
        rows.append(measure(name, smoke=args.smoke, out=out, timeout=args.timeout, quiet=args.quiet,
                            scenarios=Path(args.scenarios), pictures=args.pictures))
        if rows[-1].interrupted:
            print("report: interrupted; the table holds the experiments run so far", file=sys.stderr)
            break
    flags = "".join(f" {f}" for f, on in (("--smoke", args.smoke), ("--paper", args.paper),
                                           ("--pictures", args.pictures)) if on)
    if args.only:
        flags += " --only " + " ".join(names)
    block = table(rows, header=header(smoke=args.smoke, load_before=load_before, load_after=_load(),
                                      started=started, flags=flags))
    print(block)
    if args.write_readme:
        write_readme(Path(args.write_readme), block)
        if not args.quiet:
            print(f"report: wrote the table into {args.write_readme}", file=sys.stderr)
    failed = [r.name for r in rows if r.status.startswith(("ERROR", "TIMEOUT", "INTERRUPTED"))]
    if failed:
        print(f"report: not measured to the end: {', '.join(failed)} (see the status column)", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
