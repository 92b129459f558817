"""Directing the walk (issue #14): following a path over the surface, visiting waypoints with waits.

Core walks on numpy scenes (walk figures as for the target walks, the body's distance to the path, the
waypoints reached in order and the waits stood), refusals, and one bake per feature through the installed
add-on, measured after reload in a Blender without it.
"""

import json
import math
import pathlib
import subprocess
import sys

import bpy
import numpy as np
import pytest

from arachnid_addon.sim import direct
from arachnid_addon.sim.behaviour import PauseSettings, PauseState, pause_step
from arachnid_addon.sim.model import Spider, SpiderParams
from arachnid_addon.sim.path_follow import PathFollower
from arachnid_addon.sim.simulate import Simulation
from arachnid_addon.sim.steering import SteeringSettings
from arachnid_addon.sim.world import World
from evaluation.metrics import check_issue_targets, nearest_surface, to_recording, walk_figures
from tests import scenes

ROOT = pathlib.Path(__file__).resolve().parent.parent
FPS = 24.0
NEAR_PATH_S = 0.25  # the body's surface point stays this close to the projected path
REACH_S = 0.5  # each waypoint is reached this close
WAIT_SLACK_FRAMES = 2  # a wait is stood (every foot planted) within this many frames
SETTLE_FRAMES = 6  # on arrival, a foot still finishing its step is down within this many frames (0.25 s)
STILL_S = 0.002  # the body moves less than this (S) in a frame: standing


def walk(scene, frames, start=None, **params):
    """Simulate one spider (S = 1 m, 1 S/s) from ``start`` (default the scene's) with ``params``; returns the
    world, the course it walked, the records, the walk figures and the body centre's surface points (F, 3)."""
    world = World.build(scene.vertices, scene.triangles)
    settings = {"span": 1.0, "speed": 1.0, "seed": 1}
    settings.update(params)
    spider = Spider(SpiderParams(**settings))
    sim = Simulation(world, [spider], [scene.start if start is None else np.asarray(start, float)], FPS)
    course = sim.states[0].course
    for _ in range(frames - 1):
        sim.advance()
    records = sim.records[0]
    rec = to_recording(records, 1.0, FPS, settings.get("target"))
    fig = walk_figures(rec, world.surface.bvh)
    ground = nearest_surface(world.surface.bvh, rec.body_center)[0]
    return world, course, records, fig, ground


def gaps_to_polyline(points, polyline):
    """(F,) distance of each of ``points`` (F, 3) to the polyline (K, 3)."""
    points, polyline = np.asarray(points, float), np.asarray(polyline, float)
    a, d = polyline[:-1], np.diff(polyline, axis=0)
    length2 = np.maximum((d * d).sum(axis=1), 1e-18)
    t = np.clip(np.einsum("fkj,kj->fk", points[:, None] - a[None], d) / length2, 0.0, 1.0)
    return np.linalg.norm(a[None] + t[..., None] * d[None] - points[:, None], axis=2).min(axis=1)


def still_runs(centres, span=1.0):
    """[(first frame, frames)] of the runs of frames in which the body centre moves less than STILL_S S."""
    step = np.linalg.norm(np.diff(np.asarray(centres, float), axis=0), axis=1) / span
    still = np.concatenate([step < STILL_S, [False]])
    runs, start = [], None
    for f, s in enumerate(still):
        if s and start is None:
            start = f
        elif not s and start is not None:
            runs.append((start, f - start))
            start = None
    return runs


def stand_at(point, ground, centres, contact, span=1.0):
    """The longest stand (body still, see :func:`still_runs`) with the body's surface point within REACH_S of
    ``point`` (3,): (first frame, frames, frames of it with every foot planted); (None, 0, 0) for none.
    ``ground``, ``centres`` (F, 3) metres; ``contact`` (F, legs) bool."""
    dist = np.linalg.norm(np.asarray(ground) - np.asarray(point, float), axis=1) / span
    runs = [(f, n) for f, n in still_runs(centres, span) if dist[f] <= REACH_S]
    if not runs:
        return None, 0, 0
    start, frames = max(runs, key=lambda run: run[1])
    return start, frames, int(np.asarray(contact)[start:start + frames].all(axis=1).sum())


def _check_wait(name, stand, wait):
    """A stand (:func:`stand_at`) lasts the wait with every foot planted, after at most SETTLE_FRAMES of a foot
    finishing its step."""
    _start, frames, planted = stand
    assert frames, f"{name}: never stood there"
    assert abs(planted - wait * FPS) <= WAIT_SLACK_FRAMES, \
        f"{name}: stood {planted} frames with every foot planted, the wait is {wait * FPS:.0f}"
    assert frames - planted <= SETTLE_FRAMES, f"{name}: a foot was in the air in {frames - planted} frames of the stand"


