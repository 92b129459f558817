"""Measure a baked directed walk (a path, waypoints) in a fresh Blender with NO add-on installed (run as a
script, prints JSON after RESULT).

Usage: python tests/measure_direct.py FILE.blend RIG FRAME_START FRAME_END SURFACE_COLLECTION
Prints {"figures": ..., "failures": [...], "addon_loaded": bool, "ground": [[x, y, z], ...] (the body
centre's nearest surface point on each frame), "centres": [...] (the body centre), "contact": [[bool per leg],
...] (feet planted), "span": S}.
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

from evaluation.metrics import check_issue_targets, nearest_surface, walk_figures  # noqa: E402
from evaluation.readback import read_walk  # noqa: E402
from evaluation.scene import addon_state, read_surface  # noqa: E402


def main() -> int:
    path, rig_name, start, end, coll_name = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    rig = scene.objects[rig_name]
    state = addon_state()
    verts, tris = read_surface(bpy.data.collections[coll_name], leave_out=[rig])
    bvh = BVHTree.FromPolygons(verts.tolist(), tris.tolist(), all_triangles=True)
    rec = read_walk(scene, rig, range(start, end + 1))
    fig = walk_figures(rec, bvh)
    ground = nearest_surface(bvh, rec.body_center)[0]
    print("RESULT" + json.dumps({"figures": fig, "failures": check_issue_targets(fig),
                                 "addon_loaded": bool(state["addons"] or state["settings_registered"]
                                                      or state["handlers"]),
                                 "ground": ground.tolist(), "centres": rec.body_center.tolist(),
                                 "contact": rec.contact.tolist(),
                                 "span": rec.span}, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
