"""Loading a scenario: the :class:`Scenario` value, :func:`load_scenario` and :func:`scenario_from_text`.

:func:`scenario_from_text` reads the tables in order (the top-level horizon, then
``[model]``, ``[initial_state]``, ``[controls]``, ``[[keyframes]]``, ``[solver]`` and
``[output]``), each step in the module named after its tables; the first mistake
raises one located ``ValueError`` (see :mod:`ocp.scenario.locate`).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from models import capabilities

from .. import _checks
from .._files import check_regular_file, to_json
from ..problem import KeyframeProblem
from ..solvers import SOLVERS
from .control_tables import _read_controls
from .keyframe_tables import _read_keyframes
from .locate import _Context, _named_key, _parse_toml, _Table, strip_bom
from .model_tables import _read_initial_state, _read_model
from .smoke import _apply_smoke, _check_smoke, _keyframe_scale, smoke_enabled
from .stages import Stage, _read_stages

_TOP_KEYS = ["name", "description", "n_steps", "dt", "alpha", "smoothness", "model", "initial_state", "controls",
             "keyframes", "stages", "solver", "output", "smoke"]
_DEFAULT_SOLVER = "lbfgs"
MAX_SCENARIO_BYTES = 16 * 2**20  # a scenario is a few kB of text; refuse what cannot be one
_DEFAULT_ALPHA = 1e-3


@dataclass(frozen=True)
class Output:
    """Frame settings of a scenario's ``[output]`` table.

    fps : frames per second of exported animations and pictures.
    steps_per_frame : simulation steps per animation frame (frame k is step k·steps_per_frame).
    start_frame : number of the first frame in PC2 files (Blender scenes start at 1).
    """

    fps: float
    steps_per_frame: int = 1
    start_frame: float = 1.0


def _solver_kwargs(options: dict, name: str) -> dict:
    """The options for solver ``name``: the shared ``[solver]`` ones it has, then its own table's.

    options : {"": shared options, solver name: that solver's table}.
    """
    kwargs = {k: v for k, v in options.get("", {}).items() if k in SOLVERS[name].options}
    kwargs.update(options.get(name, {}))
    return kwargs


@dataclass(frozen=True, eq=False)
class Scenario:
    """A loaded scenario: the built model, problem and solver settings.

    Attributes
    ----------
    name : the scenario's name (``name`` key or the file's stem).
    description : free text.
    text : the TOML source (kept so a result can rebuild its scenario).
    path : the file it came from, or None.
    smoke : whether the ``[smoke]`` sizes were applied.
    data : the scenario as a plain dict, after the smoke overrides.
    model : the particle model.
    problem : the :class:`ocp.KeyframeProblem` (x0, v0 (n_particles, dim) [m], [m/s]).
    output : the :class:`Output` frame settings.
    solver_name : the default solver (``[solver] name``, default "lbfgs").
    stages : the ``[[stages]]`` solved before ``problem``, each warm-starting the next
        (:class:`ocp.scenario.Stage`; empty if the file has none).
    """

    name: str
    description: str
    text: str
    path: Path | None
    smoke: bool
    data: dict
    model: Any
    problem: KeyframeProblem
    output: Output
    solver_name: str
    _solver_options: dict = field(repr=False, default_factory=dict)
    stages: tuple[Stage, ...] = ()

    @property
    def faces(self) -> np.ndarray | None:
        """(n_faces, 3) triangle indices of a mesh model (cloth), else None."""
        return capabilities(self.model).faces

    @property
    def edges(self) -> np.ndarray | None:
        """(n_edges, 2) particle pairs of a line-linked model (a chain), else None."""
        return capabilities(self.model).edges

    def solver_options(self, name: str | None = None) -> dict:
        """The options the scenario sets for solver ``name`` (shared ones plus its own table)."""
        name = name or self.solver_name
        if name not in SOLVERS:
            raise ValueError(f"unknown solver {name!r}{_checks.suggest(name, SOLVERS)}")
        return _solver_kwargs(self._solver_options, name)

    def solver(self, name: str | None = None, **overrides):
        """A solver object for ``name`` (default the scenario's) with the scenario's options.

        ``overrides`` (e.g. ``max_iter``, ``time_limit``, ``callback``) win over the file;
        ``None`` values are ignored.
        """
        name = name or self.solver_name
        options = self.solver_options(name)
        options.update({k: v for k, v in overrides.items() if v is not None})
        try:
            return SOLVERS[name].factory(**options)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.name}: solver {name!r} rejected its options: {exc}") from None

    def with_problem(self, problem: KeyframeProblem) -> Scenario:
        """This scenario with another problem (a compiled one, or a stage's at another resolution: its model)."""
        return dataclasses.replace(self, problem=problem, model=problem.model)

    def record(self) -> dict:
        """What a result keeps of its scenario, as plain JSON values (``metadata`` of :class:`ocp.Result`).

        {"scenario": {name, text, path (str or None), smoke, data}: enough to rebuild the
        exact problem, "output": {fps, steps_per_frame, start_frame}: the frame settings}.
        """
        output = self.output
        return {
            "scenario": {"name": self.name, "text": self.text,
                         "path": None if self.path is None else str(self.path),
                         "smoke": bool(self.smoke), "data": self.data},
            "output": {"fps": output.fps, "steps_per_frame": output.steps_per_frame,
                       "start_frame": output.start_frame},
        }


def load_scenario(path, smoke: bool | None = None) -> Scenario:
    """Read a scenario TOML file and build its model, problem and solver settings.

    path : the .toml file (its layout: docs/scenario.md).
    smoke : apply the ``[smoke]`` sizes; default ``OCP_SMOKE=1`` in the environment.

    Raises ValueError (one, naming the file, line and key) for unknown keys,
    malformed TOML and invalid values.
    """
    path = check_regular_file(path, "scenario file")
    if path.stat().st_size > MAX_SCENARIO_BYTES:
        raise ValueError(f"scenario file {str(path)!r} is {path.stat().st_size} bytes; a scenario is text of "
                         f"at most {MAX_SCENARIO_BYTES} bytes")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"scenario file {str(path)!r} is not UTF-8 text ({exc.reason} at byte {exc.start}); "
                         "save it as UTF-8") from None
    return scenario_from_text(text, source=str(path), path=path, smoke=smoke)


def scenario_from_text(text: str, *, source: str = "<scenario>", path: Path | None = None,
                       smoke: bool | None = None, name: str | None = None,
                       check_smoke: bool = True) -> Scenario:
    """Build a :class:`Scenario` from TOML text (see :func:`load_scenario`).

    source : how errors name the text (a file name).
    path : the file it came from; its stem is the default name.
    name : the default name when there is no path (else "scenario").
    check_smoke : also build the ``[smoke]`` variant when loading the full size, so
    that a mistake in ``[smoke]`` is reported whichever size is loaded.
    """
    smoke = smoke_enabled() if smoke is None else bool(smoke)
    if not isinstance(text, str):
        raise TypeError(f"{source}: the scenario text must be a str, got {type(text).__name__}")
    text = strip_bom(text)
    raw = _parse_toml(text, source)
    ctx = _Context(text, source)
    top = _Table(ctx, raw, (), _TOP_KEYS, "the top level")
    scenario_name = _read_name(top, path.stem if path is not None else (name or "scenario"))
    description = top.get("description", "", "str")
    _check_smoke(ctx, top)

    data = _apply_smoke(ctx, raw) if smoke else raw
    top = _Table(ctx, data, (), _TOP_KEYS, "the top level")
    scale = _keyframe_scale(raw, top.get("n_steps", kind="int"), smoke)
    model, problem = _build_problem(ctx, data, scale)
    stages = _read_stages(ctx, data, problem, smoke, lambda changed, s: _build_problem(ctx, changed, scale * s)[1])
    solver_name, solver_options = _read_solver(ctx, top)
    output = _read_output(top, problem.dt)

    if not smoke and "smoke" in raw and check_smoke:
        # A broken [smoke] table is a broken file: build the smoke variant too (it is small).
        scenario_from_text(text, source=source, path=path, smoke=True, name=name, check_smoke=False)
    return Scenario(name=scenario_name, description=description, text=text, path=path, smoke=smoke,
                    data=to_json(data, unknown="str"), model=model, problem=problem, output=output,
                    solver_name=solver_name, _solver_options=solver_options, stages=stages)


def _build_problem(ctx: _Context, data: dict, keyframe_scale: float):
    """(model, problem) from the scenario ``data``: horizon, model, initial state, controls, keyframes.

    keyframe_scale : factor on the keyframe steps of the file (smoke runs, coarser stages).
    """
    top = _Table(ctx, data, (), _TOP_KEYS, "the top level")
    n_steps, dt, alpha = _read_horizon(top)
    smoothness = _read_smoothness(top)
    model_type, model = _read_model(ctx, top)
    x0, v0 = _read_initial_state(ctx, top, model_type, model)
    controls, bounds, force_limit, scale = _read_controls(ctx, top, model, x0)
    scaling = {} if scale is None else {"control_scale": scale}
    keyframes = _read_keyframes(ctx, top, model, x0, dt, n_steps, keyframe_scale)
    try:
        problem = KeyframeProblem(model, x0, v0, n_steps, dt, keyframes, alpha=alpha, u_bounds=bounds,
                                  controls=controls, force_limit=force_limit, smoothness=smoothness,
                                  **scaling)
    except (TypeError, ValueError) as exc:
        ctx.fail((), f"the problem could not be built: {exc}")
    return model, problem


def _read_name(top: _Table, default: str) -> str:
    """The top-level ``name`` (it names output files, so only letters, digits, '_', '-', '.')."""
    scenario_name = top.get("name", default, "str")
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", scenario_name):
        top.fail("name", "name may only hold letters, digits, '_', '-' and '.' (it names output files)")
    return scenario_name


def _read_horizon(top: _Table) -> tuple[int, float, float]:
    """(N = n_steps ≥ 1, dt > 0 [s], α ≥ 0 the control effort weight) from the top level."""
    n_steps = top.get("n_steps", kind="int")
    dt = top.get("dt", kind="real")
    alpha = top.get("alpha", _DEFAULT_ALPHA, "real")
    if n_steps < 1:
        top.fail("n_steps", f"n_steps must be >= 1, got {n_steps}")
    if dt <= 0:
        top.fail("dt", f"dt must be > 0 [s], got {dt}")
    return n_steps, float(dt), float(alpha)


def _read_smoothness(top: _Table) -> float:
    """β ≥ 0, the weight of the control forces' change between steps (top-level ``smoothness``, default 0)."""
    smoothness = top.get("smoothness", 0.0, "real")
    if smoothness < 0:
        top.fail("smoothness", f"smoothness must be >= 0 (β, the weight of the change of the control "
                               f"forces between steps; 0 turns it off), got {smoothness}")
    return float(smoothness)


def _read_solver(ctx: _Context, top: _Table) -> tuple[str, dict]:
    """(default solver name, options) from the ``[solver]`` table and its ``[solver.<name>]`` subtables.

    options : {"": the shared options, solver name: its own table}. Every registered
    solver is built once with its options, so that a bad option fails now, not at run time.
    """
    solver_data = top.get("solver", {}, "table")
    all_options = sorted(set().union(*(e.options for e in SOLVERS.values())))
    solver_table = _Table(ctx, solver_data, ("solver",), ["name"] + all_options + list(SOLVERS))
    solver_name = solver_table.get("name", _DEFAULT_SOLVER, "str")
    if solver_name not in SOLVERS:
        solver_table.fail("name", f"unknown solver {solver_name!r}{_checks.suggest(solver_name, SOLVERS)}")
    options = {"": {k: v for k, v in solver_data.items() if k != "name" and k not in SOLVERS}}
    for name in SOLVERS:
        if name in solver_data:
            sub = _Table(ctx, solver_table.get(name, kind="table"), ("solver", name), sorted(SOLVERS[name].options))
            options[name] = dict(sub.data)
    for name, entry in SOLVERS.items():
        kwargs = _solver_kwargs(options, name)
        _check_booleans(ctx, entry, options, kwargs)
        try:
            entry.factory(**kwargs)
        except (TypeError, ValueError) as exc:
            where = ("solver", name) if name in options else ("solver",)
            bad = _named_key(kwargs, str(exc))
            ctx.fail(where + ((bad,) if bad is not None else ()), f"solver {name!r}: {exc}")
    return solver_name, options


def _check_booleans(ctx: _Context, entry, options: dict, kwargs: dict) -> None:
    """Refuse a non-bool value for a solver option whose default is a bool (``codegen = "no"`` is not false)."""
    factory = entry.factory
    if not dataclasses.is_dataclass(factory):
        return
    defaults = {f.name: f.default for f in dataclasses.fields(factory)}
    for key, value in kwargs.items():
        if isinstance(defaults.get(key), bool) and not isinstance(value, bool):
            where = ("solver", entry.name) if key in options.get(entry.name, {}) else ("solver",)
            ctx.fail(where + (key,), f"solver {entry.name!r}: {key} must be true or false (a TOML "
                                     f"boolean, unquoted), got {value!r}")


def _read_output(top: _Table, dt: float) -> Output:
    """The ``[output]`` frame settings; fps defaults to real time, 1 / (dt · steps_per_frame)."""
    output_table = _Table(top.ctx, top.get("output", {}, "table"), ("output",),
                          ["fps", "steps_per_frame", "start_frame"])
    steps_per_frame = output_table.get("steps_per_frame", 1, "int")
    if steps_per_frame < 1:
        output_table.fail("steps_per_frame", "steps_per_frame must be >= 1")
    fps = output_table.get("fps", 1.0 / (dt * steps_per_frame), "real")
    if fps <= 0:
        output_table.fail("fps", "fps must be > 0")
    start = output_table.get("start_frame", 1.0, "real")
    return Output(float(fps), int(steps_per_frame), float(start))
