"""Result files: the outcome of a solve (or a simulation) as one ``.npz`` with JSON metadata.

A result file ``NAME.npz`` holds plain numeric arrays and one JSON document:

========================  ===================================================
``u``                     controls, ``problem.u_shape`` [N]
``x``, ``v``              (n_steps+1, n_particles, dim) positions [m], velocities [m/s]
``keyframe_errors``       (K,) RMS error of each keyframe [m or m/s]
``history``               (n_history,) objective φ at the start and after each iteration
``history_time``          (n_history,) wall time of each history entry [s]
``faces`` (cloth only)    (n_faces, 3) triangle indices
``edges`` (linked only)   (n_edges, 2) particle index pairs of a line-linked model (a chain)
``metadata``              0-d unicode array: the JSON document below
========================  ===================================================

The JSON holds ``format`` ("keyframe-ocp-result"), ``version`` (this module's
:data:`FORMAT_VERSION`), ``checksum`` (SHA-256 over the arrays' names, dtypes,
shapes and bytes, then the rest of the JSON: :func:`ocp.export.result_file.result_checksum`),
the scenario (its TOML text, whether smoke sizes were used,
and the resolved tables), dt, the solver, its status and statistics, and the
frame settings. A copy of the JSON is written next to the npz as
``NAME.json`` for people and other tools; the npz is the authority.

Nothing is pickled: files load with ``numpy.load(..., allow_pickle=False)``.
Every write is atomic (:func:`ocp._files.atomic_write`: a temporary file in the
same folder, then ``os.replace``), so an interrupted write never leaves a
broken file behind.

A :class:`Result` needs no scenario: :meth:`Result.from_solution` and
:meth:`Result.from_controls` take the scenario's record as plain ``metadata``.
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .. import _checks
from .._files import atomic_write, to_json
from ..solution import SolvedMotion
from .result_file import FORMAT, FORMAT_VERSION, read_result_file, result_checksum

__all__ = ["Result", "save_result", "load_result", "FORMAT_VERSION"]

#: The keys of a result's ``metadata`` argument (what ``Scenario.record()`` returns).
METADATA_KEYS = ("scenario", "output")


@dataclass(frozen=True, eq=False)
class Result(SolvedMotion):
    """A saved solve or simulation: a motion (:class:`ocp.Motion`) with its controls and record.

    Attributes
    ----------
    u : controls shaped ``problem.u_shape`` ((n_steps, n_particles, dim) [N] for per-particle
        forces; the control map decides, e.g. (n_knots, n_particles, dim) for splines).
    x, v : (n_steps+1, n_particles, dim) positions [m] and velocities [m/s] under u.
    dt : step size [s].
    objective : φ(u).
    keyframe_errors : (K,) RMS error of each keyframe [m or m/s].
    history, history_time : objective per iteration and its wall time [s].
    status : a :class:`ocp.Status` name ("CONVERGED", "INTERRUPTED", …), "RUNNING"
        for a periodic save during a solve, or "SIMULATED" for a plain simulation.
    solver : solver name ("lbfgs", "ipopt", …; "" for a simulation).
    iterations, n_evaluations : counts over all sessions (a resumed solve adds up).
    wall_time : seconds over all sessions.
    stats : the solver's statistics (JSON values only).
    scenario : {"name", "text" (the TOML source), "path", "smoke", "data" (resolved tables)},
        or {} for a result not made from a scenario.
    output : {"fps", "steps_per_frame", "start_frame"}, or {}.
    faces : (n_faces, 3) triangles for a mesh model, else None.
    edges : (n_edges, 2) links of a line-linked model (``edges`` of :mod:`models.protocol`), else None.
    sessions : one entry per solve that contributed (solver, status, iterations, wall_time).
    created : ISO time of writing.
    """

    u: np.ndarray
    x: np.ndarray
    v: np.ndarray
    dt: float
    objective: float
    keyframe_errors: np.ndarray
    history: np.ndarray
    history_time: np.ndarray
    status: str
    solver: str
    iterations: int
    n_evaluations: int
    wall_time: float
    stats: dict = field(default_factory=dict)
    scenario: dict = field(default_factory=dict)
    output: dict = field(default_factory=dict)
    faces: np.ndarray | None = None
    edges: np.ndarray | None = None
    sessions: tuple = ()
    created: str = ""

    @property
    def complete(self) -> bool:
        """False for a periodic save taken while the solve was still running."""
        return self.status != "RUNNING"

    @classmethod
    def from_solution(cls, solution, *, dt: float | None = None, metadata: dict | None = None, faces=None,
                      edges=None,
                      previous: Result | None = None) -> Result:
        """A result from an :class:`ocp.Solution`.

        dt : the step size [s]; default the Solution's own (every Solution of :func:`ocp.solve`
            has it), which a given dt must equal.
        metadata : {"scenario": {...}, "output": {...}}, what the result keeps of its
            scenario (``Scenario.record()``); None for a result made from a script.
        faces : (n_faces, 3) triangles of a mesh model, else None.
        edges : (n_edges, 2) links of a line-linked model, else None.
        previous : the result this solve was warm-started from; its history,
            counts and sessions are prepended.
        """
        dt = _step_size(solution, dt)
        session = {"solver": solution.solver, "status": solution.status.name,
                   "iterations": int(solution.iterations), "wall_time": float(solution.wall_time)}
        merged = _merge_previous(previous, solution.history, solution.history_time, (session,),
                                 iterations=int(solution.iterations), n_evaluations=int(solution.n_evaluations),
                                 wall_time=float(solution.wall_time))
        return cls(u=np.asarray(solution.u, float), x=np.asarray(solution.x, float),
                   v=np.asarray(solution.v, float), dt=dt,
                   objective=float(solution.objective),
                   keyframe_errors=np.asarray(solution.keyframe_errors, float),
                   status=solution.status.name, solver=solution.solver, stats=to_json(solution.stats),
                   faces=faces, edges=edges, **_records(metadata), **merged)

    @classmethod
    def from_controls(cls, problem, u, *, status: str = "SIMULATED", solver: str = "",
                      history=(), history_time=(), iterations: int = 0, n_evaluations: int = 0,
                      wall_time: float = 0.0, stats=None, metadata: dict | None = None, faces=None,
                      edges=None, previous: Result | None = None) -> Result:
        """A result from controls alone: simulate the :class:`ocp.KeyframeProblem` under u (zeros if None).

        metadata, faces, edges, previous : as for :meth:`from_solution`.
        """
        u = problem.shaped_u(u)
        traj = problem.simulate(u)
        merged = _merge_previous(previous, history, history_time, (), iterations=iterations,
                                 n_evaluations=n_evaluations, wall_time=wall_time)
        return cls(u=u, x=traj.x, v=traj.v, dt=float(problem.dt), objective=problem.objective(u),
                   keyframe_errors=problem.keyframe_errors(trajectory=traj), status=status, solver=solver,
                   stats=to_json(stats or {}), faces=faces, edges=edges, **_records(metadata),
                   **merged)

    def metadata(self) -> dict:
        """The JSON document (without the checksum)."""
        return {
            "format": FORMAT, "version": FORMAT_VERSION, "created": self.created,
            "dt": self.dt, "n_steps": self.n_steps, "n_particles": int(self.x.shape[1]),
            "dim": int(self.x.shape[2]), "u_shape": list(self.u.shape),
            "objective": to_json(self.objective), "status": self.status, "solver": self.solver,
            "iterations": self.iterations, "n_evaluations": self.n_evaluations,
            "wall_time": to_json(self.wall_time), "keyframe_errors": [to_json(float(e)) for e in self.keyframe_errors],
            "stats": to_json(self.stats), "scenario": to_json(self.scenario),
            "output": to_json(self.output), "sessions": to_json(list(self.sessions)),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"u": self.u, "x": self.x, "v": self.v, "keyframe_errors": self.keyframe_errors,
               "history": self.history, "history_time": self.history_time}
        if self.faces is not None:
            out["faces"] = np.asarray(self.faces, dtype=np.int64)
        if self.edges is not None:
            out["edges"] = np.asarray(self.edges, dtype=np.int64)
        return {k: np.ascontiguousarray(v) for k, v in out.items()}


def _records(metadata: dict | None) -> dict:
    """The ``scenario`` and ``output`` fields from a ``metadata`` argument ({} for what is missing)."""
    if metadata is None:
        return {"scenario": {}, "output": {}}
    if not isinstance(metadata, dict) or not set(metadata) <= set(METADATA_KEYS):
        keys = sorted(metadata) if isinstance(metadata, dict) else type(metadata).__name__
        raise ValueError(f"metadata must be a dict with keys among {list(METADATA_KEYS)} "
                         f"(as Scenario.record() returns), got {keys}")
    return {key: dict(metadata.get(key) or {}) for key in METADATA_KEYS}


def _step_size(solution, dt) -> float:
    """dt [s] of a result made from ``solution``: its own, or the given one (which must agree)."""
    own = getattr(solution, "dt", None)
    if dt is None and own is None:
        raise ValueError("Result.from_solution: this Solution has no dt (it was not made by ocp.solve); "
                         "give dt=problem.dt")
    if dt is not None and own is not None and float(dt) != float(own):
        raise ValueError(f"Result.from_solution: dt={dt} differs from the Solution's own dt {own}; drop dt=")
    return _checks.real("dt", own if dt is None else dt, positive=True)


def _merge_previous(previous: Result | None, history, history_time, sessions: tuple, *,
                    iterations: int, n_evaluations: int, wall_time: float) -> dict:
    """The history, counts and sessions of a result that continues ``previous`` (or starts afresh).

    history, history_time : this session's (n,) objective and wall time [s], both
    starting at the warm start; after ``previous`` the first entry (its last) is
    dropped and the times are shifted to follow on. Counts and wall time add up.
    """
    history = np.asarray(history, float)
    history_time = np.asarray(history_time, float)
    if previous is not None:
        t0 = previous.history_time[-1] if previous.history_time.size else 0.0
        history = np.concatenate([previous.history, history[1:]])
        history_time = np.concatenate([previous.history_time, t0 + history_time[1:]])
        iterations += previous.iterations
        n_evaluations += previous.n_evaluations
        wall_time += previous.wall_time
        sessions = tuple(previous.sessions) + tuple(sessions)
    return {"history": history, "history_time": history_time, "sessions": tuple(sessions),
            "iterations": int(iterations), "n_evaluations": int(n_evaluations), "wall_time": float(wall_time)}


def checksum(arrays: dict[str, np.ndarray], meta: dict | None = None) -> str:
    """"sha256:<hex>" over the arrays and the metadata (:func:`ocp.export.result_file.result_checksum`)."""
    return result_checksum(arrays, meta)


def save_result(result: Result, path) -> Path:
    """Write ``result`` atomically to ``path`` (.npz, suffix added if missing) and a .json copy.

    Returns the npz path.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    result = replace(result, created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
    arrays = result.arrays()
    meta = result.metadata()
    meta["checksum"] = checksum(arrays, meta)
    text = json.dumps(meta, indent=1, allow_nan=False)
    with atomic_write(path) as f:
        np.savez_compressed(f, metadata=np.array(text), **arrays)
    with atomic_write(path.with_suffix(".json"), "w") as f:
        f.write(text)
    return path


def load_result(path) -> Result:
    """Read a result file written by :func:`save_result` (never unpickles).

    Nothing in the file is trusted (:mod:`ocp.export.result_file`): a file that is not a
    result, damaged, truncated, a zip bomb, edited after writing (the checksum
    covers arrays and metadata), written by a newer format version, or with a
    field of the wrong type, range or shape raises one ValueError naming the file
    and the problem.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "result.npz"
    if not path.exists() and path.suffix != ".npz" and path.with_suffix(".npz").exists():
        path = path.with_suffix(".npz")
    if not path.exists():
        raise FileNotFoundError(f"result file {str(path)!r} does not exist")
    meta, arrays = read_result_file(path)
    return Result(u=arrays["u"], x=arrays["x"], v=arrays["v"], dt=meta["dt"],
                  objective=meta["objective"], keyframe_errors=arrays["keyframe_errors"],
                  history=arrays["history"], history_time=arrays["history_time"],
                  status=meta["status"], solver=meta["solver"], iterations=meta["iterations"],
                  n_evaluations=meta["n_evaluations"], wall_time=meta["wall_time"],
                  stats=meta.get("stats", {}), scenario=meta.get("scenario", {}),
                  output=meta.get("output", {}), faces=arrays.get("faces"), edges=arrays.get("edges"),
                  sessions=tuple(meta.get("sessions", ())), created=meta.get("created", ""))