def chain(points):
    return (tuple(tuple(float(c) for c in p) for p in points),)


ZIGZAG = [(-3.0, 0.5, 0.05), (-1.5, 2.0, 0.05), (0.0, 0.5, 0.05), (1.5, 2.0, 0.05), (3.0, 0.5, 0.05)]
WALL = [(0.0, 0.0, 0.05), (1.95, 0.0, 0.05), (1.95, 0.5, 3.95), (0.0, 0.5, 3.95), (-1.0, -0.5, 3.95)]


def loop_round_box(n=32, radius=1.8):
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)[:-1]
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.full(n, 0.05)], axis=1)


def _path_checks(name, fig, ground, line, end):
    failures = check_issue_targets(fig)
    gap = gaps_to_polyline(ground, line)
    print(f"{name}: body to path max {gap.max():.3f} S, mean {gap.mean():.3f} S; slip {fig['slip_ratio']:.3f}, "
          f">= 4 feet {fig['contact4_share']:.1%}, tilt<30 {fig['tilt_share_30']:.1%}, "
          f"turn {fig['max_turn_deg']:.1f} deg, joints inside {fig['joint_inside_share']:.1%}")
    assert not failures, f"{name}: " + "; ".join(failures)
    assert gap.max() <= NEAR_PATH_S, f"{name}: the body strays {gap.max():.3f} S from the path"
    if end is not None:
        assert np.linalg.norm(ground[-1] - end) <= REACH_S, f"{name}: the path's end was not reached"


@pytest.mark.parametrize("speed", [1.0, 1.5])
def test_a_path_zig_zagging_on_the_floor_is_followed_start_to_end(speed):
    """Four 90-degree corners floating 0.05 S over the floor, at 1 and 1.5 S/s: every walk figure met, the body
    within 0.25 S of the projected path all the way (it slows before each corner, to below 1 S/s within
    0.3 S of it), ending at its end."""
    scene = scenes.plane(1.0)
    world, course, _records, fig, ground = walk(scene, 264, start=(-3.0, 0.5, 0.005), path=chain(ZIGZAG),
                                                speed=speed)
    line = direct.surface_polyline(world, np.array(ZIGZAG), 1.0)
    assert np.abs(line[:, 2]).max() < 1e-6, "the projected path is not on the floor"
    assert course.done, "the spider did not reach the end of the path"
    _path_checks(f"zig-zag at {speed:g} S/s", fig, ground, line, line[-1])
    # It walked the zig-zag, not straight along it: it passed every corner.
    corners = np.array(ZIGZAG)[1:-1]
    for corner in corners:
        assert np.linalg.norm(ground[:, :2] - corner[:2], axis=1).min() < NEAR_PATH_S
    body_speed = np.r_[0.0, np.linalg.norm(np.diff(ground, axis=0), axis=1) * FPS]
    at_corner = np.linalg.norm(ground[:, None, :2] - corners[None, :, :2], axis=2).min(axis=1) < 0.3
    print(f"zig-zag at {speed:g} S/s: {body_speed[at_corner].max():.2f} S/s at most within 0.3 S of a corner, "
          f"{body_speed.max():.2f} S/s at most")
    assert body_speed.max() > 0.9 * speed, "it never walked at its speed"
    assert body_speed[at_corner].max() < 1.0, "it took a corner too fast"


# Over a box on a floor: up its side (a concave edge at the floor), over its rim (convex) onto the top, a 10-degree
# turn there.
OVER_BOX = [(-3.5, 0.0, 0.05), (-1.05, 0.0, 0.05), (-1.05, 0.0, 1.55), (0.6, 0.3, 1.55)]


def _corners(scene, points):
    """(arclengths, slowest speeds S/s) of the sharp corners of ``points`` projected onto ``scene`` (S = 1 m)."""
    world = World.build(scene.vertices, scene.triangles)
    line = direct.surface_polyline(world, np.array(points), 1.0)
    at, turns = direct.course_turns(world, line, direct.CORNERS.step_share, direct.CORNERS.fold_cos)
    return direct.corner_limits(at, turns, 1.0, SteeringSettings().turn_rate_rad, direct.CORNERS), line


