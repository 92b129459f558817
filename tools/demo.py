"""The demo: install the built extension as a user would, build a scene, bake spiders, render frames.

Usage: ``python tools/demo.py --out out`` (after ``tools/build_zip.py``). Writes ``out/demo/demo.blend``
and PNG frames ``out/demo/frame_####.png``; prints what it measured.
"""

import argparse
import pathlib
import time

import render_kit  # (tools/, beside this script)

ROOT = pathlib.Path(__file__).resolve().parent.parent


def build_scene(bpy):
    """A room (walls and ceiling, normals inward) with a box and a ball on the floor; a target on the ceiling."""
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=(0, 0, 1.0))
    room = bpy.context.active_object
    room.name = "Room"
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.flip_normals()
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(0.3, 0.35, 0.25))
    box = bpy.context.active_object
    box.name = "Box"
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.3, location=(-0.5, 0.45, 0.3))
    ball = bpy.context.active_object
    ball.name = "Ball"
    bpy.ops.object.shade_smooth()
    surface = bpy.data.collections.new("Walkable")
    scene.collection.children.link(surface)
    for obj in (room, box, ball):
        for coll in list(obj.users_collection):
            coll.objects.unlink(obj)
        surface.objects.link(obj)
    mat = bpy.data.materials.new("Plaster")
    if hasattr(mat, "use_nodes") and not mat.use_nodes:
        mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = (0.42, 0.40, 0.36, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.8
    for obj in (room, box, ball):
        obj.data.materials.append(mat)
    target = bpy.data.objects.new("Ceiling Target", None)
    target.location = (-0.3, 0.5, 2.0)
    scene.collection.objects.link(target)
    return surface, target, box


def add_camera_and_light(bpy, scene):
    render_kit.aim_camera(bpy, scene, (0.85, -0.9, 0.75), (-0.05, 0.3, 0.55), lens=20)
    render_kit.add_lamp(bpy, scene, "POINT", (0.3, -0.5, 1.7), 45, shadow_soft_size=0.15)
    render_kit.set_world(bpy, scene, 0.15)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out")
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--render", default="1,60,120,180,240", help="frames to render (comma separated)")
    parser.add_argument("--samples", type=int, default=16)
    args = parser.parse_args()
    out = (ROOT / args.out / "demo").resolve()
    out.mkdir(parents=True, exist_ok=True)
    bpy = render_kit.install_addon(args.out, "arachnid-demo-user-")
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, args.frames
    surface, target, box = build_scene(bpy)
    add_camera_and_light(bpy, scene)

    spiders = []
    for location, heading, settings in (
        ((-0.1, -0.35, 0.0), 0.3, {"target": target, "seed": 1}),
        ((0.3, 0.35, 0.5), 2.2, {"target": None, "seed": 7, "speed": 0.15}),
    ):
        scene.cursor.location = location
        bpy.ops.arachnid.spider_add(span=0.25)
        rig = bpy.context.active_object
        rig.rotation_euler = (0.0, 0.0, heading)
        rig.arachnid.surface = surface
        for key, value in settings.items():
            setattr(rig.arachnid, key, value)
        spiders.append(rig)
    bpy.ops.object.select_all(action="DESELECT")
    for rig in spiders:
        rig.select_set(True)
    bpy.context.view_layer.objects.active = spiders[0]
    t0 = time.perf_counter()
    result = bpy.ops.arachnid.bake(frame_start=1, frame_end=args.frames)
    bake_s = time.perf_counter() - t0
    print(f"bake: {result} {len(spiders)} spiders x {args.frames} frames in {bake_s:.1f} s")
    blend = out / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))

    render_kit.cycles(scene, args.samples, (640, 480))
    for frame in [int(f) for f in args.render.split(",") if f.strip()]:
        scene.frame_set(frame)
        scene.render.filepath = str(out / f"frame_{frame:04d}.png")
        bpy.ops.render.render(write_still=True)
        print(f"rendered {scene.render.filepath}")
    print(f"demo scene: {blend}")
    return 0 if result == {"FINISHED"} else 1


if __name__ == "__main__":
    raise SystemExit(main())
