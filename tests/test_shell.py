"""The Blender shell, driven through its operators exactly as a user would, from the installed zip."""

import json
import pathlib
import subprocess
import sys

import bpy
import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
SPAN = 0.25


def add_room(size=0.8, box=0.2):
    """A room (a cube with inward normals) with a box on its floor, both in a collection 'Room'."""
    coll = bpy.data.collections.new("Room")
    bpy.context.scene.collection.children.link(coll)
    bpy.ops.mesh.primitive_cube_add(size=size, location=(0, 0, size / 2))
    room = bpy.context.active_object
    room.name = "Walls"
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.flip_normals()
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.mesh.primitive_cube_add(size=box, location=(0.15, 0.12, box / 2))
    cube = bpy.context.active_object
    cube.name = "Crate"
    for obj in (room, cube):
        for c in list(obj.users_collection):
            c.objects.unlink(obj)
        coll.objects.link(obj)
    return coll, room, cube


def add_spider(location=(0.0, -0.2, 0.0), span=SPAN, **settings):
    bpy.context.scene.cursor.location = location
    assert bpy.ops.arachnid.spider_add(span=span) == {"FINISHED"}
    rig = bpy.context.active_object
    for key, value in settings.items():
        setattr(rig.arachnid, key, value)
    return rig


def select_only(*objs):
    bpy.ops.object.select_all(action="DESELECT")
    for obj in objs:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = objs[0] if objs else None


def pose_snapshot(rig):
    return np.array([list(pb.matrix_basis.col[3]) + list(pb.matrix_basis.to_quaternion())
                     for pb in rig.pose.bones])


@pytest.fixture()
def room_scene(addon):
    coll, room, cube = add_room()
    target = bpy.data.objects.new("Ceiling Target", None)
    target.location = (-0.1, 0.1, 0.8)
    bpy.context.scene.collection.objects.link(target)
    rig = add_spider(surface=coll, target=target, seed=2)
    select_only(rig)
    return coll, rig, target


def test_room_bake_meets_the_core_figures_after_reload_without_the_addon(room_scene, tmp_path):
    """Bake 240 frames in a room to a ceiling target; measure the saved file in a Blender without Arachnid."""
    coll, rig, target = room_scene
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=240) == {"FINISHED"}
    action = rig.animation_data.action
    assert action is not None and action.get("arachnid_bake") is not None
    before = []
    for frame in (1, 120, 240):
        bpy.context.scene.frame_set(frame)
        before.append([list(rig.pose.bones[n].matrix_basis.to_quaternion())
                       for n in ("root", "L1.femur", "R4.tarsus", "abdomen")])
    path = tmp_path / "room.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    out = subprocess.run([sys.executable, str(ROOT / "tests" / "measure_blend.py"), str(path), rig.name, "1", "240",
                          coll.name, *map(str, target.location)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.split("RESULT", 1)[1])
    assert not result["addon_loaded"]
    assert not result["failures"], result["failures"]
    np.testing.assert_allclose(result["channels"], before, atol=1e-5)
    assert result["figures"]["reached"]
    keys = ("target_error_S", "contact4_share", "slip_ratio", "max_foot_depth_S", "joint_inside_share",
            "tilt_share_30", "max_turn_deg")
    print("baked room figures", {k: result["figures"][k] for k in keys})


def test_preview_and_bake_agree_frame_by_frame(room_scene):
    _coll, rig, _target = room_scene
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 100
    preview = {}
    for frame in (1, 40, 100, 25, 60):  # forward, then scrubbing back and forth
        scene.frame_set(frame)
        preview[frame] = pose_snapshot(rig)
    assert np.abs(preview[100] - preview[1]).max() > 1e-3, "the preview did not move the rig"
    scene.frame_set(60)
    np.testing.assert_allclose(pose_snapshot(rig), preview[60], atol=1e-9)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=100) == {"FINISHED"}
    for frame, snap in preview.items():
        scene.frame_set(frame)
        np.testing.assert_allclose(pose_snapshot(rig), snap, atol=2e-5, err_msg=f"frame {frame}")


