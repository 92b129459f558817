"""Measure a baked walk in a fresh Blender with NO add-on installed (run as a script, prints JSON).

Usage: python tests/measure_blend.py FILE.blend RIG FRAME_START FRAME_END SURFACE_COLLECTION [TX TY TZ]
Prints {"figures": ..., "failures": [...], "addon_loaded": bool, "channels": [...]}.
"""

import json
import os
import pathlib
import sys
import tempfile

os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-no-addon-")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import bpy  # noqa: E402
from mathutils.bvhtree import BVHTree  # noqa: E402

from evaluation.metrics import check_issue_targets, walk_figures  # noqa: E402
from evaluation.readback import read_walk  # noqa: E402
from evaluation.scene import read_surface  # noqa: E402


def main() -> int:
    path, rig_name, start, end = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    coll_name = sys.argv[5]
    target = [float(v) for v in sys.argv[6:9]] if len(sys.argv) > 8 else None
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    rig = scene.objects[rig_name]
    loaded = any("arachnid" in key for key in bpy.context.preferences.addons.keys())  # noqa: SIM118
    verts, tris = read_surface(bpy.data.collections[coll_name], leave_out=[rig])
    bvh = BVHTree.FromPolygons(verts.tolist(), tris.tolist(), all_triangles=True)
    rec = read_walk(scene, rig, range(start, end + 1), target)
    fig = walk_figures(rec, bvh)
    channels = []
    for frame in (start, (start + end) // 2, end):
        scene.frame_set(frame)
        channels.append([list(rig.pose.bones[name].matrix_basis.to_quaternion())
                         for name in ("root", "L1.femur", "R4.tarsus", "abdomen")])
    print("RESULT" + json.dumps({"figures": fig, "failures": check_issue_targets(fig), "addon_loaded": loaded,
                                 "channels": channels}, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
