"""The ``[[keyframes]]`` tables: one :class:`ocp.Keyframe` each (see docs/scenario.md).

Every table has a ``type`` ("state", "center_of_mass" or "shape"), its step n
(``step``, negative counting from the end, or ``time`` [s]) and a ``weight`` w ≥ 0
(default 1); the other keys give that type's target q*_n.
"""

from __future__ import annotations

import numpy as np

from .. import _checks
from ..keyframes import CenterOfMassKeyframe, StateKeyframe
from ..shapes import ShapeKeyframe
from .locate import _call, _Context, _named_key, _Table
from .selection import _selection

# The most sides a circle's polygon may have.
_MAX_CIRCLE_SIDES = 1024
# Default number of sides of the regular polygon that stands for a ``circle`` region.
_CIRCLE_SIDES = 32

_STATE_TARGETS = ("x", "path", "offset", "center", "wave")  # positions; at most one per keyframe
_REGIONS = ("polygon", "polygons", "rectangles", "circle")  # shape regions; exactly one per keyframe
_SHAPE_OPTIONS = ("fill", "margin")  # optional numbers of a shape keyframe (ShapeKeyframe's fields)


def _keyframe_step(table: _Table, dt: float, n_steps: int, scale: float) -> int:
    """The keyframe's step n in 0..n_steps from ``step`` or ``time`` [s].

    scale : n_steps_smoke / n_steps in smoke mode (1 otherwise); a negative step
    counts from the end (-1 is n_steps) and is never scaled.
    """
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


# ---------------------------------------------------------------------------- center of mass
def _center_of_mass_keyframe(table: _Table, model, x0, step: int, weight: float):
    """``target`` (dim,) [m] and optional ``velocity`` (dim,) [m/s] of the centre of mass."""
    target = table.array("target", ndim=1)
    velocity = table.array("velocity", None, ndim=1)
    return _call(table, None, CenterOfMassKeyframe, step, target, weight, velocity)


