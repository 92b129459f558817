"""Smoke test on another Blender (CI runs it on the 4.2 LTS wheel): install the zip, add a spider, bake.

Usage: python tools/smoke.py --zip out/arachnid.zip. Exits non-zero, with the reason, on any failure.
"""

import argparse
import os
import tempfile


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--zip", required=True)
    args = parser.parse_args()
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-smoke-")
    import bpy
    import numpy as np

    print(f"Blender {bpy.app.version_string}")
    result = bpy.ops.extensions.package_install_files(filepath=os.path.abspath(args.zip), repo="user_default",
                                                      enable_on_install=True)
    assert result == {"FINISHED"}, f"install: {result}"
    assert "bl_ext.user_default.arachnid" in bpy.context.preferences.addons, "the extension is not enabled"
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=(0, 0, 0))
    bpy.context.scene.cursor.location = (0.0, 0.0, 1.0)
    assert bpy.ops.arachnid.spider_add(span=0.25) == {"FINISHED"}
    rig = bpy.context.active_object
    assert rig.arachnid.is_spider and "L1.tarsus" in rig.pose.bones
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=24) == {"FINISHED"}
    action = rig.animation_data.action
    assert action is not None and action.get("arachnid_bake") is not None, "no owned action after the bake"
    scene = bpy.context.scene
    roots = []
    for frame in (1, 24):
        scene.frame_set(frame)
        roots.append(np.array(rig.pose.bones["root"].location))
        foot = rig.matrix_world @ rig.pose.bones["L1.tarsus"].tail
        assert abs(foot.z - 1.0) < 0.05, f"frame {frame}: L1 foot at z={foot.z:.3f}, not on the cube top"
    assert np.linalg.norm(roots[1] - roots[0]) > 0.02, "the spider did not walk"
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert rig.animation_data is None or rig.animation_data.action is None
    # A keyframed target (legacy action fcurves on 4.2): the spider heads where it goes, not where it starts.
    target = bpy.data.objects.new("Target", None)
    scene.collection.objects.link(target)
    for frame, x in ((1, -0.6), (2, 0.6)):
        target.location = (x, 0.0, 1.0)
        target.keyframe_insert("location", frame=frame)
    rig.arachnid.target = target
    rig.arachnid.pause = False
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=48) == {"FINISHED"}
    scene.frame_set(48)
    body = rig.matrix_world @ rig.pose.bones["thorax"].head
    assert body.x > 0.05, f"the spider went to x={body.x:.2f}, not after the target that moved to x=0.6"
    print("2 passed, 0 failed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