def test_rebake_replaces_only_its_own_action_and_clear_removes_it(room_scene):
    _coll, rig, _target = room_scene
    mine = bpy.data.actions.new("UserAction")
    mine.use_fake_user = True
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=20) == {"FINISHED"}
    first = rig.animation_data.action.name
    rig.arachnid.seed = 9
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=30) == {"FINISHED"}
    owned = [a for a in bpy.data.actions if a.get("arachnid_bake") is not None]
    assert len(owned) == 1 and owned[0] == rig.animation_data.action
    assert "UserAction" in bpy.data.actions and first in {a.name for a in bpy.data.actions}
    assert all(f"contact_{leg}" in rig for leg in ("L1", "R4"))
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert rig.animation_data is None or rig.animation_data.action is None
    assert not [a for a in bpy.data.actions if a.get("arachnid_bake") is not None]
    assert "UserAction" in bpy.data.actions
    assert "contact_L1" not in rig


def test_contact_properties_follow_the_feet(room_scene):
    _coll, rig, _target = room_scene
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=60) == {"FINISHED"}
    values = []
    for frame in range(1, 61):
        bpy.context.scene.frame_set(frame)
        values.append([rig[f"contact_{leg}"] for leg in ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")])
    values = np.array(values)
    assert set(np.unique(values)) <= {0.0, 1.0}
    assert 0.5 < values.mean() < 0.9, "feet should be planted most, not all, of the time"


def snapshot_scene():
    return (sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions),
            {o.name: sorted(o.keys()) for o in bpy.data.objects})


def cancelled(capfd, words, **kwargs):
    before = snapshot_scene()
    result = bpy.ops.arachnid.bake(**kwargs)
    err = capfd.readouterr()
    assert result == {"CANCELLED"}
    assert snapshot_scene() == before, "a refused bake changed the scene"
    text = (err.out + err.err).lower()
    assert all(w in text for w in words), text[-500:]


def test_bad_input_is_refused_with_a_clear_message_and_nothing_changes(addon, capfd):
    rig = add_spider(location=(0, 0, 0))
    select_only(rig)
    cancelled(capfd, ["no visible mesh"], frame_start=1, frame_end=10)
    coll = bpy.data.collections.new("Nothing")
    bpy.context.scene.collection.children.link(coll)
    rig.arachnid.surface = coll
    cancelled(capfd, ["no mesh objects"], frame_start=1, frame_end=10)
    rig.arachnid.surface = None
    bpy.ops.mesh.primitive_plane_add(size=4)
    plane = bpy.context.active_object
    select_only(rig)
    cancelled(capfd, ["empty frame range"], frame_start=10, frame_end=5)
    select_only(rig, plane)
    cancelled(capfd, ["not an arachnid spider", plane.name.lower()], frame_start=1, frame_end=10)
    select_only(plane)
    cancelled(capfd, ["not an arachnid spider"], frame_start=1, frame_end=10)
    select_only(rig)
    rig.location = (0, 0, 3.0)
    cancelled(capfd, ["from the nearest surface"], frame_start=1, frame_end=10)
    rig.location = (0, 0, 0)
    user = bpy.data.actions.new("Hand keyed")
    rig.animation_data_create().action = user
    cancelled(capfd, ["hand keyed", "did not create"], frame_start=1, frame_end=10)
    assert rig.animation_data.action == user
    rig.animation_data.action = None


def test_a_surface_of_only_degenerate_faces_is_refused(addon, capfd):
    mesh = bpy.data.meshes.new("Flat")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (2, 0, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new("Flat", mesh)
    bpy.context.scene.collection.objects.link(obj)
    rig = add_spider(location=(0.5, 0, 0))
    select_only(rig)
    cancelled(capfd, ["cannot walk on", "no triangles with area"], frame_start=1, frame_end=10)


def test_a_selected_body_mesh_bakes_its_rig(addon):
    bpy.ops.mesh.primitive_plane_add(size=4)
    rig = add_spider(location=(0, 0, 0))
    body = rig.children[0]
    select_only(body)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=5) == {"FINISHED"}
    assert rig.animation_data.action is not None


def test_handler_is_registered_once_and_removed_on_disable(addon):
    import addon_utils

    def ours():
        return [f for f in bpy.app.handlers.frame_change_pre if f.__name__ == "arachnid_frame_change"]

    assert len(ours()) == 1
    addon_utils.disable(addon, default_set=True)
    assert len(ours()) == 0
    addon_utils.enable(addon, default_set=True)
    addon_utils.enable(addon, default_set=True)
    assert len(ours()) == 1


def test_two_spiders_bake_together_and_a_scaled_rig_walks_at_its_size(addon):
    bpy.ops.mesh.primitive_plane_add(size=6)
    a = add_spider(location=(-0.5, 0, 0), seed=1)
    b = add_spider(location=(0.5, 0, 0), seed=2)
    b.scale = (2.0, 2.0, 2.0)
    select_only(a, b)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=48) == {"FINISHED"}
    from evaluation.readback import read_walk

    ra = read_walk(bpy.context.scene, a, range(1, 49))
    rb = read_walk(bpy.context.scene, b, range(1, 49))
    assert rb.span == pytest.approx(2 * ra.span)
    feet_b = rb.leg_joints[:, :, -1]
    assert np.abs(feet_b[..., 2][rb.contact]).max() < 0.03 * rb.span, "the scaled spider's feet are off the plane"
    assert np.ptp(feet_b[0, :, 0]) == pytest.approx(2 * np.ptp(ra.leg_joints[0, :, -1, 0]), rel=0.05)


