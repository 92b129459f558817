"""The same walk whatever the scene's current frame, in the preview and the bake; the preview's cache
follows edits, keeps one walk per rig (duplicates too) and stays bounded."""

import sys

import bpy
import numpy as np
import pytest

from tests.test_shell import add_spider, pose_snapshot, select_only


def _baked_poses(rig, frames):
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        out.append(pose_snapshot(rig))
    return np.array(out)


def _floor_keyed():
    """A floor keyframed to rise 0.3 m between frames 1 and 100."""
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    floor = bpy.context.active_object
    floor.keyframe_insert("location", frame=1)
    floor.location.z = 0.3
    floor.keyframe_insert("location", frame=100)
    return floor


def _constrained_target():
    """A target that only a constraint moves: it copies the location of a keyframed empty."""
    leader = bpy.data.objects.new("Leader", None)
    bpy.context.scene.collection.objects.link(leader)
    leader.location = (0.4, 0.0, 0.0)
    leader.keyframe_insert("location", frame=1)
    leader.location = (-0.4, 0.4, 0.0)
    leader.keyframe_insert("location", frame=100)
    target = bpy.data.objects.new("Follower", None)
    bpy.context.scene.collection.objects.link(target)
    target.constraints.new("COPY_LOCATION").target = leader
    return target


def _bone_target():
    """A target parented to a bone of another armature whose pose is keyframed."""
    arm = bpy.data.armatures.new("Crane")
    crane = bpy.data.objects.new("Crane", arm)
    bpy.context.scene.collection.objects.link(crane)
    bpy.context.view_layer.objects.active = crane
    bpy.ops.object.mode_set(mode="EDIT")
    bone = arm.edit_bones.new("arm")
    bone.head, bone.tail = (0.0, 0.0, 0.0), (0.5, 0.0, 0.0)
    bpy.ops.object.mode_set(mode="OBJECT")
    pb = crane.pose.bones["arm"]
    pb.rotation_mode = "XYZ"
    pb.keyframe_insert("rotation_euler", frame=1)
    pb.rotation_euler.z = 2.0
    pb.keyframe_insert("rotation_euler", frame=100)
    target = bpy.data.objects.new("OnTheArm", None)
    bpy.context.scene.collection.objects.link(target)
    target.parent, target.parent_type, target.parent_bone = crane, "BONE", "arm"
    return target


@pytest.mark.parametrize("case", ["keyed_floor", "constraint_target", "bone_target"])
def test_the_bake_and_the_preview_do_not_depend_on_the_current_frame(addon, case):
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 120
    if case == "keyed_floor":
        _floor_keyed()
        rig = add_spider(location=(0.0, 0.0, 0.0), pause=False, seed=2)
    else:
        bpy.ops.mesh.primitive_plane_add(size=3.0)
        rig = add_spider(location=(0.0, -0.3, 0.0), pause=False, seed=2)
        rig.arachnid.target = _constrained_target() if case == "constraint_target" else _bone_target()
    frames = (1, 20, 40)
    select_only(rig)
    runs = []
    for now in (1, 100):
        scene.frame_set(now)
        assert bpy.ops.arachnid.bake(frame_start=1, frame_end=40) == {"FINISHED"}
        assert scene.frame_current == now, "the bake left the scene at another frame"
        runs.append(_baked_poses(rig, frames))
        assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-6, err_msg="the bake depends on the current frame")
    # The preview, entered at frame 100 and then scrubbed, shows the bake's walk.
    scene.frame_set(100)
    preview = []
    for frame in frames:
        scene.frame_set(frame)
        preview.append(pose_snapshot(rig))
    np.testing.assert_allclose(np.array(preview), runs[0], atol=2e-5, err_msg="the preview disagrees with the bake")


