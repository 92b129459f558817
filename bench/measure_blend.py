"""Measure the baked walks of a saved .blend in a Blender where Arachnid is NOT installed, then render a still.

Run as a script by ``bench/run.py``: ``python bench/measure_blend.py JOB.json``. The job names the .blend,
the surface collection, the rigs with their targets, the frame range and the still to render. Writes
``out_json`` (figures per rig, per-frame series, timings, whether any part of the add-on was loaded) and
``out_npz`` (the read-back body centres, joints and contacts, to compare with the core simulation).

The walk is read from the evaluated bones exactly as it plays (no add-on code runs): the surface with this
evaluation package's own reader, the figures with ``evaluation.metrics`` (pure numpy and mathutils).
"""

import json
import os
import pathlib
import sys
import tempfile
import time

os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-bench-no-addon-")
ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils.bvhtree import BVHTree  # noqa: E402

from bench.gait import gait_figures  # noqa: E402
from evaluation.metrics import FOOT, Recording, check_issue_targets, surface_distance, walk_figures  # noqa: E402
from evaluation.readback import RigReader  # noqa: E402
from evaluation.scene import addon_state, read_surface  # noqa: E402


def series(rec: Recording, bvh) -> dict[str, list[float]]:
    """Per-frame curves for the plots: feet within 0.03 S of the surface, planted-foot and body speed (S/s)."""
    n, span = rec.frames, rec.span
    feet = rec.leg_joints[:, :, FOOT]
    gap = surface_distance(bvh, feet.reshape(-1, 3)).reshape(n, 8) / span
    held = rec.contact[1:] & rec.contact[:-1]
    foot_speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * rec.fps / span
    with np.errstate(invalid="ignore"):
        slip = np.where(held.any(axis=1), (foot_speed * held).sum(axis=1) / np.maximum(held.sum(axis=1), 1), 0.0)
    body = np.linalg.norm(np.diff(rec.body_center, axis=0), axis=-1) * rec.fps / span
    return {"feet_on_surface": (gap <= 0.03).sum(axis=1).tolist(), "slip_S_per_s": [0.0, *slip.tolist()],
            "body_speed_S_per_s": [0.0, *body.tolist()]}


def main() -> int:
    job = json.loads(pathlib.Path(sys.argv[1]).read_text())
    t0 = time.perf_counter()
    bpy.ops.wm.open_mainfile(filepath=job["blend"])
    scene = bpy.context.scene
    state = addon_state()
    verts, tris = read_surface(bpy.data.collections[job["surface_collection"]])
    bvh = BVHTree.FromPolygons(verts.tolist(), tris.tolist(), all_triangles=True)
    t_open = time.perf_counter()
    readers = [RigReader(scene.objects[name]) for name in job["rigs"]]
    keyed = [r.rig.animation_data is not None and r.rig.animation_data.action is not None for r in readers]
    for frame in range(job["frame_start"], job["frame_end"] + 1):
        scene.frame_set(frame)
        for reader in readers:
            reader.read()
    t_read = time.perf_counter()
    fps = scene.render.fps / scene.render.fps_base
    result, arrays = {"addon": state, "keyed": keyed, "rigs": {}}, {}
    for k, (reader, target) in enumerate(zip(readers, job["targets"], strict=True)):
        rec = reader.recording(fps, target)
        fig = walk_figures(rec, bvh)
        result["rigs"][reader.rig.name] = {"figures": fig, "failures": check_issue_targets(fig),
                                           "gait": gait_figures(rec.contact, fps), "series": series(rec, bvh)}
        arrays[f"centre_{k}"], arrays[f"joints_{k}"] = rec.body_center, rec.leg_joints
        arrays[f"contact_{k}"], arrays[f"body_{k}"] = rec.contact, rec.body_points
    t_measure = time.perf_counter()
    render = job.get("render")
    if render:
        scene.frame_set(render["frame"])
        scene.render.filepath = render["path"]
        bpy.ops.render.render(write_still=True)
    result["timing_s"] = {"open_and_surface": t_open - t0, "read_walk": t_read - t_open,
                          "figures": t_measure - t_read, "render": time.perf_counter() - t_measure}
    result["triangles"] = len(tris)
    np.savez_compressed(job["out_npz"], **arrays)
    pathlib.Path(job["out_json"]).write_text(json.dumps(result, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
