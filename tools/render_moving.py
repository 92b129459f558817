"""Render the README's picture of a spider on a lifting arm (docs/moving_arm.png).

Usage: ``python tools/render_moving.py --out out`` (after ``tools/build_zip.py --out out``). Installs the built
extension as a user would, builds ``bench/moving.py``'s arm (a tube on two bones whose forearm lifts 45 deg),
bakes the spider walking on it and renders one Cycles frame during the lift (``--frame``), with the arm as it lay
at the first frame drawn as a faint ghost so the lift shows. Prints where the body is every 8 frames.
"""

import argparse
import pathlib
import sys

import render_kit  # (tools/, beside this script)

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
    bpy = render_kit.install_addon(args.out, "arachnid-render-user-")
    from bench import moving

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
    # On the side the spider walks round to.
    render_kit.aim_camera(bpy, scene, (0.1, 2.0, 1.0), (0.45, 0.2, 0.4), lens=30)
    render_kit.add_lamp(bpy, scene, "AREA", (0.0, 1.5, 2.5), 400, size=2.0)
    render_kit.set_world(bpy, scene, 0.3)
    render_kit.cycles(scene, args.samples, (960, 540))
    scene.frame_set(args.frame)
    scene.render.filepath = args.image
    bpy.ops.render.render(write_still=True)
    print(f"rendered {args.image}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
