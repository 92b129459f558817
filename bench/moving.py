"""Moving and deforming surfaces (issue #15): the scenes, built with Blender's own tools, and their cost.

The four scenes of the issue, each a surface collection ``Moving`` with one spider wandering on it: a turntable
spinning at 30 deg/s, a box sliding and tilting, an arm (a tube bent by an armature) that lifts, a plane with a
Wave modifier; and a floor whose shape key raises a hill under the spider. ``tests/test_moving.py`` bakes them
and measures the keys; :func:`main` times the bakes (the surface sampled and the records carried frame by frame)
against the same walk on the surface held still, and crowds on two of them.

Usage: ``make zip; .venv/bin/python -m bench.moving [--frames 96] [--repeat 3]`` (one JSON line per scene: the
bake's and the preview's cost moving and held still, see :func:`measure`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import statistics
import sys
import tempfile
import time

if __name__ == "__main__":  # run as a script: an isolated user folder for the installed zip
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="arachnid-bench-user-"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
ADDON_MODULE = "bl_ext.user_default.arachnid"

COLLECTION = "Moving"
SPAN = 0.25
FPS = 24


def _collection():
    coll = bpy.data.collections.new(COLLECTION)
    bpy.context.scene.collection.children.link(coll)
    return coll


def _mesh(name: str, verts, faces, coll):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(map(int, f)) for f in faces])
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    coll.objects.link(obj)
    return obj


def _key(owner, path: str, frame: int) -> None:
    """A linear key (a steady spin, a steady slide) on ``owner``'s ``path`` at ``frame``."""
    edit = bpy.context.preferences.edit
    keep, edit.keyframe_new_interpolation_type = edit.keyframe_new_interpolation_type, "LINEAR"
    try:
        owner.keyframe_insert(path, frame=frame)
    finally:
        edit.keyframe_new_interpolation_type = keep


def _spider(location, **settings):
    bpy.context.scene.cursor.location = location
    assert bpy.ops.arachnid.spider_add(span=SPAN) == {"FINISHED"}
    rig = bpy.context.active_object
    rig.arachnid.surface = bpy.data.collections[COLLECTION]
    rig.arachnid.pause = False
    for key, value in settings.items():
        setattr(rig.arachnid, key, value)
    return rig


def turntable(frames: int):
    """A disc of radius 1.2 m turning about +Z at 30 deg/s (linear keys), a spider near its middle."""
    coll = _collection()
    n = 32
    ring = [(1.2 * math.cos(2 * math.pi * k / n), 1.2 * math.sin(2 * math.pi * k / n)) for k in range(n)]
    verts = [(x, y, 0.0) for x, y in ring] + [(x, y, -0.1) for x, y in ring]
    faces = [tuple(range(n)), tuple(range(2 * n - 1, n - 1, -1))]
    faces += [(k, k + n, (k + 1) % n + n, (k + 1) % n) for k in range(n)]
    table = _mesh("Turntable", verts, faces, coll)
    _key(table, "rotation_euler", 1)
    table.rotation_euler.z = math.radians(30.0) * frames / FPS
    _key(table, "rotation_euler", 1 + frames)
    return _spider((0.3, -0.2, 0.0), seed=3), table


def sliding_box(frames: int):
    """A 2.4 x 2.4 x 0.3 m box sliding 0.6 m along +X while it tilts 15 deg about Y and 10 deg about X."""
    coll = _collection()
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    box = bpy.context.active_object
    box.name = "Box"
    box.data.transform(Matrix.Diagonal((2.4, 2.4, 0.3, 1.0)) @ Matrix.Translation((0.0, 0.0, -0.5)))
    for c in list(box.users_collection):
        c.objects.unlink(box)
    coll.objects.link(box)
    _key(box, "location", 1)
    _key(box, "rotation_euler", 1)
    box.location = (0.6, 0.0, 0.2)
    box.rotation_euler = (math.radians(10.0), math.radians(15.0), 0.0)
    _key(box, "location", 1 + frames)
    _key(box, "rotation_euler", 1 + frames)
    return _spider((0.0, 0.0, 0.0), seed=1), box