def test_corners_are_turns_on_the_surface_not_folds_over_its_edges():
    """The corners that slow the body: the zig-zag's three 90-degree turns (each taken at about 0.75 S/s), while
    paths that fold 90 degrees over edges, the room's floor-wall and wall-ceiling, a box's foot and rim, turn
    only where they turn on a face (no corner slows them)."""
    (at, speeds), line = _corners(scenes.plane(1.0), ZIGZAG)
    corners = np.cumsum(np.linalg.norm(np.diff(np.array(ZIGZAG)[:, :2], axis=0), axis=1))[:-1]
    assert speeds.size and 0.7 < speeds.min() < 0.8
    for corner in corners:  # slow from 0.5 S before each corner to 0.5 S after it, and nowhere else
        near = np.abs(at - corner) <= 0.55
        assert near.any() and 0.7 < speeds[near].min() < 0.8
    assert (np.abs(at[:, None] - corners[None]).min(axis=1) <= 0.55).all()
    for scene, points in ((scenes.cube_inside(1.0), WALL), (scenes.floor_box(1.0), OVER_BOX)):
        (at, speeds), line = _corners(scene, points)
        seg = np.diff(line, axis=0)
        seg /= np.linalg.norm(seg, axis=1, keepdims=True)
        bends = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", seg[:-1], seg[1:]), -1.0, 1.0)))  # in 3D
        assert bends.max() > 80.0, "the path does not fold over an edge"
        assert speeds.size == 0 or speeds.min() > 1.5, f"a fold slows the body to {speeds.min():.2f} S/s"


def test_a_path_from_the_floor_up_a_wall_and_across_the_ceiling_of_a_room():
    """The curve hugs the inside of a cube (4 S): floor, up a wall, across the ceiling. Its samples project
    onto different faces at the concave edges and are joined there by the surface route."""
    scene = scenes.cube_inside(1.0)
    world, course, _records, fig, ground = walk(scene, 300, path=chain(WALL))
    line = direct.surface_polyline(world, np.array(WALL), 1.0)
    assert line[:, 2].max() > 3.99 and line[:, 0].max() > 1.99, "the path does not lie on the wall and ceiling"
    assert course.done
    _path_checks("room floor->wall->ceiling", fig, ground, line, line[-1])
    assert ground[-1, 2] > 3.99, "the spider did not end on the ceiling"


def test_a_cyclic_path_round_a_box_is_walked_round_and_round():
    """A closed curve round a box on a floor: the spider walks to it, then keeps going round (past one lap)
    until the walk ends, close to the path all the way."""
    scene = scenes.floor_box(1.0)
    loop = loop_round_box()
    world, course, _records, fig, ground = walk(scene, 480, path=chain(loop), path_cyclic=(True,))
    assert course.follower.loop_from is not None and not course.done
    line = direct.surface_polyline(world, loop, 1.0, closed=True)
    approach = course.points[:2]  # the route from the start to the loop (straight on the floor)
    _path_checks("loop round a box", fig, ground, np.concatenate([approach, line]), None)
    angle = np.unwrap(np.arctan2(ground[:, 1], ground[:, 0]))
    on_loop = np.flatnonzero(gaps_to_polyline(ground, line) < NEAR_PATH_S)[0]
    laps = abs(angle[-1] - angle[on_loop]) / (2.0 * np.pi)
    print(f"loop round a box: {laps:.2f} laps after joining it at frame {on_loop}")
    assert laps > 1.2, f"only {laps:.2f} laps"


def test_a_square_cyclic_path_is_walked_round_at_1_5_spans_a_second_slowing_at_every_corner():
    """A closed square (3 S a side) joined at one of its corners, at 1.5 S/s: on every lap the body slows for
    each corner, the one where the loop closes too, and stays within 0.25 S of the path."""
    square = [(-1.5, -1.5, 0.05), (1.5, -1.5, 0.05), (1.5, 1.5, 0.05), (-1.5, 1.5, 0.05)]
    world, course, _records, fig, ground = walk(scenes.plane(1.0), 600, start=(-3.0, -3.0, 0.005),
                                                path=chain(square), path_cyclic=(True,), speed=1.5)
    line = direct.surface_polyline(world, np.array(square), 1.0, closed=True)
    np.testing.assert_allclose(course.points[1], square[0][:2] + (0.0,), atol=1e-6)  # joined at a corner
    _path_checks("square loop at 1.5 S/s", fig, ground, np.concatenate([course.points[:2], line]), None)
    body_speed = np.r_[0.0, np.linalg.norm(np.diff(ground, axis=0), axis=1) * FPS]
    joined = np.flatnonzero(gaps_to_polyline(ground, line) < 0.05)[0]
    corners = np.array(square)[:, :2]
    near = np.linalg.norm(ground[joined:, None, :2] - corners[None], axis=2) < 0.3  # (frames, corners)
    for k in range(4):
        passes = np.count_nonzero(np.diff(np.r_[False, near[:, k]].astype(int)) == 1)  # times it came near it
        fastest = body_speed[joined:][near[:, k]].max()
        print(f"corner {k + 1}: passed {passes} times, at most {fastest:.2f} S/s")
        assert passes >= 2, f"corner {k + 1} passed {passes} times: not twice round"
        assert fastest < 1.0, f"corner {k + 1} taken at {fastest:.2f} S/s"
    assert body_speed.max() > 1.4, "it never walked at its speed"


