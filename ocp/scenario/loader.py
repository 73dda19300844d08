"""Scenario files: one TOML file describes a whole keyframe control experiment.

A scenario names the model and its parameters, the initial state, the horizon,
the keyframes, the control effort weight α, the solver and its options, and the
output frame rate. :func:`load_scenario` reads one (stdlib :mod:`tomllib`),
checks every key and builds the model, the :class:`ocp.KeyframeProblem` and
the solver. Any unknown key or malformed file gives one ``ValueError`` naming
the file, the line and the key, and suggesting the nearest valid key.

Layout (every table but ``[model]`` and ``[[keyframes]]`` is optional)::

    name = "flock_path"              # default: the file's stem
    description = "..."
    n_steps = 120                    # N
    dt = 0.05                        # [s]
    alpha = 1e-3                     # α, weight of the control effort

    [model]                          # type = "flock" | "free_particles" | "cloth"
    type = "flock"                   # + the model's constructor parameters
    n_agents = 100

    [initial_state]                  # model-dependent generator, or explicit x and v
    spacing = 0.5

    [controls]                       # C_n u; "per_particle" (default), "spline",
    type = "per_particle"            # "shared" or "subset" with their parameters
    lower = -20.0                    # optional bounds on u [N]
    upper = 20.0                     # (and force_limit: F_max per particle [N])

    [[keyframes]]                    # one table per keyframe
    type = "center_of_mass"          # "state" | "center_of_mass" | "shape"
    step = 60                        # or time = 3.0 [s]
    target = [2.0, 1.0]

    [solver]
    name = "lbfgs"                   # default solver of `keyframe run`
    max_iter = 250                   # options shared by every solver that has them
    [solver.ipopt]                   # options for one solver only
    tol = 1e-6

    [output]
    fps = 24                         # default: real time, 1 / (dt · steps_per_frame)
    steps_per_frame = 2

    [smoke]                          # used when OCP_SMOKE=1 (or smoke=True)
    n_agents = 16
    n_steps = 30
    max_iter = 20

In smoke mode the ``[smoke]`` keys replace the sizes (``n_agents``,
``n_particles``, ``rows``, ``cols`` in ``[model]``; ``n_steps``; ``max_iter``
and ``time_limit`` in ``[solver]``; ``steps_per_frame`` in ``[output]``);
subtables ``[smoke.model]``, ``[smoke.initial_state]``, ``[smoke.controls]``,
``[smoke.solver]`` and ``[smoke.output]`` override any other key of those
tables. Every keyframe step is scaled by n_steps_smoke / n_steps so that
keyframes keep their place in the horizon, unless ``scale_keyframes = false``.
A negative ``step`` counts from the end (-1 is n_steps) and is never scaled.
The ``[smoke]`` table is checked whichever size is loaded.

Keyframe tables
---------------
``type = "center_of_mass"``: ``target`` (dim,) [m], optional ``velocity``
(dim,) [m/s].

``type = "state"``: the selected ``particles`` (default all; a list of indices,
negative counting from the end; for a cloth grid a table ``{rows = [-1]}``
and/or ``{cols = [0, -1]}``; or the ``count`` particles whose initial positions
are nearest a point, ``{nearest = [x, y, z], count = 4}``) reach one of

* ``x``: (n_selected, dim) positions, or one (dim,) point for all [m];
* ``path``: a polyline (k, dim); the selected particles are spread over it at
  equal arc length, in order [m];
* ``offset``: (dim,) shift of their initial positions [m];
* ``center``: (dim,) their initial shape, moved rigidly so its centroid is there [m];
* ``wave``: a table ``{amplitude = [ax, ay, az], periods = 1.0, phase = 0.0}``:
  their initial positions shifted by sin(2π·periods·s + phase)·amplitude, where
  s = i / (n_selected − 1) runs from 0 to 1 over the selected particles in order
  (amplitude (dim,) [m], phase [rad]; a free cloth edge drawing a sine wave);

and/or ``v``: (n_selected, dim) or one (dim,) velocity [m/s].

``type = "shape"``: the selected particles lie inside a region given by one of
``polygon`` (k, 2), ``polygons`` (a union of convex polygons), ``rectangles``
(a union of [cx, cy, width, height]) or ``circle`` [cx, cy, radius] (a regular
polygon of ``sides`` sides, default 32) [m]. In 3-D, ``plane`` =
[origin, axis_1, axis_2] places the region (default the z = 0 plane).

Every keyframe takes ``weight`` (w >= 0, default 1); a shape keyframe also
takes ``fill`` (see :class:`ocp.ShapeKeyframe`).

Controls table
--------------
``type = "per_particle"`` (one force per particle per step), ``"spline"``
(``n_knots``, ``degree``), ``"shared"`` (one force for all, optional
``n_knots``, ``degree``) or ``"subset"`` (``particles`` selected as in a
keyframe, optional ``n_knots``, ``degree``); see :mod:`ocp.controls`.
``lower``, ``upper``: bounds on u [N]; ``force_limit``: F_max [N].
"""

from __future__ import annotations

import dataclasses
import inspect
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import _checks
from ..controls import PerParticleForces
from ..keyframes import CenterOfMassKeyframe, ShapeKeyframe, StateKeyframe
from ..solvers import SOLVERS, SolverEntry, available_solvers, register_solver  # noqa: F401  (re-exported)
from ..problem import KeyframeProblem

