"""Measure the baked walks of adopted rigs in a fresh Blender with NO add-on installed (run as a script).

Usage: python tests/measure_adopted.py FILE.blend SPEC.json OUT.json

SPEC.json is a list of walks, one per rig in the file::

    {"rig": name, "collection": surface collection, "start": int, "end": int, "target": [x, y, z] or null,
     "skin": mesh object, "feet": [the legs' last bones], "channels": [bone names], "span": metres}

OUT.json gets ``{"addon": evaluation.scene.addon_state(), "walks": {rig: {...}}}``, per walk: ``figures`` and
their ``failures`` against the issue's targets (``check_issue_targets``); ``skin_tip_S`` and ``skin_group_S``, the
largest distance (in S, over several frames) from a foot-tip vertex of the deformed skin to the foot bone's
tail and from any vertex of a foot's group to where the bone carries it; ``channels``, the ``matrix_basis`` of
the listed bones at the first, middle and last frame; ``contacts``, the rig's ``contact_*`` properties, and
``contact_swings``, how many leg-frames they mark as swinging; ``read_span``, the span the read-back found;
``leg_radii_S``, the skin's leg bone radii (:func:`evaluation.readback.skin_leg_radii`) the leg clearance figures
are measured with.
A walk that cannot be read gets ``{"error": traceback}`` instead; the others are still measured. The walks are
read with the listed skins hidden (bones need no deformed mesh, and a detailed skin costs most of a frame change).
"""

import contextlib
import json
import os
import pathlib
import sys
import tempfile
import traceback

os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-no-addon-")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils.bvhtree import BVHTree  # noqa: E402

from evaluation.metrics import check_issue_targets, walk_figures  # noqa: E402
from evaluation.readback import read_walk, skin_leg_radii  # noqa: E402
from evaluation.scene import addon_state, read_surface  # noqa: E402
from tests.user_rigs import foot_vertices, skin_errors  # noqa: E402

#: Frames of the skin check, as fractions of the walk.
SKIN_AT = (0.0, 0.25, 0.5, 0.75, 1.0)


def channel_frames(start: int, end: int) -> tuple[int, int, int]:
    return start, (start + end) // 2, end


@contextlib.contextmanager
def hidden(objects):
    """``objects`` hidden in the viewport (not evaluated on a frame change) for the duration."""
    was = [obj.hide_viewport for obj in objects]
    for obj in objects:
        obj.hide_viewport = True
    try:
        yield
    finally:
        for obj, hide in zip(objects, was, strict=True):
            obj.hide_viewport = hide


def measure(walk: dict, skins=()) -> dict:
    """One walk's figures, skin errors and channels. ``skins`` (objects, the other walks' among them) are hidden
    while the walk is read, all but this walk's own while its skin is checked."""
    scene = bpy.context.scene
    rig, skin = scene.objects[walk["rig"]], scene.objects[walk["skin"]]
    start, end, span = int(walk["start"]), int(walk["end"]), float(walk["span"])
    verts, tris = read_surface(bpy.data.collections[walk["collection"]], leave_out=[rig])
    bvh = BVHTree.FromPolygons(verts.tolist(), tris.tolist(), all_triangles=True)
    with hidden([s for s in skins if s != skin]):
        with hidden([skin]):
            rec = read_walk(scene, rig, range(start, end + 1), walk["target"])
        radii = skin_leg_radii(rig, skin)
        fig = walk_figures(rec, bvh, leg_radii=radii)
        feet = foot_vertices(rig, skin, walk["feet"])
        tip = group = 0.0
        for share in SKIN_AT:
            scene.frame_set(round(start + share * (end - start)))
            t, g = skin_errors(rig, skin, feet)
            tip, group = max(tip, t), max(group, g)
        channels = []
        for frame in channel_frames(start, end):
            scene.frame_set(frame)
            channels.append([np.array(rig.pose.bones[n].matrix_basis).ravel().tolist() for n in walk["channels"]])
    contacts = sorted(k for k in rig.keys() if k.startswith("contact_"))  # noqa: SIM118 (ID properties)
    return {"figures": fig, "failures": check_issue_targets(fig), "skin_tip_S": tip / span,
            "skin_group_S": group / span, "channels": channels, "read_span": rec.span, "contacts": contacts,
            "contact_swings": int((~rec.contact).sum()), "leg_radii_S": radii.tolist()}


def main() -> int:
    path, spec_path, out_path = sys.argv[1:4]
    walks = json.loads(pathlib.Path(spec_path).read_text())
    bpy.ops.wm.open_mainfile(filepath=path)
    result = {"addon": addon_state(), "walks": {}}
    skins = [obj for obj in (bpy.context.scene.objects.get(w["skin"]) for w in walks) if obj is not None]
    for walk in walks:
        try:
            result["walks"][walk["rig"]] = measure(walk, skins)
        except Exception:  # noqa: BLE001 (one unreadable walk must not hide the others)
            result["walks"][walk["rig"]] = {"error": traceback.format_exc()}
    pathlib.Path(out_path).write_text(json.dumps(result, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
