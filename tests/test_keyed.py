"""Keyframed settings: a Speed curve stops the spider (feet planted, palps idling) and sets it off again; a
Wander Bias curve steers a wandering spider by hand."""

import bpy  # noqa: F401  (mathutils needs bpy imported first)
import numpy as np
import pytest

from arachnid_addon.sim.behaviour import PauseSettings
from arachnid_addon.sim.model import Spider, SpiderParams
from arachnid_addon.sim.simulate import simulate
from arachnid_addon.sim.world import World
from evaluation.metrics import check_issue_targets, to_recording, walk_figures
from tests import scenes

FPS = 24.0


def _walk(scene, span, frames, **params):
    world = World.build(scene.vertices, scene.triangles)
    spider = Spider(SpiderParams(span=span, **params))
    records = simulate(world, [spider], [scene.start], frames, FPS)[0]
    return world, records


@pytest.mark.parametrize(("span", "seed", "target"), [(1.0, 3, False), (0.25, 5, True), (0.01, 7, False)])
def test_a_speed_curve_one_zero_one_stops_with_every_foot_planted_and_sets_off_again(span, seed, target):
    """Speed keyed 1 -> 0 -> 1 S/s: within a second of the stop the body stands still with every foot
    planted (the palps twitch now and then: the pause-and-twitch idles), and after the restart it walks at
    the cruising speed again; every walk figure holds."""
    scene = scenes.plane(span)
    keys = tuple(np.r_[np.full(72, span), np.zeros(96), np.full(96, span)])
    world, records = _walk(scene, span, 263, speed=span, seed=seed, speed_keys=keys,
                           target=tuple(scene.target) if target else None)
    centre = np.array([r.origin for r in records])
    speed = np.linalg.norm(np.diff(centre, axis=0), axis=1) * FPS / span  # S/s, step f -> f + 1
    contact = np.array([r.contact for r in records])
    stopped = slice(72 + 24, 167)  # a second to brake and put the feet down; frame 168 sets off
    assert speed[stopped].max() < 1e-6, f"still moving at {speed[stopped].max():.3f} S/s"
    assert contact[stopped].all(), "a foot is in the air while stopped"
    palps = np.abs(np.array([r.palps for r in records[72:168]])).max()
    assert palps > 0.05, "no twitch while standing"
    assert speed[168 + 24:].max() > 0.9, f"did not set off again: {speed[168 + 24:].max():.2f} S/s"
    fig = walk_figures(to_recording(records, span, FPS), world.surface.bvh)
    assert not check_issue_targets(fig), check_issue_targets(fig)


def _yaw_rate(records) -> np.ndarray:
    """Signed turn of the heading per step about the up axis (radians), counter-clockwise positive."""
    fwd = np.array([r.frame[:, 1] for r in records])
    up = np.array([r.frame[:, 2] for r in records])
    cross = np.einsum("fi,fi->f", np.cross(fwd[:-1], fwd[1:]), up[1:])
    return np.arctan2(cross, np.einsum("fi,fi->f", fwd[:-1], fwd[1:]))


def test_at_a_keyed_crawl_the_body_still_faces_where_it_goes():
    """Speed keyed 1 S/s, then 0.04 S/s (a crawl, 4 % of the fastest key): the body keeps facing where it
    travels (it would walk sideways if the heading rule read the fastest key)."""
    scene = scenes.plane(1.0)
    keys = tuple(np.r_[np.full(48, 1.0), np.full(192, 0.04)])
    _world, records = _walk(scene, 1.0, 239, speed=1.0, seed=4, speed_keys=keys, pause=PauseSettings(enabled=False))
    centre = np.array([r.origin for r in records])
    travel = np.diff(centre, axis=0)[96:]
    fwd = np.array([r.frame[:, 1] for r in records])[97:]
    cos = np.einsum("fi,fi->f", travel, fwd) / np.maximum(np.linalg.norm(travel, axis=1), 1e-12)
    assert np.median(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))) < 20.0


def test_a_wander_bias_curve_steers_left_then_right():
    """Wander Bias keyed +1 rad/s then -1 rad/s (with no random wander): the spider circles
    counter-clockwise, then clockwise."""
    scene = scenes.plane(1.0)
    keys = tuple(np.r_[np.full(120, 1.0), np.full(120, -1.0)])
    _world, records = _walk(scene, 1.0, 239, speed=0.5, seed=1, wander_size=0.0, bias_keys=keys,
                            pause=PauseSettings(enabled=False))
    turn = _yaw_rate(records) * FPS
    assert turn[30:115].mean() > 0.5 and turn[150:235].mean() < -0.5, (turn[30:115].mean(), turn[150:235].mean())