def test_a_path_then_a_target():
    """A path and a target: the path first, start to end, then on to the target."""
    scene = scenes.plane(1.0)
    path = [(-3.0, 0.5, 0.05), (-1.0, 2.5, 0.05), (1.0, 2.5, 0.05)]
    target = (2.0, -1.0, 0.0)
    world, _course, _records, fig, ground = walk(scene, 240, start=(-3.0, 0.5, 0.005), path=chain(path),
                                                 target=target)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    near_end = np.flatnonzero(np.linalg.norm(ground - path[-1] * np.array([1, 1, 0]), axis=1) < REACH_S)
    assert near_end.size and near_end[0] < np.flatnonzero(np.linalg.norm(ground - target, axis=1) < 1.0)[0]
    assert np.linalg.norm(ground[-1] - target) < 0.2


WAYPOINTS = ((-1.0, 2.0, 0.0), (1.0, -1.0, 0.0), (2.5, 1.5, 0.0))
WAITS = (1.0, 0.5, 0.0)


def test_waypoints_are_visited_in_order_standing_at_each_for_its_wait():
    """Three waypoints, waits 1 s, 0.5 s and none: each reached within 0.5 S in order, the body standing
    still at the first two for their waits (within two frames), every walk figure met."""
    scene = scenes.plane(1.0)
    _world, course, records, fig, ground = walk(scene, 312, waypoints=WAYPOINTS, waypoint_waits=WAITS)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert course.done
    centres = np.array([r.body_center for r in records])
    contact = np.array([r.contact for r in records])
    first = []
    for k, (point, wait) in enumerate(zip(WAYPOINTS, WAITS, strict=True)):
        dist = np.linalg.norm(ground - np.array(point), axis=1)
        reached = np.flatnonzero(dist <= REACH_S)
        assert reached.size, f"waypoint {k + 1} never reached (closest {dist.min():.2f} S)"
        first.append(reached[0])
        if wait > 0.0:
            stand = stand_at(point, ground, centres, contact)
            print(f"waypoint {k + 1}: reached at frame {reached[0]}, closest {dist.min():.3f} S, stood {stand[1]} "
                  f"frames ({stand[2]} with every foot planted) for a {wait} s wait")
            _check_wait(f"waypoint {k + 1}", stand, wait)
    assert first == sorted(first), f"waypoints reached out of order: frames {first}"


def test_waiting_at_a_waypoint_the_spider_stands_planted_and_idles_then_sets_off_on_time():
    """A 4 s wait: the spider stands with every foot planted while its palps twitch now and then (the
    pause-and-twitch idles, as on a keyed stop), sets off when the wait is over (a bout of twitching that is
    still going then ends with it: the stand is not longer than the wait) and reaches the next waypoint."""
    scene = scenes.plane(1.0)
    stops = ((-1.0, 1.5, 0.0), (1.5, 0.5, 0.0))
    wait = 4.0
    # Seed 6: a bout is under way when the wait ends (it would hold the spider 16 frames longer if it ran on).
    _world, course, records, fig, ground = walk(scene, 288, seed=6, waypoints=stops, waypoint_waits=(wait, 0.0))
    assert not check_issue_targets(fig), check_issue_targets(fig)
    centres = np.array([r.body_center for r in records])
    contact = np.array([r.contact for r in records])
    start, frames, planted = stand_at(stops[0], ground, centres, contact)
    palps = np.abs(np.array([r.palps for r in records])[start:start + frames]).max(axis=(1, 2))
    print(f"waited {frames} frames ({planted} with every foot planted) for a {wait * FPS:.0f}-frame wait; palps "
          f"twitching in {(palps > 0.05).mean():.0%} of them (up to {palps.max():.2f} rad), {palps[-1]:.2f} rad on "
          f"the last; next waypoint reached within {np.linalg.norm(ground - stops[1], axis=1).min():.2f} S")
    assert palps.max() > 0.05, "no twitch in a 4 s wait"
    assert palps[-3:].max() > 0.05, "no bout under way at the end of the wait: this walk no longer tests that"
    _check_wait("the 4 s wait", (start, frames, planted), wait)
    assert contact[start + frames - planted:start + frames].all(), "a foot lifted during the wait"
    assert course.done and np.linalg.norm(ground - stops[1], axis=1).min() <= REACH_S, "it did not go on"


def test_a_bout_of_idling_never_outlasts_the_standing():
    """``pause_step`` while idle with ``idle_left_s`` seconds of standing left: a bout that starts then ends
    by then (many random draws); on a keyed stop (no limit) bouts run their full length."""
    settings = PauseSettings(idle_rate_hz=20.0)
    dt = 1.0 / FPS
    longest = {0.3: 0.0, math.inf: 0.0}
    for left in longest:
        for seed in range(200):
            state, rng = PauseState(), np.random.default_rng(seed)
            pause_step(state, settings, rng, dt, walking=False, idle=True, idle_left_s=left)
            longest[left] = max(longest[left], state.remaining_s)
    assert 0.0 < longest[0.3] <= 0.3
    assert longest[math.inf] > settings.min_s