__all__ = ["Scenario", "Output", "SolverEntry", "load_scenario", "register_solver",
           "available_solvers", "SOLVERS", "smoke_enabled", "scenario_from_text"]


def smoke_enabled() -> bool:
    """True when the environment variable ``OCP_SMOKE`` is "1" (small, fast runs)."""
    return os.environ.get("OCP_SMOKE", "") == "1"


# ---------------------------------------------------------------------------- locating keys
def _strip_comment(line: str) -> str:
    out, quote = [], None
    for ch in line:
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            break
        out.append(ch)
    return "".join(out)


_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*$")


class _Locator:
    """Maps a key path such as ("keyframes", 1, "weight") to its line in the TOML text."""

    def __init__(self, text: str):
        self.lines = [_strip_comment(line) for line in text.splitlines()]
        self.blocks: dict[tuple, tuple[int, int]] = {}
        counts: dict[tuple, int] = {}
        current: list = []
        start = 0
        order = []
        for i, line in enumerate(self.lines):
            m = _HEADER.match(line)
            if not m:
                continue
            order.append((tuple(current), start, i))
            names = [n.strip().strip("\"'") for n in m.group(2).split(".")]
            path: list = []
            for j, n in enumerate(names):
                path.append(n)
                if j < len(names) - 1 and tuple(path) in counts:
                    path.append(counts[tuple(path)] - 1)
            if m.group(1) == "[[":
                counts[tuple(path)] = counts.get(tuple(path), 0) + 1
                path.append(counts[tuple(path)] - 1)
            current, start = path, i
        order.append((tuple(current), start, len(self.lines)))
        for path, a, b in order:
            self.blocks.setdefault(path, (a, b))

    def line(self, path: tuple) -> int | None:
        """1-based line of the key at ``path`` (or of its nearest enclosing table)."""
        for cut in range(len(path), -1, -1):
            if tuple(path[:cut]) in self.blocks:
                start, end = self.blocks[tuple(path[:cut])]
                rest = path[cut:]
                break
        else:
            return None
        found = start + 1 if cut else None
        pos = start
        for key in rest:
            if isinstance(key, int):
                continue
            pat = re.compile(r"(^|[\s{,.])(" + re.escape(str(key)) + r"|\"" + re.escape(str(key))
                             + r"\"|'" + re.escape(str(key)) + r"')\s*[=.]")
            for i in range(pos, end):
                if pat.search(self.lines[i]):
                    pos, found = i, i + 1
                    break
            else:
                break
        return found


# ---------------------------------------------------------------------------- reading tables
_MISSING = object()


def _label(path: tuple) -> str:
    if not path:
        return "the top level"
    parts, out = [], ""
    for p in path:
        if isinstance(p, int):
            out = f"[[{'.'.join(parts)}]] #{p + 1}"
        else:
            parts.append(p)
            out = f"[{'.'.join(parts)}]"
    return out


class _Context:
    """Where a scenario came from, for error messages."""

    def __init__(self, text: str, source: str):
        self.source = source
        self.locator = _Locator(text)
        self.alias: dict[tuple, tuple] = {}  # merged key path -> where it was written ([smoke])

    def fail(self, path: tuple, message: str):
        path = tuple(path)
        for cut in range(len(path), 0, -1):
            if path[:cut] in self.alias:
                path = self.alias[path[:cut]] + path[cut:]
                break
        line = self.locator.line(path)
        where = f"{self.source}, line {line}" if line else self.source
        raise ValueError(f"{where}: {message}")


class _Table:
    """A TOML table whose keys are checked against a list of valid names."""

    def __init__(self, ctx: _Context, data, path: tuple, valid, what: str | None = None):
        self.ctx, self.path = ctx, tuple(path)
        self.what = what or _label(self.path)
        if not isinstance(data, dict):
            ctx.fail(self.path, f"{self.what} must be a table, got {type(data).__name__} {data!r}")
        self.data = data
        valid = list(valid)
        for key in data:
            if key not in valid:
                ctx.fail(self.path + (key,),
                         f"unknown key {key!r} in {self.what}{_checks.suggest(key, valid)}")

    def fail(self, key, message: str):
        self.ctx.fail(self.path + ((key,) if key is not None else ()), message)

    def __contains__(self, key):
        return key in self.data

    def get(self, key, default=_MISSING, kind: str | None = None):
        if key not in self.data:
            if default is _MISSING:
                self.fail(None, f"{self.what} needs the key {key!r}")
            return default
        value = self.data[key]
        if kind is not None:
            self._check(key, value, kind)
        return value

    def _check(self, key, value, kind):
        ok = {
            "int": isinstance(value, int) and not isinstance(value, bool),
            "real": isinstance(value, (int, float)) and not isinstance(value, bool),
            "bool": isinstance(value, bool),
            "str": isinstance(value, str),
            "table": isinstance(value, dict),
            "list": isinstance(value, list),
        }[kind]
        if not ok:
            words = {"int": "an integer", "real": "a number", "bool": "true or false", "str": "a string",
                     "table": "a table", "list": "an array"}
            prefix = f"{self.what} " if self.path else ""
            self.fail(key, f"{prefix}{key} must be {words[kind]}, got {value!r}")

    def array(self, key, default=_MISSING, ndim: int | tuple | None = None):
        value = self.get(key, default)
        if value is default and default is not _MISSING:
            return default
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            self.fail(key, f"{self.what} {key} must be a numeric array (nested lists of numbers "
                           f"of equal length), got {value!r}")
        if not np.all(np.isfinite(arr)):
            self.fail(key, f"{self.what} {key} contains nan or inf; give finite numbers")
        if ndim is not None and arr.ndim not in np.atleast_1d(ndim):
            self.fail(key, f"{self.what} {key} must be a {' or '.join(f'{d}-D' for d in np.atleast_1d(ndim))} "
                           f"array, got shape {arr.shape}")
        return arr


