"""Cloth topology: the particles, springs and triangles of a grid or a triangle mesh.

Pure functions of index and position arrays (no CasADi). Springs are (k, 2)
int arrays of particle pairs; faces and triangles are (n_faces, 3) int arrays.

Springs of a grid
-----------------
Particle (i, j), 0 <= i < rows, 0 <= j < cols, has row-major index i·cols + j.

* stretch (structural): (i, j)–(i, j+1) and (i, j)–(i+1, j);
* shear: (i, j)–(i+1, j+1) and (i, j+1)–(i+1, j);
* bend: (i, j)–(i, j+2) and (i, j)–(i+2, j).

Springs of a triangle mesh
--------------------------
* stretch: every edge of the mesh;
* shear: for every interior edge, shared by two triangles, a spring between
  the two vertices opposite it (the other diagonal of the quad they form);
* bend: springs that skip one vertex along the straightest path: for each
  edge a → b, the neighbour c of b that continues a → b most nearly straight,
  if it turns by less than 45°, gives the spring a–c.

A pair already joined by an earlier family is not joined again. On a
triangulated grid this gives the stretch springs, the grid's diagonals as
shear springs (plus shear springs across the rows and columns), and bend
springs that skip one vertex along rows, columns and the diagonals.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import _checks

__all__ = ["MeshTopology", "grid_faces", "grid_index", "grid_positions", "grid_springs", "index_rows",
           "lumped_masses", "mesh_topology"]

BEND_MAX_TURN = np.deg2rad(45.0)  # [rad] a bend spring continues an edge by turning less than this
MIN_SCALE = 1e-300  # [m] floor of a mesh's extent, so that the relative tolerance below stays defined
ZERO_AREA = 1e-12  # a triangle with area <= ZERO_AREA · extent² is degenerate


def index_rows(name: str, value, n: int, width: int) -> np.ndarray:
    """(k, width) int array of particle indices in 0..n−1 (None or empty gives (0, width))."""
    arr = np.asarray(value if value is not None else [], dtype=float)
    if arr.size == 0:
        return np.zeros((0, width), dtype=int)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (k, {width}), got {arr.shape}")
    return _checks.indices(name, arr, n, unique=False).reshape(arr.shape)


def grid_index(grid_shape: tuple[int, int], i, j):
    """Particle index i·cols + j of grid node (i, j) in row i, column j (ints or integer arrays).

    A negative i or j counts from the end, as in Python: −1 is the last row or column.
    Anything outside −rows..rows−1 or −cols..cols−1 is a ValueError; it never wraps
    around onto another row. Returns an int for scalar i, j, else an int64 array.
    """
    rows, cols = grid_shape
    out = []
    for name, value, n, what in (("i", i, rows, "rows"), ("j", j, cols, "columns")):
        a = np.asarray(value)
        if a.dtype.kind not in "iu" and not (a.size == 0 and a.dtype.kind == "f"):
            raise TypeError(f"Cloth.index: {name} must be integers, got {a.dtype} {value!r}")
        bad = a[(a < -n) | (a >= n)]
        if bad.size:
            raise ValueError(f"Cloth.index: {name} = {int(bad.flat[0])} is outside the grid's {n} {what} "
                             f"(0..{n - 1}, or -{n}..-1 from the end)")
        out.append(np.where(a < 0, a + n, a).astype(np.int64))
    index = out[0] * cols + out[1]
    return int(index) if index.ndim == 0 else index


def _pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a.ravel(), b.ravel()], axis=1)


def grid_positions(rows: int, cols: int, spacing: float, origin: np.ndarray, plane: str) -> np.ndarray:
    """(rows·cols, 3) positions [m] of a grid: origin + (j·h, 0, −i·h) in the "xz" plane, origin +
    (j·h, −i·h, 0) in the "xy" plane, for particle (i, j) and spacing h [m]."""
    i, j = np.divmod(np.arange(rows * cols), cols)
    zero = np.zeros(rows * cols)
    h = spacing
    offset = np.stack([j * h, zero, -i * h] if plane == "xz" else [j * h, -i * h, zero], axis=1)
    return origin + offset


def grid_springs(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stretch, shear and bend springs (k, 2) of a rows × cols grid (module docstring)."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    stretch = np.concatenate([_pairs(idx[:, :-1], idx[:, 1:]), _pairs(idx[:-1, :], idx[1:, :])])
    shear = np.concatenate([_pairs(idx[:-1, :-1], idx[1:, 1:]), _pairs(idx[:-1, 1:], idx[1:, :-1])])
    bend = np.concatenate([_pairs(idx[:, :-2], idx[:, 2:]), _pairs(idx[:-2, :], idx[2:, :])])
    return stretch, shear, bend


def grid_faces(rows: int, cols: int) -> np.ndarray:
    """(2 (rows−1)(cols−1), 3) triangles of a grid: each cell split along its (i, j)–(i+1, j+1) diagonal."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, c, d], 1), np.stack([a, d, b], 1)])


