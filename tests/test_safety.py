"""Nothing of the user's is lost: their keys in the bake's action, a hand-edited copy of the bake, their own
custom properties, a linked rig, a rig with a bone deleted. Driven through the operators of the installed zip."""

import bpy
import numpy as np
import pytest

from tests.test_shell import add_spider, driven_bake, select_only, snapshot_scene

FLOOR = 3.0


def add_floor(size=FLOOR):
    bpy.ops.mesh.primitive_plane_add(size=size)
    return bpy.context.active_object


@pytest.fixture()
def baked(addon):
    add_floor()
    rig = add_spider(location=(0.0, 0.0, 0.0), seed=3)
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=12) == {"FINISHED"}
    return rig


def _fcurves(rig):
    anim = rig.animation_data
    action = anim.action
    if hasattr(action, "layers"):
        from bpy_extras import anim_utils

        return anim_utils.action_get_channelbag_for_slot(action, anim.action_slot).fcurves
    return action.fcurves


def _user_location_keys(rig):
    """Key the rig object's location at frames 1 and 12, as a user does after a bake."""
    rig.location = (0.0, 0.0, 0.0)
    rig.keyframe_insert("location", frame=1)
    rig.location = (0.0, 0.0, 0.01)
    rig.keyframe_insert("location", frame=12)


def _location_at(rig, frame):
    bpy.context.scene.frame_set(frame)
    return tuple(rig.location)


def test_rebake_and_clear_keep_the_users_own_keys_in_the_bakes_action(baked, capfd):
    rig = baked
    _user_location_keys(rig)
    action = rig.animation_data.action
    assert action.get("arachnid_bake") is not None, "Blender keyed into the bake's action"
    rig.arachnid.seed = 4
    capfd.readouterr()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=12) == {"FINISHED"}
    assert "walk moves with it" in "".join(capfd.readouterr()), "the report did not warn that the rig is keyed"
    paths = {(fc.data_path, fc.array_index) for fc in _fcurves(rig)}
    assert ("location", 2) in paths, "re-bake removed the user's location keys"
    np.testing.assert_allclose(_location_at(rig, 12), (0.0, 0.0, 0.01), atol=1e-6)
    assert any(p.startswith('pose.bones["L1') for p, _i in paths)

    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert rig.animation_data is not None and rig.animation_data.action is not None, "clear removed the user's keys"
    paths = {(fc.data_path, fc.array_index) for fc in _fcurves(rig)}
    assert paths == {("location", 0), ("location", 1), ("location", 2)}, paths
    np.testing.assert_allclose(_location_at(rig, 12), (0.0, 0.0, 0.01), atol=1e-6)
    assert not [k for k in rig.keys() if k.startswith("contact_")]  # noqa: SIM118 (ID properties)
    # The action still holds the user's keys: baking again writes beside them.
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=12) == {"FINISHED"}
    assert any(fc.data_path.startswith("pose.bones") for fc in _fcurves(rig))
    np.testing.assert_allclose(_location_at(rig, 12), (0.0, 0.0, 0.01), atol=1e-6)


def test_a_hand_edited_copy_of_the_bake_is_never_replaced(baked, capfd):
    rig = baked
    original = rig.animation_data.action
    copy = original.copy()
    copy.name = "MyEditedWalk"
    copy.use_fake_user = False
    rig.animation_data.action = copy
    before = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=12) == {"CANCELLED"}
    text = capfd.readouterr()
    assert "copy" in (text.out + text.err).lower()
    assert snapshot_scene() == before
    assert rig.animation_data.action == copy and "MyEditedWalk" in bpy.data.actions
    assert bpy.ops.arachnid.bake_clear() == {"CANCELLED"}, "clear removed a copy it did not make"
    assert "MyEditedWalk" in bpy.data.actions


def test_a_duplicated_rig_owns_its_own_copy_of_the_bake(baked):
    rig = baked
    bpy.ops.object.duplicate()
    twin = bpy.context.active_object
    assert twin != rig and twin.animation_data.action != rig.animation_data.action
    select_only(twin)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=12) == {"FINISHED"}
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert rig.animation_data.action is not None, "clearing the duplicate cleared the original"


def test_clear_removes_only_the_contact_properties_arachnid_made(addon):
    add_floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    rig["contact_L1"] = 0.5  # the user's own, made before the bake
    rig["contact_notes"] = "mine"
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=6) == {"FINISHED"}
    assert "contact_R4" in rig
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert "contact_L1" in rig and rig["contact_notes"] == "mine"
    assert "contact_R4" not in rig


def test_a_rig_missing_a_bone_is_refused_before_simulating_and_keeps_no_new_property(addon, capfd):
    add_floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    select_only(rig)
    bpy.ops.object.mode_set(mode="EDIT")
    rig.data.edit_bones.remove(rig.data.edit_bones["L4.coxa"])
    bpy.ops.object.mode_set(mode="OBJECT")
    before = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=200) == {"CANCELLED"}
    text = capfd.readouterr()
    assert "l4.coxa" in (text.out + text.err).lower()
    assert snapshot_scene() == before
    assert not [k for k in rig.keys() if k.startswith("contact_")]  # noqa: SIM118 (ID properties)