def _call(table: _Table, key, fn, *args, **kwargs):
    """Call a library constructor; its TypeError/ValueError becomes one located ValueError."""
    try:
        return fn(*args, **kwargs)
    except (TypeError, ValueError) as exc:
        table.fail(key if key is not None else _named_key(table, str(exc)), f"{table.what}: {exc}")


def _named_key(table: _Table, message: str):
    """The key of ``table`` that an error message names (to point at its line), or None."""
    for name in sorted(table.data, key=len, reverse=True):
        if re.search(r"(?<![\w])" + re.escape(str(name)) + r"(?![\w])", message):
            return name
    return None


# ---------------------------------------------------------------------------- models
def _init_params(cls) -> list[str]:
    if dataclasses.is_dataclass(cls):
        return [f.name for f in dataclasses.fields(cls) if f.init]
    return [n for n in inspect.signature(cls).parameters if n != "self"]


def _signature_params(fn) -> list[str]:
    return [n for n, p in inspect.signature(fn).parameters.items()
            if n != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


def _lattice(n: int, dim: int, spacing: float, center) -> np.ndarray:
    side = int(np.ceil(n ** (1.0 / dim) - 1e-9))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * dim, indexing="ij"), -1).reshape(-1, dim)[:n]
    x = (grid - grid.mean(axis=0)) * spacing
    return x + (np.zeros(dim) if center is None else np.asarray(center, float))


def _plain(value):
    """TOML value -> value a constructor accepts (lists of numbers become arrays)."""
    if isinstance(value, list):
        try:
            return np.array(value, dtype=float)
        except (TypeError, ValueError):
            return value
    return value


class _ModelType:
    """How one ``[model] type`` is built from its table."""

    name = ""
    size_keys: tuple = ()

    def cls(self):
        raise NotImplementedError

    def keys(self) -> list[str]:
        return _init_params(self.cls())

    def build(self, table: _Table):
        params = {k: _plain(v) for k, v in table.data.items() if k != "type"}
        return _call(table, None, self.cls(), **params)

    def initial_keys(self) -> list[str]:
        return ["x", "v"]

    def initial_state(self, model, table: _Table):
        return self._explicit(model, table)

    @staticmethod
    def _explicit(model, table: _Table, x=None, v=None):
        n, d = model.n_particles, model.dim
        if "x" in table:
            x = table.array("x", ndim=2)
            if x.shape != (n, d):
                table.fail("x", f"{table.what} x has shape {x.shape}; the model has {n} particles in "
                                f"{d}-D, so give ({n}, {d})")
        if "v" in table:
            v = table.array("v", ndim=(1, 2))
            try:
                v = np.broadcast_to(v, (n, d)).copy()
            except ValueError:
                table.fail("v", f"{table.what} v has shape {v.shape}; give ({n}, {d}) or one ({d},) velocity")
        if x is None:
            table.fail(None, f"{table.what} needs x, an ({n}, {d}) array of initial positions [m]")
        return x, np.zeros((n, d)) if v is None else v


class _FlockType(_ModelType):
    name = "flock"
    size_keys = ("n_agents",)

    def cls(self):
        from models import Flock
        return Flock

    def initial_keys(self):
        return ["x", "v"] + _signature_params(self.cls().initial_state)

    def initial_state(self, model, table):
        if "x" in table:
            extra = [k for k in table.data if k not in ("x", "v")]
            if extra:
                table.fail(extra[0], f"{table.what} {extra[0]!r} cannot be combined with explicit x")
            return self._explicit(model, table)
        params = {k: _plain(v) for k, v in table.data.items()}
        return _call(table, None, model.initial_state, **params)


class _FreeParticlesType(_ModelType):
    name = "free_particles"
    size_keys = ("n_particles",)

    def cls(self):
        from models import FreeParticles
        return FreeParticles

    def initial_keys(self):
        return ["x", "v", "spacing", "center", "velocity"]

    def initial_state(self, model, table):
        if "x" in table:
            return self._explicit(model, table)
        spacing = table.get("spacing", 1.0, "real")
        center = table.array("center", None, ndim=1)
        x = _lattice(model.n_particles, model.dim, float(spacing), center)
        vel = table.array("velocity", np.zeros(model.dim), ndim=1)
        return self._explicit(model, table, x=x, v=np.broadcast_to(vel, x.shape).copy())