def test_paths_and_waypoints_that_cannot_be_walked_are_refused():
    """A path far from any surface, a waypoint far from it, a waypoint on an object no route reaches."""
    scene = scenes.plane(1.0)
    world = World.build(scene.vertices, scene.triangles)
    spider = Spider(SpiderParams(span=1.0, path=chain([(0.0, 0.0, 0.1), (1.0, 0.0, 3.0)])))
    with pytest.raises(direct.CourseError, match="from the nearest surface"):
        direct.build_course(world, spider, np.zeros(3))
    spider = Spider(SpiderParams(span=1.0, waypoints=((1.0, 0.0, 0.0), (2.0, 0.0, 2.5))))
    with pytest.raises(direct.CourseError, match="waypoint 2") as info:
        direct.build_course(world, spider, np.zeros(3))
    assert info.value.waypoint == 1
    # A second floor 3 S over the first (out of reach): its waypoint has no route.
    verts = np.concatenate([scene.vertices, scene.vertices + (0.0, 0.0, 1.5)])
    tris = np.concatenate([scene.triangles, scene.triangles + len(scene.vertices)])
    world = World.build(verts, tris)
    spider = Spider(SpiderParams(span=1.0, waypoints=((1.0, 0.0, 0.0), (2.0, 0.0, 1.52))))
    with pytest.raises(direct.CourseError, match="no route over the surface reaches waypoint 2"):
        direct.build_course(world, spider, np.zeros(3))


def test_the_follower_loops_and_stops():
    """PathFollower round a loop wraps its progress lap after lap; ``upto`` holds it at a stop."""
    square = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 0)], float)
    f = PathFollower(np.concatenate([[(-1.0, 0.0, 0.0)], square]), window=0.6, loop_from=1.0)
    assert f.total == pytest.approx(5.0)
    for s in np.arange(0.1, 13.0 + 1e-9, 0.1):  # the approach, then three laps
        f.advance(f.point_at(s) + (0.0, 0.0, 0.05))
    assert f.progress == pytest.approx(13.0)
    assert math.isinf(f.remaining(np.zeros(3)))
    np.testing.assert_allclose(f.point_at(f.progress + 0.5), (0.5, 0.0, 0.0))
    g = PathFollower(np.array([(0, 0, 0), (2, 0, 0)], float))
    assert g.advance(np.array([1.5, 0, 0]), upto=1.0) == pytest.approx(1.0)
    assert g.advance(np.array([1.5, 0, 0])) == pytest.approx(1.5)


# ---------------------------------------------------------------------------------------------- in Blender

SPAN = 0.25


def _collection(name, *objects):
    coll = bpy.data.collections.new(name)
    bpy.context.scene.collection.children.link(coll)
    for obj in objects:
        for other in list(obj.users_collection):
            other.objects.unlink(obj)
        coll.objects.link(obj)
    return coll


def _room(size=1.0):
    """A room: a cube with inward normals, its floor at z = 0, in a collection 'Room'."""
    bpy.ops.mesh.primitive_cube_add(size=size, location=(0.0, 0.0, size / 2))
    room = bpy.context.active_object
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.flip_normals()
    bpy.ops.object.mode_set(mode="OBJECT")
    return _collection("Room", room)


def _poly_curve(name, points, location=(0.0, 0.0, 0.0), cyclic=False):
    """A curve object of one poly spline through ``points`` (world space), its origin at ``location``."""
    data = bpy.data.curves.new(name, "CURVE")
    data.dimensions = "3D"
    spline = data.splines.new("POLY")
    spline.points.add(len(points) - 1)
    for point, co in zip(spline.points, points, strict=True):
        point.co = (*(np.asarray(co, float) - location), 1.0)
    spline.use_cyclic_u = cyclic
    obj = bpy.data.objects.new(name, data)
    obj.location = location
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _spider(location, heading_deg=0.0, **settings):
    bpy.context.scene.cursor.location = location
    assert bpy.ops.arachnid.spider_add(span=SPAN) == {"FINISHED"}
    rig = bpy.context.active_object
    rig.rotation_euler.z = math.radians(heading_deg)
    for key, value in settings.items():
        setattr(rig.arachnid, key, value)
    bpy.ops.object.select_all(action="DESELECT")
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    return rig


def _bake_and_measure(rig, coll, frames, tmp_path):
    assert bpy.ops.arachnid.bake(frame_start=1, frame_end=frames) == {"FINISHED"}
    path = tmp_path / "directed.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    out = subprocess.run([sys.executable, str(ROOT / "tests" / "measure_direct.py"), str(path), rig.name, "1",
                          str(frames), coll.name], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.split("RESULT", 1)[1])
    assert not result["addon_loaded"]
    assert not result["failures"], result["failures"]
    return result