def _key_speed(rig, values: dict) -> None:
    """Key ``rig.arachnid.speed`` at frames -> values, with constant interpolation (sharp stops)."""
    for frame, value in values.items():
        rig.arachnid.speed = value
        rig.keyframe_insert(data_path="arachnid.speed", frame=frame)
    anim = rig.animation_data
    from arachnid_addon.blender import keys  # the installed add-on's module has the same code

    for fc in keys.fcurves_of(rig, anim.action):
        for point in fc.keyframe_points:
            point.interpolation = "CONSTANT"


def test_a_keyed_speed_is_baked_beside_its_keys_and_clear_bake_keeps_them(addon):
    """The user keys Speed 1 -> 0 -> 1 S/s on the rig (Blender makes an action for it): the bake writes
    its channels into that action beside the speed keys (which it never changes), the baked spider stands
    still with every foot planted while the speed is 0 and walks again after; Clear Bake removes only the
    bake, leaving the speed keys playing."""

    from tests.test_shell import add_spider, select_only

    bpy.ops.mesh.primitive_plane_add(size=4.0)
    span = 0.25
    rig = add_spider(location=(0.0, 0.0, 0.0), span=span, seed=2)
    _key_speed(rig, {1: span, 73: 0.0, 169: span})
    action = rig.animation_data.action
    from arachnid_addon.blender import keys

    speed_keys = [tuple(p.co) for p in keys.fcurves_of(rig, action)[0].keyframe_points]
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=240) == {"FINISHED"}
    assert rig.animation_data.action == action, "the bake made another action instead of using the user's"
    scene = bpy.context.scene
    roots, contact = [], []
    for frame in range(1, 241):
        scene.frame_set(frame)
        roots.append(np.array(rig.matrix_world @ rig.pose.bones["root"].head))
        contact.append([rig[f"contact_{leg.name}"] for leg in rig.arachnid.legs])
    roots, contact = np.array(roots), np.array(contact)
    step = np.linalg.norm(np.diff(roots, axis=0), axis=1) * FPS / span
    assert step[100:167].max() < 1e-5 and (contact[100:167] > 0.5).all()
    assert step[:60].max() > 0.5 and step[200:].max() > 0.5
    assert bpy.ops.arachnid.bake_clear() == {"FINISHED"}
    assert rig.animation_data is not None and rig.animation_data.action == action
    from arachnid_addon.blender import keys

    left = [fc.data_path for fc in keys.fcurves_of(rig, action)]
    assert left == ["arachnid.speed"], left
    assert [tuple(p.co) for p in keys.fcurves_of(rig, action)[0].keyframe_points] == speed_keys
    # Cleared, the action is the user's again: keyed by hand it is never baked over.
    assert action.get("arachnid_bake") is None and rig.get("_arachnid_action") is None
    rig.pose.bones["L1.femur"].rotation_euler = (0.3, 0.0, 0.0)
    rig.keyframe_insert(data_path='pose.bones["L1.femur"].rotation_euler', frame=10)
    hand = [tuple(p.co) for fc in keys.fcurves_of(rig, action) if "L1.femur" in fc.data_path
            for p in fc.keyframe_points]
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=48) == {"CANCELLED"}
    assert [tuple(p.co) for fc in keys.fcurves_of(rig, action) if "L1.femur" in fc.data_path
            for p in fc.keyframe_points] == hand


def test_a_speed_action_another_object_plays_is_not_baked_into(addon):
    """The rig's speed-keyed action also played by another rig (a linked duplicate, an NLA strip): the bake
    refuses instead of writing into it (that would move the other one)."""
    import bpy

    from tests.test_shell import add_spider, select_only

    bpy.ops.mesh.primitive_plane_add(size=4.0)
    rig = add_spider(location=(0.0, 0.0, 0.0), span=0.25)
    _key_speed(rig, {1: 0.25, 30: 0.0})
    other = add_spider(location=(1.0, 0.0, 0.0), span=0.25)
    track = other.animation_data_create().nla_tracks.new()
    track.strips.new("speed", 1, rig.animation_data.action)
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=24) == {"CANCELLED"}
    assert rig.animation_data.action.get("arachnid_bake") is None


