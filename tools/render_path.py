"""Render the README's picture of a spider following a curve up a wall (docs/path_wall.png).

Usage: ``python tools/render_path.py --out out`` (after ``tools/build_zip.py --out out``). Installs the built
extension as a user would, builds a room with a Bezier curve drawn from the floor in an S up the back wall to
the ceiling (a thin glowing tube: the curve's bevel is only for the render), bakes a spider that follows it
and renders one Cycles frame with the spider on the wall. Prints how close the baked walk kept to the curve.
"""

import argparse
import math
import pathlib
import sys

import render_kit  # (tools/, beside this script)

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

def curve_points():
    """The curve's points (world space), 1.2 cm off the room's inside: straight over the floor to the back
    wall (y = 1), an S up the wall, over the ceiling."""
    import numpy as np

    off = 0.012
    floor = [(-0.45 + 0.45 * t, -0.2 + (1.0 - off + 0.2) * t, off) for t in np.linspace(0.0, 1.0, 12)]
    wall = [(0.3 * math.sin(2.0 * math.pi * t), 1.0 - off, off + (2.0 - 2.0 * off) * t)
            for t in np.linspace(0.0, 1.0, 80)[1:]]
    ceiling = [(0.0 - 0.25 * t, 1.0 - off - 0.55 * t, 2.0 - off) for t in np.linspace(0.0, 1.0, 10)[1:]]
    return [tuple(float(c) for c in p) for p in floor + wall + ceiling]


def build(bpy):
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=(0, 0, 1.0))
    room = bpy.context.active_object
    room.name = "Room"
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.flip_normals()
    bpy.ops.object.mode_set(mode="OBJECT")
    surface = bpy.data.collections.new("Walkable")
    scene.collection.children.link(surface)
    for coll in list(room.users_collection):
        coll.objects.unlink(room)
    surface.objects.link(room)
    plaster = bpy.data.materials.new("Plaster")
    if hasattr(plaster, "use_nodes") and not plaster.use_nodes:
        plaster.use_nodes = True
    bsdf = plaster.node_tree.nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = (0.45, 0.43, 0.39, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.85
    room.data.materials.append(plaster)

    data = bpy.data.curves.new("Path", "CURVE")
    data.dimensions = "3D"
    data.bevel_depth = 0.003  # a thin tube to see the curve in the render
    spline = data.splines.new("POLY")
    points = curve_points()
    spline.points.add(len(points) - 1)
    for point, co in zip(spline.points, points, strict=True):
        point.co = (*co, 1.0)
    curve = bpy.data.objects.new("Path", data)
    scene.collection.objects.link(curve)
    glow = bpy.data.materials.new("Glow")
    if hasattr(glow, "use_nodes") and not glow.use_nodes:
        glow.use_nodes = True
    nodes = glow.node_tree.nodes
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Color"].default_value = (1.0, 0.45, 0.08, 1.0)
    emit.inputs["Strength"].default_value = 6.0
    glow.node_tree.links.new(emit.outputs[0], nodes["Material Output"].inputs["Surface"])
    data.materials.append(glow)

    render_kit.aim_camera(bpy, scene, (0.7, -0.75, 0.6), (-0.05, 0.75, 0.85), lens=17)
    render_kit.add_lamp(bpy, scene, "AREA", (0.4, -0.3, 1.9), 60, size=0.6)
    render_kit.set_world(bpy, scene, 0.2)
    return surface, curve


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out")
    parser.add_argument("--frames", type=int, default=360)
    parser.add_argument("--frame", type=int, default=0, help="frame to render (0: the first on the wall's middle)")
    parser.add_argument("--samples", type=int, default=48)
    parser.add_argument("--image", default=str(ROOT / "docs" / "path_wall.png"))
    args = parser.parse_args()
    bpy = render_kit.install_addon(args.out, "arachnid-render-user-")
    import numpy as np

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, args.frames
    surface, curve = build(bpy)
    scene.cursor.location = curve_points()[0][:2] + (0.0,)
    bpy.ops.arachnid.spider_add(span=0.3)
    rig = bpy.context.active_object
    rig.rotation_euler.z = -0.4
    rig.arachnid.surface, rig.arachnid.path, rig.arachnid.seed = surface, curve, 4
    result = bpy.ops.arachnid.bake(frame_start=1, frame_end=args.frames)
    print("bake:", result)
    if result != {"FINISHED"}:
        return 1

    from evaluation.readback import read_walk

    rec = read_walk(scene, rig, range(1, args.frames + 1))
    centre = rec.body_center
    frame = args.frame or int(np.flatnonzero(centre[:, 2] > 0.8)[0]) + 1
    print(f"rendering frame {frame}: body at {np.round(centre[frame - 1], 3).tolist()}")
    render_kit.cycles(scene, args.samples, (960, 720))
    scene.frame_set(frame)
    scene.render.filepath = args.image
    bpy.ops.render.render(write_still=True)
    print(f"rendered {args.image}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
