"""Measure the baked walks of a saved .blend in a Blender where Arachnid is NOT installed, then render a still.

Run as a script by ``bench/run.py``: ``python bench/measure_blend.py JOB.json``. The job names the .blend,
the surface collection, the rigs with their targets, the frame range and the still to render. Writes
``out_json`` (figures per rig, per-frame series, timings, whether any part of the add-on was loaded) and
``out_npz`` (the read-back body centres, joints and contacts, to compare with the core simulation).

The walk is read from the evaluated bones exactly as it plays (no add-on code runs): the surface with this
script's own reader, the figures with ``arachnid_addon.sim.metrics`` (pure numpy and mathutils).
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

from arachnid_addon.sim.metrics import FOOT, Recording, check_issue_targets, surface_distance, walk_figures  # noqa: E402
from arachnid_addon.sim.skeleton import LEG_NAMES, SEGMENT_NAMES, build_skeleton  # noqa: E402
from bench.gait import gait_figures  # noqa: E402


def addon_state() -> dict:
    """Traces of Arachnid in this Blender: enabled add-ons, the registered settings, its frame handler."""
    return {
        "addons": [a.module for a in bpy.context.preferences.addons if "arachnid" in a.module],
        "settings_registered": hasattr(bpy.types.Object, "arachnid"),
        "handlers": [getattr(f, "__name__", "") for f in bpy.app.handlers.frame_change_pre
                     if "arachnid" in getattr(f, "__name__", "")],
    }


def read_surface(collection) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices and triangles of the evaluated meshes of ``collection`` (spiders left out)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    verts, tris, offset = [], [], 0
    for obj in collection.all_objects:
        if obj.type != "MESH":
            continue
        ev = obj.evaluated_get(depsgraph)
        mesh = ev.to_mesh()
        mesh.calc_loop_triangles()
        co = np.empty(3 * len(mesh.vertices))
        mesh.vertices.foreach_get("co", co)
        tri = np.empty(3 * len(mesh.loop_triangles), dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", tri)
        m = np.array(ev.matrix_world)
        verts.append(co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3])
        tris.append(tri.reshape(-1, 3) + offset)
        offset += len(mesh.vertices)
        ev.to_mesh_clear()
    return np.concatenate(verts), np.concatenate(tris)


class RigReader:
    """Reads one rig's walk frame by frame from its evaluated pose (bones named as in the INTERFACE)."""

    def __init__(self, rig):
        raw = rig.get("arachnid", {})
        species = raw.get("species", 0)
        species = ("huntsman", "wolf")[species] if isinstance(species, int) and species < 2 else "huntsman"
        self.rig = rig
        self.span_local = float(raw.get("span", 0.25))
        skel = build_skeleton(self.span_local, species)
        self.points = np.c_[skel.body_points(), np.ones(len(skel.body_points()))]
        self.on_abdomen = skel.body_points()[:, 1] < skel.pedicel_y
        bones = rig.data.bones
        self.rest_inv = {n: np.linalg.inv(np.array(bones[n].matrix_local)) for n in ("thorax", "abdomen")}
        self.scale = float(np.cbrt(abs(np.linalg.det(np.array(rig.matrix_world)[:3, :3]))))
        self.frames: dict[str, list] = {k: [] for k in ("centre", "up", "forward", "body", "joints", "contact")}

    def read(self) -> None:
        rig, out = self.rig, self.frames
        mw = np.array(rig.matrix_world)
        pose = rig.pose.bones
        thorax = mw @ np.array(pose["thorax"].matrix)
        abdomen = mw @ np.array(pose["abdomen"].matrix)
        head, tail = np.array(pose["thorax"].head), np.array(pose["thorax"].tail)
        out["centre"].append((mw @ np.append(0.5 * (head + tail), 1.0))[:3])
        out["up"].append(thorax[:3, 2] / np.linalg.norm(thorax[:3, 2]))
        out["forward"].append(thorax[:3, 1] / np.linalg.norm(thorax[:3, 1]))
        body_t = (self.points @ (thorax @ self.rest_inv["thorax"]).T)[:, :3]
        body_a = (self.points @ (abdomen @ self.rest_inv["abdomen"]).T)[:, :3]
        out["body"].append(np.where(self.on_abdomen[:, None], body_a, body_t))
        legs = []
        for name in LEG_NAMES:
            chain = [np.array(pose[f"{name}.{seg}"].head) for seg in SEGMENT_NAMES]
            chain.append(np.array(pose[f"{name}.tarsus"].tail))
            legs.append((np.c_[np.array(chain), np.ones(6)] @ mw.T)[:, :3])
        out["joints"].append(legs)
        out["contact"].append([float(rig.get(f"contact_{name}", 1.0)) > 0.5 for name in LEG_NAMES])

    def recording(self, fps: float, target) -> Recording:
        f = self.frames
        return Recording(body_center=np.array(f["centre"]), body_up=np.array(f["up"]),
                         body_forward=np.array(f["forward"]), body_points=np.array(f["body"]),
                         leg_joints=np.array(f["joints"]), contact=np.array(f["contact"]),
                         span=self.span_local * self.scale, fps=fps,
                         target=None if target is None else np.asarray(target, float))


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
