# SPDX-License-Identifier: GPL-3.0-or-later
"""Export to game engines: a baked walk goes through Blender's own glTF 2.0 (GLB) and FBX exporters, is imported
back into an empty scene by Blender's own importers, and plays the same, frame by frame.

What is compared: every foot tip in world space on every frame of the bake. Bones may come back re-oriented
(the glTF importer turns bones to fit its own heuristic, and glTF keeps no bone lengths), so the imported foot
tip is the point that lay at the original foot tip in the rest pose, carried by the imported foot bone (what a
skin vertex there does); the imported rest pose itself must match the original one in world space.

What each format keeps of the contact channels (``contact_<leg>``) is asserted as it is, not skipped: neither
Blender exporter writes the animation of a custom property (the FBX exporter samples transforms, shape keys and
camera lenses only, and the FBX importer reads only transform curves; glTF has no animation of extras), so both
carry at most a static value: FBX the one at the frame exported from, glTF the one at frame 0.

Blender 4.2 has no pytest here: :func:`test_round_trips_on_blender_42` runs this module as a script with the
4.2 wheel's Python (``python -m tests.test_export <zip>``), which prints the same measurements.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import tempfile

import bpy
import numpy as np
from mathutils import Vector

from tests import user_rigs

try:
    import pytest
except ImportError:  # run as a script by Blender 4.2's Python (see the module docstring)
    pytest = None

ROOT = pathlib.Path(__file__).resolve().parent.parent
VENV42_PYTHON = ROOT / ".venv42" / "bin" / "python"
FRAMES = 48
#: Leg span of each rig kind, metres (the generated spider's ``span`` argument; a user rig's build span).
SPANS = {"generated": 0.25, "insect6": 0.08, "spider8_fbx": 0.25}
#: Foot tips of an exactly kept animation (glTF, FBX without curve simplification) agree to this, in spans.
EXACT_S = 1e-4
#: Foot tips of an FBX exported with the default curve simplification (factor 1.0) agree to this, in spans.
SIMPLIFIED_S = 0.01

#: The exports: name -> (exporter, options). Options are Blender's own; everything else at its default.
EXPORTS = {
    "glb": ("gltf", {"export_format": "GLB"}),
    "glb_extras": ("gltf", {"export_format": "GLB", "export_extras": True}),
    "glb_leaf": ("gltf", {"export_format": "GLB", "export_leaf_bone": True}),
    "fbx": ("fbx", {"use_custom_props": True}),  # bake_anim (on), simplify 1.0: the defaults
    "fbx_exact": ("fbx", {"use_custom_props": True, "bake_anim_simplify_factor": 0.0}),
}


def _select_only(obj) -> None:
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def bake_rig(kind: str):
    """An empty scene with a floor and a baked walker: a generated spider, or a user rig adopted."""
    bpy.ops.wm.read_homefile(use_empty=True)
    span = SPANS[kind]
    bpy.ops.mesh.primitive_plane_add(size=30 * span)
    if kind == "generated":
        bpy.context.scene.cursor.location = (0.0, 0.0, 0.0)
        assert bpy.ops.arachnid.spider_add(span=span) == {"FINISHED"}
        rig = bpy.context.active_object
    else:
        rig, _skin = user_rigs.BUILDERS[kind](kind, span, (0.0, 0.0, 0.0))
        _select_only(rig)
        assert bpy.ops.arachnid.rig_adopt() == {"FINISHED"}
    rig.arachnid.pause = False
    _select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=FRAMES) == {"FINISHED"}
    return rig


def _tails(rig, bones) -> list[list[float]]:
    return [list(rig.matrix_world @ rig.pose.bones[b].tail) for b in bones]


def record(rig) -> dict:
    """The baked walk as it plays in Blender: foot tips (F, L, 3) in world space, contacts (F, L), rest pose."""
    legs = [leg.name for leg in rig.arachnid.legs]
    tips = [leg.tip_bone for leg in rig.arachnid.legs]
    scene = bpy.context.scene
    feet, contacts = [], []
    for frame in range(1, FRAMES + 1):
        scene.frame_set(frame)
        feet.append(_tails(rig, tips))
        contacts.append([float(rig[f"contact_{leg}"]) for leg in legs])
    feet = np.array(feet)
    scene.frame_set(0)  # before the bake: its first keys, held (what the glTF exporter reads custom properties at)
    at_0 = [float(rig[f"contact_{leg}"]) for leg in legs]
    rest_tails = [list(rig.matrix_world @ rig.data.bones[b].tail_local) for b in tips]
    rest_heads = [list(rig.matrix_world @ rig.data.bones[b].head_local) for b in tips]
    span = float(np.linalg.norm(feet[0][:, None] - feet[0][None, :], axis=-1).max())
    modes = sorted({pb.rotation_mode for pb in rig.pose.bones})
    return {"legs": legs, "tips": tips, "feet": feet.tolist(), "contacts": contacts, "contacts_at_0": at_0,
            "span": span,
            "rest_tails": rest_tails, "rest_heads": rest_heads, "modes": modes}


def export_all(rig, folder: pathlib.Path, contacts) -> tuple[dict[str, str], int]:
    """Export the scene in every way of :data:`EXPORTS`, from a frame where some feet are down and some up
    (so a contact value that travels shows which frame it came from). Returns the files and that frame."""
    mixed = [i for i, c in enumerate(contacts) if 0.0 < np.mean(c) < 1.0]
    assert mixed, "no frame of the walk has a foot in the air: the contact checks would prove nothing"
    frame = mixed[len(mixed) // 2] + 1
    bpy.context.scene.frame_set(frame)
    _select_only(rig)
    files = {}
    for name, (exporter, options) in EXPORTS.items():
        path = str(folder / f"{name}.{'glb' if exporter == 'gltf' else 'fbx'}")
        assert getattr(bpy.ops.export_scene, exporter)(filepath=path, **options) == {"FINISHED"}, name
        files[name] = path
    return files, frame


def _fcurves(obj) -> list:
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return []
    action = anim.action
    if hasattr(action, "layers"):  # Blender 4.4+: the slot's channelbag
        from bpy_extras import anim_utils

        bag = anim_utils.action_get_channelbag_for_slot(action, anim.action_slot)
        return list(bag.fcurves) if bag is not None else []
    return list(action.fcurves)


def _bone_map(imported, names) -> dict[str, str]:
    """Original bone name -> imported bone name: the same name, else the one that matches it ignoring case
    and punctuation (importers may rename)."""
    def key(name):
        return "".join(ch for ch in name.lower() if ch.isalnum())

    bones = imported.data.bones
    loose = {key(b.name): b.name for b in bones}
    out = {}
    for name in names:
        found = name if name in bones else loose.get(key(name))
        assert found is not None, f"bone {name!r} is missing after import: {[b.name for b in bones][:20]}"
        out[name] = found
    return out


def _contact_props(rig, legs) -> dict[str, float | None]:
    return {leg: (float(rig[f"contact_{leg}"]) if f"contact_{leg}" in rig else None) for leg in legs}


def measure_import(path: str, original: dict) -> dict:
    """Import ``path`` into an empty scene and measure it against the ``original`` walk."""
    bpy.ops.wm.read_homefile(use_empty=True)
    if path.endswith(".glb"):
        assert bpy.ops.import_scene.gltf(filepath=path) == {"FINISHED"}
    else:
        assert bpy.ops.import_scene.fbx(filepath=path) == {"FINISHED"}  # its use_custom_props is on by default
    scene = bpy.context.scene
    armatures = [o for o in scene.objects if o.type == "ARMATURE"]
    assert len(armatures) == 1, [o.name for o in scene.objects]
    rig = armatures[0]
    props = _contact_props(rig, original["legs"])  # as imported, before any frame change
    settings = getattr(rig, "arachnid", None)
    spider_again = bool(settings is not None and settings.is_spider)  # the add-on takes it for one of its rigs
    if spider_again:  # its live preview would pose it (the same walk, simulated again): measure the keys alone
        settings.is_spider = False
    names = _bone_map(rig, original["tips"])
    tips = [names[b] for b in original["tips"]]
    span = original["span"]
    # The imported rest pose, in world space (heads: glTF keeps no bone tails).
    rest_heads = np.array([list(rig.matrix_world @ rig.data.bones[b].head_local) for b in tips])
    rest_error = float(np.linalg.norm(rest_heads - np.array(original["rest_heads"]), axis=1).max()) / span
    carried = [rig.data.bones[b].matrix_local.inverted() @ rig.matrix_world.inverted() @ Vector(p)
               for b, p in zip(tips, original["rest_tails"], strict=True)]
    # "Add Leaf Bones" (FBX: on by default, named <bone>_end; glTF: off, <bone>_leaf): the head is the foot tip.
    leaves = next(([f"{b}{tag}" for b in tips] for tag in ("_end", "_leaf")
                   if all(f"{b}{tag}" in rig.pose.bones for b in tips)), None)
    has_leaves = leaves is not None
    feet, leaf_heads = [], []
    for frame in range(1, FRAMES + 1):
        scene.frame_set(frame)
        feet.append([list(rig.matrix_world @ rig.pose.bones[b].matrix @ local)
                     for b, local in zip(tips, carried, strict=True)])
        if has_leaves:
            leaf_heads.append([list(rig.matrix_world @ rig.pose.bones[b].head) for b in leaves])
    errors = np.linalg.norm(np.array(feet) - np.array(original["feet"]), axis=2).max(axis=1) / span
    leaf_error = (float(np.linalg.norm(np.array(leaf_heads) - np.array(original["feet"]), axis=2).max()) / span
                  if has_leaves else None)
    action = rig.animation_data.action if rig.animation_data else None
    return {
        "max_error_S": float(errors.max()),
        "worst_frame": int(errors.argmax()) + 1,
        "rest_error_S": rest_error,
        "leaf_error_S": leaf_error,
        "frame_range": list(action.frame_range) if action is not None else None,
        "actions": len(bpy.data.actions),
        "animated_props": sorted({fc.data_path for fc in _fcurves(rig) if fc.data_path.startswith("[")}),
        "contact_props": props,
        "contact_props_later": _contact_props(rig, original["legs"]),  # at the last frame
        "spider_again": spider_again,
        "skinned": sorted(o.name for o in scene.objects if o.type == "MESH" and any(
            m.type == "ARMATURE" and m.object == rig for m in o.modifiers)),
        "modes": sorted({pb.rotation_mode for pb in rig.pose.bones}),
        "world_scale": list(rig.matrix_world.to_scale()),
    }


def round_trip(kind: str) -> dict:
    """Bake ``kind``, export it every way, import each file into an empty scene and measure it."""
    rig = bake_rig(kind)
    original = record(rig)
    with tempfile.TemporaryDirectory(prefix="arachnid-export-") as folder:
        files, frame = export_all(rig, pathlib.Path(folder), original["contacts"])
        imported = {name: measure_import(path, original) for name, path in files.items()}
    return {"kind": kind, "blender": bpy.app.version_string, "export_frame": frame,
            "contacts_at_export": dict(zip(original["legs"], original["contacts"][frame - 1], strict=True)),
            "contacts_at_0": dict(zip(original["legs"], original["contacts_at_0"], strict=True)),
            "original_modes": original["modes"], "imported": imported}


def check(result: dict) -> None:
    """What each format keeps, asserted."""
    where = f"{result['kind']} on Blender {result['blender']}"
    at_export = result["contacts_at_export"]
    for name, got in result["imported"].items():
        label = f"{name}, {where}"
        # The bone animation: every foot tip on every frame, over the same frames.
        limit = SIMPLIFIED_S if name == "fbx" else EXACT_S
        assert got["max_error_S"] < limit, f"{label}: foot tips off by {got['max_error_S']:.2e} S " \
                                           f"(frame {got['worst_frame']})"
        assert got["rest_error_S"] < EXACT_S, f"{label}: the rest pose moved by {got['rest_error_S']:.2e} S"
        if name.startswith("fbx") or name == "glb_leaf":  # leaf bones mark the foot tips: their heads
            assert got["leaf_error_S"] is not None and got["leaf_error_S"] < limit, f"{label}: leaf bones"
        else:
            assert got["leaf_error_S"] is None, f"{label}: leaf bones without asking"
        assert got["frame_range"] == [1.0, float(FRAMES)], f"{label}: frame range {got['frame_range']}"
        assert got["actions"] == 1, f"{label}: {got['actions']} actions imported"
        assert len(got["skinned"]) == 1, f"{label}: meshes skinned to the rig: {got['skinned']}"
        # Rotation modes: both importers key every bone in quaternions, whatever the original modes.
        assert got["modes"] == ["QUATERNION"], f"{label}: {got['modes']}"
        # Contacts: never animated. Without custom properties (glTF's default) they are gone; with them, a static
        # value: glTF reads it at frame 0 (before the bake: its first keys), FBX at the frame exported from.
        assert got["animated_props"] == [], f"{label}: animated custom properties {got['animated_props']}"
        expected = {"glb": dict.fromkeys(at_export), "glb_leaf": dict.fromkeys(at_export),
                    "glb_extras": result["contacts_at_0"]}.get(name, at_export)
        assert got["contact_props"] == expected, f"{label}: contacts {got['contact_props']} != {expected}"
        # On 4.2 the add-on's settings are custom properties too: a GLB with extras carries them, and imported
        # into a Blender with Arachnid the rig is a spider again (its live preview would pose it and write the
        # contacts; measure_import turns that off to measure the keys).
        spider_again = name == "glb_extras" and result["blender"].startswith("4.2")
        assert got["spider_again"] == spider_again, f"{label}: taken for an Arachnid spider: {got['spider_again']}"
        if not spider_again:
            assert got["contact_props_later"] == expected, f"{label}: the contact properties changed with the frame"


def _report(result: dict) -> None:
    print(f"\n{result['kind']} (Blender {result['blender']}; original modes {result['original_modes']}):")
    for name, got in result["imported"].items():
        leaf = f", leaf bones {got['leaf_error_S']:.2e} S" if got["leaf_error_S"] is not None else ""
        print(f"  {name:10s} max foot error {got['max_error_S']:.2e} S (frame {got['worst_frame']}){leaf}, rest "
              f"{got['rest_error_S']:.1e} S, frames {got['frame_range']}, modes {got['modes']}, world scale "
              f"{np.round(got['world_scale'], 4).tolist()}, contacts {got['contact_props']}")


def test_generated_spider_round_trips_through_gltf_and_fbx(addon):
    result = round_trip("generated")
    _report(result)
    check(result)


def test_adopted_insect_in_euler_modes_round_trips(addon):
    result = round_trip("insect6")
    assert {"XYZ", "YXZ"} <= set(result["original_modes"]), result["original_modes"]
    _report(result)
    check(result)


def test_adopted_fbx_spider_rotated_and_scaled_round_trips(addon):
    """A rig as an FBX import leaves it (object rotated 90 degrees about X, scale 0.01, data in cm)."""
    result = round_trip("spider8_fbx")
    _report(result)
    check(result)
    for got in result["imported"].values():
        np.testing.assert_allclose(got["world_scale"], [0.01] * 3, rtol=1e-5)


def test_round_trips_on_blender_42(addon_zip, tmp_path):
    if not VENV42_PYTHON.exists():
        pytest.skip("no Blender 4.2 environment at .venv42")
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="arachnid-user42-"))
    out = subprocess.run([str(VENV42_PYTHON), "-m", "tests.test_export", str(addon_zip)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, (out.stdout + out.stderr)[-4000:]
    results = json.loads(out.stdout.split("RESULT", 1)[1])
    assert [r["blender"][:3] for r in results] == ["4.2"] * len(results)
    for result in results:
        _report(result)
        check(result)


def main(argv: list[str]) -> int:
    """Install the zip ``argv[0]`` into this Blender and print the round trips of every rig kind as JSON."""
    result = bpy.ops.extensions.package_install_files(filepath=argv[0], repo="user_default", enable_on_install=True)
    assert result == {"FINISHED"}, result
    results = [round_trip(kind) for kind in SPANS]
    print("RESULT" + json.dumps(results), flush=True)
    return 0


if __name__ == "__main__":
    code = main(sys.argv[1:])
    sys.stderr.flush()
    os._exit(code)  # the 4.2 wheel crashes (SIGSEGV) tearing down after the importers ran; everything is out
