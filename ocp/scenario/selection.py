"""Particle selections: the ``particles`` key of keyframes and controls, and grid rows/cols.

``particles`` is one of

* ``"all"`` (the default);
* a non-empty list of indices, negative ones counting from the end (-1 is n_particles − 1);
* ``{rows = [...], cols = [...]}`` for a grid model (a cloth made by ``Cloth.grid``):
  the particles i·cols + j of the listed rows i and columns j (all of them where one is left out);
* ``{nearest = [x, y(, z)], count = k}``: the k particles whose initial positions are
  nearest the point [m], in index order.
"""

from __future__ import annotations

import numpy as np

from models import capabilities

from .. import _checks
from .locate import _Table


def _is_index(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _index_list(table: _Table, key: str, values: list, n: int) -> np.ndarray:
    """The TOML list at ``key`` as indices in 0..n−1 (negative ones wrapped); order and repeats kept."""
    if not values or not all(_is_index(i) for i in values):
        table.fail(key, f"{table.what} {key} must be a non-empty list of integer indices")
    try:
        return _checks.indices(f"{table.what} {key}", values, n, allow_negative=True, unique=False)
    except (TypeError, ValueError) as exc:
        table.fail(key, str(exc))


def _selection(table: _Table, model, x0=None) -> np.ndarray | None:
    """The indices that ``table``'s ``particles`` key selects, or None for all particles.

    x0 : (n_particles, dim) initial positions [m], for ``{nearest = ..., count = k}``.
    """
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
        return _index_list(table, "particles", spec, n)
    if isinstance(spec, dict) and "nearest" in spec:
        return _nearest(table, spec, model, x0)
    if isinstance(spec, dict):
        sub = _Table(table.ctx, spec, table.path + ("particles",), ["rows", "cols", "nearest", "count"],
                     f"{table.what} particles")
        if "count" in sub:
            sub.fail("count", f"{sub.what} count goes with nearest = [a point]")
        shape = capabilities(model).grid_shape
        if shape is None:
            table.fail("particles", f"{table.what} particles = {{rows, cols}} needs a grid model "
                                    "(a cloth made by Cloth.grid)")
        return _grid_indices(sub, shape)
    table.fail("particles", f"{table.what} particles must be \"all\", a list of indices or a table")


def _nearest(table: _Table, spec: dict, model, x0) -> np.ndarray:
    """The ``count`` particles whose initial positions x0 are nearest the point ``nearest``, in index order."""
    sub = _Table(table.ctx, spec, table.path + ("particles",), ["nearest", "count"], f"{table.what} particles")
    point = sub.array("nearest", ndim=1)
    if point.shape != (model.dim,):
        sub.fail("nearest", f"{sub.what} nearest must be a point of {model.dim} coordinates [m]")
    n = model.n_particles
    count = sub.get("count", 1, "int")
    if not 1 <= count <= n:
        sub.fail("count", f"{sub.what} count must be in 1..{n}")
    dist = np.linalg.norm(np.asarray(x0, float) - point, axis=1)
    return np.sort(np.argsort(dist, kind="stable")[:count])


def _grid_indices(sub: _Table, shape) -> np.ndarray:
    """Row-major indices i·cols + j of the grid rows × cols picked by ``{rows = [...], cols = [...]}``."""
    rows_n, cols_n = shape
    picked = []
    for key, size in (("rows", rows_n), ("cols", cols_n)):
        values = sub.get(key, None, "list")
        if values is None:
            picked.append(np.arange(size))
        else:
            picked.append(_index_list(sub, key, values, size))
    rows, cols = picked
    return np.array([r * cols_n + c for r in rows for c in cols], dtype=int)