def test_rendering_an_unbaked_spider_renders_the_previewed_pose(room_scene, tmp_path):
    """The frame-change handler is safe during a render and poses the rig as the preview does."""
    _coll, rig, _target = room_scene
    scene = bpy.context.scene
    scene.frame_set(30)
    expected = pose_snapshot(rig)
    scene.frame_set(1)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = (0.0, -0.35, 0.4)
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.frame_start, scene.frame_end, scene.frame_step = 1, 30, 29  # renders frames 1 and 30
    scene.render.filepath = str(tmp_path / "frame_")
    seen = []

    def during_render(_scene, *_args):
        seen.append(pose_snapshot(rig))

    # render_pre fires before the frame is set; render_post after it was rendered, with the pose it used
    bpy.app.handlers.render_post.append(during_render)
    try:
        assert bpy.ops.render.render(animation=True) == {"FINISHED"}
    finally:
        bpy.app.handlers.render_post.remove(during_render)
    assert (tmp_path / "frame_0030.png").exists()
    assert len(seen) == 2
    np.testing.assert_allclose(seen[1], expected, atol=1e-9)


def test_baked_rig_matches_the_simulation_bone_for_bone(addon):
    """Every baked bone, the abdomen's bend and sway included, is where the core simulation put it."""
    from arachnid_addon.blender import session
    from arachnid_addon.sim.simulate import simulate
    from evaluation import readback

    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, 0.5))
    rig = add_spider(location=(0.0, -0.1, 1.0))
    rig.rotation_euler = (0.0, 0.0, -1.5708)  # head for the +X edge: the abdomen bends going over it
    target = bpy.data.objects.new("Side", None)
    target.location = (0.5, 0.0, 0.45)
    bpy.context.scene.collection.objects.link(target)
    rig.arachnid.target = target
    rig.arachnid.pause = False
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=96) == {"FINISHED"}
    baked = readback.read_walk(bpy.context.scene, rig, range(1, 97))
    scene = bpy.context.scene
    prepared = session.prepare(scene, bpy.context.view_layer, bpy.context.evaluated_depsgraph_get(), rig)
    records = simulate(prepared.world, [prepared.spider], [prepared.start], 96, 24.0)[0]
    bends = np.array([r.abdomen_pitch for r in records])
    assert np.abs(bends).max() > 0.05, "the walk never bent the abdomen: the test would prove nothing"
    sways = np.array([r.abdomen_sway for r in records])
    assert np.abs(sways).max() > 0.05, "the walk never swayed the abdomen: the test would prove nothing"
    np.testing.assert_allclose(baked.body_points, np.array([r.body_points for r in records]), atol=1e-4)
    np.testing.assert_allclose(baked.leg_joints, np.array([r.leg_joints for r in records]), atol=1e-4)


