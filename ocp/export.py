"""Export a trajectory to animation packages: PC2, MDD, an OBJ sequence, or npz.

Frames: frame k shows simulation step n = k · steps_per_frame (k = 0, 1, … while
n <= n_steps) and plays at ``fps`` frames per second. Positions are written as
float32 xyz; 2-D models get z = 0. Coordinates are written as simulated (no
axis swap): Blender is z-up, so a cloth simulated with z up appears upright.

PC2 (Blender's Mesh Cache modifier, little-endian)::

    char[12]  "POINTCACHE2\\0"
    int32     version (1)
    int32     number of points P
    float32   start frame
    float32   sample rate (frames between samples; 1.0: a sample per frame)
    int32     number of samples S
    float32   x, y, z for each point of each sample (S · P · 3 values)

MDD (big-endian)::

    int32     number of frames S
    int32     number of points P
    float32   time of each frame [s] (S values: k / fps)
    float32   x, y, z for each point of each frame (S · P · 3 values)

OBJ sequence: one ``NAME_####.obj`` per frame (numbered from the start frame)
with ``v x y z`` lines; a cloth adds its triangles as ``f`` lines (1-based), a
flock lists its vertices as points (``p`` line).

npz: ``x``, ``v`` (S, P, dim) [m], [m/s]; ``steps`` (S,); ``times`` (S,) frame
times k / fps [s]; ``sim_times`` (S,) n · dt [s]; ``fps``; ``dt``; and
``faces`` (F, 3) for a cloth. Loads with ``allow_pickle=False``.

Every file is written atomically (:func:`ocp._files.atomic_write`: temporary file, then rename).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _checks
from ._files import atomic_write, safe_name
from .results import Result

__all__ = ["FORMATS", "frame_steps", "frame_positions", "write_pc2", "write_mdd",
           "write_obj_sequence", "write_npz", "export_result"]

#: The formats :func:`export_result` writes (the CLI's ``export --format`` choices).
FORMATS = ("pc2", "mdd", "obj", "npz")


def frame_steps(n_steps: int, steps_per_frame: int = 1) -> np.ndarray:
    """(S,) simulation steps shown by the frames: 0, k, 2k, … <= n_steps (k = steps_per_frame)."""
    _checks.integer("steps_per_frame", steps_per_frame, minimum=1)
    return np.arange(0, n_steps + 1, steps_per_frame)


def frame_positions(x: np.ndarray, steps_per_frame: int = 1) -> np.ndarray:
    """(S, P, 3) float32 positions of the frames from x (n_steps+1, P, dim); z = 0 in 2-D."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 3 or x.shape[2] not in (1, 2, 3):
        raise ValueError(f"x must be (n_steps+1, n_particles, dim) with dim 1..3, got shape {x.shape}")
    frames = x[frame_steps(x.shape[0] - 1, steps_per_frame)]
    out = np.zeros(frames.shape[:2] + (3,), dtype=np.float32)
    out[:, :, :frames.shape[2]] = frames
    return out


def write_pc2(path, positions, *, start_frame: float = 1.0, sample_rate: float = 1.0) -> Path:
    """Write (S, P, 3) positions as a little-endian PC2 point cache (see module docstring)."""
    pos = _positions(positions)
    header = (b"POINTCACHE2\0" + np.array([1, pos.shape[1]], "<i4").tobytes()
              + np.array([start_frame, sample_rate], "<f4").tobytes()
              + np.array([pos.shape[0]], "<i4").tobytes())
    with atomic_write(path) as f:
        f.write(header)
        f.write(pos.astype("<f4").tobytes())
    return Path(path)


def write_mdd(path, positions, *, fps: float) -> Path:
    """Write (S, P, 3) positions as a big-endian MDD file; frame k at time k / fps [s]."""
    pos = _positions(positions)
    fps = _checks.real("fps", fps, positive=True)
    times = np.arange(pos.shape[0]) / fps
    with atomic_write(path) as f:
        f.write(np.array([pos.shape[0], pos.shape[1]], ">i4").tobytes())
        f.write(times.astype(">f4").tobytes())
        f.write(pos.astype(">f4").tobytes())
    return Path(path)


