"""Export a trajectory to animation packages: PC2, MDD, an OBJ sequence, npz, or USD.

Frames (:func:`plan_frames`). By default the motion plays in real time: frame k
shows the simulation at time t_k = k / fps [s] (k = 0, 1, … while t_k <= n_steps·dt),
the positions interpolated linearly between steps, whatever fps is. With
``steps_per_frame`` K frame k shows step k·K exactly and plays K·dt·fps times
faster than real time. Every export reports its duration and playback speed
(:meth:`FramePlan.describe`). Positions are written as float32 xyz; 2-D models
get z = 0.

Blender conventions (checked with Blender 3.4; the README names the settings):

* PC2 and MDD: Blender's Mesh Cache modifier reads sample F at scene frame F with
  its defaults (Frame Start 0, Frame Scale 1, Time Mode Frame, Play Mode Scene)
  and ignores the header's start frame. So the first ``start_frame`` samples
  (default 1) repeat the first frame: scene frame ``start_frame`` shows step 0 and
  the last frame is ``start_frame + n_frames - 1``. The PC2 header's start frame
  is 0, which is where its first sample is. Coordinates are as simulated (z up,
  as in Blender; the modifier's default axes Forward +Y, Up +Z keep them).
* OBJ: ``up="y"`` (the default) writes (x, z, −y), which Blender's OBJ importer
  with its defaults (Forward −Z, Up Y) turns back into the simulation's z-up axes;
  ``up="z"`` writes the coordinates as simulated (import with Forward Y, Up Z).
  Vertex order is the particle order.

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
line-linked model (a chain: ``edges``) its links as polylines (``l`` lines, one per
:func:`ocp.export.links.polylines` run, which Blender imports as mesh edges), and a flock lists its
vertices as points (``p`` line).

npz: ``x``, ``v`` (S, P, dim) [m], [m/s]; ``steps`` (S,) the step at or before each
frame; ``times`` (S,) frame times k / fps [s]; ``sim_times`` (S,) the simulation
time shown [s]; ``fps``; ``dt``; ``speed``; ``faces`` (F, 3) for a cloth and ``edges``
(E, 2) for a line-linked model. Loads with ``allow_pickle=False``.

USD (:mod:`ocp.export.usd`, needs the ``usd`` extra): see there.

Every file is written atomically (:func:`ocp._files.atomic_write`: temporary file, then rename).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import _checks
from .._files import atomic_write, safe_name
from ..trajectory import Motion
from ._positions import checked_positions, xyz
from .links import index_rows, polylines

__all__ = ["FORMATS", "FramePlan", "frame_steps", "frame_positions", "plan_frames", "sample_motion", "write_pc2",
           "write_mdd", "write_obj_sequence", "write_npz", "export_plan", "export_result",
           "obstacle_meshes"]

#: The formats :func:`export_result` writes (the CLI's ``export --format`` choices).
FORMATS = ("pc2", "mdd", "obj", "npz", "usd")
#: Axes an OBJ file may have up.
UP_AXES = ("y", "z")


@dataclass(frozen=True)
class FramePlan:
    """Which simulation time each exported frame shows, and how fast it plays.

    times : (S,) simulation time t_k shown by frame k [s].
    fps : playback frames per second.
    start_frame : scene frame number of frame 0.
    speed : playback speed against real time (1.0: real time).
    sim_duration : n_steps · dt [s], the simulated time.
    """

    times: np.ndarray
    fps: float
    start_frame: int
    speed: float
    sim_duration: float

    @property
    def n_frames(self) -> int:
        return int(self.times.size)

    @property
    def duration(self) -> float:
        """Playback time from the first to the last frame [s]."""
        return (self.n_frames - 1) / self.fps

    @property
    def last_frame(self) -> int:
        return self.start_frame + self.n_frames - 1

    def describe(self) -> str:
        """"frames 1–81 at 20 fps: 4 s of playback for 4 s simulated (real time)"."""
        pace = "real time" if abs(self.speed - 1.0) < 1e-9 else f"{self.speed:.3g}x real time"
        return (f"frames {self.start_frame}–{self.last_frame} at {self.fps:g} fps: {self.duration:.3g} s of "
                f"playback for {self.sim_duration:.3g} s simulated ({pace})")


def plan_frames(n_steps: int, dt: float, fps: float, *, steps_per_frame: int | None = None,
                start_frame: int = 1) -> FramePlan:
    """The frames of an export: real time at ``fps`` by default, or every ``steps_per_frame``-th step."""
    fps = _checks.real("fps", fps, positive=True)
    dt = _checks.real("dt", dt, positive=True)
    _checks.integer("start_frame", start_frame, minimum=0)
    total = n_steps * dt
    if steps_per_frame is None:
        times = np.arange(int(np.floor(total * fps * (1 + 1e-12) + 1e-9)) + 1) / fps
        speed = 1.0
    else:
        times = frame_steps(n_steps, steps_per_frame) * dt
        speed = steps_per_frame * dt * fps
    return FramePlan(times, fps, int(start_frame), float(speed), float(total))


def sample_motion(x, dt: float, times) -> np.ndarray:
    """x (n_steps+1, P, dim) at the times (S,) [s], linear between steps (exact at multiples of dt)."""
    x = np.asarray(x, dtype=float)
    s = np.clip(np.asarray(times, float) / dt, 0, x.shape[0] - 1)
    n = np.minimum(np.floor(s + 1e-9).astype(int), x.shape[0] - 1)
    w = np.clip(s - n, 0.0, 1.0)[:, None, None]
    nxt = np.minimum(n + 1, x.shape[0] - 1)
    return (1 - w) * x[n] + w * x[nxt]


def frame_steps(n_steps: int, steps_per_frame: int = 1) -> np.ndarray:
    """(S,) simulation steps shown by the frames: 0, k, 2k, … <= n_steps (k = steps_per_frame)."""
    _checks.integer("steps_per_frame", steps_per_frame, minimum=1)
    return np.arange(0, n_steps + 1, steps_per_frame)


def frame_positions(x: np.ndarray, steps_per_frame: int = 1) -> np.ndarray:
    """(S, P, 3) float32 positions of the frames from x (n_steps+1, P, dim); z = 0 in 2-D."""
    x = _xyz(x)
    return x[frame_steps(x.shape[0] - 1, steps_per_frame)].astype(np.float32)


def write_pc2(path, positions, *, start_frame: float = 1.0, sample_rate: float = 1.0) -> Path:
    """Write (S, P, 3) positions as a little-endian PC2 point cache (see module docstring).

    start_frame is written into the header as given (:func:`export_result` pads the
    samples for Blender instead and writes 0).
    """
    pos = checked_positions(positions)
    header = (b"POINTCACHE2\0" + np.array([1, pos.shape[1]], "<i4").tobytes()
              + np.array([start_frame, sample_rate], "<f4").tobytes()
              + np.array([pos.shape[0]], "<i4").tobytes())
    with atomic_write(path) as f:
        f.write(header)
        f.write(pos.astype("<f4").tobytes())
    return Path(path)


def write_mdd(path, positions, *, fps: float) -> Path:
    """Write (S, P, 3) positions as a big-endian MDD file; frame k at time k / fps [s]."""
    pos = checked_positions(positions)
    fps = _checks.real("fps", fps, positive=True)
    times = np.arange(pos.shape[0]) / fps
    with atomic_write(path) as f:
        f.write(np.array([pos.shape[0], pos.shape[1]], ">i4").tobytes())
        f.write(times.astype(">f4").tobytes())
        f.write(pos.astype(">f4").tobytes())
    return Path(path)


def write_obj_sequence(folder, positions, faces=None, *, name: str = "frame",
                       first: int = 1, up: str = "z", edges=None) -> list[Path]:
    """One OBJ file per frame, ``folder/NAME_####.obj`` numbered from ``first``.

    faces : (F, 3) 0-based triangle indices (written 1-based as ``f`` lines).
    edges : (E, 2) 0-based particle pairs, the links of a line-linked model, written
        1-based as ``l`` polylines (:func:`ocp.export.links.polylines`).
    With neither, the vertices are written as one ``p`` (points) element.
    up : "z" writes (x, y, z) as given; "y" writes (x, z, −y), the OBJ convention
    Blender's importer assumes by default.
    """
    if up not in UP_AXES:
        raise ValueError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    pos = checked_positions(positions)
    if up == "y":
        pos = np.stack([pos[:, :, 0], pos[:, :, 2], -pos[:, :, 1]], axis=2)
    folder = Path(folder)
    n_points = pos.shape[1]
    faces, edges = index_rows("faces", faces, n_points, 3), index_rows("edges", edges, n_points, 2)
    tail = ""
    if faces is not None:
        tail += "".join(f"f {a} {b} {c}\n" for a, b, c in faces + 1)
    if edges is not None:
        tail += "".join("l " + " ".join(str(i) for i in line + 1) + "\n" for line in polylines(edges))
    if faces is None and edges is None:
        tail = "p " + " ".join(str(i) for i in range(1, n_points + 1)) + "\n"
    digits = max(4, len(str(first + pos.shape[0] - 1)))
    paths = []
    for k, frame in enumerate(pos):
        path = folder / f"{name}_{first + k:0{digits}d}.obj"
        body = "".join(f"v {x:.7g} {y:.7g} {z:.7g}\n" for x, y, z in frame.astype(float))
        with atomic_write(path, "w") as f:
            f.write(f"# {name}: frame {first + k}, {n_points} points, {up} up\n")
            f.write(f"o {name}\n")
            f.write(body)
            f.write(tail)
        paths.append(path)
    return paths


def write_npz(path, x, v=None, *, dt: float, fps: float, steps_per_frame: int | None = 1, faces=None,
              plan: FramePlan | None = None, edges=None) -> Path:
    """Frames of x (and v) (n_steps+1, P, dim) as an npz (see module docstring).

    plan : the frames (default :func:`plan_frames` of fps and steps_per_frame; None: real time).
    """
    x = np.asarray(x, dtype=float)
    plan = plan or plan_frames(x.shape[0] - 1, dt, fps, steps_per_frame=steps_per_frame)
    steps = np.minimum(np.floor(plan.times / dt + 1e-9).astype(int), x.shape[0] - 1)
    arrays = {"x": sample_motion(x, dt, plan.times), "steps": steps, "times": np.arange(plan.n_frames) / plan.fps,
              "sim_times": plan.times, "fps": np.float64(plan.fps), "dt": np.float64(dt),
              "speed": np.float64(plan.speed)}
    if v is not None:
        arrays["v"] = sample_motion(v, dt, plan.times)
    if faces is not None:
        arrays["faces"] = np.asarray(faces, dtype=np.int64)
    if edges is not None:
        arrays["edges"] = np.asarray(edges, dtype=np.int64)
    with atomic_write(path) as f:
        np.savez(f, **arrays)
    return Path(path)


def obstacle_meshes(obstacles, x) -> list[dict]:
    """The obstacles as static meshes (for the .blend and USD exports): {"name", "vertices" (R·C, 3) [m],
    "faces" (F, 4) quads} from each obstacle's surface grid (``models`` ``Obstacle.surface``, as
    the pictures draw it). x : (N+1, P, dim) the motion [m]; a plane or the ground is a square
    patch centred on the motion's bounding box, reaching 0.6 of its largest side beyond it."""
    pts = _xyz(x).reshape(-1, 3)
    out = []
    for k, ob in enumerate(obstacles or ()):
        X, Y, Z = (np.asarray(a, float) for a in ob.surface_around(pts.min(axis=0), pts.max(axis=0)))
        rows, cols = X.shape
        index = np.arange(rows * cols).reshape(rows, cols)
        quads = np.stack([index[:-1, :-1], index[:-1, 1:], index[1:, 1:], index[1:, :-1]], axis=-1)
        out.append({"name": f"obstacle {k + 1} ({type(ob).__name__})",
                    "vertices": np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1).tolist(),
                    "faces": quads.reshape(-1, 4).tolist()})
    return out


