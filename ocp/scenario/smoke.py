"""The ``[smoke]`` table: small sizes for fast runs (``OCP_SMOKE=1`` or ``smoke=True``).

Shorthand keys replace the sizes (``n_agents``, ``n_particles``, ``rows``, ``cols`` in
``[model]``; ``n_steps``; ``max_iter`` and ``time_limit`` in ``[solver]``;
``steps_per_frame`` in ``[output]``; the top-level weights ``alpha`` and ``smoothness``, e.g.
for heavier smoke particles); the subtables ``[smoke.model]``,
``[smoke.initial_state]``, ``[smoke.controls]``, ``[smoke.solver]`` and ``[smoke.output]``
override any key of those tables. Keyframe steps are scaled by n_steps_smoke / n_steps
unless ``scale_keyframes = false``.
"""

from __future__ import annotations

import os

from ..solvers import SOLVERS
from .locate import _Context, _Table
from .model_tables import MODEL_TYPES

_SMOKE_TABLES = ("model", "initial_state", "controls", "solver", "output")
_SMOKE_KEYS = ["n_agents", "n_particles", "rows", "cols", "n_steps", "max_iter", "time_limit",
               "steps_per_frame", "scale_keyframes", "alpha", "smoothness"]
_SIZE_KEYS = ("n_agents", "n_particles", "rows", "cols")  # model sizes; each applies to some model types
_SOLVER_KEYS = ("max_iter", "time_limit")


def smoke_enabled() -> bool:
    """True when the environment variable ``OCP_SMOKE`` is "1" (small, fast runs)."""
    return os.environ.get("OCP_SMOKE", "") == "1"


def _check_smoke(ctx: _Context, top: _Table) -> None:
    """Check the ``[smoke]`` table's keys (done whichever size is loaded)."""
    if "smoke" in top:
        _Table(ctx, top.get("smoke", kind="table"), ("smoke",), _SMOKE_KEYS + list(_SMOKE_TABLES))


def _keyframe_scale(raw: dict, n_steps: int, smoke: bool) -> float:
    """n_steps / the file's n_steps in smoke mode (keyframes keep their place), else 1.

    1 as well when ``[smoke] scale_keyframes = false``.
    """
    full_steps = raw.get("n_steps", n_steps)
    scale = n_steps / full_steps if smoke and isinstance(full_steps, int) and full_steps > 0 else 1.0
    if smoke and isinstance(raw.get("smoke"), dict) and raw["smoke"].get("scale_keyframes") is False:
        scale = 1.0
    return scale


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
        if key in _SIZE_KEYS:
            model = table("model")
            kind = model.get("type") if isinstance(model, dict) else None
            model_type = MODEL_TYPES.get(kind)
            if model_type is not None and key not in model_type.size_keys:
                smoke.fail(key, f"[smoke] {key} does not apply to model type {kind!r} "
                                f"(its sizes: {', '.join(model_type.size_keys)})")
            model[key] = value
            ctx.alias[("model", key)] = ("smoke", key)
        elif key in ("n_steps", "alpha", "smoothness"):   # top-level keys
            data[key] = value
            ctx.alias[(key,)] = ("smoke", key)
        elif key in _SOLVER_KEYS:
            solver = table("solver")
            solver[key] = value
            ctx.alias[("solver", key)] = ("smoke", key)
            for name in SOLVERS:  # the smoke value also wins over a solver's own table
                if isinstance(solver.get(name), dict) and key in solver[name]:
                    solver[name] = {k: v for k, v in solver[name].items() if k != key}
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
    """Merge ``overlay`` into ``target`` recursively; ``ctx.alias`` maps each merged key path to ``origin``."""
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(target.get(key), dict):
            target[key] = dict(target[key])
            _merge(ctx, target[key], value, path + (key,), origin + (key,))
        else:
            target[key] = value
            ctx.alias[path + (key,)] = origin + (key,)
