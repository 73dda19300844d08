"""USD export (Pixar's Universal Scene Description, through the optional ``usd-core`` package).

A cloth (``faces`` given) becomes a ``UsdGeomMesh`` ``/Root/<name>`` with its
triangles (``faceVertexCounts`` 3, ``faceVertexIndices``) and time-sampled
``points``; a line-linked model (a chain: ``edges`` given) becomes a
``UsdGeomBasisCurves`` of type linear, one curve per run of its links
(:func:`ocp.export.links.polylines`: ``curveVertexCounts``, time-sampled ``points`` in
run order, which for a chain 0–1–…–(n−1) is the particle order) and constant
``widths`` (Blender imports it as a curve, usdview draws it as lines; with
``faces`` too the links are a second prim ``/Root/<name>_links``); a flock
becomes a ``UsdGeomPoints`` with time-sampled ``points`` and a constant ``widths``.
Frame k is time code ``start_frame + k``; the stage's ``timeCodesPerSecond`` and
``framesPerSecond`` are the export's fps and its start/end time codes the first and
last frame, so Blender, Houdini, usdview and Omniverse play it at the right speed.
``upAxis`` is Z (the simulation's) and ``metersPerUnit`` 1. Install the extra with ``pip install ".[usd]"``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._files import atomic_path
from ._positions import checked_positions
from .links import index_rows, polylines

__all__ = ["usd_available", "write_usd"]

INSTALL = 'USD export needs usd-core (Pixar\'s USD library): pip install ".[usd]" (or pip install usd-core)'


def usd_available() -> bool:
    """True when ``pxr`` (usd-core) can be imported."""
    try:
        import pxr  # noqa: F401
    except ImportError:
        return False
    return True


def write_usd(path, positions, *, fps: float, start_frame: int = 1, faces=None, name: str = "particles",
              width: float | None = None, obstacles=(), edges=None) -> Path:
    """Write (S, P, 3) positions [m] as a USD stage (.usd, .usda or .usdc by suffix); returns the path.

    faces : (F, 3) 0-based triangles of a cloth, or None.
    edges : (E, 2) 0-based particle pairs, the links of a line-linked model, or None.
        With neither the particles are points.
    width : point (or curve) diameter [m] (default 2 % of the motion's extent).
    obstacles : static meshes {"name", "vertices" (V, 3) [m], "faces" (F, k)} written under
        /Root/obstacles (:func:`ocp.export.obstacle_meshes` makes them from a model's obstacles).
    """
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError:
        raise ImportError(INSTALL) from None
    pos = checked_positions(positions)
    faces, edges = index_rows("faces", faces, pos.shape[1], 3), index_rows("edges", edges, pos.shape[1], 2)
    extent = float(np.ptp(pos.reshape(-1, 3), axis=0).max()) or 1.0
    w = float(width if width is not None else 0.02 * extent)
    path = Path(path)
    with atomic_path(path) as tmp:
        layer_path = f"{tmp}.layer{path.suffix or '.usd'}"  # USD writes a new file of its own
        stage = Usd.Stage.CreateNew(layer_path)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(float(fps))
        stage.SetFramesPerSecond(float(fps))
        stage.SetStartTimeCode(float(start_frame))
        stage.SetEndTimeCode(float(start_frame + pos.shape[0] - 1))
        root = UsdGeom.Xform.Define(stage, "/Root")
        stage.SetDefaultPrim(root.GetPrim())
        prim_path = Sdf.Path("/Root").AppendChild(_identifier(name))
        prims = []  # (geom, the particles its points are, in order)
        if faces is not None:
            geom = UsdGeom.Mesh.Define(stage, prim_path)
            geom.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(faces)))
            geom.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in faces.ravel()]))
            geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            prims.append((geom, slice(None)))
        if edges is not None:
            runs = polylines(edges)
            curves = UsdGeom.BasisCurves.Define(stage, prim_path if faces is None else
                                                Sdf.Path(f"{prim_path}_links"))
            curves.CreateTypeAttr(UsdGeom.Tokens.linear)
            curves.CreateCurveVertexCountsAttr(Vt.IntArray([len(r) for r in runs]))
            order = np.concatenate(runs) if runs else np.zeros(0, dtype=np.int64)
            curves.CreateWidthsAttr(Vt.FloatArray([w] * order.size))
            curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
            prims.append((curves, order))
        if not prims:
            geom = UsdGeom.Points.Define(stage, prim_path)
            geom.CreateWidthsAttr(Vt.FloatArray([w] * pos.shape[1]))
            prims.append((geom, slice(None)))
        for geom, which in prims:
            _time_sampled_points(geom, pos[:, which], start_frame)
        if obstacles:
            UsdGeom.Scope.Define(stage, "/Root/obstacles")
            for ob in obstacles:
                faces_ob = np.asarray(ob["faces"], dtype=np.int64)
                verts = np.asarray(ob["vertices"], dtype=np.float32)
                mesh = UsdGeom.Mesh.Define(stage, Sdf.Path("/Root/obstacles").AppendChild(_identifier(ob["name"])))
                mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(verts))
                mesh.CreateFaceVertexCountsAttr(Vt.IntArray([int(faces_ob.shape[1])] * len(faces_ob)))
                mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in faces_ob.ravel()]))
                mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
                mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, verts.min(axis=0))),
                                                     Gf.Vec3f(*map(float, verts.max(axis=0)))]))
        try:
            stage.GetRootLayer().Save()
            del stage
            Path(layer_path).replace(tmp)
        finally:
            Path(layer_path).unlink(missing_ok=True)
    return path


def _time_sampled_points(geom, pos: np.ndarray, start_frame: int) -> None:
    """``points`` and ``extent`` of ``geom`` at time code start_frame + k from pos (S, P, 3) [m]."""
    from pxr import Gf, Usd, Vt
    points = geom.CreatePointsAttr()
    extent_attr = geom.CreateExtentAttr()
    for k, frame in enumerate(pos):
        t = Usd.TimeCode(float(start_frame + k))
        points.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(frame)), t)
        lo, hi = (frame.min(axis=0), frame.max(axis=0)) if frame.size else (np.zeros(3), np.zeros(3))
        extent_attr.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]), t)


def _identifier(name: str) -> str:
    """``name`` as a valid USD prim name (letters, digits, underscores; not starting with a digit)."""
    clean = "".join(c if c.isalnum() or c == "_" else "_" for c in str(name)) or "particles"
    return clean if not clean[0].isdigit() else "_" + clean