def export_result(result: Motion, format: str, out, *, fps: float | None = None,
                  steps_per_frame: int | None = None, start_frame: float | None = None,
                  name: str | None = None, up: str = "y", obstacles=()) -> list[Path]:
    """Export a motion in ``format`` (one of :data:`FORMATS`) into folder ``out``.

    result : an :class:`ocp.Result` (its scenario gives the defaults of fps, start frame, name and
        a cloth's faces), or any other :class:`ocp.Motion` (Solution, Trajectory).

    fps : default the scenario's ``[output]`` fps. The motion plays in real time
        unless ``steps_per_frame`` is given (:func:`plan_frames`; the scenario's
        ``steps_per_frame`` is for its pictures and is not used here).
    start_frame : scene frame of step 0 (default the scenario's, else 1).
    up : the up axis of OBJ files ("y", Blender's import default, or "z").
    obstacles : the scenario's obstacles (``models`` obstacles); "usd" writes them as static
        meshes under /Root/obstacles (:func:`obstacle_meshes`), the other formats hold the motion only.
    name : file stem; default the scenario name. Either is sanitised (:func:`ocp._files.safe_name`:
        no separators, no "..", nothing absolute), so every file lands inside ``out``.
        Returns the written paths; :func:`export_plan` gives the frames they hold.
    """
    if format not in FORMATS:
        raise ValueError(f"unknown export format {format!r}{_checks.suggest(str(format), FORMATS)}")
    if up not in UP_AXES:
        raise ValueError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    plan = export_plan(result, fps=fps, steps_per_frame=steps_per_frame, start_frame=start_frame)
    name = safe_name(name or (getattr(result, "scenario", None) or {}).get("name") or "animation", "animation")
    faces = getattr(result, "faces", None)  # a Result's (cloth); none for a Solution or Trajectory
    edges = getattr(result, "edges", None)  # a Result's (a line-linked model's links); likewise
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if format == "npz":
        return [write_npz(out / f"{name}.npz", result.x, result.v, dt=result.dt, fps=plan.fps,
                          faces=faces, plan=plan, edges=edges)]
    pos = checked_positions(sample_motion(_xyz(result.x), result.dt, plan.times))
    if format == "usd":
        from .usd import write_usd  # optional dependency (usd-core)
        return [write_usd(out / f"{name}.usd", pos, fps=plan.fps, start_frame=plan.start_frame, name=name,
                          faces=faces, edges=edges, obstacles=obstacle_meshes(obstacles, result.x))]
    padded = np.concatenate([np.repeat(pos[:1], plan.start_frame, axis=0), pos])  # Blender: frame F is sample F
    if format == "pc2":
        return [write_pc2(out / f"{name}.pc2", padded, start_frame=0.0)]
    if format == "mdd":
        return [write_mdd(out / f"{name}.mdd", padded, fps=plan.fps)]
    return write_obj_sequence(out / f"{name}_obj", pos, faces, name=name, first=plan.start_frame, up=up,
                              edges=edges)


def export_plan(result: Motion, *, fps: float | None = None, steps_per_frame: int | None = None,
                start_frame: float | None = None) -> FramePlan:
    """The :class:`FramePlan` :func:`export_result` uses for these arguments (defaults from ``[output]``)."""
    output = getattr(result, "output", None) or {}  # a Result's [output] settings
    if fps is None:
        fps = output.get("fps") or 1.0 / result.dt
    if steps_per_frame is not None:
        _checks.integer("steps_per_frame", steps_per_frame, minimum=1)
    start = start_frame if start_frame is not None else output.get("start_frame", 1)
    if float(start) != int(float(start)):
        raise ValueError(f"start_frame must be a whole frame number, got {start}")
    return plan_frames(result.n_steps, result.dt, fps, steps_per_frame=steps_per_frame,
                       start_frame=int(float(start)))


def _xyz(x) -> np.ndarray:
    """x (n_steps+1, P, dim) as float (n_steps+1, P, 3): z = 0 in 2-D (and y = z = 0 in 1-D)."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 3 or x.shape[2] not in (1, 2, 3):
        raise ValueError(f"x must be (n_steps+1, n_particles, dim) with dim 1..3, got shape {x.shape}")
    return xyz(x)
