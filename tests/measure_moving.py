"""Measure a baked walk on a moving surface in a fresh Blender with NO add-on installed (run as a script, prints
JSON): every frame against the surface as that frame evaluates it (see ``evaluation.moving``).

Usage: python tests/measure_moving.py FILE.blend RIG FRAME_START FRAME_END SURFACE_COLLECTION
Prints RESULT{"figures": ..., "failures": [...], "addon_loaded": bool}.
"""

import json
import os
import pathlib
import sys
import tempfile

os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-no-addon-")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import bpy  # noqa: E402

from arachnid_addon.sim.surface import canonical_triangles  # noqa: E402
from evaluation.moving import moving_failures, moving_figures  # noqa: E402
from evaluation.readback import RigReader  # noqa: E402
from evaluation.scene import addon_state, read_surface  # noqa: E402


def main() -> int:
    path, rig_name, start, end, coll_name = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    rig = scene.objects[rig_name]
    state = addon_state()
    loaded = bool(state["addons"] or state["settings_registered"] or state["handlers"])
    reader = RigReader(rig)
    surfaces = []
    for frame in range(start, end + 1):
        scene.frame_set(frame)
        reader.read()
        verts, tris = read_surface(bpy.data.collections[coll_name], leave_out=[rig])
        surfaces.append((verts, canonical_triangles(tris)))
    rec = reader.recording(scene.render.fps / scene.render.fps_base)
    fig = moving_figures(rec, surfaces)
    print("RESULT" + json.dumps({"figures": fig, "failures": moving_failures(fig), "addon_loaded": loaded},
                                default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
