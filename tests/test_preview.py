"""The live preview follows what the user changes (surface edits, a moved floor, settings), walks spiders of
any Body Height, size and surface as the bake does; bad settings are refused; the sidebar panel says what
is going on. Driven through the installed zip's operators, handlers and panel, as a user would."""

import sys
from types import SimpleNamespace

import bmesh
import bpy
import numpy as np
import pytest

from tests.test_shell import SPAN, add_spider, cancelled, pose_snapshot, select_only


def _preview_module(addon):
    return sys.modules[addon + ".arachnid_addon.blender.preview"]


def _floor(size=3.0, location=(0.0, 0.0, 0.0), collection=None):
    bpy.ops.mesh.primitive_plane_add(size=size, location=location)
    floor = bpy.context.active_object
    if collection is not None:
        for coll in list(floor.users_collection):
            coll.objects.unlink(floor)
        collection.objects.link(floor)
    return floor


def _collection(name):
    coll = bpy.data.collections.new(name)
    bpy.context.scene.collection.children.link(coll)
    return coll


def _floor_height(floor):
    """The highest z of the floor as evaluated (modifiers included), in world space."""
    ev = floor.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    try:
        return max((floor.matrix_world @ v.co).z for v in mesh.vertices)
    finally:
        ev.to_mesh_clear()


def _root_z_now(rig):
    """The world height of the rig's root bone (where the walk puts the spider) as posed now."""
    return (rig.matrix_world @ rig.pose.bones["root"].matrix.translation).z


def _root_z(rig, frame):
    bpy.context.scene.frame_set(frame)
    return _root_z_now(rig)


def _bake_pose(rig, frame, frame_end=12):
    """The pose at ``frame`` of a fresh bake of ``rig`` (then cleared, so the preview drives it again)."""
    scene = bpy.context.scene
    now = scene.frame_current
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=frame_end) == {"FINISHED"}
    scene.frame_set(frame)
    pose = pose_snapshot(rig)
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    scene.frame_set(now)
    return pose


# -- 1. The preview cache refreshes after edits ---------------------------------------------------------------

def _edit_in_edit_mode(floor):
    select_only(floor)
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(floor.data)
    for v in bm.verts:
        v.co.z += 0.1
    bmesh.update_edit_mesh(floor.data)
    bpy.ops.object.mode_set(mode="OBJECT")


def _edit_with_bmesh(floor):
    bm = bmesh.new()
    bm.from_mesh(floor.data)
    for v in bm.verts:
        v.co.z += 0.1
    bm.to_mesh(floor.data)
    bm.free()
    floor.data.update()


def _add_modifier(floor):
    mod = floor.modifiers.new("Lift", "DISPLACE")  # no texture: every vertex moves along its normal
    mod.strength = 0.2


def _change_modifier(floor):
    mod = floor.modifiers.new("Lift", "DISPLACE")
    mod.strength = 0.05
    scene = bpy.context.scene
    scene.frame_set(11)
    scene.frame_set(10)  # the preview walks on the floor with the first strength ...
    mod.strength = 0.25  # ... then the user changes it


@pytest.mark.parametrize("edit", [_edit_in_edit_mode, _edit_with_bmesh, _add_modifier, _change_modifier],
                         ids=["edit_mode", "bmesh_update", "modifier_added", "modifier_changed"])
def test_the_preview_walks_on_the_edited_surface(addon, edit):
    floor = _floor()
    rig = add_spider(location=(0.0, 0.0, 0.0), pause=False, seed=1)
    scene = bpy.context.scene
    scene.frame_set(1)
    assert _root_z(rig, 10) == pytest.approx(0.0, abs=0.01)
    edit(floor)
    scene.frame_set(11)  # one frame change after the edit
    z, preview = _root_z_now(rig), pose_snapshot(rig)
    height = _floor_height(floor)
    assert height > 0.09, "the edit did not raise the floor: the test would prove nothing"
    assert z == pytest.approx(height, abs=0.01), "the preview walks on the old floor"
    np.testing.assert_allclose(preview, _bake_pose(rig, 11), atol=2e-5, err_msg="the preview is not the bake")


def _move_floor_and_look(update):
    floor = _floor()
    rig = add_spider(location=(0.0, 0.0, 0.0), pause=False, seed=1)
    scene = bpy.context.scene
    scene.frame_set(1)
    assert _root_z(rig, 10) == pytest.approx(0.0, abs=0.01)
    floor.location = (0.3, 0.0, 0.15)
    if update:
        bpy.context.view_layer.update()  # what the viewport does after the user moved the floor
    scene.frame_set(11)  # one frame change after the move
    z, preview = _root_z_now(rig), pose_snapshot(rig)
    assert z == pytest.approx(0.15, abs=0.01), "the preview walks where the floor was"
    np.testing.assert_allclose(preview, _bake_pose(rig, 11), atol=2e-5, err_msg="the preview is not the bake")