def lifting_arm(frames: int, rings: int = 41, segments: int = 20, radius: float = 0.3, length: float = 3.0):
    """An arm: a closed tube along X (radius 0.3 m, 3 m) skinned to two bones meeting at x = 0; the forearm
    (x > 0) lifts 45 deg over the walk. A spider on top, just past the elbow."""
    coll = _collection()
    xs = np.linspace(-length / 2, length / 2, rings)
    verts = [(x, radius * math.cos(2 * math.pi * k / segments), radius * math.sin(2 * math.pi * k / segments))
             for x in xs for k in range(segments)]
    faces = [(i * segments + k, i * segments + (k + 1) % segments, (i + 1) * segments + (k + 1) % segments,
              (i + 1) * segments + k) for i in range(rings - 1) for k in range(segments)]
    faces += [tuple(range(segments - 1, -1, -1)), tuple(range((rings - 1) * segments, rings * segments))]
    arm = _mesh("Arm", verts, faces, coll)
    data = bpy.data.armatures.new("Skeleton")
    rig = bpy.data.objects.new("Skeleton", data)
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    upper = data.edit_bones.new("upper")
    upper.head, upper.tail = (-length / 2, 0.0, 0.0), (0.0, 0.0, 0.0)
    fore = data.edit_bones.new("fore")
    fore.head, fore.tail = (0.0, 0.0, 0.0), (length / 2, 0.0, 0.0)
    fore.parent = upper
    bpy.ops.object.mode_set(mode="OBJECT")
    groups = {name: arm.vertex_groups.new(name=name) for name in ("upper", "fore")}
    blend = 0.35  # the elbow bends smoothly over this length either side of the joint
    for i, v in enumerate(arm.data.vertices):
        w = min(max((v.co.x + blend) / (2 * blend), 0.0), 1.0)
        w = w * w * (3 - 2 * w)
        groups["fore"].add([i], w, "REPLACE")
        groups["upper"].add([i], 1.0 - w, "REPLACE")
    mod = arm.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    pb = rig.pose.bones["fore"]
    pb.rotation_mode = "XYZ"
    pb.keyframe_insert("rotation_euler", frame=1)
    pb.rotation_euler.x = math.radians(45.0)  # about the bone's X: the forearm's tip rises (+Z)
    pb.keyframe_insert("rotation_euler", frame=1 + frames)
    return _spider((0.35, 0.0, radius), seed=2, body_height=1.0), arm


def wave_plane(frames: int):
    """A 3 x 3 m grid (30 x 30 quads) with a Wave modifier: rings up to 0.1 m high, 1.5 m apart, travelling
    outward from beside the spider."""
    coll = _collection()
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=30, y_subdivisions=30, size=3.0)
    plane = bpy.context.active_object
    plane.name = "Sea"
    for c in list(plane.users_collection):
        c.objects.unlink(plane)
    coll.objects.link(plane)
    wave = plane.modifiers.new("Wave", "WAVE")
    wave.height, wave.width, wave.narrowness, wave.speed = 0.1, 1.5, 1.5, 0.02
    wave.start_position_x, wave.start_position_y = -1.0, -0.5
    return _spider((0.0, 0.0, 0.0), seed=4), plane


def rising_bump(frames: int):
    """A 2.4 x 2.4 m grid (24 x 24 quads) with a shape key that raises a round hill 0.25 m high (0.45 m
    standard width) under the spider, keyed from 0 to 1 over the walk."""
    coll = _collection()
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=24, y_subdivisions=24, size=2.4)
    floor = bpy.context.active_object
    floor.name = "Floor"
    for c in list(floor.users_collection):
        c.objects.unlink(floor)
    coll.objects.link(floor)
    floor.shape_key_add(name="Basis")
    bump = floor.shape_key_add(name="Bump")
    for point in bump.data:
        x, y = point.co.x - 0.35, point.co.y
        point.co.z += 0.25 * math.exp(-(x * x + y * y) / (2 * 0.45**2))
    bump.value = 0.0
    bump.keyframe_insert("value", frame=1)
    bump.value = 1.0
    bump.keyframe_insert("value", frame=1 + frames)
    return _spider((0.1, 0.05, 0.0), seed=6), floor


SCENES = {"turntable": turntable, "sliding_box": sliding_box, "lifting_arm": lifting_arm, "wave_plane": wave_plane,
          "rising_bump": rising_bump}


#: Scenes roomy enough for a crowd: a square grid of spiders this far apart (metres) round the origin.
CROWD_SCENES = {"turntable": 0.45, "wave_plane": 0.6}