class MeshTopology(NamedTuple):
    """A checked triangle mesh and its springs (each (k, 2) int)."""

    vertices: np.ndarray  # (n, 3) [m]
    triangles: np.ndarray  # (n_faces, 3) int
    areas: np.ndarray  # (n_faces,) [m²]
    stretch: np.ndarray
    shear: np.ndarray
    bend: np.ndarray


def _check_triangles(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Raise ValueError for a degenerate mesh; return the triangle areas (n_faces,) [m²]."""
    if T.shape[0] == 0:
        raise ValueError("triangles is empty; a mesh needs at least one triangle")
    bad = (T[:, 0] == T[:, 1]) | (T[:, 1] == T[:, 2]) | (T[:, 0] == T[:, 2])
    if np.any(bad):
        t = int(np.flatnonzero(bad)[0])
        raise ValueError(f"degenerate mesh: triangle {t} {tuple(T[t])} repeats a vertex")
    if np.unique(np.sort(T, axis=1), axis=0).shape[0] != T.shape[0]:
        raise ValueError("degenerate mesh: a triangle is given twice")
    area = 0.5 * np.linalg.norm(np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]]), axis=1)
    scale = max(np.ptp(V, axis=0).max(), MIN_SCALE)
    if np.any(area <= ZERO_AREA * scale**2):
        t = int(np.argmin(area))
        raise ValueError(f"degenerate mesh: triangle {t} {tuple(T[t])} has zero area")
    unused = np.setdiff1d(np.arange(V.shape[0]), T.ravel())
    if unused.size:
        raise ValueError(f"degenerate mesh: vertex {int(unused[0])} belongs to no triangle")
    return area


def _bend_springs(V: np.ndarray, stretch: np.ndarray, taken: set) -> list:
    """Bend pairs (a, c): c continues the edge a → b most nearly straight (module docstring)."""
    neighbours = [[] for _ in range(V.shape[0])]
    for a, b in stretch.tolist():
        neighbours[a].append(b)
        neighbours[b].append(a)
    bend = []
    for a in range(V.shape[0]):
        for b in neighbours[a]:
            ab = V[b] - V[a]
            best, best_turn = None, BEND_MAX_TURN
            for c in neighbours[b]:
                if c == a:
                    continue
                bc = V[c] - V[b]
                cos = ab @ bc / (np.linalg.norm(ab) * np.linalg.norm(bc))
                turn = np.arccos(np.clip(cos, -1.0, 1.0))
                if turn < best_turn:
                    best, best_turn = c, turn
            if best is not None:
                pair = (min(a, best), max(a, best))
                if pair not in taken:
                    taken.add(pair)
                    bend.append(pair)
    return bend


def mesh_topology(vertices, triangles) -> MeshTopology:
    """Check a triangle mesh and derive its springs (module docstring).

    vertices : (n, 3) positions [m], n >= 3.  triangles : (n_faces, 3) int vertex indices.

    Raises ValueError for a degenerate mesh: repeated or out-of-range indices
    in a triangle, zero-area triangles, repeated triangles, edges shared by
    more than two triangles, unused or coincident vertices.
    """
    V = _checks.float_array("vertices", vertices, np.shape(vertices))
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 3:
        raise ValueError(f"vertices must have shape (n, 3) with n >= 3, got {V.shape}")
    T = index_rows("triangles", triangles, V.shape[0], 3)
    area = _check_triangles(V, T)
    # edges and the triangles' vertices opposite them
    edges = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    opposite = np.concatenate([T[:, 2], T[:, 0], T[:, 1]])
    uniq, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    if np.any(counts > 2):
        e = uniq[np.argmax(counts)]
        raise ValueError(f"degenerate mesh: edge {tuple(e)} is shared by more than two triangles "
                         "(non-manifold)")
    stretch = uniq
    taken = {tuple(e) for e in stretch.tolist()}
    shear = []
    inverse = inverse.ravel()
    for k in np.flatnonzero(counts == 2):
        a, b = np.sort(opposite[inverse == k])
        if (a, b) not in taken:
            taken.add((a, b))
            shear.append((a, b))
    bend = _bend_springs(V, stretch, taken)
    return MeshTopology(V, T, area, stretch, np.array(shear, dtype=int).reshape(-1, 2),
                        np.array(bend, dtype=int).reshape(-1, 2))


def lumped_masses(n: int, triangles: np.ndarray, areas: np.ndarray, density: float) -> np.ndarray:
    """(n,) masses [kg]: each vertex gets a third of the area of its triangles times ``density`` [kg/m²]."""
    mass = np.zeros(n)
    np.add.at(mass, triangles.ravel(), np.repeat(areas / 3.0, 3) * density)
    return mass
