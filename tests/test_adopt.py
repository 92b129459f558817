"""Adopting the user's own rigs (``bpy.ops.arachnid.rig_adopt()``) and baking them: the legs, body and front
are found whatever the names, rolls, units and transform; the baked walks meet every walk figure after reload
in a Blender without the add-on; the user's bones are keyed in their own rotation modes, the skin follows,
and everything else of theirs is left alone; bad rigs are refused with a message naming bones.

The rigs are built in ``tests/user_rigs.py`` the way people build them (edit bones, a skinned mesh). The walk
campaign (one module fixture) builds, per rig kind, one .blend with six scenes far apart (plane, room, floor
with a box, noise terrain; wandering and to a target), adopts and bakes a rig in each, and measures the file
in a fresh process without the add-on (``tests/measure_adopted.py``), two files at a time.
"""

from __future__ import annotations

import json
import math
import pathlib
import re
import subprocess
import sys
import time
import traceback

import bpy
import numpy as np
import pytest
from mathutils import Euler, Matrix, Vector

from tests import scenes, user_rigs
from tests.test_shell import select_only
from tests.user_rigs import EXPECTED

ROOT = pathlib.Path(__file__).resolve().parent.parent
KINDS = tuple(user_rigs.BUILDERS)
#: Leg span per rig kind, metres: a spider, a small insect, the spider in an FBX's cm, a crab.
SPANS = {"spider8": 0.25, "insect6": 0.08, "spider8_fbx": 0.25, "crab10": 0.3}
#: Cruising speed of the walks, in leg spans per second.
SPEED_S = 1.0
WANDER_FRAMES, TARGET_FRAMES = 192, 240
#: The walks of the campaign: scene -> frames (a target scene walks to the scene's target).
WALKS = {"plane_wander": WANDER_FRAMES, "plane_target": TARGET_FRAMES, "room_wander": WANDER_FRAMES,
         "room_ceiling": TARGET_FRAMES, "box_wander": WANDER_FRAMES, "floor_box": TARGET_FRAMES,
         "terrain_wander": WANDER_FRAMES, "terrain_target": TARGET_FRAMES}
#: Scenes sit this many spans apart along X, each with its own surface collection.
SPACING_S = 50.0
#: Each walk's rig is turned this much more about the vertical than the one before (degrees).
YAW_DEG = 50.0
#: The walk whose rig is built at half its span under an object scaled 2x.
SCALED = "terrain_target"
#: The walk whose rig gets the in-process checks (keys, skin, untouched bones, clear).
PROBE = "plane_wander"
#: Skin tolerance: a foot-tip vertex within this of the foot bone's tail, in spans.
SKIN_TOL_S = 1e-4

ROTATION_PATHS = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}


def rotation_path(mode: str) -> str:
    return ROTATION_PATHS.get(mode, "rotation_euler")


# --------------------------------------------------------------------------------------------------------------
# Reading rigs


def adoption(rig) -> dict:
    """What ``rig.arachnid`` says after an adoption."""
    s = rig.arachnid
    return {"is_spider": bool(s.is_spider), "body": s.body_bone, "forward": s.forward_axis,
            "legs": [(leg.name, leg.root_bone, leg.tip_bone) for leg in s.legs], "span": float(s.span)}


def expected_legs(kind: str) -> list[tuple[str, str, str]]:
    return [(name, root, tip) for name, (root, tip) in EXPECTED[kind]["legs"].items()]


def chain(rig, root: str, tip: str) -> list[str]:
    """The bones from ``root`` down to ``tip`` (parent links in the rig)."""
    bone, names = rig.data.bones[tip], [tip]
    while bone.name != root:
        bone = bone.parent
        assert bone is not None, f"{root} is not an ancestor of {tip}"
        names.append(bone.name)
    return names[::-1]


def _rna(value):
    if hasattr(value, "bl_rna"):
        return getattr(value, "name", None)
    if hasattr(value, "__len__") and not isinstance(value, str):
        return tuple(value)
    return value


def settings_snapshot(group) -> dict:
    """Every RNA property of a PropertyGroup (pointers by name, collections item by item)."""
    out = {}
    for prop in group.bl_rna.properties:
        if prop.identifier == "rna_type":
            continue
        value = getattr(group, prop.identifier)
        out[prop.identifier] = ([settings_snapshot(item) for item in value] if prop.type == "COLLECTION"
                                else _rna(value))
    return out


def bone_snapshot(rig, names=None) -> dict:
    """Rest data and pose of bones (all, or ``names``)."""
    out = {}
    for bone in rig.data.bones:
        if names is not None and bone.name not in names:
            continue
        pb = rig.pose.bones[bone.name]
        out[bone.name] = (tuple(np.round(np.array(bone.matrix_local).ravel(), 7)),
                          tuple(np.round(bone.tail_local, 7)), bone.parent.name if bone.parent else None,
                          bone.use_connect, pb.rotation_mode, tuple(np.round(np.array(pb.matrix_basis).ravel(), 7)))
    return out


def skin_snapshot(skin) -> dict:
    """The user's mesh as they made it: modifiers, vertex groups and weights, rest vertices, parent."""
    co = np.empty(3 * len(skin.data.vertices))
    skin.data.vertices.foreach_get("co", co)
    weights = sorted((v.index, g.group, round(g.weight, 6)) for v in skin.data.vertices for g in v.groups)
    mods = [(m.name, m.type, getattr(m, "object", None) and m.object.name, getattr(m, "use_vertex_groups", None),
             getattr(m, "use_bone_envelopes", None)) for m in skin.modifiers]
    return {"modifiers": mods, "groups": [(g.name, g.index) for g in skin.vertex_groups], "weights": weights,
            "co": tuple(np.round(co, 7)), "parent": skin.parent.name if skin.parent else None}