def _surface_world(coll):
    from evaluation.scene import read_surface

    return World.build(*read_surface(coll))


# A curve 0.05 S off the inside of a 1 m room (4 S): along the floor, diagonally up the +X wall, across the
# ceiling.
ROOM_PATH = [(0.0, -0.2, 0.0125), (0.4875, -0.2, 0.0125), (0.4875, 0.1, 0.9875), (0.0, 0.2, 0.9875)]


def test_a_baked_path_up_a_wall_plays_without_the_addon(addon, tmp_path):
    """A curve object (moved off its points by its transform) from the floor up a wall to the ceiling; the
    bake, reloaded in a Blender without Arachnid, meets every walk figure with the body within 0.25 S of
    the curve as projected onto the room, ending at its end."""
    coll = _room()
    curve = _poly_curve("Climb", ROOM_PATH, location=(0.1, 0.05, 0.2))
    rig = _spider((0.0, -0.2, 0.0), -90.0, surface=coll, path=curve, seed=3)
    result = _bake_and_measure(rig, coll, 300, tmp_path)
    line = direct.surface_polyline(_surface_world(coll), np.array(ROOM_PATH), SPAN)
    ground = np.array(result["ground"])
    gap = gaps_to_polyline(ground, line) / SPAN
    fig = result["figures"]
    print(f"baked path up a wall: body to path max {gap.max():.3f} S, mean {gap.mean():.3f} S; slip "
          f"{fig['slip_ratio']:.3f}, >= 4 feet {fig['contact4_share']:.1%}, tilt<30 {fig['tilt_share_30']:.1%}, "
          f"end {np.linalg.norm(ground[-1] - line[-1]) / SPAN:.3f} S from the path's end")
    assert gap.max() <= NEAR_PATH_S
    assert np.linalg.norm(ground[-1] - line[-1]) / SPAN <= REACH_S
    assert ground[:, 2].max() > 0.99, "it never reached the ceiling"


def test_baked_waypoints_in_a_custom_order_with_waits_play_without_the_addon(addon, tmp_path):
    """Three empties named against their Order (B first, then A, then C), waits 1 s, 0.5 s and none: after
    reload without Arachnid, each is reached within 0.5 S in that order and the spider stands at the first two
    for their waits (within two frames)."""
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    floor = _collection("Floor", bpy.context.active_object)
    stops = {}
    for name, location, order, wait in (("A", (-0.2, 0.35, 0.0), 2, 0.5), ("B", (0.3, 0.2, 0.0), 1, 1.0),
                                        ("C", (0.0, -0.25, 0.0), 3, 0.0)):
        empty = bpy.data.objects.new(name, None)
        empty.location = location
        empty.arachnid.waypoint_order = order
        empty.arachnid.waypoint_wait = wait
        bpy.context.scene.collection.objects.link(empty)
        stops[name] = (np.array(location), wait)
    waypoints = _collection("Stops", *(bpy.data.objects[n] for n in "ABC"))
    rig = _spider((0.0, 0.0, 0.0), surface=floor, waypoints=waypoints, seed=2)
    result = _bake_and_measure(rig, floor, 276, tmp_path)
    ground = np.array(result["ground"])
    centres, contact = np.array(result["centres"]), np.array(result["contact"], bool)
    first = []
    for name in "BAC":
        point, wait = stops[name]
        dist = np.linalg.norm(ground - point, axis=1) / SPAN
        reached = np.flatnonzero(dist <= REACH_S)
        assert reached.size, f"waypoint {name} never reached (closest {dist.min():.2f} S)"
        first.append(int(reached[0]))
        stand = stand_at(point, ground, centres, contact, SPAN)
        print(f"baked waypoint {name}: reached at frame {reached[0] + 1}, closest {dist.min():.3f} S, stood "
              f"{stand[1]} frames ({stand[2]} with every foot planted; wait {wait * FPS:.0f})")
        if wait > 0.0:
            _check_wait(f"baked waypoint {name}", stand, wait)
    assert first == sorted(first), f"reached out of order (B, A, C): frames {first}"


def _snapshot():
    return (sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions),
            {o.name: sorted(o.keys()) for o in bpy.data.objects})


def _refused(capfd, *words):
    before = _snapshot()
    result = bpy.ops.arachnid.bake(frame_start=1, frame_end=10)
    text = " ".join(capfd.readouterr()).lower()
    assert result == {"CANCELLED"}, text[-500:]
    assert _snapshot() == before, "a refused bake changed the scene"
    assert all(w.lower() in text for w in words), text[-500:]
    with capfd.disabled():
        print("refused:", text.strip().splitlines()[-1][:240])