class _ClothType(_ModelType):
    """``models.Cloth.grid(rows, cols, ...)``; obstacles as ``[[model.obstacles]]`` tables.

    Keys: the parameters of ``Cloth.grid`` (rows, cols, spacing, origin, plane,
    pinned) and of ``Cloth`` (mass, stiffnesses, dampings, gravity, drag,
    integrator, ...), plus ``obstacles``: tables with ``type`` = "plane",
    "ground", "sphere" or "torus" and that obstacle's parameters.
    """

    name = "cloth"
    size_keys = ("rows", "cols")
    _STRUCTURE = ("rest_positions", "faces", "stretch_springs", "shear_springs", "bend_springs",
                  "grid_shape")

    def cls(self):
        from models import Cloth

        return Cloth

    def _obstacle_types(self) -> dict:
        from models import obstacles

        base = getattr(obstacles, "Obstacle", None)
        out = {}
        for name, obj in vars(obstacles).items():
            if inspect.isclass(obj) and base is not None and issubclass(obj, base) and obj is not base:
                out[_snake(name)] = obj
        return out

    def keys(self):
        cls = self.cls()
        keys = _signature_params(cls.grid)
        keys += [k for k in _init_params(cls) if k not in self._STRUCTURE and k not in keys]
        if "obstacles" not in keys:
            keys.append("obstacles")
        return keys

    def build(self, table):
        for key in ("rows", "cols"):
            table.get(key, kind="int")
        params = {k: _plain(v) for k, v in table.data.items() if k not in ("type", "obstacles")}
        if "pinned" in params and isinstance(table.data["pinned"], dict):
            params["pinned"] = _grid_indices(_Table(table.ctx, table.data["pinned"],
                                                    table.path + ("pinned",), ["rows", "cols"],
                                                    "[model] pinned"),
                                             (table.data.get("rows"), table.data.get("cols")))
        elif isinstance(params.get("pinned"), np.ndarray):
            params["pinned"] = params["pinned"].astype(int).tolist()
        if "obstacles" in table:
            obstacles = table.get("obstacles", kind="list")
            kinds = self._obstacle_types()
            built = []
            for i, spec in enumerate(obstacles):
                path = table.path + ("obstacles", i)
                if not isinstance(spec, dict) or "type" not in spec:
                    table.ctx.fail(path, f"[[model.obstacles]] #{i + 1} needs type = one of "
                                         f"{', '.join(sorted(kinds)) or '(none available)'}")
                kind = spec["type"]
                if kind not in kinds:
                    table.ctx.fail(path + ("type",), f"unknown obstacle type {kind!r}"
                                                     f"{_checks.suggest(str(kind), kinds)}")
                sub = _Table(table.ctx, spec, path, ["type"] + _init_params(kinds[kind]),
                             f"[[model.obstacles]] #{i + 1}")
                built.append(_call(sub, None, kinds[kind],
                                   **{k: _plain(v) for k, v in spec.items() if k != "type"}))
            params["obstacles"] = tuple(built)
        rows, cols = params.pop("rows"), params.pop("cols")
        return _call(table, None, self.cls().grid, rows, cols, **params)

    def initial_keys(self):
        return ["x", "v", "offset", "velocity"]

    def initial_state(self, model, table):
        if "x" in table:
            return self._explicit(model, table)
        x = np.array(model.rest_positions, float)
        off = table.array("offset", np.zeros(model.dim), ndim=1)
        if off.shape != (model.dim,):
            table.fail("offset", f"[initial_state] offset must have {model.dim} entries")
        vel = table.array("velocity", np.zeros(model.dim), ndim=1)
        if vel.shape != (model.dim,):
            table.fail("velocity", f"[initial_state] velocity must have {model.dim} entries")
        v = np.broadcast_to(vel, x.shape).copy()
        pinned = np.asarray(getattr(model, "pinned", ()), dtype=int)
        if pinned.size:
            v[pinned] = 0.0  # pinned particles never move
        return self._explicit(model, table, x=x + off, v=v)


def _grid_indices(sub: "_Table", shape) -> np.ndarray:
    """Row-major indices i·cols + j of the grid rows × cols picked by ``{rows = [...], cols = [...]}``."""
    rows_n, cols_n = shape
    picked = []
    for key, size in (("rows", rows_n), ("cols", cols_n)):
        vals = sub.get(key, None, "list")
        if vals is None:
            picked.append(np.arange(size))
            continue
        if not vals or not all(isinstance(i, int) and not isinstance(i, bool) for i in vals):
            sub.fail(key, f"{sub.what} {key} must be a non-empty list of integers")
        if min(vals) < -size or max(vals) >= size:
            sub.fail(key, f"{sub.what} {key} holds an index outside -{size}..{size - 1}")
        picked.append(np.mod(np.array(vals, dtype=int), size))
    rows, cols = picked
    return np.array([r * cols_n + c for r in rows for c in cols], dtype=int)


def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


MODEL_TYPES: dict[str, _ModelType] = {t.name: t for t in (_FlockType(), _FreeParticlesType(), _ClothType())}


# ---------------------------------------------------------------------------- keyframes
_KEYFRAME_KEYS = {
    "state": ["type", "step", "time", "weight", "particles", "x", "path", "offset", "center", "wave", "v"],
    "center_of_mass": ["type", "step", "time", "weight", "target", "velocity"],
    "shape": ["type", "step", "time", "weight", "particles", "polygon", "polygons", "rectangles",
              "circle", "sides", "plane", "fill"],
}


def _rectangle(cx, cy, w, h) -> np.ndarray:
    return np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2],
                     [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2]])