def test_a_contact_property_of_the_users_that_is_text_is_refused_and_the_old_bake_kept(baked, capfd):
    rig = baked
    before_paths = {(fc.data_path, fc.array_index) for fc in _fcurves(rig)}
    rig["contact_R2"] = "my note"
    snapshot = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=12) == {"CANCELLED"}
    assert "contact_r2" in "".join(capfd.readouterr()).lower()
    assert snapshot_scene() == snapshot and rig["contact_R2"] == "my note"
    assert {(fc.data_path, fc.array_index) for fc in _fcurves(rig)} == before_paths, "the old bake was damaged"


def test_a_linked_rig_without_an_override_is_refused(addon, tmp_path, capfd):
    add_floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    library = tmp_path / "lib.blend"
    bpy.data.libraries.write(str(library), {rig, *rig.children})
    bpy.ops.wm.read_homefile(use_empty=True)
    add_floor()
    with bpy.data.libraries.load(str(library), link=True) as (_src, dst):
        dst.objects = ["Spider"]
    linked = dst.objects[0]
    bpy.context.scene.collection.objects.link(linked)
    select_only(linked)
    before = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=6) == {"CANCELLED"}
    text = capfd.readouterr()
    assert "library override" in (text.out + text.err).lower()
    assert snapshot_scene() == before and linked.animation_data is None


def _root_path(rig, frames):
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        out.append(np.array(rig.matrix_world @ rig.pose.bones["root"].matrix.translation))
    return np.array(out)


@pytest.mark.parametrize("span", [0.001, 0.25, 25.0])
def test_speed_is_capped_at_the_species_top_speed_whatever_the_size(addon, capfd, span):
    """At 0.25 m/s a 1 mm spider would run 250 spans a second: it runs at its top speed and the report
    says so; a 25 m spider at 0.25 m/s is not capped."""
    from arachnid_addon.sim.skeleton import SPECIES

    top_spans = SPECIES["huntsman"].top_speed_spans
    add_floor(size=max(40.0 * span, 3.0))
    bpy.context.scene.cursor.location = (0.0, 0.0, 0.0)
    assert bpy.ops.arachnid.spider_add(span=span) == {"FINISHED"}
    rig = bpy.context.active_object
    rig.arachnid.pause = False
    rig.arachnid.speed = 0.25
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=49) == {"FINISHED"}
    text = capfd.readouterr()
    capped = top_spans * span < 0.25
    assert ("capped" in (text.out + text.err)) == capped
    path = _root_path(rig, range(1, 50))
    step = np.linalg.norm(np.diff(path, axis=0), axis=1) / span  # spans per frame
    expected = min(0.25 / span, top_spans) / 24.0
    assert step.max() <= 1.15 * expected, f"{step.max():.3f} spans a frame, expected at most {expected:.3f}"
    assert np.median(step[24:]) >= 0.5 * expected, "the spider did not walk at its speed"


@pytest.mark.parametrize("value", [float("nan"), float("inf")])  # Blender stores inf as the largest float
def test_a_speed_that_is_not_a_number_is_refused(addon, capfd, value):
    add_floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    rig.arachnid.speed = value
    select_only(rig)
    before = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=6) == {"CANCELLED"}
    assert "speed" in "".join(capfd.readouterr()).lower()
    assert snapshot_scene() == before


def test_bad_transforms_are_refused_with_a_message(addon, capfd):
    add_floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    target = bpy.data.objects.new("Goal", None)
    bpy.context.scene.collection.objects.link(target)
    rig.arachnid.target = target
    select_only(rig)
    target.location = (float("nan"), 0.0, 0.0)
    before = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=6) == {"CANCELLED"}
    assert "goal" in "".join(capfd.readouterr()).lower()
    target.location = (0.5, 0.0, 0.0)
    rig.scale = (float("inf"),) * 3  # Blender stores the largest float
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=6) == {"CANCELLED"}
    assert "scale" in "".join(capfd.readouterr()).lower()
    rig.scale = (1.0, 1.0, 1.0)
    assert snapshot_scene() == before


def test_a_spider_far_from_the_world_origin_is_refused(addon, capfd):
    bpy.ops.mesh.primitive_plane_add(size=3.0, location=(1.0e6, 0.0, 0.0))
    rig = add_spider(location=(1.0e6, 0.0, 0.0))
    select_only(rig)
    before = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=6) == {"CANCELLED"}
    assert "origin" in "".join(capfd.readouterr()).lower()
    assert snapshot_scene() == before