def test_invoking_the_bake_without_a_window_bakes_in_one_go(addon):
    bpy.ops.mesh.primitive_plane_add(size=4)
    rig = add_spider(location=(0, 0, 0))
    select_only(rig)
    assert bpy.ops.arachnid.bake("INVOKE_DEFAULT", frame_start=1, frame_end=12) == {"FINISHED"}
    assert rig.animation_data.action.get("arachnid_bake") is not None


def test_walks_over_a_subdivided_monkey_to_the_back_of_its_head(addon):
    """Any geometry: a closed, curved, modifier-evaluated mesh (Suzanne with subdivision), top to back."""
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree

    from evaluation.metrics import check_issue_targets, walk_figures
    from evaluation.readback import read_walk

    bpy.ops.mesh.primitive_monkey_add(size=2.0, location=(0, 0, 1.0))
    monkey = bpy.context.active_object
    monkey.modifiers.new("Subdivision", "SUBSURF").levels = 2
    mesh = monkey.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    verts = [monkey.matrix_world @ v.co for v in mesh.vertices]
    surface = BVHTree.FromPolygons(verts, [tuple(p.vertices) for p in mesh.polygons])
    back, *_ = surface.find_nearest(Vector((0.0, 0.9, 0.4)))  # a point on the back of the head
    target = bpy.data.objects.new("Back", None)
    target.location = back
    bpy.context.scene.collection.objects.link(target)
    rig = add_spider(location=(0.0, -0.3, 2.2), target=target, pause=False)
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=300) == {"FINISHED"}
    fig = walk_figures(read_walk(bpy.context.scene, rig, range(1, 301), target.location), surface)
    assert not check_issue_targets(fig), check_issue_targets(fig)


def test_spiders_keep_their_distance_and_a_partial_bake_matches_the_preview(addon):
    """Two spiders heading at each other steer apart; baking one of them sees the other, as the preview did."""
    bpy.ops.mesh.primitive_plane_add(size=6)
    a = add_spider(location=(-0.12, 0.0, 0.0), seed=1, pause=False, wander_rate=0.0)
    b = add_spider(location=(0.12, 0.0, 0.0), seed=2, pause=False, wander_rate=0.0)
    a.rotation_euler = (0.0, 0.0, -1.5708)  # facing +X, toward b
    b.rotation_euler = (0.0, 0.0, 1.5708)  # facing -X, toward a
    scene = bpy.context.scene
    preview = {}
    for frame in range(1, 73):
        scene.frame_set(frame)
        preview[frame] = pose_snapshot(a)
    from evaluation.readback import read_walk

    ra, rb = read_walk(scene, a, range(1, 73)), read_walk(scene, b, range(1, 73))
    gap = np.linalg.norm(ra.body_center - rb.body_center, axis=1) / SPAN
    assert gap[0] < 1.0 and gap.min() > 0.5, f"closest approach {gap.min():.2f} S: they walked into each other"
    select_only(a)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=72) == {"FINISHED"}
    assert b.animation_data is None, "the other spider must not be keyed"
    for frame in (1, 24, 48, 72):
        scene.frame_set(frame)
        np.testing.assert_allclose(pose_snapshot(a), preview[frame], atol=2e-5, err_msg=f"frame {frame}")


