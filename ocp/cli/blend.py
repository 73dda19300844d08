"""``keyframe blend RESULT``: a ready .blend of a result, written by a real Blender run headless.

Beside the .blend go the PC2 point cache of the motion (real time at the
scenario's fps, padded so that Blender's default Mesh Cache settings show step 0
at scene frame 1, :mod:`ocp.export`) and the job file Blender reads. The scene
holds the mesh (a cloth's triangles, a flock's points as vertices) at step 0, the
Mesh Cache modifier, the frame range and fps, and every keyframe target (a
centre of mass as an empty, target positions as a point cloud, a shape's outline
as a curve, named "#k target (step n, t s)") with a timeline marker "#k" at its
frame, and the scenario's obstacles as meshes (collection "obstacles"). Without
Blender it says how to install it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from models import capabilities

from .._files import safe_name
from ..export import export_plan, export_result, obstacle_meshes
from ..export._positions import xyz
from ..plotting import keyframe_label
from .inputs import load_saved, scenario_from_result
from .session import say

__all__ = ["INSTALL_BLENDER", "add_blend_command", "blend_job", "blend_targets", "blender_path", "cmd_blend",
           "run_blender"]

INSTALL_BLENDER = ("Blender was not found: install it (Debian/Ubuntu: sudo apt-get install blender; "
                   "elsewhere https://www.blender.org/download/) or pass --blender PATH")
#: Seconds a headless Blender run may take.
TIMEOUT = 600


def blender_path(given: str | None = None) -> str | None:
    """The Blender executable: ``given``, else ``$BLENDER``, else ``blender`` on PATH; None if none exists."""
    for candidate in (given, os.environ.get("BLENDER"), "blender"):
        if candidate:
            found = shutil.which(candidate)
            if found:
                return found
    return None


def add_blend_command(sub, formatter) -> None:
    """Register ``blend`` on the sub-parsers ``sub`` of :func:`ocp.cli.parser.build_parser`."""
    p = sub.add_parser("blend", formatter_class=formatter, help="write a ready Blender scene (.blend) of a result",
                       description="Run Blender headless to write a .blend: the mesh with a Mesh Cache modifier "
                                   "on the exported PC2, the scene's frame range and fps, and the keyframe "
                                   "targets with timeline markers. Needs Blender (apt-get install blender).",
                       epilog="example:\n  python -m ocp blend out/flock_path/result.npz --fps 24")
    p.add_argument("result", help="result .npz (or its folder)")
    p.add_argument("--out", metavar="FILE.blend", help="the .blend to write (default: <result folder>/<name>.blend)")
    p.add_argument("--fps", type=float, help="frames per second (default: the scenario's [output] fps); real time")
    p.add_argument("--start-frame", type=int, metavar="F", help="scene frame that shows step 0 (default 1)")
    p.add_argument("--blender", metavar="PATH", help="the Blender executable (default: $BLENDER, else blender)")
    p.set_defaults(func=cmd_blend)


def cmd_blend(args) -> int:
    """``blend RESULT``: export the PC2, write the job, run Blender, report the scene."""
    exe = blender_path(args.blender)
    if exe is None:
        raise ValueError(INSTALL_BLENDER)

    source = Path(args.result)
    result = load_saved(source)
    folder = source if source.is_dir() else source.parent
    name = safe_name((result.scenario or {}).get("name") or "animation", "animation")
    blend = Path(args.out) if args.out else folder / f"{name}.blend"
    if blend.suffix != ".blend":
        raise ValueError(f"--out must name a .blend file, got {blend}")
    scenario = scenario_from_result(result, source)
    job, plan = blend_job(result, scenario.problem.keyframes, blend, name=name, dim=scenario.model.dim,
                          obstacles=capabilities(scenario.model).obstacles, fps=args.fps,
                          start_frame=args.start_frame)
    say(f"running {exe} headless to write {blend} ...", file=sys.stderr)
    seconds, version = run_blender(exe, job)
    say(f"wrote {blend} in {seconds:.1f} s (Blender {version}): {name} with "
        f"{len(job['mesh']['vertices'])} vertices, Mesh Cache on {job['pc2']}, {len(job['targets'])} keyframe "
        f"target(s), {len(job['obstacles'])} obstacle(s)")
    say(plan.describe())
    return 0


def blend_job(result, keyframes, blend, *, name: str, dim: int, obstacles=(), fps=None, start_frame=None):
    """(job, plan): the PC2 of ``result`` exported beside ``blend`` and the job :mod:`.blender_scene` reads.

    keyframes : the problem's, drawn as targets (:func:`blend_targets`); dim : the model's (2 or 3);
    obstacles : the model's, as meshes; fps, start_frame : as :func:`ocp.export.export_plan`.
    """
    blend = Path(blend)
    blend.parent.mkdir(parents=True, exist_ok=True)
    options = {"fps": fps, "start_frame": start_frame}
    (pc2,) = export_result(result, "pc2", blend.parent, name=blend.stem, **options)
    plan = export_plan(result, **options)
    job = {"mesh": {"name": name, "vertices": xyz(result.x[0]).tolist(),
                    "faces": [] if result.faces is None else np.asarray(result.faces).tolist(),
                    "edges": [] if result.edges is None else np.asarray(result.edges).tolist()},
           "pc2": pc2.name, "frame_start": plan.start_frame, "frame_end": plan.last_frame, "fps": plan.fps,
           "targets": blend_targets(keyframes, dim, result.dt, plan),
           "obstacles": obstacle_meshes(obstacles, result.x),
           "blend": str(blend.resolve())}
    return job, plan


def run_blender(exe: str, job: dict) -> tuple[float, str]:
    """Write ``job`` beside its .blend (``job["blend"]`` with suffix .blend.json) and run Blender headless on
    :mod:`.blender_scene` to write the .blend. Returns (seconds, Blender's version)."""
    blend = Path(job["blend"])
    job_path = blend.with_suffix(".blend.json")
    job_path.write_text(json.dumps(job))
    script = Path(__file__).with_name("blender_scene.py")
    t = time.perf_counter()
    proc = subprocess.run([exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(script),
                           "--", str(job_path)], capture_output=True, text=True, timeout=TIMEOUT)
    if proc.returncode != 0 or not blend.exists():
        tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
        raise ValueError(f"Blender failed (exit {proc.returncode}) writing {blend}: {tail}")
    return time.perf_counter() - t, _version(proc.stdout)


def blend_targets(keyframes, dim: int, dt: float, plan) -> list[dict]:
    """The keyframe targets as JSON data for :mod:`.blender_scene`: one entry per target mark
    (:meth:`ocp.Keyframe.target_marks` in the model's ``dim``; 2-D targets at z = 0).

    Each entry: "name" ("#k (step n, t s) target", then " 2", " 3" … for a keyframe's further marks),
    "frame" (the scene frame of step n under ``plan``), "kind" ("point", "points" or "outline") and
    "points" (M, 3) or, for an outline, "segments" (M, 2, 3) [m].
    """
    out = []
    for k, kf in enumerate(keyframes):
        frame = plan.start_frame + int(round(kf.step * dt * plan.fps / plan.speed))
        for j, mark in enumerate(kf.target_marks(dim)):
            entry = {"name": f"{keyframe_label(k, kf, dt)} target" + (f" {j + 1}" if j else ""), "frame": frame,
                     "kind": mark.kind}
            if mark.kind == "outline":
                entry["segments"] = xyz(mark.segments).tolist()
            else:
                entry["points"] = xyz(mark.points).tolist()
            out.append(entry)
    return out


def _version(stdout: str) -> str:
    for line in stdout.splitlines():
        if line.startswith("Blender "):
            return line.split()[1]
    return "?"