def rig_snapshot(rig) -> dict:
    """Everything a refused adoption must leave as it was."""
    anim = rig.animation_data
    return {"settings": settings_snapshot(rig.arachnid), "bones": bone_snapshot(rig),
            "props": {k: _rna(rig[k]) for k in rig.keys()},  # noqa: SIM118 (ID properties)
            "data_props": sorted(rig.data.keys()),  # noqa: SIM118
            "action": anim.action.name if anim and anim.action else None,
            "skins": {c.name: skin_snapshot(c) for c in rig.children if c.type == "MESH"},
            "data": (len(bpy.data.objects), len(bpy.data.actions), len(bpy.data.armatures)),
            "matrix": tuple(np.round(np.array(rig.matrix_world).ravel(), 7))}


def fcurves(rig):
    anim = rig.animation_data
    if anim is None or anim.action is None:
        return []
    action = anim.action
    if hasattr(action, "layers"):
        from bpy_extras import anim_utils

        bag = anim_utils.action_get_channelbag_for_slot(action, anim.action_slot)
        return list(bag.fcurves) if bag is not None else []
    return list(action.fcurves)


def keyed(rig) -> tuple[dict[str, set[str]], set[str]]:
    """({bone: keyed properties}, keyed custom properties of the object)."""
    bones, props = {}, set()
    for fc in fcurves(rig):
        m = re.fullmatch(r'pose\.bones\["(.+?)"\]\.(\w+)', fc.data_path)
        if m:
            bones.setdefault(m.group(1), set()).add(m.group(2))
        elif (m := re.fullmatch(r'\["(.+?)"\]', fc.data_path)):
            props.add(m.group(1))
    return bones, props


def adopt(rig, **kwargs):
    select_only(rig)
    return bpy.ops.arachnid.rig_adopt(**kwargs)


def refused(capfd, rig, words, **kwargs) -> str:
    """Run rig_adopt; it must return CANCELLED, change nothing of ``rig`` and say every one of ``words``
    (case-insensitive; a tuple in ``words`` means any one of them). Returns the message."""
    before = rig_snapshot(rig)
    capfd.readouterr()
    error = ""
    try:
        result = bpy.ops.arachnid.rig_adopt(**kwargs)
    except RuntimeError as exc:  # an ERROR report (or a failed poll) raises in background mode
        result, error = {"CANCELLED"}, str(exc)
    out = capfd.readouterr()
    text = (error + out.out + out.err).lower()
    print("rig_adopt said:", text.strip()[-400:])
    assert result == {"CANCELLED"}, f"not refused: {text[-600:]}"
    assert rig_snapshot(rig) == before, "a refused adoption changed the rig"
    for word in words:
        options = word if isinstance(word, tuple) else (word,)
        assert any(w.lower() in text for w in options), f"the message does not name {options}: {text[-600:]}"
    return text


# --------------------------------------------------------------------------------------------------------------
# Adoption: the right legs, body and front


def build(kind, location=(0.0, 0.0, 0.0), name=None):
    return user_rigs.BUILDERS[kind](name or kind, SPANS[kind], location)


@pytest.mark.parametrize("kind", KINDS)
def test_adoption_finds_the_body_the_legs_in_order_and_the_front(addon, kind):
    rig, _skin = build(kind)
    assert adopt(rig) == {"FINISHED"}
    got = adoption(rig)
    assert got["is_spider"]
    assert got["body"] == EXPECTED[kind]["body"]
    assert got["forward"] == EXPECTED[kind]["forward"]
    assert got["legs"] == expected_legs(kind)
    for _name, root, tip in got["legs"]:
        assert len(chain(rig, root, tip)) >= 2
    scale = 0.01 if kind == "spider8_fbx" else 1.0  # the span is at object scale 1: in the FBX's cm
    assert got["span"] * scale == pytest.approx(SPANS[kind], rel=0.25), "leg span far from the tip-to-tip span"


TRANSFORMS = {"tilted_scaled": ((3.0, -2.0, 1.0), (0.4, -0.3, 2.2), 2.5),
              "upside_down_small": ((-1.0, 4.0, 2.0), (math.pi, 0.0, 0.7), 0.5)}


@pytest.mark.parametrize("how", TRANSFORMS)
@pytest.mark.parametrize("kind", KINDS)
def test_adoption_is_the_same_whatever_the_object_transform(addon, kind, how):
    plain, _ = build(kind, name=f"{kind} plain")
    assert adopt(plain) == {"FINISHED"}
    moved, _ = build(kind, name=f"{kind} moved")
    location, rotation, scale = TRANSFORMS[how]
    moved.matrix_world = Matrix.LocRotScale(location, Euler(rotation), (scale,) * 3) @ moved.matrix_world
    bpy.context.view_layer.update()
    assert adopt(moved) == {"FINISHED"}
    a, b = adoption(plain), adoption(moved)
    assert b["span"] == pytest.approx(a["span"], rel=1e-4), "the span is not at object scale 1"
    assert {**b, "span": 0} == {**a, "span": 0}


def test_the_fbx_rig_stands_as_the_plain_one_and_adopts_to_the_same_legs_in_its_own_axes(addon):
    plain, _ = build("spider8", location=(0.5, 0.2, 0.0))
    fbx, _ = build("spider8_fbx", location=(0.5, 0.2, 0.0))
    for name in plain.data.bones.keys():  # noqa: SIM118
        for attr in ("head", "tail"):
            a = plain.matrix_world @ getattr(plain.pose.bones[name], attr)
            b = fbx.matrix_world @ getattr(fbx.pose.bones[name], attr)
            assert (a - b).length < 1e-6, f"{name}.{attr}: the builder's FBX rig does not stand as the plain one"
    assert adopt(plain) == {"FINISHED"} and adopt(fbx) == {"FINISHED"}
    a, b = adoption(plain), adoption(fbx)
    assert b["span"] == pytest.approx(100.0 * a["span"], rel=1e-4), "the cm rig's span is not 100x the m rig's"
    assert (a["forward"], b["forward"]) == ("NEG_Y", "POS_Z")
    assert a["legs"] == b["legs"]


def test_an_explicit_body_bone_is_used(addon):
    rig, _ = build("insect6")
    assert adopt(rig, body_bone="thorax") == {"FINISHED"}
    assert adoption(rig)["body"] == "thorax" and adoption(rig)["legs"] == expected_legs("insect6")


