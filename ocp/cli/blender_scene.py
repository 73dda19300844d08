"""Run inside Blender (``blender -b --python blender_scene.py -- JOB.json``): build and save the scene of a result.

Not imported by ``ocp``: Blender's own Python runs it, and it reads only the JSON
job that :mod:`ocp.cli.blend` writes (data, never code):

* ``mesh``: {"name", "vertices" (P, 3) at step 0 [m], "faces" (F, 3) or [], "edges" (E, 2)
  or [] (the links of a line-linked model, a chain: loose mesh edges; optional)};
* ``pc2``: the point cache beside the .blend (a file name, loaded relative to it);
* ``frame_start``, ``frame_end``, ``fps``: the scene's frame range and rate;
* ``targets``: [{"name", "kind" ("point", "points" or "outline"), "points" (M, 3) or
  "segments" (M, 2, 3), "frame"}] the keyframe targets' marks, each shown as an empty,
  a point cloud or a curve, with a timeline marker "#k" at its keyframe's frame;
* ``obstacles``: [{"name", "vertices" (V, 3) [m], "faces" (F, 4)}] the scenario's
  obstacles as static meshes (optional);
* ``blend``: the .blend to write.

The Mesh Cache modifier keeps Blender's defaults (Frame Start 0, Frame Scale 1,
Time Mode Frame, Play Mode Scene, Forward +Y, Up +Z): the PC2 export already
repeats step 0 so that scene frame ``frame_start`` shows it.
"""

import json
import sys
from pathlib import Path

import bpy  # Blender's module; this file only runs inside Blender


def main(job_path: str) -> None:
    job = json.loads(Path(job_path).read_text())
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = int(job["frame_start"]), int(job["frame_end"])
    fps = float(job["fps"])
    scene.render.fps, scene.render.fps_base = max(int(round(fps)), 1), max(int(round(fps)), 1) / fps
    mesh_job = job["mesh"]
    mesh = bpy.data.meshes.new(mesh_job["name"])
    mesh.from_pydata([tuple(v) for v in mesh_job["vertices"]], [tuple(e) for e in mesh_job.get("edges", [])],
                     [tuple(f) for f in mesh_job["faces"]])
    mesh.update()
    obj = bpy.data.objects.new(mesh_job["name"], mesh)
    scene.collection.objects.link(obj)
    blend = Path(job["blend"])
    cache = obj.modifiers.new("keyframe-ocp motion", "MESH_CACHE")
    cache.cache_format = "PC2"
    cache.filepath = "//" + job["pc2"]  # relative to the .blend, so the folder can move
    targets = bpy.data.collections.new("keyframe targets")
    scene.collection.children.link(targets)
    marked = set()
    for target in job["targets"]:
        _target(targets, target)
        marker = (target["name"].split(" ")[0], int(target["frame"]))
        if marker not in marked:  # one marker per keyframe, however many marks its target has
            marked.add(marker)
            scene.timeline_markers.new(marker[0], frame=marker[1])
    if job.get("obstacles"):
        obstacles = bpy.data.collections.new("obstacles")
        scene.collection.children.link(obstacles)
        for ob in job["obstacles"]:
            m = bpy.data.meshes.new(ob["name"])
            m.from_pydata([tuple(v) for v in ob["vertices"]], [], [tuple(f) for f in ob["faces"]])
            m.update()
            obstacles.objects.link(bpy.data.objects.new(ob["name"], m))
    scene.frame_set(scene.frame_start)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), relative_remap=True)


def _target(collection, target) -> None:
    name = target["name"]
    if target["kind"] == "point":
        empty = bpy.data.objects.new(name, None)
        empty.empty_display_type = "PLAIN_AXES"
        empty.empty_display_size = 0.1
        empty.location = tuple(target["points"][0])
        collection.objects.link(empty)
    elif target["kind"] == "points":
        mesh = bpy.data.meshes.new(name)
        mesh.from_pydata([tuple(p) for p in target["points"]], [], [])
        collection.objects.link(bpy.data.objects.new(name, mesh))
    else:  # an outline: one poly spline per segment
        curve = bpy.data.curves.new(name, "CURVE")
        curve.dimensions = "3D"
        for a, b in target["segments"]:
            spline = curve.splines.new("POLY")
            spline.points.add(1)
            spline.points[0].co = (*a, 1.0)
            spline.points[1].co = (*b, 1.0)
        collection.objects.link(bpy.data.objects.new(name, curve))


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1])