def _polyline_points(path: np.ndarray, k: int) -> np.ndarray:
    """k points at equal arc length along a polyline (first and last at its ends)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], k) if k > 1 else np.array([0.0])
    return np.stack([np.interp(t, s, path[:, j]) for j in range(path.shape[1])], axis=1)


def _selection(table: _Table, model, x0=None) -> np.ndarray | None:
    if "particles" not in table:
        return None
    spec = table.get("particles")
    n = model.n_particles
    if isinstance(spec, str):
        if spec != "all":
            table.fail("particles", f"{table.what} particles must be \"all\", a list of indices, a "
                                    "table {rows = [...], cols = [...]} or {nearest = [...], count = k}")
        return None
    if isinstance(spec, list):
        if not spec or not all(isinstance(i, int) and not isinstance(i, bool) for i in spec):
            table.fail("particles", f"{table.what} particles must be a non-empty list of integer indices")
        idx = np.array(spec, dtype=int)
        if idx.min() < -n or idx.max() >= n:
            table.fail("particles", f"{table.what} particles holds an index outside -{n}..{n - 1}")
        return np.mod(idx, n)
    if isinstance(spec, dict) and "nearest" in spec:
        sub = _Table(table.ctx, spec, table.path + ("particles",), ["nearest", "count"],
                     f"{table.what} particles")
        point = sub.array("nearest", ndim=1)
        if point.shape != (model.dim,):
            sub.fail("nearest", f"{sub.what} nearest must be a point of {model.dim} coordinates [m]")
        count = sub.get("count", 1, "int")
        if not 1 <= count <= n:
            sub.fail("count", f"{sub.what} count must be in 1..{n}")
        dist = np.linalg.norm(np.asarray(x0, float) - point, axis=1)
        return np.sort(np.argsort(dist, kind="stable")[:count])
    if isinstance(spec, dict):
        sub = _Table(table.ctx, spec, table.path + ("particles",), ["rows", "cols", "nearest", "count"],
                     f"{table.what} particles")
        if "count" in sub:
            sub.fail("count", f"{sub.what} count goes with nearest = [a point]")
        shape = getattr(model, "grid_shape", None)
        if shape is None:
            table.fail("particles", f"{table.what} particles = {{rows, cols}} needs a grid model "
                                    "(a cloth made by Cloth.grid)")
        return _grid_indices(sub, shape)
    table.fail("particles", f"{table.what} particles must be \"all\", a list of indices or a table")


def _keyframe_step(table: _Table, dt: float, n_steps: int, scale: float) -> int:
    has_step, has_time = "step" in table, "time" in table
    if has_step == has_time:
        table.fail(None, f"{table.what} needs exactly one of step (an integer in 0..n_steps) or time [s]")
    if has_step:
        step = table.get("step", kind="int")
        if step < 0:  # from the end: -1 is the last step, n_steps
            step = n_steps + 1 + step
            scale = 1.0
    else:
        t = table.get("time", kind="real")
        step = int(round(t / dt))
    step = int(round(step * scale))
    if not 0 <= step <= n_steps:
        key = "step" if has_step else "time"
        table.fail(key, f"{table.what} lies at step {step}, outside 0..n_steps = 0..{n_steps}")
    return step


def _wave(table: _Table, n_sel: int, d: int) -> np.ndarray:
    """(n_sel, d) shifts sin(2π·periods·s + phase)·amplitude of a ``wave`` target, s = 0..1 in order."""
    sub = _Table(table.ctx, table.get("wave", kind="table"), table.path + ("wave",),
                 ["amplitude", "periods", "phase"], f"{table.what} wave")
    amplitude = sub.array("amplitude", ndim=1)
    if amplitude.shape != (d,):
        sub.fail("amplitude", f"{sub.what} amplitude must have {d} entries (a displacement [m]), "
                              f"got {amplitude.size}")
    periods = sub.get("periods", 1.0, "real")
    phase = sub.get("phase", 0.0, "real")
    for key, value in (("periods", periods), ("phase", phase)):
        if not np.isfinite(value):
            sub.fail(key, f"{sub.what} {key} must be finite, got {value}")
    s = np.linspace(0.0, 1.0, n_sel) if n_sel > 1 else np.zeros(1)
    return np.sin(2 * np.pi * float(periods) * s + float(phase))[:, None] * amplitude


def _build_keyframe(table: _Table, model, x0, dt, n_steps, scale):
    kind = table.data["type"]
    step = _keyframe_step(table, dt, n_steps, scale)
    weight = table.get("weight", 1.0, "real")
    d = model.dim
    if kind == "center_of_mass":
        target = table.array("target", ndim=1)
        velocity = table.array("velocity", None, ndim=1)
        kf = _call(table, None, CenterOfMassKeyframe, step, target, float(weight), velocity)
    elif kind == "state":
        sel = _selection(table, model, x0)
        n_sel = model.n_particles if sel is None else len(sel)
        base = x0 if sel is None else x0[sel]
        given = [k for k in ("x", "path", "offset", "center", "wave") if k in table]
        if len(given) > 1:
            table.fail(given[1], f"{table.what} give only one of x, path, offset, center and wave")
        x = None
        if "x" in table:
            x = table.array("x", ndim=(1, 2))
            if x.ndim == 1:
                x = np.broadcast_to(x, (n_sel, x.size)).copy()
        elif "path" in table:
            path = table.array("path", ndim=2)
            if path.shape[0] < 2:
                table.fail("path", f"{table.what} path needs at least 2 points")
            x = _polyline_points(path, n_sel)
        elif "offset" in table:
            off = table.array("offset", ndim=1)
            if off.shape != (d,):
                table.fail("offset", f"{table.what} offset must have {d} entries, got {off.size}")
            x = base + off
        elif "center" in table:
            c = table.array("center", ndim=1)
            if c.shape != (d,):
                table.fail("center", f"{table.what} center must have {d} entries, got {c.size}")
            x = base - base.mean(axis=0) + c
        elif "wave" in table:
            x = base + _wave(table, n_sel, d)
        v = table.array("v", None, ndim=(1, 2))
        if v is not None and v.ndim == 1:
            v = np.broadcast_to(v, (n_sel, v.size)).copy()
        if x is None and v is None:
            table.fail(None, f"{table.what} needs a target: x, path, offset, center or wave (positions) "
                             "and/or v")
        for key, arr in (("x", x), ("v", v)):
            if arr is not None and arr.shape != (n_sel, d):
                table.fail(key if key in table else "path",
                           f"{table.what} {key} has shape {arr.shape}; expected ({n_sel}, {d}) "
                           "(selected particles, dim)")
        kf = _call(table, None, StateKeyframe, step, x, v, float(weight), sel)
    else:  # shape
        sel = _selection(table, model, x0)
        given = [k for k in ("polygon", "polygons", "rectangles", "circle") if k in table]
        if len(given) != 1:
            table.fail(given[1] if given else None,
                       f"{table.what} needs exactly one of polygon, polygons, rectangles or circle")
        key = given[0]
        if key == "polygon":
            polys = [table.array("polygon", ndim=2)]
        elif key == "polygons":
            raw = table.get("polygons", kind="list")
            polys = []
            for i, p in enumerate(raw):
                try:
                    polys.append(np.array(p, dtype=float))
                except (TypeError, ValueError):
                    table.fail("polygons", f"{table.what} polygons[{i}] must be a (k, 2) array")
        elif key == "rectangles":
            rects = table.array("rectangles", ndim=2)
            if rects.shape[1] != 4:
                table.fail("rectangles", f"{table.what} rectangles must be rows [cx, cy, width, height]")
            polys = [_rectangle(*r) for r in rects]
        else:
            c = table.array("circle", ndim=1)
            if c.shape != (3,) or c[2] <= 0:
                table.fail("circle", f"{table.what} circle must be [cx, cy, radius] with radius > 0")
            sides = table.get("sides", 32, "int")
            if sides < 3:
                table.fail("sides", f"{table.what} sides must be >= 3")
            a = 2 * np.pi * np.arange(sides) / sides
            polys = [np.column_stack([c[0] + c[2] * np.cos(a), c[1] + c[2] * np.sin(a)])]
        if "sides" in table and key != "circle":
            table.fail("sides", f"{table.what} sides only applies to circle")
        plane = table.array("plane", None, ndim=2)
        if plane is not None and plane.shape != (3, 3):
            table.fail("plane", f"{table.what} plane must be [origin, axis_1, axis_2], each 3 numbers")
        more = {"fill": float(table.get("fill", kind="real"))} if "fill" in table else {}
        kf = _call(table, None, ShapeKeyframe, step, polys, float(weight),
                   None if plane is None else tuple(plane), sel, **more)
    try:
        kf.validate(model, n_steps)
    except (TypeError, ValueError) as exc:
        table.fail(_named_key(table, str(exc)), f"{table.what}: {exc}")
    return kf


# ---------------------------------------------------------------------------- controls
def _control_types() -> dict:
    """``[controls] type`` -> (ControlMap class, its option keys)."""
    from ..controls import SharedForce, SplineForces, SubsetForces

    out = {"per_particle": (PerParticleForces, [])}
    for name, cls in (("spline", SplineForces), ("shared", SharedForce), ("subset", SubsetForces)):
        out[name] = (cls, _init_params(cls))
    return out


def _build_controls(ctx: "_Context", data, model, x0):
    """(control map, u_bounds or None, {"force_limit": F} or {}) from the ``[controls]`` table.

    type = "per_particle" (default) | "spline" | "shared" | "subset", with that map's
    parameters (n_knots, degree; subset: particles, selected like a keyframe's);
    lower / upper: bounds on u [N]; force_limit: F_max on each particle's force [N].
    """
    types = _control_types()
    kind = data.get("type", "per_particle") if isinstance(data, dict) else None
    if isinstance(data, dict) and kind not in types:
        ctx.fail(("controls", "type"), f"unknown controls type {kind!r}{_checks.suggest(str(kind), types)}")
    cls, params = types.get(kind, types["per_particle"])
    extra = ["force_limit"] if "force_limit" in inspect.signature(KeyframeProblem).parameters else []
    table = _Table(ctx, data, ("controls",), ["type", "lower", "upper"] + extra + params)
    kwargs = {}
    for key in params:
        if key not in table:
            continue
        if key == "particles":
            sel = _selection(table, model, x0)
            kwargs[key] = tuple(range(model.n_particles)) if sel is None else tuple(int(i) for i in sel)
        else:
            kwargs[key] = _plain(table.get(key))
    controls = _call(table, None, cls, **kwargs)
    bounds = None
    if "lower" in table or "upper" in table:
        lo = table.get("lower", -np.inf, "real")
        hi = table.get("upper", np.inf, "real")
        if lo > hi:
            table.fail("lower", f"[controls] lower = {lo} exceeds upper = {hi}")
        bounds = (float(lo), float(hi))
    limit = {}
    if "force_limit" in table:
        limit["force_limit"] = float(table.get("force_limit", kind="real"))
    return controls, bounds, limit


# ---------------------------------------------------------------------------- the scenario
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


_TOP_KEYS = ["name", "description", "n_steps", "dt", "alpha", "model", "initial_state", "controls",
             "keyframes", "solver", "output", "smoke"]
_SMOKE_KEYS = ["n_agents", "n_particles", "rows", "cols", "n_steps", "max_iter", "time_limit",
               "steps_per_frame", "scale_keyframes"]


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

    @property
    def faces(self) -> np.ndarray | None:
        """(n_faces, 3) triangle indices of a mesh model (cloth), else None."""
        faces = getattr(self.model, "faces", None)
        return None if faces is None else np.asarray(faces, dtype=np.int64)

    def solver_options(self, name: str | None = None) -> dict:
        """The options the scenario sets for solver ``name`` (shared ones plus its own table)."""
        name = name or self.solver_name
        if name not in SOLVERS:
            raise ValueError(f"unknown solver {name!r}{_checks.suggest(name, SOLVERS)}")
        entry = SOLVERS[name]
        shared = {k: v for k, v in self._solver_options.get("", {}).items() if k in entry.options}
        shared.update(self._solver_options.get(name, {}))
        return shared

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

    def with_problem(self, problem: KeyframeProblem) -> "Scenario":
        return dataclasses.replace(self, problem=problem)


def load_scenario(path, smoke: bool | None = None) -> Scenario:
    """Read a scenario TOML file and build its model, problem and solver settings.

    path : the .toml file.
    smoke : apply the ``[smoke]`` sizes; default ``OCP_SMOKE=1`` in the environment.

    Raises ValueError (one, naming the file, line and key) for unknown keys,
    malformed TOML and invalid values.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"scenario file {str(path)!r} does not exist") from None
    return scenario_from_text(text, source=str(path), path=path, smoke=smoke)


