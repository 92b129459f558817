"""Bake three tied starts through the installed add-on and print a digest of every key (run as a script).

Usage: python tests/bake_digest.py ZIP. Scenes: a UV sphere from its pole, a cube from a corner, a grid from a
vertex; each spider wanders 48 frames. Prints one line per scene: its name and a hash of all keyframes.
"""

import hashlib
import os
import sys
import tempfile

os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-digest-")

import bpy  # noqa: E402
import numpy as np  # noqa: E402


def fcurves(rig):
    anim = rig.animation_data
    if hasattr(anim.action, "layers"):
        from bpy_extras import anim_utils

        return anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot).fcurves
    return anim.action.fcurves


def bake(name, add_mesh, start):
    bpy.ops.wm.read_homefile(use_empty=True)
    add_mesh()
    bpy.context.scene.cursor.location = start
    bpy.ops.arachnid.spider_add(span=0.25)
    rig = bpy.context.active_object
    rig.arachnid.seed = 1
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=48) == {"FINISHED"}
    h = hashlib.sha256()
    for fc in sorted(fcurves(rig), key=lambda f: (f.data_path, f.array_index)):
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        h.update(f"{fc.data_path}[{fc.array_index}]".encode() + co.tobytes())
    print("DIGEST", name, h.hexdigest()[:20])


def main() -> int:
    result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default",
                                                      enable_on_install=True)
    assert result == {"FINISHED"}
    bake("sphere_pole", lambda: bpy.ops.mesh.primitive_uv_sphere_add(radius=0.6, segments=48, ring_count=24),
         (0.0, 0.0, 0.6))
    bake("cube_corner", lambda: bpy.ops.mesh.primitive_cube_add(size=1.0), (0.5, 0.5, 0.5))
    bake("grid_vertex", lambda: bpy.ops.mesh.primitive_grid_add(x_subdivisions=20, y_subdivisions=20, size=2.0),
         (0.0, 0.0, 0.0))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
