"""The particles' topology that exports write: faces and links as checked index rows, links as runs.

A cloth's ``faces`` (F, 3) become mesh faces; the ``edges`` (E, 2) of a line-linked
model (a chain, a rope, hair: :mod:`models.protocol`) become OBJ ``l`` polylines and
USD curves, both of which hold runs of particles (:func:`polylines`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["index_rows", "polylines"]


def index_rows(name: str, rows, n_points: int, width: int) -> np.ndarray | None:
    """``rows`` (k, width) as int64 particle indices in 0..n_points−1, or None for None."""
    if rows is None:
        return None
    rows = np.asarray(rows, dtype=np.int64)
    if rows.size == 0:
        rows = rows.reshape(0, width)
    if rows.ndim != 2 or rows.shape[1] != width or (rows.size and (rows.min() < 0 or rows.max() >= n_points)):
        raise ValueError(f"{name} must be ({name[0].upper()}, {width}) indices in 0..{n_points - 1}, "
                         f"got shape {rows.shape}")
    return rows


def polylines(edges) -> list[np.ndarray]:
    """The links (E, 2) as runs of particle indices, each link in exactly one run.

    A run goes from a particle that does not continue a line (an end or a junction: not
    exactly two links) through particles with two links until the next such particle;
    what is left are closed loops, each run from its smallest index back to it. A chain
    0–1–…–(n−1) is the one run [0, 1, …, n−1]. Runs are what OBJ ``l`` elements and USD
    curves hold.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    links: dict[int, list[tuple[int, int]]] = {}
    for k, (a, b) in enumerate(edges.tolist()):
        links.setdefault(a, []).append((k, b))
        links.setdefault(b, []).append((k, a))
    used = np.zeros(len(edges), bool)
    runs = []

    def walk(start: int) -> list[int]:
        run, here = [start], start
        while True:
            step = next(((k, other) for k, other in links[here] if not used[k]), None)
            if step is None:
                return run
            used[step[0]] = True
            here = step[1]
            run.append(here)
            if len(links[here]) != 2:
                return run

    for start in sorted(links, key=lambda p: (len(links[p]) == 2, p)):
        while any(not used[k] for k, _ in links[start]):
            runs.append(np.array(walk(start)))
    return runs