# ---------------------------------------------------------------------------- state
def _polyline_points(path: np.ndarray, k: int) -> np.ndarray:
    """k points at equal arc length along a polyline (first and last at its ends)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], k) if k > 1 else np.array([0.0])
    return np.stack([np.interp(t, s, path[:, j]) for j in range(path.shape[1])], axis=1)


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


def _state_positions(table: _Table, base: np.ndarray, n_sel: int, d: int) -> np.ndarray | None:
    """The target positions q*_n (n_sel, d) [m] of the selected particles, or None if none is given.

    base : (n_sel, d) their initial positions, which ``offset``, ``center`` and ``wave`` move.
    """
    given = [k for k in _STATE_TARGETS if k in table]
    if len(given) > 1:
        table.fail(given[1], f"{table.what} give only one of x, path, offset, center and wave")
    if "x" in table:
        x = table.array("x", ndim=(1, 2))
        return np.broadcast_to(x, (n_sel, x.size)).copy() if x.ndim == 1 else x
    if "path" in table:
        path = table.array("path", ndim=2)
        if path.shape[0] < 2:
            table.fail("path", f"{table.what} path needs at least 2 points")
        return _polyline_points(path, n_sel)
    if "offset" in table:
        off = table.array("offset", ndim=1)
        if off.shape != (d,):
            table.fail("offset", f"{table.what} offset must have {d} entries, got {off.size}")
        return base + off
    if "center" in table:
        c = table.array("center", ndim=1)
        if c.shape != (d,):
            table.fail("center", f"{table.what} center must have {d} entries, got {c.size}")
        return base - base.mean(axis=0) + c
    if "wave" in table:
        return base + _wave(table, n_sel, d)
    return None


def _state_keyframe(table: _Table, model, x0, step: int, weight: float):
    """The selected ``particles`` reach positions (x, path, offset, center or wave) and/or velocities v."""
    d = model.dim
    sel = _selection(table, model, x0)
    n_sel = model.n_particles if sel is None else len(sel)
    base = x0 if sel is None else x0[sel]
    x = _state_positions(table, base, n_sel, d)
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
    return _call(table, None, StateKeyframe, step, x, v, weight, sel)


# ---------------------------------------------------------------------------- shape
def _rectangle(cx, cy, w, h) -> np.ndarray:
    """(4, 2) corners of the axis-aligned rectangle of centre (cx, cy), width w and height h [m]."""
    return np.array([[cx - w / 2, cy - h / 2], [cx + w / 2, cy - h / 2],
                     [cx + w / 2, cy + h / 2], [cx - w / 2, cy + h / 2]])


def _circle(table: _Table) -> np.ndarray:
    """(sides, 2) vertices of the regular polygon inscribed in ``circle`` = [cx, cy, radius] [m]."""
    c = table.array("circle", ndim=1)
    if c.shape != (3,) or c[2] <= 0:
        table.fail("circle", f"{table.what} circle must be [cx, cy, radius] with radius > 0")
    sides = table.get("sides", _CIRCLE_SIDES, "int")
    if not 3 <= sides <= _MAX_CIRCLE_SIDES:
        table.fail("sides", f"{table.what} sides must be in 3..{_MAX_CIRCLE_SIDES} (a polygon of more sides "
                            f"is no rounder on screen, and each side is a term of the penalty), got {sides}")
    a = 2 * np.pi * np.arange(sides) / sides
    return np.column_stack([c[0] + c[2] * np.cos(a), c[1] + c[2] * np.sin(a)])


def _region(table: _Table) -> list[np.ndarray]:
    """The region as a union of (k, 2) polygons [m], from the one region key the table gives."""
    given = [k for k in _REGIONS if k in table]
    if len(given) != 1:
        table.fail(given[1] if given else None,
                   f"{table.what} needs exactly one of polygon, polygons, rectangles or circle")
    key = given[0]
    if key == "polygon":
        polys = [table.array("polygon", ndim=2)]
    elif key == "polygons":
        polys = []
        for i, p in enumerate(table.get("polygons", kind="list")):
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
        polys = [_circle(table)]
    if "sides" in table and key != "circle":
        table.fail("sides", f"{table.what} sides only applies to circle")
    return polys


def _shape_keyframe(table: _Table, model, x0, step: int, weight: float):
    """The selected ``particles`` lie inside a region, placed in 3-D by ``plane``; optional ``fill``, ``margin``."""
    sel = _selection(table, model, x0)
    polys = _region(table)
    plane = table.array("plane", None, ndim=2)
    if plane is not None and plane.shape != (3, 3):
        table.fail("plane", f"{table.what} plane must be [origin, axis_1, axis_2], each 3 numbers")
    more = {key: float(table.get(key, kind="real")) for key in _SHAPE_OPTIONS if key in table}
    return _call(table, None, ShapeKeyframe, step, polys, weight,
                 None if plane is None else tuple(plane), sel, **more)


# ---------------------------------------------------------------------------- the [[keyframes]] tables
_COMMON_KEYS = ["type", "step", "time", "weight"]

#: ``type`` -> (the keys its table may hold, the builder (table, model, x0, step, weight) -> Keyframe).
_KEYFRAME_TYPES = {
    "state": (_COMMON_KEYS + ["particles", *_STATE_TARGETS, "v"], _state_keyframe),
    "center_of_mass": (_COMMON_KEYS + ["target", "velocity"], _center_of_mass_keyframe),
    "shape": (_COMMON_KEYS + ["particles", *_REGIONS, "sides", "plane", *_SHAPE_OPTIONS], _shape_keyframe),
}


def _build_keyframe(table: _Table, model, x0, dt: float, n_steps: int, scale: float):
    """One keyframe from its table, checked against the model and horizon (``Keyframe.validate``)."""
    step = _keyframe_step(table, dt, n_steps, scale)
    weight = table.get("weight", 1.0, "real")
    _, build = _KEYFRAME_TYPES[table.data["type"]]
    keyframe = build(table, model, x0, step, float(weight))
    try:
        keyframe.validate(model, n_steps)
    except (TypeError, ValueError) as exc:
        table.fail(_named_key(table.data, str(exc)), f"{table.what}: {exc}")
    return keyframe


def _read_keyframes(ctx: _Context, top: _Table, model, x0, dt: float, n_steps: int, scale: float) -> list:
    """The keyframes of the ``[[keyframes]]`` tables, in order (at least one).

    x0 : (n_particles, dim) initial positions [m]; dt [s]; scale as in :func:`_keyframe_step`.
    """
    specs = top.get("keyframes", kind="list")
    if not specs:
        top.fail("keyframes", "give at least one [[keyframes]] table")
    keyframes = []
    for i, spec in enumerate(specs):
        path = ("keyframes", i)
        if not isinstance(spec, dict):
            ctx.fail(path, f"[[keyframes]] #{i + 1} must be a table")
        if "type" not in spec:
            ctx.fail(path, f"[[keyframes]] #{i + 1} needs type = one of {', '.join(_KEYFRAME_TYPES)}")
        if not isinstance(spec["type"], str) or spec["type"] not in _KEYFRAME_TYPES:
            ctx.fail(path + ("type",), f"unknown keyframe type {spec['type']!r}"
                                       f"{_checks.suggest(str(spec['type']), _KEYFRAME_TYPES)}")
        table = _Table(ctx, spec, path, _KEYFRAME_TYPES[spec["type"]][0])
        keyframes.append(_build_keyframe(table, model, x0, dt, n_steps, scale))
    return keyframes