def test_paths_and_waypoints_that_cannot_be_walked_are_refused_and_nothing_changes(addon, capfd):
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    floor = _collection("Floor", bpy.context.active_object)
    rig = _spider((0.0, 0.0, 0.0), surface=floor)
    far = _poly_curve("High", [(0.0, 0.0, 0.05), (0.5, 0.0, 0.8)])
    rig.arachnid.path = far
    _refused(capfd, "High", "from the nearest surface", "within 0.5 m")
    empty_curve = bpy.data.objects.new("Nothing", bpy.data.curves.new("Nothing", "CURVE"))
    bpy.context.scene.collection.objects.link(empty_curve)
    rig.arachnid.path = empty_curve
    _refused(capfd, "Nothing", "has no points")
    # A curve converted to a mesh after it was picked is no longer a curve.
    bent = _poly_curve("Bent", [(0.0, 0.0, 0.01), (0.5, 0.0, 0.01)])
    rig.arachnid.path = bent
    with bpy.context.temp_override(active_object=bent, selected_objects=[bent], selected_editable_objects=[bent]):
        bpy.ops.object.convert(target="MESH")
    assert rig.arachnid.path == bent and bent.type == "MESH"
    bpy.ops.object.select_all(action="DESELECT")
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    floor.objects.link(bpy.data.objects.new("Helper", None))  # not a mesh: not walked on
    _refused(capfd, "Bent", "not a curve")
    rig.arachnid.path = None
    rig.arachnid.waypoints = _collection("Markers", bpy.data.objects["Bent"])
    _refused(capfd, "Markers", "has no empties")
    # A waypoint over a shelf 0.4 m above the floor, out of the route's reach.
    bpy.ops.mesh.primitive_plane_add(size=0.6, location=(0.8, 0.0, 0.4))
    floor.objects.link(bpy.context.active_object)
    bpy.context.scene.collection.objects.unlink(bpy.context.active_object)
    shelf_stop = bpy.data.objects.new("On the shelf", None)
    shelf_stop.location = (0.8, 0.0, 0.4)
    rig.arachnid.waypoints = _collection("Stops", shelf_stop)
    bpy.ops.object.select_all(action="DESELECT")
    rig.select_set(True)
    bpy.context.view_layer.objects.active = rig
    _refused(capfd, "On the shelf", "no route")


def test_the_panel_shows_the_path_and_the_waypoints_in_order_with_their_waits(addon):
    from tests.test_preview import _draw

    bpy.ops.mesh.primitive_plane_add(size=3.0)
    stops = []
    for name, order in (("Z", 0), ("Y", 1), ("X", 0)):
        empty = bpy.data.objects.new(name, None)
        empty.arachnid.waypoint_order = order
        bpy.context.scene.collection.objects.link(empty)
        stops.append(empty)
    curve = _poly_curve("Trail", [(0.0, 0.0, 0.01), (0.5, 0.0, 0.01)])
    rig = _spider((0.0, 0.0, 0.0), path=curve, waypoints=_collection("Stops", *stops))
    drawn = _draw(rig)
    assert {"path", "waypoints", "waypoint_order", "waypoint_wait"} <= set(drawn["props"])
    listed = [t for t in drawn["texts"] if t and t[:1].isdigit()]
    assert listed == ["1. X", "2. Z", "3. Y"], listed  # by Order, then by name
    assert not [icon for _t, icon in drawn["labels"] if icon == "ERROR"]
    rig.arachnid.waypoints = _collection("Nothing here")
    assert any("has no empties" in (t or "") for t in _draw(rig)["texts"])


def test_a_moving_target_is_chased_once_the_course_is_done():
    """Waypoints and a target keyed to move: the waypoint first (the target's moves do not reroute the
    spider meanwhile), then the target where it has gone."""
    scene = scenes.plane(1.0)
    moving = tuple((2.0, -2.0 + 0.01 * f, 0.0) for f in range(300))  # drifts 3 S along +y over 12.5 s
    _world, course, _records, fig, ground = walk(scene, 300, start=(0.0, 0.0, 0.005), waypoints=((-1.5, 1.5, 0.0),),
                                                 waypoint_waits=(0.5,), target=moving[0], target_path=moving)
    failures = [f for f in check_issue_targets(fig) if not f.startswith("target not reached")]  # it moved on
    assert not failures, failures
    at_stop = np.flatnonzero(np.linalg.norm(ground - (-1.5, 1.5, 0.0), axis=1) <= REACH_S)
    assert at_stop.size and course.done
    assert np.linalg.norm(ground[-1] - moving[-1]) <= 1.0, "the moved target was not reached"