# --------------------------------------------------------------------------------------------------------------
# Refusals: a message naming bones, nothing changed


def test_refused_when_no_armature_is_active(addon, capfd):
    rig, skin = build("spider8")
    select_only(skin)
    before = rig_snapshot(rig)
    skin_before = skin_snapshot(skin)
    refused(capfd, rig, ["armature"])
    assert rig_snapshot(rig) == before and skin_snapshot(skin) == skin_before


def test_refused_a_biped_with_fewer_than_two_leg_pairs(addon, capfd):
    rig, _ = user_rigs.biped("Person", 1.7)
    select_only(rig)
    refused(capfd, rig, [("thigh.l", "shin.l", "foot.l", "thigh.r", "shin.r", "foot.r")])


def _edit(rig):
    select_only(rig)
    bpy.ops.object.mode_set(mode="EDIT")
    return rig.data.edit_bones


def _done():
    bpy.ops.object.mode_set(mode="OBJECT")


def test_refused_a_leg_without_a_partner(addon, capfd):
    rig, _ = build("spider8")
    bones = _edit(rig)
    for name in user_rigs.spider8_leg_names(4, "R"):
        bones.remove(bones[name])
    _done()
    select_only(rig)
    refused(capfd, rig, [tuple(n.lower() for n in user_rigs.spider8_leg_names(4, "L"))])


def test_refused_a_leg_of_one_bone(addon, capfd):
    rig, _ = build("spider8")
    bones = _edit(rig)
    names = user_rigs.spider8_leg_names(2, "L")
    foot = bones[names[-1]].tail.copy()
    for name in names[1:]:
        bones.remove(bones[name])
    bones[names[0]].tail = foot  # one bone from the hip to the foot
    _done()
    select_only(rig)
    refused(capfd, rig, [names[0].lower()])


def test_refused_a_bone_of_zero_length(addon, capfd):
    """Blender keeps a bone whose head and tail coincide in Edit Mode, nudging its tail 2e-6 up on leaving
    it: a bone of no length inside a leg (the next bone, connected, now starts at its head)."""
    rig, _ = build("spider8")
    bones = _edit(rig)
    c, d = user_rigs.spider8_leg_names(2, "R")[2:]
    bones[c].tail = bones[c].head.copy()
    bones[d].head = bones[c].head.copy()
    _done()
    assert rig.data.bones[c].length < 1e-5, "Blender did not keep the zero-length bone"
    select_only(rig)
    refused(capfd, rig, [c.lower()])


def test_refused_a_body_bone_inside_a_leg_and_an_unknown_one_keeping_the_earlier_adoption(addon, capfd):
    rig, _ = build("spider8")
    assert adopt(rig) == {"FINISHED"}
    earlier = adoption(rig)
    rig.arachnid.body_bone = "leg1_b.L"
    said = [refused(capfd, rig, ["leg1_b.l"], body_bone="leg1_b.L")]
    rig.arachnid.body_bone = earlier["body"]
    said.append(refused(capfd, rig, ["no_such_bone"], body_bone="no_such_bone"))
    print(said)
    assert adoption(rig) == earlier


# --------------------------------------------------------------------------------------------------------------
# Re-adopting after the user edited the rig


def _plane(size):
    bpy.ops.mesh.primitive_plane_add(size=size)
    return bpy.context.active_object


def _bake(rig, end=48):
    select_only(rig)
    return bpy.ops.arachnid.bake(frame_start=1, frame_end=end)


def test_re_adopting_after_a_leg_pair_is_deleted_maps_the_rest_and_bakes_again(addon):
    _plane(20 * SPANS["spider8"])
    rig, skin = build("spider8")
    assert adopt(rig) == {"FINISHED"}
    assert _bake(rig) == {"FINISHED"}
    bones = _edit(rig)
    for side in "LR":
        for name in user_rigs.spider8_leg_names(3, side):
            bones.remove(bones[name])
    _done()
    assert adopt(rig) == {"FINISHED"}
    legs = {name: (root, tip) for name, root, tip in adoption(rig)["legs"]}
    want = {f"{side}{i}": (user_rigs.spider8_leg_names(p, side)[0], user_rigs.spider8_leg_names(p, side)[-1])
            for side in "LR" for i, p in enumerate((1, 2, 4), start=1)}
    assert legs == want
    select_only(rig)
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert not [k for k in rig.keys() if k.startswith("contact_")]  # noqa: SIM118
    assert _bake(rig) == {"FINISHED"}
    bones_keyed, props = keyed(rig)
    assert props >= {f"contact_{leg}" for leg in want} and "contact_L4" not in props
    assert "contact_L4" not in rig and "contact_R4" not in rig
    assert set(bones_keyed) <= set(rig.data.bones.keys())
    assert {"leg4_d.L", "leg4_d.R"} <= set(bones_keyed)


def test_re_adopting_after_bones_are_renamed_follows_the_new_names_and_bakes_again(addon):
    _plane(20 * SPANS["crab10"])
    rig, skin = build("crab10")
    assert adopt(rig) == {"FINISHED"}
    assert _bake(rig) == {"FINISHED"}
    root, tip = EXPECTED["crab10"]["legs"]["L1"]
    rig.data.bones[root].name = "claw_upper"
    rig.data.bones[tip].name = "claw_lower"
    rig.data.bones["carapace"].name = "shell"
    assert "claw_upper" in skin.vertex_groups, "Blender renames the vertex groups with the bones"
    assert adopt(rig) == {"FINISHED"}
    got = adoption(rig)
    assert got["body"] == "shell"
    want = [(n, {root: "claw_upper"}.get(r, r), {tip: "claw_lower"}.get(t, t)) for n, r, t in expected_legs("crab10")]
    assert got["legs"] == want
    select_only(rig)
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert _bake(rig) == {"FINISHED"}
    bones_keyed, _props = keyed(rig)
    assert {"claw_upper", "claw_lower"} <= set(bones_keyed) and root not in bones_keyed