@pytest.mark.parametrize(("span", "rate_deg", "seed"), [(1.0, 45.0, 1), (0.05, -30.0, 2), (0.25, 60.0, 3)])
def test_a_standing_spider_faces_a_look_at_target_circling_it_stepping_round_without_sliding(span, rate_deg, seed):
    """A look-at point circles a standing spider (2 S away, 30-60 degrees a second, either way): after the
    first turn toward it the spider faces it within 15 degrees on every frame, turning by stepping: its
    feet step round (every leg steps) and no planted foot slides."""
    scene = scenes.plane(span)
    world = World.build(scene.vertices, scene.triangles)
    start = np.asarray(scene.start, float)
    angles = np.radians(90.0 + rate_deg * np.arange(241) / FPS)
    path = tuple(map(tuple, start + 2.0 * span * np.c_[np.cos(angles), np.sin(angles), np.zeros_like(angles)]))
    spider = Spider(SpiderParams(span=span, speed=0.0, seed=seed, look_at_path=path,
                                 pause=PauseSettings(enabled=False)))
    records = simulate(world, [spider], [start], 240, FPS)[0]
    fwd = np.array([r.frame[:, 1] for r in records])
    to = np.array(path)[: len(records)] - np.array([r.body_center for r in records])
    to[:, 2] = 0.0
    to /= np.linalg.norm(to, axis=1, keepdims=True)
    error = np.degrees(np.arccos(np.clip(np.einsum("fi,fi->f", fwd, to), -1.0, 1.0)))
    assert error[48:].max() < 15.0, f"faced it within {error[48:].max():.1f} degrees"
    feet = np.array([r.leg_joints[:, -1] for r in records])
    contact = np.array([r.contact for r in records])
    held = contact[1:] & contact[:-1]
    slide = np.linalg.norm(np.diff(feet, axis=0), axis=2)[held]
    assert slide.max() < 1e-3 * span, f"a planted foot slid {slide.max() / span:.2e} S"  # the IK tolerance
    assert (~contact).any(axis=0).all(), "some leg never stepped: the body turned over planted feet"
    centre = np.array([r.origin for r in records])
    assert np.linalg.norm(centre - centre[0], axis=1).max() < 0.05 * span, "it walked instead of turning"


def test_a_baked_spider_turns_to_face_a_keyframed_look_at_empty(addon):
    """Through the add-on: Look At an empty keyed to circle the standing spider (speed 0): the baked thorax
    faces it within 15 degrees once it has turned toward it."""
    import math

    from tests.test_shell import add_spider, select_only

    bpy.ops.mesh.primitive_plane_add(size=4.0)
    span = 0.25
    rig = add_spider(location=(0.0, 0.0, 0.0), span=span, speed=0.0, pause=False)
    empty = bpy.data.objects.new("Fly", None)
    bpy.context.scene.collection.objects.link(empty)
    for frame in range(1, 241, 6):
        angle = math.radians(90.0 + 40.0 * (frame - 1) / FPS)
        empty.location = (0.5 * math.cos(angle), 0.5 * math.sin(angle), 0.05)
        empty.keyframe_insert(data_path="location", frame=frame)
    rig.arachnid.look_at = empty
    select_only(rig)
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=240) == {"FINISHED"}
    scene = bpy.context.scene
    worst = 0.0
    for frame in range(60, 235):
        scene.frame_set(frame)
        thorax = rig.matrix_world @ rig.pose.bones["thorax"].matrix
        forward = np.array(thorax.col[1][:3])
        to = np.array(empty.matrix_world.translation - thorax.translation)
        forward[2] = to[2] = 0.0
        cos = forward @ to / (np.linalg.norm(forward) * np.linalg.norm(to))
        worst = max(worst, math.degrees(math.acos(min(1.0, max(-1.0, cos)))))
    assert worst < 15.0, f"faced the empty within {worst:.1f} degrees only"


def test_the_preview_faces_a_look_at_object_moved_by_a_constraint_where_the_bake_does(addon):
    """Look At an empty that only a constraint moves (it copies a keyframed empty): the bake reads it at its first
    frame, and so does the live preview, entered at a late frame and scrubbed back."""
    from tests.test_preview import _bake_and_compare, _preview_poses
    from tests.test_shell import add_spider

    bpy.ops.mesh.primitive_plane_add(size=4.0)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 60
    leader = bpy.data.objects.new("Leader", None)
    scene.collection.objects.link(leader)
    for frame, location in ((1, (0.5, 0.0, 0.05)), (60, (-0.5, 0.1, 0.05))):
        leader.location = location
        leader.keyframe_insert("location", frame=frame)
    fly = bpy.data.objects.new("Fly", None)
    scene.collection.objects.link(fly)
    fly.constraints.new("COPY_LOCATION").target = leader
    rig = add_spider(location=(0.0, 0.0, 0.0), span=0.25, speed=0.0, pause=False, seed=3)
    rig.arachnid.look_at = fly
    scene.frame_set(60)
    poses = _preview_poses([rig], (60, 30, 10, 45))
    assert np.abs(poses[60][0] - poses[10][0]).max() > 1e-3, "the preview did not turn the spider"
    _bake_and_compare([rig], poses, 60)