def test_the_preview_follows_a_moved_floor(addon):
    _move_floor_and_look(update=True)


def test_the_preview_follows_a_floor_moved_by_a_script_at_the_next_frame_change(addon):
    _move_floor_and_look(update=False)


@pytest.mark.parametrize(("name", "value"), [("seed", 7), ("speed", 0.1)])
def test_the_preview_shows_the_walk_of_the_new_settings(addon, name, value):
    _floor()
    rig = add_spider(location=(0.0, 0.0, 0.0), pause=False, seed=1)
    scene = bpy.context.scene
    scene.frame_set(1)
    scene.frame_set(30)
    before = pose_snapshot(rig)
    setattr(rig.arachnid, name, value)
    scene.frame_set(30)  # one frame change after the edit
    after = pose_snapshot(rig)
    assert np.abs(after - before).max() > 1e-3, f"changing {name} did not change the previewed walk"
    np.testing.assert_allclose(after, _bake_pose(rig, 30, frame_end=30), atol=2e-5,
                               err_msg=f"the preview is not a bake with the new {name}")


# -- 2. Body Height --------------------------------------------------------------------------------------------

def _baked_walk(body_height, frames=48):
    from evaluation.readback import read_walk

    bpy.ops.wm.read_homefile(use_empty=True)
    _floor(size=4.0)
    rig = add_spider(location=(0.0, 0.0, 0.0), pause=False, seed=1, body_height=body_height)
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=frames) == {"FINISHED"}
    return read_walk(bpy.context.scene, rig, range(1, frames + 1))


@pytest.mark.parametrize("body_height", [0.7, 1.3])
def test_feet_stay_on_the_floor_at_another_body_height(addon, body_height):
    walk = _baked_walk(body_height)
    feet_z = walk.leg_joints[:, :, -1, 2]
    assert walk.contact.mean() > 0.5
    assert np.abs(feet_z[walk.contact]).max() < 0.001, "planted feet are off the floor"
    assert feet_z.min() > -0.005, "a foot went through the floor"
    assert np.ptp(walk.body_center[:, 0]) + np.ptp(walk.body_center[:, 1]) > 0.1, "the spider did not walk"


@pytest.mark.parametrize("body_height", [0.7, 1.3])
def test_the_body_stands_lower_or_higher_with_body_height(addon, body_height):
    natural = _baked_walk(1.0).body_center[:, 2].mean()
    assert natural == pytest.approx(0.1 * SPAN, rel=0.2)
    height = _baked_walk(body_height).body_center[:, 2].mean()
    assert height == pytest.approx(body_height * natural, rel=0.1), \
        f"body at {height:.4f} m with Body Height {body_height}, {natural:.4f} m at 1.0"


# -- 3. Refusals -----------------------------------------------------------------------------------------------
# test_shell covers no surface, an empty surface collection, an empty frame range, a non-spider selected, a
# spider far from the surface and a hand-keyed action; test_safety a non-finite speed, scale or target.

def test_bad_settings_are_refused_with_a_message_and_nothing_changes(addon, capfd):
    _floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    select_only(rig)
    rig.scale = (1.0, 2.0, 1.0)
    cancelled(capfd, [rig.name.lower(), "non-uniform", "scale"], frame_start=1, frame_end=10)
    rig.scale = (-1.0, 1.0, 1.0)  # mirrored
    cancelled(capfd, [rig.name.lower(), "negative scale"], frame_start=1, frame_end=10)
    rig.scale = (1.0, 1.0, 1.0)
    for itself in (rig, rig.children[0]):
        rig.arachnid.target = itself
        cancelled(capfd, ["target is the spider itself"], frame_start=1, frame_end=10)
    rig.arachnid.target = None
    rig.arachnid.pause_min, rig.arachnid.pause_max = 1.5, 0.5
    cancelled(capfd, ["pause max", "shorter than pause min"], frame_start=1, frame_end=10)
    rig.arachnid.pause_max = 1.5  # equal is fine
    assert rig.animation_data is None
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=3) == {"FINISHED"}, "the fixed settings still refused"


