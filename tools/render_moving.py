"""Render the README's picture of a spider on a lifting arm (docs/moving_arm.png).

Usage: ``python tools/render_moving.py --out out`` (after ``tools/build_zip.py --out out``). Installs the built
extension as a user would, builds ``bench/moving.py``'s arm (a tube on two bones whose forearm lifts 45 deg),
bakes the spider walking on it and renders one Cycles frame during the lift (``--frame``), with the arm as it lay
at the first frame drawn as a faint ghost so the lift shows. Prints where the body is every 8 frames.
"""

import argparse
import math
import os
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _material(bpy, name, colour, alpha=1.0):
    mat = bpy.data.materials.new(name)
    if hasattr(mat, "use_nodes") and not mat.use_nodes:
        mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.6
    bsdf.inputs["Alpha"].default_value = alpha
    return mat


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out")
    parser.add_argument("--frames", type=int, default=96)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--frame", type=int, default=73, help="the frame rendered")
    parser.add_argument("--image", default=str(ROOT / "docs" / "moving_arm.png"))
    args = parser.parse_args()
    zip_path = ROOT / args.out / "arachnid.zip"
    if not zip_path.exists():
        sys.exit(f"{zip_path} is missing: build it first (python tools/build_zip.py --out {args.out})")
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-render-user-")
    import bpy

    from bench import moving

    bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default", enable_on_install=True)
    rig, arm = moving.build("lifting_arm", args.frames)
    scene = bpy.context.scene
    arm.data.materials.append(_material(bpy, "Skin", (0.75, 0.55, 0.45)))
    ghost = bpy.data.objects.new("Arm at frame 1", arm.data.copy())  # the arm as it lay at the start
    ghost.scale = (1.0, 0.97, 0.97)  # inside the arm where the two agree
    ghost.data.materials.clear()
    ghost.data.materials.append(_material(bpy, "Ghost", (0.5, 0.6, 0.8), alpha=0.25))
    scene.collection.objects.link(ghost)
    bpy.ops.object.select_all(action="DESELECT")
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    result = bpy.ops.arachnid.bake(frame_start=1, frame_end=1 + args.frames)
    print("bake:", result)
    if result != {"FINISHED"}:
        return 1
    from evaluation.readback import read_walk

    rec = read_walk(scene, rig, range(1, 2 + args.frames))
    for k in range(0, len(rec.body_center), 8):
        print("frame", 1 + k, "body", [round(float(c), 3) for c in rec.body_center[k]],
              "up", [round(float(c), 2) for c in rec.body_up[k]])
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = 30
    cam.location = (0.1, 2.0, 1.0)  # on the side the spider walks round to
    scene.collection.objects.link(cam)
    scene.camera = cam
    look = (0.45, 0.2, 0.4)
    d = [a - b for a, b in zip(look, cam.location, strict=True)]
    cam.rotation_euler = (math.pi / 2 + math.atan2(d[2], math.hypot(d[0], d[1])), 0.0,
                          math.atan2(d[1], d[0]) - math.pi / 2)
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", type="AREA"))
    lamp.data.energy, lamp.data.size = 400, 2.0
    lamp.location = (0.0, 1.5, 2.5)
    scene.collection.objects.link(lamp)
    world = bpy.data.worlds.new("World")
    if not world.use_nodes:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.3
    scene.world = world
    scene.render.engine = "CYCLES"
    scene.cycles.samples = args.samples
    scene.cycles.use_denoising = True
    scene.render.resolution_x, scene.render.resolution_y = 960, 540
    scene.render.image_settings.file_format = "PNG"
    scene.frame_set(args.frame)
    scene.render.filepath = args.image
    bpy.ops.render.render(write_still=True)
    print(f"rendered {args.image}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
