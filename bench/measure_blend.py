"""Measure the baked walks of a saved .blend in a Blender where Arachnid is NOT installed, then render a still.

Run as a script by ``bench/run.py``: ``python bench/measure_blend.py JOB.json``. The job names the .blend,
the surface collection, the rigs with their targets, the frame range and the still to render. Writes
``out_json`` (figures per rig, per-frame series, timings, whether any part of the add-on was loaded) and
``out_npz`` (the read-back body centres, joints and contacts, to compare with the core simulation).

Optional job keys (the creatures section, ``bench/creatures.py``): ``surfaces``, a surface collection per rig
(instead of ``surface_collection`` for all); ``frame_ends``, a last frame per rig; ``series`` false to leave
out the per-frame curves; no ``out_npz``, no arrays. Gait figures (``bench/gait.py``, eight legs) are None for a
creature of another leg count.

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

from bench.gait import LEGS, gait_figures  # noqa: E402
from evaluation.metrics import FOOT, Recording, check_issue_targets, surface_distance, walk_figures  # noqa: E402
from evaluation.readback import RigReader, adopted_skin, skin_leg_radii  # noqa: E402
from evaluation.scene import addon_state, read_surface  # noqa: E402


def series(rec: Recording, bvh) -> dict[str, list[float]]:
    """Per-frame curves for the plots: feet within 0.03 S of the surface, planted-foot and body speed (S/s)."""
    n, span = rec.frames, rec.span
    feet = rec.leg_joints[:, :, FOOT]
    gap = surface_distance(bvh, feet.reshape(-1, 3)).reshape(n, feet.shape[1]) / span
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
    surfaces = job.get("surfaces") or [job["surface_collection"]] * len(job["rigs"])
    bvhs, tris = {}, []
    for name in dict.fromkeys(surfaces):
        verts, tris_one = read_surface(bpy.data.collections[name])
        bvhs[name] = BVHTree.FromPolygons(verts.tolist(), tris_one.tolist(), all_triangles=True)
        tris.append(tris_one)
    t_open = time.perf_counter()
    readers = [RigReader(scene.objects[name]) for name in job["rigs"]]
    ends = job.get("frame_ends") or [job["frame_end"]] * len(readers)
    keyed = [r.rig.animation_data is not None and r.rig.animation_data.action is not None for r in readers]
    for frame in range(job["frame_start"], max(ends) + 1):
        scene.frame_set(frame)
        for reader, end in zip(readers, ends, strict=True):
            if frame <= end:
                reader.read()
    t_read = time.perf_counter()
    fps = scene.render.fps / scene.render.fps_base
    result, arrays = {"addon": state, "keyed": keyed, "rigs": {}}, {}
    for k, (reader, target, surface) in enumerate(zip(readers, job["targets"], surfaces, strict=True)):
        rec = reader.recording(fps, target)
        bvh = bvhs[surface]
        skin = adopted_skin(reader.rig)  # an adopted rig's legs are as thick as its own skin
        fig = walk_figures(rec, bvh, leg_radii=None if skin is None else skin_leg_radii(reader.rig, skin))
        result["rigs"][reader.rig.name] = {
            "figures": fig, "failures": check_issue_targets(fig),
            "gait": gait_figures(rec.contact, fps) if rec.contact.shape[1] == len(LEGS) else None,
            "series": series(rec, bvh) if job.get("series", True) else None}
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
    result["triangles"] = int(sum(len(t) for t in tris))
    if job.get("out_npz"):
        np.savez_compressed(job["out_npz"], **arrays)
    pathlib.Path(job["out_json"]).write_text(json.dumps(result, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
