"""One solve run from the command line: live progress, periodic saves, Ctrl-C and the saved result.

Ctrl-C during a solve only sets a flag (:func:`interrupts`) and says at once that
the solve stops and saves: a KeyboardInterrupt raised wherever the signal lands
can fall inside a CasADi call, which swallows it and goes on. The per-iteration
callback, plain Python, raises it instead; every solver turns that into status
INTERRUPTED with the best iterate, which is then saved. A second Ctrl-C raises at
once; the best iterate is still saved, and the pictures are skipped
(:attr:`SolveSession.skip_pictures`). While a result is being written, Ctrl-C
waits until the file is complete. (IPOPT installs its own Ctrl-C handler while it
runs: it stops at the end of the iteration and the message comes then.)

Set-up phases that take time (compiling the problem) are announced with their
duration on stderr, unless ``quiet``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

from .._signals import on_sigint
from ..export import Result, save_result
from ..solve import solve
from .progress import Progress

__all__ = ["SolveSession", "interrupts", "provenance", "say", "warn"]


def say(*parts, file=None) -> None:
    """Print a line to stdout (or ``file``) at once."""
    print(*parts, file=file or sys.stdout, flush=True)


def warn(message: str) -> None:
    """Print ``keyframe: message`` to stderr."""
    print(f"keyframe: {message}", file=sys.stderr, flush=True)


def provenance(scenario) -> dict:
    """The keywords of :meth:`ocp.Result.from_solution` and ``from_controls`` that come from a scenario.

    metadata : ``scenario.record()`` (its TOML text, name, smoke setting and frame settings).
    faces : (n_faces, 3) triangles of a mesh model, else None.
    edges : (n_edges, 2) links of a line-linked model, else None.
    """
    return {"metadata": scenario.record(), "faces": scenario.faces, "edges": scenario.edges}


@contextlib.contextmanager
def interrupts(*, hold: bool = False):
    """Record Ctrl-C (SIGINT) inside the block instead of raising KeyboardInterrupt where it lands.

    Yields the list of signals seen so far (empty: none); the previous handler is
    restored on leaving.

    hold=False (a solve): the first Ctrl-C is only recorded, for the solver's
        callback to act on; a second raises KeyboardInterrupt at once.
    hold=True (a result being written): every Ctrl-C is recorded and announced,
        and KeyboardInterrupt is raised once the block has finished.

    Outside the main thread signals cannot be caught, and the block runs unguarded.
    """
    seen: list[int] = []

    def handler(signum, frame):
        seen.append(signum)
        if hold:
            warn("saving the result; please wait")
        elif len(seen) == 1:
            warn("Ctrl-C: stopping after this iteration and saving the best iterate "
                 "(Ctrl-C again: save and exit without pictures)")
        else:
            warn("Ctrl-C again: saving the best iterate, then exiting without pictures")
            raise KeyboardInterrupt

    with on_sigint(handler):
        yield seen
    if hold and seen:
        raise KeyboardInterrupt


class SolveSession:
    """Solve a scenario with one solver, printing progress and saving the result as it goes.

    Parameters
    ----------
    scenario : the :class:`ocp.Scenario`. When the solver uses code generation its
        problem is compiled first (cached on disk), so that progress lines and periodic
        saves, which simulate the best iterate, run as fast as the solver's evaluations.
    solver_name : a name in :data:`ocp.solvers.SOLVERS`.
    result_path : the result file (.npz, with its .json beside it), saved every
        ``save_every`` seconds with status RUNNING and once more at the end.
    max_iter, time_limit : override the scenario's solver options (None: keep them).
    quiet : no progress lines.
    save_every : seconds between periodic saves; None or ≤ 0 for never.
    previous : the result this solve continues (``keyframe resume``); its history,
        counts and sessions are prepended.
    label : prefix of the progress lines (default the solver name).

    After :meth:`run`, ``skip_pictures`` is True when Ctrl-C was pressed twice.
    """

    def __init__(self, scenario, solver_name: str, result_path, *, max_iter: int | None = None,
                 time_limit: float | None = None, quiet: bool = False, save_every: float | None = None,
                 previous: Result | None = None, label: str | None = None):
        self.solver_name = solver_name
        self.result_path = Path(result_path)
        self.previous = previous
        self.quiet = quiet
        # the settings every registered solver takes (ocp.solvers.RUN_SETTINGS; see ocp.AbstractSolver)
        self.solver = scenario.solver(solver_name, max_iter=max_iter, time_limit=time_limit,
                                      callback=self._on_iterate)
        if self.solver.codegen:
            t = time.perf_counter()
            if not quiet:
                say(f"{scenario.name}: generating and compiling C for φ and dφ/du ...", file=sys.stderr)
            scenario = scenario.with_problem(scenario.problem.compile())
            if not quiet:
                info = scenario.problem.compile_info
                how = "cache hit" if getattr(info, "cache_hit", False) else "compiled"
                say(f"{scenario.name}: C ready in {time.perf_counter() - t:.1f} s ({how})", file=sys.stderr)
        self.skip_pictures = False
        self.scenario = scenario
        self.progress = Progress(scenario.problem, label=solver_name if label is None else label, quiet=quiet,
                                 max_iter=self.solver.max_iter,
                                 save_every=save_every if save_every and save_every > 0 else None,
                                 on_save=self._save_running)
        self._stop: list[int] = []  # the Ctrl-C presses seen during the solve

    def run(self, u0=None) -> tuple[Result, bool]:
        """Solve from the flat controls u0 (default zeros); save and return (result, interrupted)."""
        problem = self.scenario.problem
        if not self.quiet:
            say(f"{self.scenario.name}: solving {problem!r} with {self.solver_name} "
                f"(Ctrl-C stops and saves the best iterate)", file=sys.stderr)
        try:
            with interrupts() as self._stop:
                solution = solve(problem, self.solver, u0=u0)
        except KeyboardInterrupt:
            # A second Ctrl-C, or one outside the solver's own handling (e.g. while it finished up).
            self.skip_pictures = True
            if self.progress.best_u is None:
                raise
            with interrupts(hold=True):
                result = self._best_so_far("INTERRUPTED")
                self.save(result)
            return result, True
        with interrupts(hold=True):
            result = Result.from_solution(solution, previous=self.previous, **provenance(self.scenario))
            if self._stop and result.status != "INTERRUPTED":
                result = _interrupted(result)
            self.save(result)
        self.skip_pictures = len(self._stop) > 1
        return result, bool(self._stop) or result.status == "INTERRUPTED"

    def _on_iterate(self, iterate) -> None:
        """The solver's callback: a progress line, maybe a periodic save, and the stop on Ctrl-C."""
        self.progress(iterate)
        if self._stop:
            raise KeyboardInterrupt

    def _best_so_far(self, status: str, wall_time: float = 0.0) -> Result:
        progress = self.progress
        return Result.from_controls(self.scenario.problem, progress.best_u, status=status, solver=self.solver_name,
                                    history=progress.history, history_time=progress.history_time,
                                    iterations=max(len(progress.history) - 1, 0), wall_time=wall_time,
                                    previous=self.previous, **provenance(self.scenario))

    def _save_running(self, progress: Progress) -> None:
        wall_time = progress.history_time[-1] if progress.history_time else 0.0
        self.save(self._best_so_far("RUNNING", wall_time))

    def save(self, result: Result) -> Path:
        """Save ``result`` to ``result_path``; if that fails, to a fallback file (printed), never losing it.

        The fallback is ``keyframe-<stem>-<pid>-<time>.npz`` in the system's temporary folder;
        ``result_path`` then points there, so later (periodic) saves go there too.
        """
        try:
            return save_result(result, self.result_path)
        except OSError as exc:
            fallback = Path(tempfile.gettempdir()) / (f"keyframe-{self.result_path.stem}-{os.getpid()}-"
                                                      f"{time.strftime('%Y%m%d-%H%M%S')}.npz")
            path = save_result(result, fallback)
            warn(f"could not save the result to {self.result_path} ({exc.strerror or exc}); "
                 f"saved it to {path} instead")
            self.result_path = path
            return path


def _interrupted(result: Result) -> Result:
    """``result`` marked INTERRUPTED; the status the solver reported is kept in ``stats["solver_status"]``."""
    sessions = result.sessions[:-1] + (dict(result.sessions[-1], status="INTERRUPTED"),)
    return dataclasses.replace(result, status="INTERRUPTED", sessions=sessions,
                               stats=dict(result.stats, solver_status=result.status))