# --------------------------------------------------------------------------------------------------------------
# The walk campaign: every rig kind on every scene, measured without the add-on


def _mesh_object(name, vertices, triangles, collection):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(vertices).tolist(), [], np.asarray(triangles).tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def scene_for(walk: str, span: float) -> scenes.Scene:
    """The scene of a walk, start and target adjusted so a target lies within reach of the frames."""
    kind = walk.split("_")[0]
    if kind == "plane":
        sc = scenes.plane(span)
    elif kind == "terrain":
        sc = scenes.noise_terrain(span)
    elif kind == "room":  # floor -> wall -> ceiling: start 1 S from the -X wall, target on the ceiling above
        sc = scenes.cube_inside(span)
        off = scenes.SIDE_OFFSET_S * span
        sc.start = np.array([-1.0 * span, 0.0, off])
        sc.target = np.array([-1.0 * span, 0.0, 4.0 * span - off])
    else:  # floor_box, box_wander: start 2.5 S from the box's -X face, target the middle of its top
        sc = scenes.floor_box(span)
        sc.start = np.array([-3.5 * span, 0.0, scenes.SIDE_OFFSET_S * span])
    if walk.endswith("_wander"):
        sc.target = None
    return sc


def _walk_kind(kind: str, out: pathlib.Path) -> dict:
    """Build, adopt and bake every walk of ``kind`` in one scene; check keys and skin in process; save."""
    span = SPANS[kind]
    res = {"adopted": {}, "errors": {}, "spec": []}
    rigs, skins = {}, {}
    before = {}
    for i, walk in enumerate(WALKS):
        sc = scene_for(walk, span)
        offset = np.array([i * SPACING_S * span, 0.0, 0.0])
        coll = bpy.data.collections.new(f"{kind}.{walk}")
        bpy.context.scene.collection.children.link(coll)
        _mesh_object(f"{kind}.{walk}.surface", sc.vertices + offset, sc.triangles, coll)
        # Each rig turned its own way on the ground (its first heading); one scaled up 2x, built at half size.
        size = 0.5 if walk == SCALED else 1.0
        rig, skin = user_rigs.BUILDERS[kind](f"{kind}.{walk}", size * span, (0.0, 0.0, 0.0))
        turn = Matrix.LocRotScale(sc.start + offset, Euler((0.0, 0.0, math.radians(YAW_DEG * i))), (1 / size,) * 3)
        rig.matrix_world = turn @ rig.matrix_world
        bpy.context.view_layer.update()
        before[walk] = (skin_snapshot(skin), bone_snapshot(rig, EXPECTED[kind]["unmapped"]))
        try:
            result = adopt(rig)
        except Exception:  # noqa: BLE001 (recorded; the test of this walk reports it)
            res["errors"][walk] = traceback.format_exc()
            continue
        res["adopted"][walk] = (sorted(result), adoption(rig))
        if result != {"FINISHED"}:
            continue
        settings = rig.arachnid
        settings.surface = coll
        settings.speed = SPEED_S * span
        settings.seed = i
        target = None
        if sc.target is not None:
            target = bpy.data.objects.new(f"{kind}.{walk}.target", None)
            target.location = tuple(sc.target + offset)
            target.empty_display_size = 0.1 * span
            bpy.context.scene.collection.objects.link(target)
            settings.target = target
            settings.pause = False
        rigs[walk], skins[walk] = rig, skin
        res["spec"].append({"rig": rig.name, "collection": coll.name, "start": 1, "end": WALKS[walk],
                            "target": None if target is None else list(target.location), "skin": skin.name,
                            "feet": [tip for _n, _r, tip in adoption(rig)["legs"]],
                            "channels": [settings.body_bone, *(r for _n, r, _t in adoption(rig)["legs"][:1]),
                                         adoption(rig)["legs"][-1][2]], "span": span, "walk": walk})
    for frames in sorted(set(WALKS.values())):
        group = [rigs[w] for w in rigs if WALKS[w] == frames]
        if not group:
            continue
        select_only(*group)
        try:
            result = bpy.ops.arachnid.bake(frame_start=1, frame_end=frames)
        except Exception:  # noqa: BLE001
            result = traceback.format_exc()
        for w in rigs:
            if WALKS[w] == frames:
                res.setdefault("baked", {})[w] = str(result)
    scene = bpy.context.scene
    for spec in res["spec"]:  # the channels as baked, to compare after reload
        rig = rigs[spec["walk"]]
        spec["channels_here"] = []
        for frame in (1, (1 + spec["end"]) // 2, spec["end"]):
            scene.frame_set(frame)
            spec["channels_here"].append([np.array(rig.pose.bones[n].matrix_basis).ravel().tolist()
                                          for n in spec["channels"]])
    if PROBE in rigs:
        res["probe"] = _probe(kind, rigs[PROBE], skins[PROBE], before[PROBE], WALKS[PROBE])
    path = out / f"{kind}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    res["blend"] = str(path)
    if PROBE in rigs:  # after saving: the file keeps the bake
        res["probe"]["after_clear"] = _after_clear(kind, rigs[PROBE], skins[PROBE], before[PROBE])
    return res


def _probe(kind, rig, skin, before, frames) -> dict:
    """In-process checks of one baked rig: its keys, rotation modes, contact properties, the skin."""
    bones_keyed, props = keyed(rig)
    legs = adoption(rig)["legs"]
    modes = {pb.name: pb.rotation_mode for pb in rig.pose.bones}
    chains = {name: chain(rig, root, tip) for name, root, tip in legs}
    feet = user_rigs.foot_vertices(rig, skin, [tip for _n, _r, tip in legs])
    skin_err = []
    scene = bpy.context.scene
    for frame in np.linspace(1, frames, 5).round().astype(int):
        scene.frame_set(int(frame))
        skin_err.append(user_rigs.skin_errors(rig, skin, feet))
    scene.frame_set(frames // 2)
    unmapped_mid = bone_snapshot(rig, EXPECTED[kind]["unmapped"])
    return {"keyed": {b: sorted(p) for b, p in bones_keyed.items()}, "props": sorted(props),
            "rig_props": sorted(k for k in rig.keys() if k.startswith("contact_")),  # noqa: SIM118
            "modes": modes, "chains": chains, "skin_err": skin_err, "legs": [n for n, _r, _t in legs],
            "body": rig.arachnid.body_bone,
            "skin_same": skin_snapshot(skin) == before[0], "unmapped_same": unmapped_mid == before[1]}


def _after_clear(kind, rig, skin, before) -> dict:
    select_only(rig)
    result = bpy.ops.arachnid.bake_clear()
    bpy.context.scene.frame_set(30)
    bones_keyed, props = keyed(rig)
    return {"result": sorted(result), "keyed": sorted(bones_keyed), "props": sorted(props),
            "rig_props": sorted(k for k in rig.keys() if k.startswith("contact_")),  # noqa: SIM118
            "skin_same": skin_snapshot(skin) == before[0],
            "unmapped_same": bone_snapshot(rig, EXPECTED[kind]["unmapped"]) == before[1]}


def _measure_cmd(res: dict, out: pathlib.Path, kind: str) -> list[str]:
    spec = out / f"{kind}.json"
    spec.write_text(json.dumps([{k: v for k, v in s.items() if k != "channels_here"} for s in res["spec"]]))
    res["measured_path"] = str(out / f"{kind}.measured.json")
    return [sys.executable, str(ROOT / "tests" / "measure_adopted.py"), res["blend"], str(spec),
            res["measured_path"]]


@pytest.fixture(scope="module")
def campaign(installed_addon, tmp_path_factory) -> dict:
    """Per rig kind: adoptions, bakes, in-process checks and the measurements of the saved file (data only)."""
    out = tmp_path_factory.mktemp("adopted")
    results, running = {}, []
    t0 = time.perf_counter()
    for kind in KINDS:
        bpy.ops.wm.read_homefile(use_empty=True)
        try:
            res = _walk_kind(kind, out)
        except Exception:  # noqa: BLE001
            res = {"fatal": traceback.format_exc()}
        results[kind] = res
        if "blend" in res and res["spec"]:
            while sum(p.poll() is None for _k, p, _f in running) >= 2:
                time.sleep(0.2)
            log = open(out / f"{kind}.log", "w")  # noqa: SIM115 (closed below)
            running.append((kind, subprocess.Popen(_measure_cmd(res, out, kind), stdout=log, stderr=log), log))
    for kind, proc, log in running:
        try:
            proc.wait(timeout=900)
        finally:
            log.close()
        res = results[kind]
        path = pathlib.Path(res["measured_path"])
        if proc.returncode == 0 and path.exists():
            res["measured"] = json.loads(path.read_text())
        else:
            res["measure_error"] = (out / f"{kind}.log").read_text()[-4000:]
    bpy.ops.wm.read_homefile(use_empty=True)
    print(f"adopted-rig campaign: {time.perf_counter() - t0:.1f} s")
    return results


def _kind(campaign, kind) -> dict:
    res = campaign[kind]
    assert "fatal" not in res, res.get("fatal")
    return res


@pytest.mark.parametrize("kind", KINDS)
def test_campaign_rigs_adopt_the_same_wherever_they_stand(campaign, kind):
    res = _kind(campaign, kind)
    assert not res["errors"], res["errors"]
    for walk in WALKS:
        result, got = res["adopted"][walk]
        assert result == ["FINISHED"], (walk, result)
        assert (got["body"], got["forward"], got["legs"]) == (
            EXPECTED[kind]["body"], EXPECTED[kind]["forward"], expected_legs(kind)), walk
    assert set(res["baked"].values()) == {"{'FINISHED'}"}, res["baked"]


@pytest.mark.parametrize("walk", WALKS)
@pytest.mark.parametrize("kind", KINDS)
def test_baked_walk_meets_every_figure_after_reload_without_the_addon(campaign, kind, walk):
    res = _kind(campaign, kind)
    assert "measured" in res, res.get("measure_error") or res.get("errors")
    measured = res["measured"]
    assert not measured["addon"]["addons"] and not measured["addon"]["settings_registered"], measured["addon"]
    name = f"{kind}.{walk}"
    assert name in measured["walks"], f"{name} was not adopted: {res['adopted'].get(walk)}"
    assert res.get("baked", {}).get(walk) == "{'FINISHED'}", f"{name} was not baked: {res.get('baked')}"
    m = measured["walks"][name]
    assert "error" not in m, m.get("error")
    fig = m["figures"]
    keys = ("target_error_S", "frames_to_reach", "contact4_share", "contact3_share", "slip_ratio",
            "max_foot_depth_S", "body_inside_frames", "joint_inside_share", "tilt_share_30", "max_turn_deg",
            "max_jump_S", "neighbour_swing_frames")
    summary = {k: fig.get(k) for k in keys}
    print(name, summary)
    assert not m["failures"], f"{name}: {m['failures']} {summary}"
    if WALKS[walk] == TARGET_FRAMES and not walk.endswith("_wander"):
        assert fig["reached"] and fig["target_error_S"] <= 1.0, summary
    assert m["read_span"] == pytest.approx(SPANS[kind], rel=0.25)
    assert m["skin_tip_S"] < SKIN_TOL_S and m["skin_group_S"] < SKIN_TOL_S, (m["skin_tip_S"], m["skin_group_S"])
    legs = [leg for leg, _r, _t in expected_legs(kind)]
    assert m["contacts"] == sorted(f"contact_{leg}" for leg in legs), "contact properties lost on reload"
    assert m["contact_swings"] > 0, "no foot ever swings by the reloaded contact properties"
    here = next(s["channels_here"] for s in res["spec"] if s["rig"] == name)
    np.testing.assert_allclose(m["channels"], here, atol=1e-5, err_msg="the keys read back differently")


@pytest.mark.parametrize("kind", KINDS)
def test_the_bake_keys_the_users_bones_in_their_own_rotation_modes(campaign, kind):
    res = _kind(campaign, kind)
    assert "probe" in res, res.get("errors") or res.get("adopted", {}).get(PROBE)
    p = res["probe"]
    modes, keyed_bones = p["modes"], p["keyed"]
    all_rotations = {"rotation_quaternion", "rotation_euler", "rotation_axis_angle"}
    for leg, bones in p["chains"].items():
        for bone in bones:
            own = rotation_path(modes[bone])
            assert own in keyed_bones.get(bone, []), f"{leg} {bone} ({modes[bone]}) not keyed on {own}"
            assert not set(keyed_bones[bone]) & (all_rotations - {own}), f"{bone} keyed {keyed_bones[bone]}"
    body = p["body"]
    assert body in keyed_bones, "the body bone carries no keys"
    assert not set(keyed_bones[body]) & (all_rotations - {rotation_path(modes[body])}), keyed_bones[body]
    used = {modes[b] for bones in p["chains"].values() for b in bones} | {modes[body]}
    wanted = {"spider8": {"QUATERNION"}, "insect6": {"XYZ", "YXZ"}, "spider8_fbx": {"AXIS_ANGLE", "XYZ"},
              "crab10": {"QUATERNION", "ZXY"}}[kind]
    assert wanted <= used, f"the rig's rotation modes were changed: {used}"
    for bone in EXPECTED[kind]["unmapped"]:
        assert bone not in keyed_bones, f"unmapped bone {bone} keyed: {keyed_bones[bone]}"
    contacts = {f"contact_{leg}" for leg in p["legs"]}
    assert contacts <= set(p["props"]), f"contact keys missing: {contacts - set(p['props'])}"
    assert contacts <= set(p["rig_props"])


@pytest.mark.parametrize("kind", KINDS)
def test_the_skin_follows_the_walk_and_the_users_mesh_and_other_bones_stay_as_they_were(campaign, kind):
    res = _kind(campaign, kind)
    assert "probe" in res, res.get("errors") or res.get("adopted", {}).get(PROBE)
    p = res["probe"]
    span = SPANS[kind]
    worst = np.array(p["skin_err"]).max(axis=0) / span
    assert worst[0] < SKIN_TOL_S, f"a foot-tip vertex is {worst[0]:.2e} S from its bone's tail"
    assert worst[1] < SKIN_TOL_S, f"a foot's vertex group strays {worst[1]:.2e} S from its bone"
    assert p["skin_same"], "the bake changed the user's mesh, modifiers or vertex groups"
    assert p["unmapped_same"], f"the bake changed the unmapped bones {EXPECTED[kind]['unmapped']}"
    c = p["after_clear"]
    assert c["result"] == ["FINISHED"]
    assert not c["keyed"] and not [x for x in c["props"] if x.startswith("contact_")], c
    assert not c["rig_props"], c["rig_props"]
    assert c["skin_same"] and c["unmapped_same"], "bake_clear changed the user's mesh or unmapped bones"


def test_constraints_that_fight_the_keys_are_named_and_left_in_place(addon, capfd):
    """A Copy Rotation on a leg bone and an IK on a foot override the bake's keys: adopting and baking name
    them (bone and constraint) in the report, and both stay on the rig, unmuted."""
    rig, _skin = build("spider8")
    _plane(8.0 * SPANS["spider8"])
    femur, foot = EXPECTED["spider8"]["legs"]["L2"][0], EXPECTED["spider8"]["legs"]["R3"][1]
    copy = rig.pose.bones[femur].constraints.new("COPY_ROTATION")
    copy.name = "Follow Me"
    ik = rig.pose.bones[foot].constraints.new("IK")
    ik.name = "Foot IK"
    capfd.readouterr()
    assert adopt(rig) == {"FINISHED"}
    said = capfd.readouterr()
    text = said.out + said.err
    assert f"{femur}: Follow Me" in text and f"{foot}: Foot IK" in text, text[-600:]
    capfd.readouterr()
    assert _bake(rig) == {"FINISHED"}
    said = capfd.readouterr()
    text = said.out + said.err
    assert "constraints override the baked keys" in text and f"{foot}: Foot IK" in text, text[-600:]
    assert [c.name for c in rig.pose.bones[femur].constraints] == ["Follow Me"] and not copy.mute
    assert [c.name for c in rig.pose.bones[foot].constraints] == ["Foot IK"] and not ik.mute


def test_refused_from_pose_mode_the_rig_stays_in_pose_mode(addon, capfd):
    """A refusal changes nothing, the mode included."""
    rig, _ = user_rigs.biped("Person", 1.7)
    select_only(rig)
    bpy.ops.object.mode_set(mode="POSE")
    refused(capfd, rig, ["thigh"])
    assert bpy.context.mode == "POSE"
    bpy.ops.object.mode_set(mode="OBJECT")


def test_bones_the_walk_cannot_key_as_it_moves_them_are_refused(addon, capfd):
    """A body bone connected to its parent (its location would be ignored) and leg bones that do not inherit
    their parent's rotation are refused, naming them, with nothing changed."""
    rig, _ = build("spider8")
    _edit(rig)
    rig.data.edit_bones["body"].use_connect = True
    _done()
    select_only(rig)
    refused(capfd, rig, ["body", "connected", "root"])
    _edit(rig)
    rig.data.edit_bones["body"].use_connect = False
    _done()
    foot = EXPECTED["spider8"]["legs"]["L2"][1]
    rig.data.bones[foot].use_inherit_rotation = False
    refused(capfd, rig, [foot, "inherit"])


def test_a_posed_root_above_the_body_carries_nothing_away(addon):
    """The unkeyed root under the body bone is posed (lifted 0.1 S): the baked feet still stand on the floor
    where the walk put them."""
    rig, _ = build("spider8")
    span = SPANS["spider8"]
    _plane(8.0 * span)
    lift = rig.data.bones["root"].matrix_local.to_3x3().inverted() @ rig.matrix_world.to_3x3().inverted()
    rig.pose.bones["root"].location = lift @ Vector((0.0, 0.0, 0.1 * span))  # 0.1 S up in world
    assert adopt(rig) == {"FINISHED"}
    assert _bake(rig, 24) == {"FINISHED"}
    bpy.context.scene.frame_set(12)
    feet = [rig.matrix_world @ rig.pose.bones[tip].tail for name, _r, tip in expected_legs("spider8")
            if rig[f"contact_{name}"] > 0.5]
    assert len(feet) >= 4 and max(abs(f.z) for f in feet) < 0.01 * span, [round(f.z / span, 3) for f in feet]


@pytest.mark.parametrize("kind", ["spider8", "spider8_fbx", "insect6"])
def test_an_adopted_rigs_leg_clearance_is_measured_with_its_own_skin(campaign, kind):
    """Issue #12 for adopted rigs: the clearance between legs is measured with the radii of the user's own
    skin (each leg bone's spindle, read from the vertices it drives), not a generated spider's tubes: every
    leg bone's measured radius is the spindle it was built with, within 3 %, however the rig is scaled."""
    res = _kind(campaign, kind)
    assert "measured" in res, res.get("measure_error") or res.get("errors")
    design = user_rigs._spider_design(8) if kind.startswith("spider8") else user_rigs._insect_design()
    built = sorted({b.radius for b in design if b.radius > 0 and b.name not in {"body", "root"}})
    design_span = user_rigs.leg_span(user_rigs.foot_tips(design))
    for walk in WALKS:
        m = res["measured"]["walks"].get(f"{kind}.{walk}")
        if m is None or "error" in m:
            continue  # reported by the walk's own test
        radii = np.array(m["leg_radii_S"])
        assert radii.shape[0] == len(expected_legs(kind)), radii.shape
        # Every leg of these designs has the same spindles, thickest at the hip: built in that order.
        want = np.array(built[::-1]) / design_span * SPANS[kind] / m["read_span"]
        np.testing.assert_allclose(radii, np.broadcast_to(want, radii.shape), rtol=0.03, err_msg=walk)


#: The rigs' designs (tests/user_rigs.py): each leg bone carries a spindle of skin of its ``radius``.
DESIGNS = {"spider8": lambda: user_rigs._spider_design(8), "spider8_fbx": lambda: user_rigs._spider_design(8),
           "insect6": user_rigs._insect_design, "crab10": user_rigs._crab_design}


def _built_radii(kind) -> dict[str, float]:
    """Each leg bone's spindle radius as the rig was built, in leg spans."""
    design = DESIGNS[kind]()
    span = user_rigs.leg_span(user_rigs.foot_tips(design))
    return {b.name: b.radius / span for b in design if b.radius > 0}


def test_skin_radii_are_the_enclosing_radius_of_the_vertices_each_bone_drives():
    """The pure core: points scattered round random bones at random radii (one in twelve sticking out
    further, as spines) give each bone its radius within 2 %; a bone that drives none is NaN, and in a leg it
    takes its nearest measured neighbour's radius."""
    from arachnid_addon.sim.skin_radii import bone_radii, chain_radii

    rng = np.random.default_rng(12)
    heads = rng.normal(size=(4, 3))
    tails = heads + rng.normal(size=(4, 3))
    radii = rng.uniform(0.02, 0.2, size=4)
    points, owner = [], []
    for bone in range(3):  # bone 3 drives nothing
        axis = tails[bone] - heads[bone]
        side = np.cross(axis, rng.normal(size=(400, 3)))
        side /= np.linalg.norm(side, axis=1, keepdims=True)
        out = np.where(np.arange(400) % 12 == 0, 2.5, rng.uniform(0.985, 1.0, size=400))
        points.append(heads[bone] + rng.uniform(0, 1, (400, 1)) * axis + side * (radii[bone] * out)[:, None])
        owner.append(np.full(400, bone))
    got = bone_radii(np.concatenate(points), np.concatenate(owner), heads, tails)
    np.testing.assert_allclose(got[:3], radii[:3], rtol=0.02)
    assert np.isnan(got[3])
    assert chain_radii({"a": 1.0, "c": 3.0}, ("a", "b", "c", "d")) == (1.0, 1.0, 3.0, 3.0)
    assert chain_radii({}, ("a", "b")) is None
    with pytest.raises(ValueError, match="owner"):
        bone_radii(np.zeros((5, 3)), np.zeros(4, dtype=int), heads, tails)


@pytest.mark.parametrize("kind", KINDS)
def test_adopting_measures_each_leg_bones_radius_from_its_skin_and_the_walk_keeps_legs_that_far_apart(addon,
                                                                                                       kind):
    """Adopt Rig reads each leg bone's radius from the skin it deforms and stores it in ``rig.arachnid``:
    every leg bone's is the spindle it was built with within 3 % (the crab's claws twice as thick as its other
    legs, the FBX rig in its centimetres), and the walk built from the rig keeps its legs apart by those radii
    (its spider's leg radii, metres at world size, are the spindles within 3 %)."""
    rig, _skin = build(kind)
    assert adopt(rig) == {"FINISHED"}
    s = rig.arachnid
    built = _built_radii(kind)
    stored = {item.name: item.radius / s.span for item in s.bone_radii}
    leg_bones = {n for _name, root, tip in expected_legs(kind) for n in chain(rig, root, tip)}
    assert set(stored) == leg_bones, sorted(set(stored) ^ leg_bones)
    for name in leg_bones:
        assert stored[name] == pytest.approx(built[name], rel=0.03), name
    scene_io = sys.modules[addon + ".arachnid_addon.blender.scene_io"]
    model = sys.modules[addon + ".arachnid_addon.sim.model"]
    spider = model.Spider(scene_io.spider_params(rig, bpy.context.scene))
    for leg, (name, root, tip) in enumerate(expected_legs(kind)):
        bones = chain(rig, root, tip)
        want = [built[n] for n in bones] + [0.0] * (spider.leg_radii.shape[1] - len(bones))  # padding: none
        np.testing.assert_allclose(spider.leg_radii[leg] / spider.S, want, rtol=0.03, err_msg=name)


def test_a_rig_without_a_skin_keeps_the_generated_leg_thickness_and_says_so(addon, capfd):
    """With its skin deleted, the crab adopts, its message says no skin is weighted to its legs, it stores no
    radii and its walk keeps the legs apart by a generated spider's leg thickness."""
    rig, skin = build("crab10")
    bpy.data.objects.remove(skin)
    capfd.readouterr()
    assert adopt(rig) == {"FINISHED"}
    said = capfd.readouterr()
    assert "no skin" in said.out + said.err, (said.out + said.err)[-600:]
    assert len(rig.arachnid.bone_radii) == 0
    scene_io = sys.modules[addon + ".arachnid_addon.blender.scene_io"]
    model = sys.modules[addon + ".arachnid_addon.sim.model"]
    body_mesh = sys.modules[addon + ".arachnid_addon.sim.body_mesh"]
    spider = model.Spider(scene_io.spider_params(rig, bpy.context.scene))
    np.testing.assert_allclose(spider.leg_radii, body_mesh.leg_tube_radii(spider.skeleton) * spider.S)


def test_legs_the_skin_does_not_reach_are_named_and_keep_the_generated_thickness(addon, capfd):
    """A skin that leaves one leg unweighted (as one mirrored by a modifier leaves a side): the spider rig adopts,
    the report names that leg as having no skin vertices and the generated thickness, its bones get the generated
    spider's radii while the other legs keep their skin's."""
    rig, skin = build("spider8")
    for name in user_rigs.spider8_leg_names(2, "R"):
        skin.vertex_groups.remove(skin.vertex_groups[name])
    capfd.readouterr()
    assert adopt(rig) == {"FINISHED"}
    said = capfd.readouterr()
    text = said.out + said.err
    assert "no skin vertices are weighted to legs" in text and "R2" in text.split("no skin vertices")[1][:80], \
        text[-600:]
    stored = {item.name for item in rig.arachnid.bone_radii}
    assert not stored.intersection(user_rigs.spider8_leg_names(2, "R"))
    assert set(user_rigs.spider8_leg_names(2, "L")) <= stored
    scene_io = sys.modules[addon + ".arachnid_addon.blender.scene_io"]
    model = sys.modules[addon + ".arachnid_addon.sim.model"]
    body_mesh = sys.modules[addon + ".arachnid_addon.sim.body_mesh"]
    spider = model.Spider(scene_io.spider_params(rig, bpy.context.scene))
    tubes = body_mesh.leg_tube_radii(spider.skeleton) * spider.S
    r2 = spider.skeleton.legs.names.index("R2")
    np.testing.assert_allclose(spider.leg_radii[r2], tubes[r2])
    assert not np.allclose(spider.leg_radii[spider.skeleton.legs.names.index("L2")], tubes[r2])


#: With footholds spaced from the other feet (stepping.keep_feet_apart) and the legs kept apart by the rig's own
#: skin radii, the most a rig's legs may touch (share of frames, mean over the campaign's walks) measured with its
#: own skin. Measured: crab10 0.073 (0.042..0.109 a walk; 0.26 with feet spaced only by angle, 0.32 with the legs
#: kept apart by a generated spider's thinner tubes), spider8 and spider8_fbx 0.012 (0.027; 0.060).
SPACED_TOUCHING_MEAN_MAX = {"crab10": 0.10, "spider8": 0.02, "spider8_fbx": 0.02}


@pytest.mark.parametrize("kind", SPACED_TOUCHING_MEAN_MAX)
def test_footholds_spaced_from_the_other_feet_keep_an_adopted_rigs_legs_from_touching(campaign, kind):
    """Issue #12, prevented where it starts: each new foothold keeps the two legs' skin radii plus a margin
    from every other foot, planted or planned, and does not cross a same-side leg seen from above, so the
    crab's crowded two-bone legs (whose tips overlap whenever two feet stand within 0.019 S) and the spiders'
    legs touch, measured with the rig's own skin after reload, in at most ``SPACED_TOUCHING_MEAN_MAX`` of the
    frames on average over the walks."""
    res = _kind(campaign, kind)
    assert "measured" in res, res.get("measure_error") or res.get("errors")
    shares = {}
    for walk in WALKS:
        m = res["measured"]["walks"].get(f"{kind}.{walk}")
        if m is not None and "error" not in m:
            shares[walk] = m["figures"]["legs_touching_share"]
    assert len(shares) == len(WALKS), f"walks not measured: {set(WALKS) - set(shares)}"
    assert np.mean(list(shares.values())) <= SPACED_TOUCHING_MEAN_MAX[kind], shares


def test_a_rig_scaled_to_zero_is_refused_with_a_message_and_left_as_it_was(addon, capfd):
    """A careless user's rig at scale 0: Adopt says its scale is zero and changes nothing (before, a numpy
    traceback from the up direction's solve)."""
    rig, _skin = build("spider8")
    rig.scale = (0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    select_only(rig)
    refused(capfd, rig, ["zero scale"])


def test_skin_radii_survive_detect_again_save_and_reload_and_the_rebake_is_the_same(addon, tmp_path):
    """Detect pressed twice keeps one radius per leg bone; the radii are saved with the file, and baking again
    after reloading it gives the same pose as the bake before saving."""
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    rig, _skin = build("spider8")
    assert adopt(rig) == {"FINISHED"}
    count = len(rig.arachnid.bone_radii)
    assert count == 32
    assert adopt(rig) == {"FINISHED"}
    assert len(rig.arachnid.bone_radii) == count
    radii = {item.name: item.radius for item in rig.arachnid.bone_radii}
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=24) == {"FINISHED"}
    bpy.context.scene.frame_set(24)
    pose = [np.array(pb.matrix_basis) for pb in rig.pose.bones]
    name, path = rig.name, tmp_path / "adopted.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    rig = bpy.data.objects[name]
    assert {item.name: item.radius for item in rig.arachnid.bone_radii} == radii
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=24) == {"FINISHED"}
    bpy.context.scene.frame_set(24)
    for before, after in zip(pose, [np.array(pb.matrix_basis) for pb in rig.pose.bones], strict=True):
        np.testing.assert_allclose(after, before, atol=1e-6)