def test_a_target_on_another_floor_is_refused_as_unreachable(addon, capfd):
    _floor(size=1.0)
    _floor(size=1.0, location=(5.0, 0.0, 0.0))
    target = bpy.data.objects.new("Far Goal", None)
    target.location = (5.0, 0.0, 0.0)
    bpy.context.scene.collection.objects.link(target)
    rig = add_spider(location=(0.0, 0.0, 0.0), target=target)
    select_only(rig)
    cancelled(capfd, ["cannot reach", "far goal"], frame_start=1, frame_end=10)
    assert rig.animation_data is None
    target.location = (0.3, 0.2, 0.0)  # on its own floor: reachable
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=3) == {"FINISHED"}


# -- 4. Spiders of two sizes -----------------------------------------------------------------------------------

def _bake_and_compare(rigs, poses, frame_end):
    """Bake ``rigs`` over 1..``frame_end`` and check every previewed pose {frame: [snapshot per rig]}."""
    select_only(*rigs)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=frame_end) == {"FINISHED"}
    for frame, snaps in poses.items():
        bpy.context.scene.frame_set(frame)
        for rig, snap in zip(rigs, snaps, strict=True):
            np.testing.assert_allclose(pose_snapshot(rig), snap, atol=2e-5, err_msg=f"{rig.name}, frame {frame}")


def _preview_poses(rigs, frames):
    out = {}
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        out[frame] = [pose_snapshot(rig) for rig in rigs]
    return out


def test_a_small_and_a_large_spider_bake_together_each_at_its_size(addon):
    from evaluation.readback import read_walk

    _floor(size=8.0)
    small = add_spider((-0.8, 0.0, 0.0), span=0.1, pause=False, seed=1)
    large = add_spider((0.8, 0.0, 0.0), span=0.5, pause=False, seed=2)
    rigs = (small, large)
    frames = (1, 24, 48, 12)
    preview = _preview_poses(rigs, frames)
    for k, rig in enumerate(rigs):
        assert np.abs(preview[48][k] - preview[1][k]).max() > 1e-3, f"{rig.name} did not walk in the preview"
    _bake_and_compare(rigs, preview, 48)
    walks = [read_walk(bpy.context.scene, rig, range(1, 49)) for rig in rigs]
    heights, reaches = [], []
    for rig, walk in zip(rigs, walks, strict=True):
        span = rig.arachnid.span
        assert walk.span == pytest.approx(span)
        feet = walk.leg_joints[:, :, -1]
        assert np.abs(feet[..., 2][walk.contact]).max() < 0.03 * span, f"{rig.name}'s feet are off the floor"
        assert feet[..., 2].min() > -0.03 * span, f"{rig.name}'s feet went through the floor"
        heights.append(walk.body_center[:, 2].mean())
        reaches.append(max(np.linalg.norm(a - b) for a in feet[0] for b in feet[0]))  # foot to foot, frame 1
    assert heights[1] / heights[0] == pytest.approx(5.0, rel=0.05), f"body heights {heights}"
    assert reaches[1] / reaches[0] == pytest.approx(5.0, rel=0.05), f"stances {reaches}"


# -- 5. Spiders on two surfaces --------------------------------------------------------------------------------

def test_spiders_on_two_surfaces_preview_each_on_its_own_floor_as_baked(addon):
    from evaluation.readback import RigReader

    low, high = _collection("Low"), _collection("High")
    floors = {"Low": (0.0, 0.0, 0.0), "High": (4.0, 0.0, 0.5)}
    _floor(size=3.0, location=floors["Low"], collection=low)
    _floor(size=3.0, location=floors["High"], collection=high)
    a = add_spider(location=floors["Low"], surface=low, pause=False, seed=1)
    b = add_spider(location=floors["High"], surface=high, pause=False, seed=2)
    rigs = (a, b)
    preview = _preview_module(addon)
    readers = [RigReader(rig) for rig in rigs]
    frames = (1, 30, 60, 15, 45)  # scrubbing forward and back
    poses = {}
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        poses[frame] = [pose_snapshot(rig) for rig in rigs]
        for reader in readers:
            reader.read()
    assert len(preview._groups) == 2, "the spiders on two surfaces were not previewed apart"
    assert not any(preview.cache_id(rig) in preview.errors for rig in rigs), preview.errors
    for k, (rig, reader, where) in enumerate(zip(rigs, readers, floors.values(), strict=True)):
        assert np.abs(poses[60][k] - poses[1][k]).max() > 1e-3, f"{rig.name} did not walk"
        feet = np.array(reader.frames["joints"])[:, :, -1]  # (frames, legs, 3)
        centre = np.array(reader.frames["centre"])
        assert np.abs(feet[..., :2] - np.array(where[:2])).max() < 1.5, f"{rig.name} left its floor"
        assert feet[..., 2].min() > where[2] - 0.005, f"{rig.name}'s feet are below its floor"
        assert np.median(feet[..., 2]) == pytest.approx(where[2], abs=0.003), f"{rig.name} is not on its floor"
        assert np.abs(centre[:, 2] - where[2] - 0.1 * SPAN).max() < 0.01, f"{rig.name}'s body is not on its floor"
    _bake_and_compare(rigs, poses, 60)