def test_preview_goes_on_for_the_other_spiders_when_one_cannot_walk(addon):
    import sys

    bpy.ops.mesh.primitive_plane_add(size=4)
    good = add_spider(location=(0.0, 0.0, 0.0), pause=False)
    stray = add_spider(location=(0.0, 0.0, 5.0))  # far above the plane: nothing to stand on
    scene = bpy.context.scene
    scene.frame_set(1)
    scene.frame_set(30)
    assert np.abs(np.array(good.pose.bones["root"].location)).max() > 0.02, "the good spider did not walk"
    handler = sys.modules[addon + ".arachnid_addon.blender.preview"]
    assert "from the nearest surface" in handler.errors[handler.cache_id(stray)]


def driven_bake(frame_start: int, frame_end: int):
    """A stand-in for the modal bake operator: the operator's own modal methods and state, without a window
    (headless there is none to deliver its timer and Esc events). Instantiating it prepares the bake."""
    import time
    from types import SimpleNamespace

    op_class = bpy.types.ARACHNID_OT_bake
    bake_module = sys.modules[op_class.__module__]

    class Driven:
        properties = SimpleNamespace(is_property_set=lambda name: True)
        modal, _stop, _finish = op_class.modal, op_class._stop, op_class._finish

        def __init__(self):
            self.frame_start, self.frame_end = frame_start, frame_end
            self.reports = []
            _rigs, self._start, self._end, self._sims = bake_module._prepare_all(self, bpy.context)
            self._frame, self._t0, self._timer = 0, time.perf_counter(), None
            bpy.context.window_manager.progress_begin(0, self._end - self._start)

        def report(self, kind, message):
            self.reports.append((kind, message))

    return Driven


def test_modal_bake_runs_in_slices_and_esc_leaves_the_scene_as_it_was(room_scene):
    """The bake invoked from the UI runs as a modal operator in ~50 ms slices. Headless there is no window to
    deliver its timer and Esc events, so the operator's own modal method is driven with them here."""
    from types import SimpleNamespace

    _coll, rig, _target = room_scene
    Driven = driven_bake(1, 240)
    timer, esc = SimpleNamespace(type="TIMER"), SimpleNamespace(type="ESC")
    actions_before = set(bpy.data.actions.keys())
    op = Driven()
    assert op.modal(bpy.context, SimpleNamespace(type="MOUSEMOVE")) == {"PASS_THROUGH"}
    assert op.modal(bpy.context, timer) == {"RUNNING_MODAL"}
    assert 0 < op._frame < 239, "one timer event should bake a slice, not everything"
    assert op.modal(bpy.context, esc) == {"CANCELLED"}
    assert "cancelled" in op.reports[-1][1]
    assert rig.animation_data is None or rig.animation_data.action is None
    assert set(bpy.data.actions.keys()) == actions_before and "contact_L1" not in rig

    op = Driven()
    slices = 0
    while (result := op.modal(bpy.context, timer)) == {"RUNNING_MODAL"}:
        slices += 1
    assert result == {"FINISHED"} and slices >= 2
    poses = {}
    for frame in (1, 120, 240):
        bpy.context.scene.frame_set(frame)
        poses[frame] = pose_snapshot(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=240) == {"FINISHED"}  # in one go: the same walk
    for frame, snap in poses.items():
        bpy.context.scene.frame_set(frame)
        np.testing.assert_allclose(pose_snapshot(rig), snap, atol=1e-6, err_msg=f"frame {frame}")