def write_obj_sequence(folder, positions, faces=None, *, name: str = "frame",
                       first: int = 1) -> list[Path]:
    """One OBJ file per frame, ``folder/NAME_####.obj`` numbered from ``first``.

    faces : (F, 3) 0-based triangle indices (written 1-based as ``f`` lines), or
    None to write the vertices as one ``p`` (points) element.
    """
    pos = _positions(positions)
    folder = Path(folder)
    n_points = pos.shape[1]
    if faces is not None:
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= n_points:
            raise ValueError(f"faces must be (F, 3) indices in 0..{n_points - 1}, got shape {faces.shape}")
        tail = "".join(f"f {a} {b} {c}\n" for a, b, c in faces + 1)
    else:
        tail = "p " + " ".join(str(i) for i in range(1, n_points + 1)) + "\n"
    digits = max(4, len(str(first + pos.shape[0] - 1)))
    paths = []
    for k, frame in enumerate(pos):
        path = folder / f"{name}_{first + k:0{digits}d}.obj"
        body = "".join(f"v {x:.7g} {y:.7g} {z:.7g}\n" for x, y, z in frame.astype(float))
        with atomic_write(path, "w") as f:
            f.write(f"# {name}: frame {first + k}, {n_points} points\n")
            f.write(f"o {name}\n")
            f.write(body)
            f.write(tail)
        paths.append(path)
    return paths


def write_npz(path, x, v=None, *, dt: float, fps: float, steps_per_frame: int = 1, faces=None) -> Path:
    """Frames of x (and v) (n_steps+1, P, dim) as an npz (see module docstring)."""
    x = np.asarray(x, dtype=float)
    steps = frame_steps(x.shape[0] - 1, steps_per_frame)
    fps = _checks.real("fps", fps, positive=True)
    arrays = {"x": x[steps], "steps": steps, "times": np.arange(steps.size) / fps,
              "sim_times": steps * float(dt), "fps": np.float64(fps), "dt": np.float64(dt)}
    if v is not None:
        arrays["v"] = np.asarray(v, dtype=float)[steps]
    if faces is not None:
        arrays["faces"] = np.asarray(faces, dtype=np.int64)
    with atomic_write(path) as f:
        np.savez(f, **arrays)
    return Path(path)


def export_result(result: Result, format: str, out, *, fps: float | None = None,
                  steps_per_frame: int | None = None, start_frame: float | None = None,
                  name: str | None = None) -> list[Path]:
    """Export a :class:`ocp.results.Result` in ``format`` (one of :data:`FORMATS`) into folder ``out``.

    fps, steps_per_frame, start_frame : default to the scenario's ``[output]`` settings.
    name : file stem; default the scenario name. Either is sanitised (:func:`ocp._files.safe_name`:
        no separators, no "..", nothing absolute), so every file lands inside ``out``.
        Returns the written paths.
    """
    if format not in FORMATS:
        raise ValueError(f"unknown export format {format!r}{_checks.suggest(str(format), FORMATS)}")
    output = result.output or {}
    spf = int(steps_per_frame if steps_per_frame is not None else output.get("steps_per_frame", 1))
    _checks.integer("steps_per_frame", spf, minimum=1)
    if fps is None:
        fps = output.get("fps") or 1.0 / (result.dt * spf)
    fps = _checks.real("fps", fps, positive=True)
    start = float(start_frame if start_frame is not None else output.get("start_frame", 1.0))
    name = safe_name(name or (result.scenario or {}).get("name") or "animation", "animation")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if format == "npz":
        return [write_npz(out / f"{name}.npz", result.x, result.v, dt=result.dt, fps=fps,
                          steps_per_frame=spf, faces=result.faces)]
    pos = frame_positions(result.x, spf)
    if format == "pc2":
        return [write_pc2(out / f"{name}.pc2", pos, start_frame=start)]
    if format == "mdd":
        return [write_mdd(out / f"{name}.mdd", pos, fps=fps)]
    return write_obj_sequence(out / f"{name}_obj", pos, result.faces, name=name, first=int(round(start)))


def _positions(positions) -> np.ndarray:
    pos = np.asarray(positions, dtype=np.float32)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] < 1:
        raise ValueError(f"positions must be (n_frames, n_points, 3), got shape {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions contain NaN or inf; nothing was written")
    return pos