# -- 6. The panel ----------------------------------------------------------------------------------------------

class _Layout:
    """A stand-in for bpy.types.UILayout: every call is recorded and returns another recording layout."""

    def __init__(self, log):
        self._log = log

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self._log.append((name, args, kwargs))
            return _Layout(self._log)
        return call


def _draw(obj):
    """What the Arachnid panel draws with ``obj`` active: {'labels': [...], 'props': [...], 'operators': [...]}."""
    log = []
    context = SimpleNamespace(active_object=obj, scene=bpy.context.scene)
    bpy.types.ARACHNID_PT_spider.draw(SimpleNamespace(layout=_Layout(log)), context)
    labels = [(kw.get("text"), kw.get("icon")) for name, _args, kw in log if name == "label"]
    return {"labels": labels, "texts": [text for text, _icon in labels],
            "props": [args[1] for name, args, _kw in log if name == "prop"],
            "operators": [args[0] for name, args, _kw in log if name == "operator"]}


def test_the_panel_without_a_spider_offers_to_add_one(addon):
    drawn = _draw(None)
    assert drawn["operators"] == ["arachnid.spider_add"]
    assert drawn["texts"] == ["Select a spider to set it up"] and drawn["props"] == []
    floor = _floor()
    assert _draw(floor)["texts"] == ["Select a spider to set it up"], "a plain mesh is not a spider"


def test_the_panel_shows_a_spiders_settings(addon):
    _floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    for obj in (rig, rig.children[0]):  # the rig, or its body mesh
        drawn = _draw(obj)
        assert rig.name in drawn["texts"]
        for prop in ("surface", "target", "speed", "seed", "wander_size", "gait", "stride", "body_height", "pause",
                     "pause_min", "pause_max", "preview"):
            assert prop in drawn["props"], prop
        assert {"arachnid.bake", "arachnid.bake_clear"} <= set(drawn["operators"])
        assert not [t for t in drawn["texts"] if t.startswith(("Baked", "Capped")) or "not in this scene" in t]
        assert not [icon for _t, icon in drawn["labels"] if icon == "ERROR"]


def test_the_panel_shows_the_previews_error(addon):
    _floor()
    rig = add_spider(location=(0.0, 0.0, 5.0))  # far above the floor: nothing to stand on
    bpy.context.scene.frame_set(2)
    preview = _preview_module(addon)
    error = preview.errors.get(preview.cache_id(rig))
    assert error and "from the nearest surface" in error
    assert (error, "ERROR") in _draw(rig)["labels"]
    rig.location = (0.0, 0.0, 0.0)  # fixed: the error goes
    bpy.context.view_layer.update()  # as the viewport does after a move
    bpy.context.scene.frame_set(3)
    assert not [icon for _t, icon in _draw(rig)["labels"] if icon == "ERROR"]


def test_the_panel_says_a_spider_is_baked(addon):
    _floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=5) == {"FINISHED"}
    assert "Baked: playing from keyframes" in _draw(rig)["texts"]
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert "Baked: playing from keyframes" not in _draw(rig)["texts"]


def test_the_panel_notes_a_capped_speed(addon):
    _floor()
    rig = add_spider(location=(0.0, 0.0, 0.0), speed=3.0)  # a 0.25 m huntsman tops out at 1.5 spans/s
    assert "Capped at 0.375 m/s: a huntsman's top speed at this size" in _draw(rig)["texts"]
    rig.arachnid.speed = 0.3
    assert not [t for t in _draw(rig)["texts"] if t.startswith("Capped")]


def test_the_panel_notes_a_target_not_in_the_scene(addon):
    _floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    target = bpy.data.objects.new("Goal", None)
    bpy.context.scene.collection.objects.link(target)
    rig.arachnid.target = target
    assert not [t for t in _draw(rig)["texts"] if "not in this scene" in t]
    bpy.context.scene.collection.objects.unlink(target)  # still set in the field, gone from the scene
    assert "Goal is not in this scene: wandering" in _draw(rig)["texts"]