def test_a_mesh_edited_through_the_data_api_renews_the_preview_and_the_bake(addon):
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    floor = bpy.context.active_object
    rig = add_spider(location=(0.0, 0.0, 0.0), pause=False)
    scene = bpy.context.scene
    scene.frame_set(1)
    scene.frame_set(10)
    low = rig.pose.bones["root"].location.z
    for v in floor.data.vertices:
        v.co.z += 0.1
    scene.frame_set(11)
    scene.frame_set(10)
    assert rig.pose.bones["root"].location.z > low + 0.09, "the preview walks on the old floor"
    preview = pose_snapshot(rig)
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=12) == {"FINISHED"}
    scene.frame_set(10)
    np.testing.assert_allclose(pose_snapshot(rig), preview, atol=2e-5, err_msg="the bake walks on the old floor")


def test_a_duplicated_spider_walks_on_its_own(addon):
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    rig = add_spider(location=(0.0, 0.0, 0.0), pause=False, seed=1)
    select_only(rig)
    bpy.ops.object.duplicate_move(TRANSFORM_OT_translate={"value": (0.8, 0.0, 0.0)})
    twin = bpy.context.active_object
    assert twin != rig
    scene = bpy.context.scene
    scene.frame_set(1)
    start = pose_snapshot(rig), pose_snapshot(twin)
    scene.frame_set(30)
    for obj, before in zip((rig, twin), start, strict=True):
        assert np.abs(pose_snapshot(obj) - before).max() > 1e-3, f"{obj.name} did not move in the preview"
    assert rig.arachnid.rig_uid != twin.arachnid.rig_uid


def test_the_preview_cache_stays_bounded_while_scrubbing(addon):
    bpy.ops.mesh.primitive_plane_add(size=30.0)
    rig = add_spider(location=(0.0, 0.0, 0.0), pause=False)
    handler = sys.modules[addon + ".arachnid_addon.blender.preview"]
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 4000
    scene.frame_set(2)
    first = pose_snapshot(rig)
    handler.MAX_RECORDS, keep = 200, handler.MAX_RECORDS  # so that scrubbing 3000 frames evicts frame 2's record
    try:
        for frame in range(3, 3000, 3):
            scene.frame_set(frame)
        assert all(1 not in cached[1].records for cached in handler._groups.values()), "frame 2 was not evicted"
    finally:
        handler.MAX_RECORDS = keep
    for gid in list(handler._groups):
        group = handler._groups[gid][1]
        assert len(group.records) <= 200
        assert len(group.checkpoints) <= 3000 // handler.CHECKPOINT_EVERY + 1
    scene.frame_set(2)  # evicted long ago: recomputed from the checkpoint before it, the same pose
    np.testing.assert_allclose(pose_snapshot(rig), first, atol=1e-9)
    for k in range(5):  # old settings' groups do not pile up
        rig.arachnid.seed = k + 1
        scene.frame_set(5 + k)
    assert len(handler._groups) == 1


def _shape_keyed_floor():
    """A floor raised 0.1 m by a shape key keyed from 0 at frame 1 to 1 at frame 50 (it deforms by itself)."""
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    floor = bpy.context.active_object
    floor.shape_key_add(name="Basis")
    up = floor.shape_key_add(name="Up")
    for point in up.data:
        point.co.z += 0.1
    up.value = 0.0
    up.keyframe_insert("value", frame=1)
    up.value = 1.0
    up.keyframe_insert("value", frame=50)
    return floor


def test_a_bake_reads_a_deforming_floor_at_its_own_first_frame_whatever_the_preview_cached(addon):
    _shape_keyed_floor()
    rig = add_spider(location=(0.0, 0.0, 0.1), pause=False)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 60
    for frame in (1, 2, 50):  # the preview reads the floor at frame 1, where it is low
        scene.frame_set(frame)
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=50, frame_end=55) == {"FINISHED"}
    scene.frame_set(52)
    legs = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")
    planted = [(rig.matrix_world @ rig.pose.bones[f"{leg}.tarsus"].tail).z
               for leg in legs if rig[f"contact_{leg}"] > 0.5]
    assert len(planted) >= 4
    np.testing.assert_allclose(planted, 0.1, atol=0.003, err_msg="the bake walked on the floor of another frame")


