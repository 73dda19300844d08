"""The output side: results on disk and the motion in the files animation packages read.

* :mod:`ocp.export.results` — :class:`Result`, what a solve leaves behind, and
  :func:`save_result` / :func:`load_result` (one ``.npz`` with a checksum);
* :mod:`ocp.export.result_file` — reading a result file that nobody vouches for;
* :mod:`ocp.export.formats` — frames (:func:`plan_frames`) and the PC2, MDD, OBJ and
  npz writers, :func:`export_result`;
* :mod:`ocp.export.links` — faces and links as checked index rows, links as runs (:func:`polylines`);
* :mod:`ocp.export.usd` — USD (needs the ``usd`` extra).
"""

from .formats import (
    FORMATS,
    UP_AXES,
    FramePlan,
    export_plan,
    export_result,
    frame_positions,
    frame_steps,
    obstacle_meshes,
    plan_frames,
    sample_motion,
    write_mdd,
    write_npz,
    write_obj_sequence,
    write_pc2,
)
from .links import polylines
from .results import Result, load_result, save_result
from .usd import usd_available, write_usd

__all__ = [
    "FORMATS",
    "UP_AXES",
    "FramePlan",
    "Result",
    "export_plan",
    "export_result",
    "frame_positions",
    "frame_steps",
    "load_result",
    "obstacle_meshes",
    "plan_frames",
    "polylines",
    "sample_motion",
    "save_result",
    "usd_available",
    "write_mdd",
    "write_npz",
    "write_obj_sequence",
    "write_pc2",
    "write_usd",
]