def scenario_from_text(text: str, *, source: str = "<scenario>", path: Path | None = None,
                       smoke: bool | None = None, name: str | None = None,
                       check_smoke: bool = True) -> Scenario:
    """Build a :class:`Scenario` from TOML text (see :func:`load_scenario`).

    check_smoke : also build the ``[smoke]`` variant when loading the full size, so
    that a mistake in ``[smoke]`` is reported whichever size is loaded.
    """
    smoke = smoke_enabled() if smoke is None else bool(smoke)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"line (\d+)", msg)
        line = ""
        if m:
            lines = text.splitlines()
            k = int(m.group(1))
            if 1 <= k <= len(lines):
                line = f"\n    {k} | {lines[k - 1]}"
        raise ValueError(f"{source}: malformed TOML: {msg}{line}") from None
    ctx = _Context(text, source)
    top = _Table(ctx, raw, (), _TOP_KEYS, "the top level")
    default_name = path.stem if path is not None else (name or "scenario")
    scen_name = top.get("name", default_name, "str")
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", scen_name):
        top.fail("name", "name may only hold letters, digits, '_', '-' and '.' (it names output files)")
    description = top.get("description", "", "str")

    if "smoke" in raw:
        _Table(ctx, top.get("smoke", kind="table"), ("smoke",), _SMOKE_KEYS + list(_SMOKE_TABLES))
    data = _apply_smoke(ctx, raw) if smoke else raw
    top = _Table(ctx, data, (), _TOP_KEYS, "the top level")
    n_steps = top.get("n_steps", kind="int")
    dt = top.get("dt", kind="real")
    alpha = top.get("alpha", 1e-3, "real")
    if n_steps < 1:
        top.fail("n_steps", f"n_steps must be >= 1, got {n_steps}")
    if dt <= 0:
        top.fail("dt", f"dt must be > 0 [s], got {dt}")
    full_steps = raw.get("n_steps", n_steps)
    scale = n_steps / full_steps if smoke and isinstance(full_steps, int) and full_steps > 0 else 1.0
    if smoke and isinstance(raw.get("smoke"), dict) and raw["smoke"].get("scale_keyframes") is False:
        scale = 1.0

    # model
    mdata = top.get("model", kind="table")
    if "type" not in mdata:
        ctx.fail(("model",), f"[model] needs type = one of {', '.join(MODEL_TYPES)}")
    kind = mdata["type"]
    if kind not in MODEL_TYPES:
        ctx.fail(("model", "type"), f"unknown model type {kind!r}{_checks.suggest(str(kind), MODEL_TYPES)}")
    mtype = MODEL_TYPES[kind]
    mtable = _Table(ctx, mdata, ("model",), ["type"] + mtype.keys())
    model = mtype.build(mtable)

    # initial state
    itable = _Table(ctx, top.get("initial_state", {}, "table"), ("initial_state",), mtype.initial_keys())
    x0, v0 = mtype.initial_state(model, itable)

    # controls
    controls, bounds, force_limit = _build_controls(ctx, top.get("controls", {}, "table"), model, x0)

    # keyframes
    kdata = top.get("keyframes", kind="list")
    if not kdata:
        top.fail("keyframes", "give at least one [[keyframes]] table")
    keyframes = []
    for i, spec in enumerate(kdata):
        kpath = ("keyframes", i)
        if not isinstance(spec, dict):
            ctx.fail(kpath, f"[[keyframes]] #{i + 1} must be a table")
        if "type" not in spec:
            ctx.fail(kpath, f"[[keyframes]] #{i + 1} needs type = one of {', '.join(_KEYFRAME_KEYS)}")
        if spec["type"] not in _KEYFRAME_KEYS:
            ctx.fail(kpath + ("type",), f"unknown keyframe type {spec['type']!r}"
                                        f"{_checks.suggest(str(spec['type']), _KEYFRAME_KEYS)}")
        ktable = _Table(ctx, spec, kpath, _KEYFRAME_KEYS[spec["type"]])
        keyframes.append(_build_keyframe(ktable, model, x0, float(dt), n_steps, scale))

    # problem
    try:
        problem = KeyframeProblem(model, x0, v0, n_steps, float(dt), keyframes, alpha=float(alpha),
                                  u_bounds=bounds, controls=controls, **force_limit)
    except (TypeError, ValueError) as exc:
        ctx.fail((), f"the problem could not be built: {exc}")

    # solver
    sdata = top.get("solver", {}, "table")
    all_options = sorted(set().union(*(e.options for e in SOLVERS.values())))
    stable = _Table(ctx, sdata, ("solver",), ["name"] + all_options + list(SOLVERS))
    solver_name = stable.get("name", "lbfgs", "str")
    if solver_name not in SOLVERS:
        stable.fail("name", f"unknown solver {solver_name!r}{_checks.suggest(solver_name, SOLVERS)}")
    options = {"": {k: v for k, v in sdata.items() if k != "name" and k not in SOLVERS}}
    for sname in SOLVERS:
        if sname in sdata:
            sub = _Table(ctx, stable.get(sname, kind="table"), ("solver", sname),
                         sorted(SOLVERS[sname].options))
            options[sname] = dict(sub.data)
    for sname, entry in SOLVERS.items():  # every option set must be accepted now, not at run time
        opts = {k: v for k, v in options[""].items() if k in entry.options}
        opts.update(options.get(sname, {}))
        try:
            entry.factory(**opts)
        except (TypeError, ValueError) as exc:
            where = ("solver", sname) if sname in options else ("solver",)
            bad = next((k for k in opts if k in str(exc)), None)
            ctx.fail(where + ((bad,) if bad else ()), f"solver {sname!r}: {exc}")

    # output
    otable = _Table(ctx, top.get("output", {}, "table"), ("output",), ["fps", "steps_per_frame", "start_frame"])
    spf = otable.get("steps_per_frame", 1, "int")
    if spf < 1:
        otable.fail("steps_per_frame", "steps_per_frame must be >= 1")
    fps = otable.get("fps", 1.0 / (float(dt) * spf), "real")
    if fps <= 0:
        otable.fail("fps", "fps must be > 0")
    start = otable.get("start_frame", 1.0, "real")
    output = Output(float(fps), int(spf), float(start))

    if not smoke and "smoke" in raw and check_smoke:
        # A broken [smoke] table is a broken file: build the smoke variant too (it is small).
        scenario_from_text(text, source=source, path=path, smoke=True, name=name, check_smoke=False)
    return Scenario(name=scen_name, description=description, text=text, path=path, smoke=smoke,
                    data=_jsonable(data), model=model, problem=problem, output=output,
                    solver_name=solver_name, _solver_options=options)


