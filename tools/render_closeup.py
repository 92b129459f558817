"""Render close-ups of a spider's legs where feet gather (issue #12): inside a sphere and beside a box on a floor.

Usage: ``python tools/render_closeup.py --out out`` (after ``tools/build_zip.py --out out``). Installs the built
extension as a user would, builds the test scenes ``sphere_inside`` and ``floor_box`` (``--scenes``: any of
``tests/scenes.py``) at
S = 0.25 m as meshes, bakes a spider (``--species``) walking to each scene's target, and renders Cycles frames
with the camera a span or so from the body, aimed at it (``docs/closeup_<scene>_<frame>.png`` unless ``--dir``).
Prints the walk's leg-clearance figures (``evaluation.metrics.walk_figures`` on the baked keys).
"""

import argparse
import pathlib
import sys

import render_kit  # (tools/, beside this script)

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SPAN = 0.25


def _mesh(bpy, name, scene_def, colour):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(scene_def.vertices.tolist(), [], scene_def.triangles.tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    mat = bpy.data.materials.new(name)
    if hasattr(mat, "use_nodes") and not mat.use_nodes:
        mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*colour, 1.0)
    mesh.materials.append(mat)
    return obj


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out")
    parser.add_argument("--species", default="huntsman")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--render", default="60,120", help="frames to render (comma separated)")
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--dir", default=str(ROOT / "docs"))
    parser.add_argument("--scenes", default="sphere_inside,floor_box", help="test scenes (comma separated)")
    args = parser.parse_args()
    frames = [int(f) for f in args.render.split(",") if f.strip()]
    if not all(1 <= f <= args.frames for f in frames):
        parser.error(f"--render frames must lie in 1..{args.frames} (--frames)")
    bpy = render_kit.install_addon(args.out, "arachnid-closeup-user-")
    import numpy as np

    from evaluation.metrics import walk_figures
    from evaluation.readback import read_walk
    from tests import scenes as test_scenes

    for name in [n.strip() for n in args.scenes.split(",") if n.strip()]:
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        scene.frame_start, scene.frame_end = 1, args.frames
        sc = next(s for s in test_scenes.all_scenes(SPAN) if s.name == name)
        surface = _mesh(bpy, name, sc, (0.30, 0.33, 0.36))
        target = bpy.data.objects.new("Target", None)
        target.location = sc.target.tolist()
        scene.collection.objects.link(target)
        scene.cursor.location = sc.start.tolist()
        bpy.ops.arachnid.spider_add(span=SPAN, species=args.species)
        rig = bpy.context.active_object
        rig.arachnid.target = target
        result = bpy.ops.arachnid.bake(frame_start=1, frame_end=args.frames)
        print(name, "bake:", result)
        if result != {"FINISHED"}:
            return 1
        rec = read_walk(scene, rig, range(1, args.frames + 1))
        bvh = surface_bvh(surface)
        fig = walk_figures(rec, bvh)
        print(name, {k: fig.get(k) for k in ("legs_touching_share", "leg_clearance_min_spans",
                                              "leg_clearance_min_bones", "neighbour_swing_frames",
                                              "leg_body_through_share", "slip_ratio", "max_foot_depth_S")})
        render_kit.set_world(bpy, scene, 0.4)
        render_kit.cycles(scene, args.samples, (800, 600))
        for frame in frames:
            body = np.asarray(rec.body_center[frame - 1])
            up = np.asarray(rec.body_up[frame - 1])
            side = np.cross(up, [0.0, 0.0, 1.0]) if abs(up[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
            side /= np.linalg.norm(side)
            eye = body + (0.45 * up + 1.0 * side) * SPAN * 1.5
            if bvh.ray_cast(body.tolist(), (eye - body).tolist(), float(np.linalg.norm(eye - body)))[0] is not None:
                eye = body + (0.45 * up - 1.0 * side) * SPAN * 1.5  # the other side: that one is behind a wall
            scene.frame_set(frame)
            for ob in [o for o in scene.objects if o.type in ("CAMERA", "LIGHT")]:
                bpy.data.objects.remove(ob)
            render_kit.aim_camera(bpy, scene, tuple(eye), tuple(body), lens=40)
            render_kit.add_lamp(bpy, scene, "POINT", tuple(body + up * SPAN * 2.0 + side * SPAN), 60.0)
            scene.render.filepath = str(pathlib.Path(args.dir) / f"closeup_{name}_{frame}.png")
            bpy.ops.render.render(write_still=True)
            print("rendered", scene.render.filepath)
    return 0


def surface_bvh(obj):
    """A BVH of ``obj``'s mesh in world space (for the walk figures)."""
    from mathutils.bvhtree import BVHTree

    mesh = obj.data
    verts = [obj.matrix_world @ v.co for v in mesh.vertices]
    return BVHTree.FromPolygons(verts, [tuple(p.vertices) for p in mesh.polygons])


if __name__ == "__main__":
    raise SystemExit(main())