def test_a_floor_deformed_through_a_dependency_is_not_rebuilt_every_frame(addon):
    """A Displace modifier whose texture coordinates follow a keyed empty changes the floor on every frame
    with nobody editing it: the preview must not rebuild and re-simulate from the start on every frame."""
    mover = bpy.data.objects.new("Mover", None)
    bpy.context.scene.collection.objects.link(mover)
    mover.keyframe_insert("location", frame=1)
    mover.location.x = 1.0
    mover.keyframe_insert("location", frame=60)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=10, y_subdivisions=10, size=3.0)
    floor = bpy.context.active_object
    displace = floor.modifiers.new("Wobble", "DISPLACE")
    displace.texture = bpy.data.textures.new("Clouds", "CLOUDS")
    displace.texture_coords, displace.texture_coords_object, displace.strength = "OBJECT", mover, 0.1
    rig = add_spider(location=(0.0, 0.0, 0.05), pause=False)
    session = sys.modules[addon + ".arachnid_addon.blender.session"]
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 60
    scene.frame_set(30)  # the preview is first asked for at frame 30: it must read the floor of frame 1
    before = session.GEOMETRY_REVISION[0]
    for frame in range(2, 40):
        scene.frame_set(frame)
    assert session.GEOMETRY_REVISION[0] - before <= 2, "the preview's surface was renewed on every frame"
    preview = pose_snapshot(rig)  # the floor as it is at frame 1, as the bake reads it
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=39) == {"FINISHED"}
    scene.frame_set(39)
    np.testing.assert_allclose(pose_snapshot(rig), preview, atol=2e-5, err_msg="the preview read another floor")


def test_a_mesh_a_script_edits_before_every_frame_is_followed(addon):
    """A plain floor raised by a script before each frame change is an edit each time (not a surface that
    changes by itself): the preview walks on the floor as it is now."""
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    floor = bpy.context.active_object
    rig = add_spider(location=(0.0, 0.0, 0.0), pause=False)
    scene = bpy.context.scene
    scene.frame_set(1)
    for frame in range(2, 7):
        for v in floor.data.vertices:
            v.co.z += 0.05
        scene.frame_set(frame)
    assert rig.pose.bones["root"].location.z > 0.24, "the preview stopped following the edited floor"


def test_rendering_an_animation_does_not_jump_frames(addon, tmp_path):
    """While a render runs, the preview reads the scene where it is (no jumps to the start frame that other
    handlers would see) and uses the walk it has cached (no rebuild on every rendered frame)."""
    _floor_keyed()  # a time-dependent surface: outside renders the preview jumps to the start frame to read it
    add_spider(location=(0.0, 0.0, 0.0), pause=False)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 3
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.render.filepath = str(tmp_path / "frame_")
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    seen = []

    def spy(scene, _depsgraph=None):
        seen.append(scene.frame_current)

    session = sys.modules[addon + ".arachnid_addon.blender.session"]
    scene.frame_set(1)  # the preview builds its cache, reading the floor at the start frame
    prepared, prepare = [], session.prepare

    def counting(*args, **kwargs):
        prepared.append(args[-1] if args else None)
        return prepare(*args, **kwargs)

    session.prepare = counting
    bpy.app.handlers.frame_change_pre.append(spy)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.frame_change_pre.remove(spy)
        session.prepare = prepare
    assert not prepared, f"the render rebuilt the preview {len(prepared)} times (re-simulating from the start)"
    # The render visits 1, 2, 3 (then Blender puts the scene back at its frame); before, each rendered frame
    # was preceded by a jump to frame 1: 1, 1, 2, 1, 2, 3, ...
    assert seen[:3] == [1, 2, 3], f"frames seen during the render: {seen}"