def test_the_preview_walks_the_path_and_the_waypoints_as_the_bake_does(addon):
    """Played and scrubbed back and forth, the live preview poses a spider on a path with a waypoint after it
    (waiting there) exactly as the bake then keys it."""
    from tests.test_preview import _bake_and_compare, _preview_poses

    coll = _room()
    stop = bpy.data.objects.new("Stop", None)
    stop.location = (0.3, 0.3, 0.0)
    stop.arachnid.waypoint_wait = 0.5
    bpy.context.scene.collection.objects.link(stop)
    curve = _poly_curve("Trail", ROOM_PATH[:2])
    rig = _spider((0.0, -0.2, 0.0), -90.0, surface=coll, path=curve, waypoints=_collection("Stops", stop))
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 90
    poses = _preview_poses([rig], (1, 30, 90, 20, 60, 75))
    assert np.abs(poses[90][0] - poses[1][0]).max() > 1e-3, "the preview did not move the rig"
    _bake_and_compare([rig], poses, 90)


@pytest.mark.parametrize("moved", ["path", "waypoint", "path_parent"])
def test_the_preview_reads_a_moving_path_and_waypoints_where_they_are_at_the_start_frame(addon, moved):
    """A path curve, a waypoint, or the path's parent keyframed to move: the bake reads them where they are at
    its first frame, and so does the live preview, entered at a late frame and scrubbed back and forth."""
    from tests.test_preview import _bake_and_compare, _preview_poses

    bpy.ops.mesh.primitive_plane_add(size=3.0)
    floor = _collection("Floor", bpy.context.active_object)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 60
    curve = _poly_curve("Trail", [(0.0, 0.0, 0.01), (0.3, 0.15, 0.01), (0.5, 0.0, 0.01)])
    stop = bpy.data.objects.new("Stop", None)
    stop.location = (0.2, -0.3, 0.0)
    scene.collection.objects.link(stop)
    keyed = {"path": curve, "waypoint": stop, "path_parent": bpy.data.objects.new("Carrier", None)}[moved]
    if moved == "path_parent":
        scene.collection.objects.link(keyed)
        curve.parent = keyed
    for frame, location in ((1, (0.0, 0.0, 0.0)), (60, (-0.4, 0.6, 0.0))):
        keyed.location = location if keyed is not stop else (0.2 + location[0], -0.3 + location[1], 0.0)
        keyed.keyframe_insert("location", frame=frame)
    rig = _spider((0.0, 0.0, 0.0), 90.0, surface=floor, path=curve, waypoints=_collection("Stops", stop), seed=4)
    scene.frame_set(60)
    poses = _preview_poses([rig], (60, 30, 10, 45))
    assert np.abs(poses[60][0] - poses[10][0]).max() > 1e-3, "the preview did not move the rig"
    assert scene.frame_current == 45
    _bake_and_compare([rig], poses, 60)


def test_curves_are_read_as_blender_draws_them(addon):
    """Bezier, NURBS and poly splines in world space; a cyclic spline closed; several splines in order; a
    bevelled curve (drawn as a tube) read from its splines along the same line."""
    import importlib

    scene_io = importlib.import_module(f"{addon}.arachnid_addon.blender.scene_io")
    bpy.ops.curve.primitive_bezier_circle_add(radius=0.5, location=(1.0, 2.0, 0.1))
    circle = bpy.context.active_object
    chains, cyclic = scene_io.curve_chains(circle, SPAN)
    ring = np.array(chains[0])
    assert cyclic == (True,) and len(chains) == 1 and len(ring) >= 16
    np.testing.assert_allclose(np.linalg.norm(ring[:, :2] - (1.0, 2.0), axis=1), 0.5, atol=0.01)
    np.testing.assert_allclose(ring[:, 2], 0.1, atol=1e-6)
    circle.data.bevel_depth = 0.02  # now a tube: its wire is gone, the splines are read instead
    tube, closed = scene_io.curve_chains(circle, SPAN)
    tube = np.array(tube[0])
    assert closed == (True,) and len(tube) >= len(ring)
    np.testing.assert_allclose(np.linalg.norm(tube[:, :2] - (1.0, 2.0), axis=1), 0.5, atol=0.01)
    bpy.ops.curve.primitive_nurbs_path_add(location=(0.0, 0.0, 0.0))
    nurbs = bpy.context.active_object
    (line,), (open_,) = scene_io.curve_chains(nurbs, SPAN)
    line = np.array(line)
    assert not open_ and line[0, 0] < line[-1, 0], "a NURBS path runs from its first point to its last"
    two = _poly_curve("Two", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
    extra = two.data.splines.new("POLY")
    extra.points.add(2)
    for point, co in zip(extra.points, [(2.0, 0.0, 0.0), (2.0, 1.0, 0.0), (3.0, 1.0, 0.0)], strict=True):
        point.co = (*co, 1.0)
    chains, cyclic = scene_io.curve_chains(two, SPAN)
    assert [len(c) for c in chains] == [2, 3] and cyclic == (False, False)
    np.testing.assert_allclose(chains[1][-1], (3.0, 1.0, 0.0), atol=1e-6)