def build(name: str, frames: int, spiders: int = 1):
    """An empty scene with scene ``name`` of :data:`SCENES` over frames 1..1 + ``frames``: (rig, surface object).
    ``spiders`` > 1 (a scene of :data:`CROWD_SCENES`): that many on a square grid round the origin, the first
    one ``rig`` (see :func:`spider_rigs` for all)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, 1 + frames
    rig, obj = SCENES[name](frames)
    if spiders > 1:
        side = math.ceil(math.sqrt(spiders))
        gap = CROWD_SCENES[name]
        spots = [((i - (side - 1) / 2) * gap, (j - (side - 1) / 2) * gap) for i in range(side) for j in range(side)]
        rig.location = (*spots[0], 0.0)
        for k, (x, y) in enumerate(spots[1:spiders], start=1):
            _spider((x, y, 0.0), seed=10 + k)
    scene.frame_set(1)
    return rig, obj


def spider_rigs() -> list:
    """Every spider rig of the scene (the ones :func:`build` added)."""
    return [o for o in bpy.context.scene.objects if o.type == "ARMATURE" and o.arachnid.is_spider]


def _select(rig) -> None:
    bpy.ops.object.select_all(action="DESELECT")
    for other in spider_rigs():
        other.select_set(True)
    bpy.context.view_layer.objects.active = rig


def _bake(rig, frames: int) -> tuple[float, dict]:
    """Seconds of one bake of every spider of the scene (``rig`` active) over 1..1 + ``frames`` (caches emptied
    first) and its phase timings."""
    _addon("blender.preview").clear_caches()
    _select(rig)
    t0 = time.perf_counter()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=1 + frames) == {"FINISHED"}
    return time.perf_counter() - t0, dict(_addon("operators.bake").LAST_TIMING)


def _preview(rig, frames: int) -> float:
    """Seconds a frame of the live preview takes (every spider of the scene), stepping forward one frame at a
    time from the start."""
    scene = bpy.context.scene
    _addon("blender.preview").clear_caches()
    for other in spider_rigs():
        other.arachnid.preview = True
    scene.frame_set(1)
    t0 = time.perf_counter()
    for frame in range(2, 2 + frames):
        scene.frame_set(frame)
    return (time.perf_counter() - t0) / frames


def hold_still(obj) -> None:
    """``obj`` made a static mesh of its shape at frame 1: its animation (and its armature's) removed, its
    deforming modifiers applied, its shape keys (at 0 there) removed. The same walk on a surface that does not
    move, for comparison."""
    bpy.context.scene.frame_set(1)
    armatures = [m.object for m in obj.modifiers if m.type == "ARMATURE"]
    bpy.context.view_layer.objects.active = obj
    for m in list(obj.modifiers):
        bpy.ops.object.modifier_apply(modifier=m.name)
    for owner in (obj, *armatures):
        if owner.animation_data is not None:
            owner.animation_data_clear()
    if obj.data.shape_keys is not None:  # keyed from 0 at frame 1: the basis is the shape there
        obj.shape_key_clear()


def _addon(module: str):
    return sys.modules[f"{ADDON_MODULE}.arachnid_addon.{module}"]


def figures(rig, frames: int) -> dict:
    """The walk baked on ``rig`` measured as ``tests/test_moving.py`` measures it (``evaluation.moving``): every
    frame 1..1 + ``frames`` against the surface as that frame evaluates it (in this Blender, add-on enabled)."""
    from arachnid_addon.sim.surface import canonical_triangles
    from evaluation.moving import moving_failures, moving_figures
    from evaluation.readback import RigReader
    from evaluation.scene import read_surface

    scene = bpy.context.scene
    reader, surfaces = RigReader(rig), []
    for frame in range(1, 2 + frames):
        scene.frame_set(frame)
        reader.read()
        verts, tris = read_surface(bpy.data.collections[COLLECTION], leave_out=[rig])
        surfaces.append((verts, canonical_triangles(tris)))
    fig = moving_figures(reader.recording(FPS), surfaces)
    return {**fig, "failures": moving_failures(fig)}


def _worst(figs: list[dict]) -> dict:
    """The worst of several spiders' :func:`figures`, figure by figure, and all their misses."""
    low = ("contact4_share", "tilt_share_30", "world_foot_travel_max_S")
    out = {k: (min if k in low else max)(f[k] for f in figs) for k, v in figs[0].items()
           if isinstance(v, (int, float)) and not isinstance(v, bool)}
    out["failures"] = [msg for f in figs for msg in f["failures"]]
    return out


def measure(name: str, frames: int, repeat: int, spiders: int = 1) -> dict:
    """Bake and preview cost of scene ``name`` moving and held still with ``spiders`` spiders (median of
    ``repeat`` bakes, ms per spider-frame; the spider-frames are the frames baked, 1 + ``frames``, times the
    spiders; the preview per frame), and the moving walk's figures (the worst spider's)."""
    rows: dict = {"scene": name if spiders == 1 else f"{name} x{spiders}", "frames": 1 + frames,
                  "spiders": spiders}
    for kind in ("moving", "still"):
        bakes, carry, previews = [], [], []
        for k in range(repeat):
            rig, obj = build(name, frames, spiders)
            if kind == "still":
                hold_still(obj)
            seconds, timing = _bake(rig, frames)
            bakes.append(seconds)
            carry.append(timing.get("carry_s", 0.0))
            if k == 0:  # the same walks measured on the surface moving and held still
                rows["figures" if kind == "moving" else "still_figures"] = _worst(
                    [figures(r, frames) for r in spider_rigs()])
            rig, obj = build(name, frames, spiders)
            if kind == "still":
                hold_still(obj)
            previews.append(_preview(rig, min(frames, 48)))
        n = (1 + frames) * spiders
        rows[kind] = {"bake_ms_per_spider_frame": round(1e3 * statistics.median(bakes) / n, 3),
                      "bake_spread_ms": [round(1e3 * min(bakes) / n, 3), round(1e3 * max(bakes) / n, 3)],
                      "carry_ms_per_frame": round(1e3 * statistics.median(carry) / (1 + frames), 3),
                      "preview_ms_per_frame": round(1e3 * statistics.median(previews), 3)}
    return rows


def run_all(frames: int = 96, repeat: int = 3, names=None, log=print, crowd: int = 16) -> list[dict]:
    """:func:`measure` for every scene of :data:`SCENES` (or ``names``) with one spider, then those of
    :data:`CROWD_SCENES` with ``crowd`` spiders (0: none), logging each row as it comes."""
    rows = []
    jobs = [(name, 1) for name in names or SCENES]
    jobs += [(name, crowd) for name in CROWD_SCENES if crowd > 1 and name in (names or SCENES)]
    for name, spiders in jobs:
        rows.append(measure(name, frames, repeat, spiders))
        log(json.dumps(rows[-1]))
    return rows


def markdown(rows: list[dict]) -> list[str]:
    """The bench report's section for :func:`run_all`'s rows."""
    lines = ["## Moving and deforming surfaces (issue #15)", "",
             "Spiders wandering on each surface of `bench/moving.py` (one; `x16`: sixteen on a grid); the bake "
             "and the preview moving and with the surface held still (its animation removed, its modifiers "
             "applied at frame 1). Bake: median ms per spider-frame (spread); carrying: sampling the surface and "
             "carrying the records, ms per frame (all spiders); preview: ms per frame (all spiders). The figures "
             "are measured against the surface as each frame evaluates it, the planted feet in its own frame "
             "(the worst spider's); in brackets the same walk's on the surface held still (what the walk itself does: "
             "the carrying adds the difference).", "",
             "| scene | bake moving | of which carrying | bake still | preview moving / still | planted drift max "
             "(still) | ≥ half the feet down | inside (body frames / joints) | tilt p90 | misses |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        m, s, f = r["moving"], r["still"], r.get("figures", {})
        lines.append(f"| {r['scene']} | {m['bake_ms_per_spider_frame']:.2f} ({m['bake_spread_ms'][0]:.2f}-"
                     f"{m['bake_spread_ms'][1]:.2f}) | {m['carry_ms_per_frame']:.2f} | "
                     f"{s['bake_ms_per_spider_frame']:.2f} | {m['preview_ms_per_frame']:.2f} / "
                     f"{s['preview_ms_per_frame']:.2f} | {f.get('planted_drift_max_S', float('nan')):.4f} S "
                     f"({r.get('still_figures', {}).get('planted_drift_max_S', float('nan')):.4f} S) | "
                     f"{f.get('contact4_share', float('nan')):.0%} | {f.get('body_inside_frames')} / "
                     f"{f.get('joint_inside_share', float('nan')):.0%} | {f.get('tilt_p90_deg', float('nan')):.1f}° | "
                     f"{'; '.join(f.get('failures', [])) or 'none'} |")
    return lines + [""]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--zip", default=str(ROOT / "out" / "arachnid.zip"), help="the extension zip (make zip)")
    parser.add_argument("--frames", type=int, default=96)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--crowd", type=int, default=16, help="spiders of the crowd rows (0: none)")
    args = parser.parse_args()
    result = bpy.ops.extensions.package_install_files(filepath=args.zip, repo="user_default", enable_on_install=True)
    if result != {"FINISHED"}:
        sys.exit(f"could not install {args.zip}: {result}")
    rows = run_all(args.frames, args.repeat, args.scenes.split(","), log=lambda text: print(text, flush=True),
                   crowd=args.crowd)
    print("\n".join(markdown(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