_SMOKE_TABLES = ("model", "initial_state", "controls", "solver", "output")


def _apply_smoke(ctx: _Context, raw: dict) -> dict:
    """A copy of the raw scenario with the ``[smoke]`` overrides applied.

    Shorthand keys (n_agents, rows, n_steps, max_iter, ...) and subtables
    ([smoke.model], [smoke.solver], ...) are merged into the scenario; every
    merged key remembers where it came from, so errors point at the [smoke] line.
    """
    if "smoke" not in raw:
        return raw
    smoke = _Table(ctx, raw["smoke"], ("smoke",), _SMOKE_KEYS + list(_SMOKE_TABLES))
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}

    def table(name):
        value = data.get(name, {})
        data[name] = dict(value) if isinstance(value, dict) else value
        return data[name]

    for key, value in smoke.data.items():
        if key in ("n_agents", "n_particles", "rows", "cols"):
            model = table("model")
            kind = model.get("type") if isinstance(model, dict) else None
            mtype = MODEL_TYPES.get(kind)
            if mtype is not None and key not in mtype.size_keys:
                smoke.fail(key, f"[smoke] {key} does not apply to model type {kind!r} "
                                f"(its sizes: {', '.join(mtype.size_keys)})")
            model[key] = value
            ctx.alias[("model", key)] = ("smoke", key)
        elif key == "n_steps":
            data["n_steps"] = value
            ctx.alias[("n_steps",)] = ("smoke", key)
        elif key in ("max_iter", "time_limit"):
            solver = table("solver")
            solver[key] = value
            ctx.alias[("solver", key)] = ("smoke", key)
            for sname in SOLVERS:
                if isinstance(solver.get(sname), dict) and key in solver[sname]:
                    solver[sname] = {k: v for k, v in solver[sname].items() if k != key}
        elif key == "steps_per_frame":
            table("output")[key] = value
            ctx.alias[("output", key)] = ("smoke", key)
        elif key == "scale_keyframes":
            smoke.get(key, kind="bool")
    for name in _SMOKE_TABLES:
        if name in smoke.data:
            sub = smoke.get(name, kind="table")
            target = table(name)
            if not isinstance(target, dict):
                continue  # the main validation reports it
            _merge(ctx, target, sub, (name,), ("smoke", name))
    return data


def _merge(ctx: _Context, target: dict, overlay: dict, path: tuple, origin: tuple) -> None:
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(target.get(key), dict):
            target[key] = dict(target[key])
            _merge(ctx, target[key], value, path + (key,), origin + (key,))
        else:
            target[key] = value
            ctx.alias[path + (key,)] = origin + (key,)


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)