def test_a_deleted_target_counts_as_no_target(addon):
    add_floor()
    rig = add_spider(location=(0.0, 0.0, 0.0), seed=5)
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=30) == {"FINISHED"}
    wander = _root_path(rig, range(1, 31))
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    target = bpy.data.objects.new("Goal", None)
    target.location = (1.0, 0.0, 0.0)
    bpy.context.scene.collection.objects.link(target)
    rig.arachnid.target = target
    select_only(target)
    assert bpy.ops.object.delete() == {"FINISHED"}
    assert rig.arachnid.target is not None, "the setting still points at the deleted object"
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=30) == {"FINISHED"}
    np.testing.assert_allclose(_root_path(rig, range(1, 31)), wander, atol=1e-6)


def test_a_rig_carried_by_an_animated_parent_is_refused(addon, capfd):
    add_floor()
    rig = add_spider(location=(0.0, 0.0, 0.0))
    carrier = bpy.data.objects.new("Cart", None)
    bpy.context.scene.collection.objects.link(carrier)
    carrier.keyframe_insert("location", frame=1)
    carrier.location.x = 1.0
    carrier.keyframe_insert("location", frame=20)
    rig.parent = carrier
    select_only(rig)
    before = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=6) == {"CANCELLED"}
    assert "carried" in "".join(capfd.readouterr()).lower()
    assert snapshot_scene() == before


def test_a_linked_duplicate_never_changes_the_original_bake(baked, capfd):
    """Alt+D shares the bake's action: baking the duplicate is refused (it would rewrite the original's walk)
    and clearing it only unassigns it from the duplicate."""
    rig = baked
    action = rig.animation_data.action
    paths = {(fc.data_path, fc.array_index) for fc in _fcurves(rig)}
    bpy.ops.object.duplicate(linked=True)
    twin = bpy.context.active_object
    assert twin != rig and twin.animation_data.action == action
    select_only(twin)
    twin.arachnid.seed = 11
    before = snapshot_scene()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=12) == {"CANCELLED"}
    assert "single-user" in "".join(capfd.readouterr()).lower()
    assert snapshot_scene() == before
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert twin.animation_data is None or twin.animation_data.action is None
    assert rig.animation_data.action == action
    assert {(fc.data_path, fc.array_index) for fc in _fcurves(rig)} == paths, "the original bake was changed"


def test_a_modal_bake_that_finds_a_rig_changed_when_it_ends_writes_nothing(addon):
    """The modal bake keeps the UI live: a rig given an action of the user's while it ran makes the bake
    write no rig at all (not the ones before it)."""
    from types import SimpleNamespace

    add_floor()
    first = add_spider(location=(-0.4, 0.0, 0.0))
    second = add_spider(location=(0.4, 0.0, 0.0))
    select_only(first, second)
    Driven = driven_bake(1, 6)
    op = Driven()
    mine = bpy.data.actions.new("MyOwnAction")
    later = max((first, second), key=lambda r: r.name)
    later.animation_data_create().action = mine
    while (result := op.modal(bpy.context, SimpleNamespace(type="TIMER"))) == {"RUNNING_MODAL"}:
        pass
    assert result == {"CANCELLED"} and "nothing was written" in op.reports[-1][1]
    earlier = first if later is second else second
    assert earlier.animation_data is None or earlier.animation_data.action is None, "one rig was baked"
    assert later.animation_data.action == mine


def test_an_ant_and_a_spider_bake_together_on_one_floor(addon):
    """Creatures with different legs on one surface are simulated apart (each its own batch) in the preview
    and in one bake, and each rig gets its own contact channels (three per side for the ant)."""
    add_floor()
    bpy.context.scene.cursor.location = (-0.4, 0.0, 0.0)
    assert bpy.ops.arachnid.spider_add(span=0.2, species="ant") == {"FINISHED"}
    ant = bpy.context.active_object
    spider = add_spider(location=(0.4, 0.0, 0.0))
    scene = bpy.context.scene
    scene.frame_set(1)
    start = [np.array(r.pose.bones["root"].location) for r in (ant, spider)]
    scene.frame_set(12)  # the live preview walks both, each in its own batch
    for rig, before in zip((ant, spider), start, strict=True):
        assert np.abs(np.array(rig.pose.bones["root"].location) - before).max() > 1e-3, f"{rig.name} did not walk"
    select_only(ant, spider)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=24) == {"FINISHED"}
    assert [leg.name for leg in ant.arachnid.legs] == ["L1", "L2", "L3", "R1", "R2", "R3"]
    assert "contact_R3" in ant and "contact_R4" not in ant and "contact_R4" in spider
    bpy.context.scene.frame_set(24)
    for rig in (ant, spider):
        feet = [(rig.matrix_world @ rig.pose.bones[f"{leg.name}.tarsus"].tail).z for leg in rig.arachnid.legs]
        assert min(feet) > -0.002 and sorted(feet)[len(feet) // 2 - 1] < 0.003, f"{rig.name}'s feet: {feet}"