def test_a_keyframed_target_is_chased_and_the_preview_agrees(addon):
    """An empty keyframed to wait, then to slide across the floor: the spider goes to it, follows it, and
    stops where it stops; the live preview shows the same walk."""
    from evaluation import readback

    bpy.ops.mesh.primitive_plane_add(size=6)
    rig = add_spider(location=(0.0, -0.6, 0.0))
    target = bpy.data.objects.new("Moving Target", None)
    bpy.context.scene.collection.objects.link(target)
    waypoint, stop = (0.0, 0.0, 0.0), (0.8, 0.4, 0.0)
    for frame, where in ((1, waypoint), (48, waypoint), (144, stop)):
        target.location = where
        target.keyframe_insert("location", frame=frame)
    rig.arachnid.target = target
    rig.arachnid.pause = False
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 240
    select_only(rig)
    scene.frame_set(48)
    preview_48 = pose_snapshot(rig)
    scene.frame_set(200)
    preview_200 = pose_snapshot(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=240) == {"FINISHED"}
    walk = readback.read_walk(scene, rig, range(1, 241))
    near = lambda f, p: np.linalg.norm(walk.body_center[f - 1][:2] - np.array(p[:2]))  # noqa: E731
    assert near(48, waypoint) < 0.25 * SPAN * 4, "did not go to where the target waited"
    assert near(240, stop) < 0.5 * SPAN, "did not end where the target stopped"
    assert near(96, stop) > near(240, stop) + 0.1, "was already at the end: it did not follow"
    for frame, snap in ((48, preview_48), (200, preview_200)):
        scene.frame_set(frame)
        np.testing.assert_allclose(pose_snapshot(rig), snap, atol=2e-5, err_msg=f"frame {frame}")


def test_target_path_matches_blender_frame_by_frame_and_follows_key_edits(addon):
    """The sampled path of a keyframed target (here riding on a spinning, keyframed parent) is where Blender
    puts it on each frame; editing a key changes it; an unanimated target has none."""
    from arachnid_addon.blender import scene_io

    scene = bpy.context.scene
    still = bpy.data.objects.new("Still", None)
    scene.collection.objects.link(still)
    assert scene_io.target_path(still, 1, 50) is None
    carrier = bpy.data.objects.new("Carrier", None)
    target = bpy.data.objects.new("Target", None)
    for obj in (carrier, target):
        scene.collection.objects.link(obj)
    target.parent = carrier
    target.location = (0.5, 0.0, 0.2)
    carrier.rotation_mode = "XYZ"
    for frame, angle, x in ((1, 0.0, 0.0), (40, 1.5, 0.3)):
        carrier.rotation_euler = (0.0, 0.0, angle)
        carrier.location = (x, 0.0, 0.0)
        carrier.keyframe_insert("rotation_euler", frame=frame)
        carrier.keyframe_insert("location", frame=frame)
    target.keyframe_insert("location", frame=1)
    target.location = (0.5, 0.4, 0.2)
    target.keyframe_insert("location", frame=30)
    path = scene_io.target_path(target, 1, 50)
    for frame in (1, 12, 30, 41, 50):
        scene.frame_set(frame)
        np.testing.assert_allclose(path[min(frame - 1, len(path) - 1)], target.matrix_world.translation,
                                   atol=1e-5, err_msg=f"frame {frame}")
    anim = target.animation_data
    fcurves = (anim.action.fcurves if not hasattr(anim.action, "layers") else
               __import__("bpy_extras").anim_utils.action_get_channelbag_for_slot(anim.action,
                                                                                 anim.action_slot).fcurves)
    key = next(fc for fc in fcurves if fc.data_path == "location" and fc.array_index == 1).keyframe_points[-1]
    key.co.y = 0.9
    key.handle_left.y = key.handle_right.y = 0.9
    moved = scene_io.target_path(target, 1, 50)
    assert np.linalg.norm(np.array(moved[29]) - np.array(path[29])) > 0.3, "a key edit did not change the path"


def test_the_bake_says_when_it_capped_a_speed_in_plain_english(addon, capfd):
    """A Speed above the creature's top speed is walked at the top speed, and the bake's report says so, with the
    article the creature's name takes ("an ant", "a huntsman")."""
    bpy.ops.mesh.primitive_plane_add(size=6.0)
    bpy.context.scene.cursor.location = (0.0, 0.0, 0.0)
    assert bpy.ops.arachnid.spider_add(span=0.25, species="ant") == {"FINISHED"}
    ant = bpy.context.active_object
    ant.arachnid.speed = 1.0  # m/s: 4 S/s, above the ant's 0.8 S/s
    select_only(ant)
    capfd.readouterr()
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=6) == {"FINISHED"}
    text = capfd.readouterr()
    text = text.out + text.err
    assert "was capped at 0.2 m/s, the top speed of an ant of its size" in text, text[-400:]
