"""The test scenes, and the walk metrics on hand-built recordings: a clean walk passes, each fault is caught."""

import dataclasses
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from evaluation import metrics
from tests import scenes

SPAN = 0.5  # metres, so that every length really goes through the span


# --------------------------------------------------------------------------------------------------------------
# Scenes


@pytest.fixture(scope="module")
def all_scenes():
    return scenes.all_scenes(SPAN)


def _signed_volume(scene):
    v = scene.vertices[scene.triangles]
    return np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0


def _edge_use(triangles):
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


def test_all_scenes_build_with_valid_arrays(all_scenes):
    names = [s.name for s in all_scenes]
    assert names == ["plane", "noise_terrain", "sphere_outside", "sphere_inside", "cube_outside", "cube_inside",
                     "floor_box", "bevelled_box"]
    for s in all_scenes:
        assert s.vertices.dtype == np.float64 and s.vertices.shape[1] == 3, s.name
        assert s.triangles.dtype == np.int64 and s.triangles.shape[1] == 3, s.name
        assert s.triangles.min() >= 0 and s.triangles.max() < len(s.vertices), s.name
        a, b, c = (s.vertices[s.triangles[:, k]] for k in range(3))
        assert np.linalg.norm(np.cross(b - a, c - a), axis=1).min() > 1e-10, f"{s.name} has degenerate triangles"
        assert s.start.shape == (3,) and s.target.shape == (3,), s.name
        assert_allclose(np.linalg.norm(s.start_up), 1.0)
        assert_allclose(np.linalg.norm(s.target_up), 1.0)


def test_start_and_target_lie_on_the_surface_on_the_spider_side(all_scenes):
    for s in all_scenes:
        bvh = scenes.scene_bvh(s)
        points = np.stack([s.start, s.target])
        location, _, distance = metrics.nearest_surface(bvh, points)
        assert (distance <= 0.01 * SPAN).all(), (s.name, distance / SPAN)
        # The up vectors point from the surface toward the spider's side.
        for p, loc, up in zip(points, location, (s.start_up, s.target_up), strict=True):
            assert np.dot(p - loc, up) > 0.0, s.name


def test_scenes_scale_with_the_span():
    for build in (scenes.plane, scenes.cube_inside, scenes.bevelled_box, scenes.noise_terrain):
        one, two = build(1.0), build(2.0)
        assert_allclose(two.vertices, 2.0 * one.vertices, atol=1e-12)
        assert_allclose(two.start, 2.0 * one.start, atol=1e-12)


def test_plane_and_terrain_targets_are_about_6_spans_away():
    for s in (scenes.plane(SPAN), scenes.noise_terrain(SPAN)):
        assert np.linalg.norm(s.target - s.start) / SPAN == pytest.approx(6.0, abs=0.3), s.name
    terrain = scenes.noise_terrain(SPAN)
    assert len(terrain.triangles) == 2 * 120 * 120
    assert np.ptp(terrain.vertices[:, 2]) / SPAN == pytest.approx(2.0, abs=0.3)


def test_cube_is_built_like_blenders_primitive():
    cube = scenes.cube_outside(SPAN)
    assert cube.vertices.shape == (24, 3) and cube.triangles.shape == (12, 3)
    assert np.ptp(cube.vertices, axis=0) == pytest.approx([3 * SPAN] * 3)
    assert _signed_volume(cube) == pytest.approx((3 * SPAN) ** 3)
    # Every face has its own vertices: no vertex is used by triangles of two different faces.
    face_of = np.repeat(np.arange(6), 2)
    owners = [set(face_of[np.any(cube.triangles == v, axis=1)]) for v in range(24)]
    assert all(len(o) == 1 for o in owners)
    assert scenes.cube_outside(SPAN, subdivisions=2).vertices.shape == (6 * 16, 3)


def test_outward_and_inward_normals():
    assert _signed_volume(scenes.sphere_outside(SPAN)) > 0.0
    assert _signed_volume(scenes.sphere_inside(SPAN)) > 0.0  # same sphere; only the spider is inside
    assert _signed_volume(scenes.bevelled_box(SPAN)) > 0.0
    room = scenes.cube_inside(SPAN)
    assert _signed_volume(room) == pytest.approx(-((4 * SPAN) ** 3))
    v = room.vertices[room.triangles]
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    to_centre = np.array([0.0, 0.0, 2.0 * SPAN]) - v.mean(axis=1)
    assert (np.einsum("ij,ij->i", normals, to_centre) > 0.0).all(), "room normals must point inward"
    assert room.vertices[:, 2].min() == pytest.approx(0.0)


def test_floor_box_objects_share_no_vertices():
    s = scenes.floor_box(SPAN)
    assert len(s.vertices) == 4 + 24 and len(s.triangles) == 2 + 12
    floor_verts = set(s.triangles[:2].ravel())
    box_verts = set(s.triangles[2:].ravel())
    assert not floor_verts & box_verts
    box = s.vertices[sorted(box_verts)]
    assert box[:, 2].min() == pytest.approx(0.0) and np.ptp(box, axis=0) == pytest.approx([2 * SPAN, 2 * SPAN,
                                                                                        1.5 * SPAN])
    assert np.abs(box[:, 0]).max() == pytest.approx(SPAN)
    assert s.start[0] == pytest.approx(-5 * SPAN)  # 4 S from the box's -X face


def test_bevelled_box_is_closed_and_start_target_on_opposite_faces():
    s = scenes.bevelled_box(SPAN)
    assert (_edge_use(s.triangles) == 2).all(), "the bevelled box must be one closed surface"
    assert _signed_volume(s) == pytest.approx(4 * 2.5 * 1.5 * SPAN**3, rel=0.05)
    assert not np.isclose(np.abs(s.start_up), 1.0).any(), "the box should be rotated off the axes"
    centre = s.vertices.mean(axis=0)
    assert_allclose(centre, 0.0, atol=1e-9)
    assert_allclose(s.target_up, -s.start_up)
    # Start and target are the centres of the two opposite faces: straight through the centre along the normal.
    assert_allclose(s.start, -s.target, atol=1e-12)
    assert np.linalg.norm(s.start - s.target) / SPAN == pytest.approx(1.5 + 2 * scenes.SIDE_OFFSET_S)
    _, normals, _ = metrics.nearest_surface(scenes.scene_bvh(s), np.stack([s.start, s.target]))
    assert_allclose(np.abs(normals @ s.start_up), 1.0, atol=1e-5)
    # The surface is flat around the face centres: both faces are perpendicular to the start-target line.
    assert_allclose(normals[0], -normals[1], atol=1e-5)


def test_dense_terrain_sizes_and_build_time():
    assert len(scenes.dense_terrain(10_000).triangles) == pytest.approx(10_000, rel=0.02)
    assert len(scenes.dense_terrain(100_000).triangles) == pytest.approx(100_000, rel=0.02)
    t0 = time.perf_counter()
    big = scenes.dense_terrain(1_000_000)
    elapsed = time.perf_counter() - t0
    assert len(big.triangles) == pytest.approx(1_000_000, rel=0.02)
    assert elapsed < 5.0


# --------------------------------------------------------------------------------------------------------------
# Surface queries


@pytest.fixture(scope="module")
def plane_bvh():
    return scenes.scene_bvh(scenes.plane(SPAN))


@pytest.fixture(scope="module")
def sphere_bvh():
    return scenes.scene_bvh(scenes.sphere_outside(SPAN))


def test_surface_distance_is_unsigned(plane_bvh):
    pts = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, -0.25], [1.0, -2.0, 0.0], [np.nan, 0.0, 0.0]])
    assert_allclose(metrics.surface_distance(plane_bvh, pts)[:3], [0.3, 0.25, 0.0], atol=1e-6)
    assert np.isnan(metrics.surface_distance(plane_bvh, pts)[3])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        metrics.surface_distance(plane_bvh, np.zeros((4, 2)))


def test_penetration_is_relative_to_the_side_of_the_root(plane_bvh, sphere_bvh):
    r = 2.0 * SPAN
    # Inside the sphere (normals outward): the root inside, a point further in is outside, one past the wall in.
    chains = np.array([
        [[0, 0, -0.8 * r], [0, 0, -0.95 * r]],
        [[0, 0, -0.8 * r], [0, 0, -1.1 * r]],
        [[0, 0, 1.2 * r], [0, 0, 0.9 * r]],
    ])
    depth = metrics.penetration_depth(sphere_bvh, chains)
    assert depth[0, 0] == 0.0
    assert depth[1, 0] == pytest.approx(0.1 * r, rel=0.05)
    assert depth[2, 0] == pytest.approx(0.1 * r, rel=0.05)
    # A chain that dives below the plane and comes back up: only the points below are inside.
    chain = np.array([[[0, 0, 0.3], [0.1, 0, -0.1], [0.2, 0, -0.2], [0.3, 0, 0.1], [0.4, 0, -0.05]]])
    assert_allclose(metrics.penetration_depth(plane_bvh, chain)[0], [0.1, 0.2, 0.0, 0.05], atol=1e-6)
    # A joint exactly on the surface is outside, and the crossing is counted once for the point below it.
    chain = np.array([[[0, 0, 0.3], [0.1, 0.1, 0.0], [0.2, 0.1, -0.1]]])
    assert_allclose(metrics.penetration_depth(plane_bvh, chain)[0], [0.0, 0.1], atol=1e-6)


def test_body_frames_are_rotations():
    rng = np.random.default_rng(3)
    up, fwd = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    frames = metrics.body_frames(up, fwd)
    assert_allclose(np.einsum("fji,fjk->fik", frames, frames), np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)
    assert_allclose(np.linalg.det(frames), 1.0)
    assert_allclose(frames[:, :, 2], up / np.linalg.norm(up, axis=1, keepdims=True))


# --------------------------------------------------------------------------------------------------------------
# Hand-built walks

FPS = 24.0
TETRAPOD_A = (0, 5, 2, 7)  # L1, R2, L3, R4
TETRAPOD_B = (4, 1, 6, 3)  # R1, L2, R3, L4


def make_walk(frames=120, speed_S=1.0, start_xy=(-3.0, 0.5), heading=(1.0, 0.0), height_S=0.3,
              groups=(TETRAPOD_A, TETRAPOD_B), period=20, target=None) -> metrics.Recording:
    """A clean walk on the floor z = 0: straight line, body level, planted feet fixed, alternating tetrapods.

    In each ``period`` of frames every group in ``groups`` swings in turn for ``0.4 * period`` frames while
    the others stand.
    """
    S = SPAN
    t = np.arange(frames)
    fwd = np.array([*heading, 0.0]) / np.linalg.norm(heading)
    right = np.cross(fwd, (0.0, 0.0, 1.0))
    step = speed_S * S / FPS
    centre = np.array([start_xy[0] * S, start_xy[1] * S, height_S * S]) + t[:, None] * step * fwd
    up = np.broadcast_to((0.0, 0.0, 1.0), (frames, 3)).copy()
    forward = np.broadcast_to(fwd, (frames, 3)).copy()
    # Leg i: hip on a small ring, foot rest position on a big ring, both in the body frame (right, fwd).
    side = np.array([-1, -1, -1, -1, 1, 1, 1, 1])
    along = np.array([0.6, 0.2, -0.2, -0.6] * 2)
    hip = 0.08 * S * (side[:, None] * right + along[:, None] * fwd)
    rest = 0.42 * S * (side[:, None] * right + along[:, None] * fwd)
    swing_len = int(0.4 * period)
    offset = {leg: k * (period // len(groups)) for k, group in enumerate(groups) for leg in group}
    def anchor(leg, c):
        """Planted foot of cycle ``c``: the rest position around the centre half a stance after landing."""
        mid = offset[leg] + c * period + swing_len + (period - swing_len) / 2
        p = centre[0] + mid * step * fwd + rest[leg]
        return np.array([p[0], p[1], 0.0])

    feet = np.zeros((frames, 8, 3))
    contact = np.ones((frames, 8), dtype=bool)
    for leg in range(8):
        for f in range(frames):
            cycle, phase = divmod(f - offset[leg], period)
            if phase < swing_len:
                s = (phase + 1) / (swing_len + 1)
                feet[f, leg] = (1 - s) * anchor(leg, cycle - 1) + s * anchor(leg, cycle)
                feet[f, leg, 2] = 0.2 * S * np.sin(np.pi * s)
                contact[f, leg] = False
            else:
                feet[f, leg] = anchor(leg, cycle)
    hips = centre[:, None] + hip[None]
    s = np.array([0.2, 0.4, 0.6, 0.8])[None, None, :, None]
    inner = (1 - s) * hips[:, :, None] + s * feet[:, :, None]
    inner[..., 2] += 0.3 * S * np.sin(np.pi * s[..., 0])
    joints = np.concatenate([hips[:, :, None], inner, feet[:, :, None]], axis=2)
    body_points = centre[:, None] + S * np.stack([0.15 * fwd, -0.35 * fwd, -0.2 * fwd - (0, 0, 0.12)])[None]
    return metrics.Recording(centre, up, forward, body_points, joints, contact, span=S, fps=FPS, target=target)


def _with(rec, **changes):
    return dataclasses.replace(rec, **{k: np.array(v) for k, v in changes.items()})


@pytest.fixture(scope="module")
def clean(plane_bvh):
    rec = make_walk()
    target = rec.body_center[-1] * (1, 1, 0) + (0.5 * SPAN, 0.0, 0.0)
    rec = dataclasses.replace(rec, target=target)
    return rec, metrics.walk_figures(rec, plane_bvh)


def test_clean_walk_passes_every_target(clean):
    rec, fig = clean
    assert metrics.check_issue_targets(fig) == []
    assert fig["frames"] == 120
    assert fig["reached"] is True and fig["target_error_S"] == pytest.approx(0.5, abs=0.01)
    assert 0 < fig["frames_to_reach"] < 120
    assert fig["slip_ratio"] == pytest.approx(0.0, abs=1e-9)
    assert fig["mean_speed_S_per_s"] == pytest.approx(1.0)
    assert fig["contact4_share"] == 1.0 and fig["contact3_share"] == 1.0
    assert fig["max_foot_depth_S"] == pytest.approx(0.0, abs=1e-6)
    assert fig["body_inside_frames"] == 0 and fig["joint_inside_share"] == 0.0
    assert fig["tilt_share_30"] == 1.0 and fig["mean_tilt_deg"] == pytest.approx(0.0, abs=1e-3)
    assert fig["max_turn_deg"] == pytest.approx(0.0, abs=1e-5)
    assert fig["max_jump_S"] == pytest.approx(1.0 / FPS)
    assert fig["any_nan"] is False
    # Alternating tetrapods: at most four legs swing, never two neighbours.
    assert fig["max_swinging"] == 4 and fig["neighbour_swing_frames"] == 0
    assert_allclose(fig["duty_factor"], 0.6, atol=0.05)
    assert list(fig["duty_by_leg"]) == ["L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4"]


def test_other_objects_with_the_same_fields_are_accepted(plane_bvh, clean):
    rec, fig = clean
    plain = type("Rec", (), {f.name: getattr(rec, f.name) for f in dataclasses.fields(rec)})()
    assert metrics.walk_figures(plain, plane_bvh) == fig


def test_bad_shapes_are_named():
    rec = make_walk(frames=10)
    with pytest.raises(ValueError, match="leg_joints"):
        _with(rec, leg_joints=rec.leg_joints[..., :2])  # points need three coordinates (any number of legs, bones)
    with pytest.raises(ValueError, match="contact"):
        _with(rec, contact=rec.contact[:, :4])
    with pytest.raises(ValueError, match="frames"):
        _with(rec, body_up=rec.body_up[:5])


def _failures(rec, bvh):
    fig = metrics.walk_figures(rec, bvh)
    return fig, metrics.check_issue_targets(fig)


def test_sliding_feet_are_caught(plane_bvh, clean):
    rec, _ = clean
    joints = rec.leg_joints.copy()
    # Planted feet creep along with the body at 30% of its speed.
    drift = 0.3 * (rec.body_center - rec.body_center[0])
    joints[:, :, 5] += np.where(rec.contact[..., None], drift[:, None], 0.0)
    fig, fails = _failures(_with(rec, leg_joints=joints), plane_bvh)
    assert fig["slip_ratio"] == pytest.approx(0.3, abs=0.05)
    assert any("slide" in f for f in fails)


def test_feet_sliding_while_the_body_stands_still(plane_bvh):
    rec = make_walk(frames=30, speed_S=0.0)
    joints = rec.leg_joints.copy()
    joints[:, 0, 5, 0] += np.arange(30) * 0.01 * SPAN
    fig = metrics.walk_figures(_with(rec, leg_joints=joints), plane_bvh)
    assert fig["slip_ratio"] == float("inf")
    assert metrics.walk_figures(rec, plane_bvh)["slip_ratio"] == 0.0


def test_a_foot_under_the_plane_is_caught(plane_bvh, clean):
    rec, _ = clean
    joints = rec.leg_joints.copy()
    joints[50, 2, 5, 2] = -0.05 * SPAN  # L3, planted
    fig, fails = _failures(_with(rec, leg_joints=joints), plane_bvh)
    assert fig["max_foot_depth_S"] == pytest.approx(0.05, abs=1e-4)
    assert fig["joint_inside_share"] == 0.0, "the foot tip is not one of the joints"
    assert fails == [f for f in fails if "sinks" in f] and len(fails) == 1
    # Within the limit is fine.
    joints[50, 2, 5, 2] = -0.015 * SPAN
    assert metrics.check_issue_targets(metrics.walk_figures(_with(rec, leg_joints=joints), plane_bvh)) == []


def test_a_body_point_behind_a_wall_is_caught():
    scene = scenes.floor_box(SPAN)
    bvh = scenes.scene_bvh(scene)
    # Walk along +X toward the box's -X face (x = -S); the body centre stops 1 S before it.
    rec = make_walk(frames=60, start_xy=(-2.0 - 59 / FPS, 0.0))
    assert rec.body_center[-1, 0] == pytest.approx(-2.0 * SPAN)
    fig, fails = _failures(rec, bvh)
    assert fails == [] and fig["body_inside_frames"] == 0
    points = rec.body_points.copy()
    points[-10:, 0, 0] = -0.9 * SPAN  # thorax front pushed through the wall in the last 10 frames
    fig, fails = _failures(_with(rec, body_points=points), bvh)
    assert fig["body_inside_frames"] == 10
    assert len(fails) == 1 and "body point" in fails[0]


def test_leg_joints_inside_are_caught(plane_bvh, clean):
    rec, _ = clean
    joints = rec.leg_joints.copy()
    joints[:2, 1, 2, 2] = -0.05 * SPAN  # one knee below the floor for 2 of 120 frames
    fig, fails = _failures(_with(rec, leg_joints=joints), plane_bvh)
    assert fig["joint_inside_share"] == pytest.approx(2 / 120)
    assert len(fails) == 1 and "joints" in fails[0]
    joints[:2, 1, 2, 2] = -0.005 * SPAN  # within the 0.01 S tolerance
    assert metrics.walk_figures(_with(rec, leg_joints=joints), plane_bvh)["joint_inside_share"] == 0.0


def test_a_teleport_is_caught(plane_bvh, clean):
    rec, _ = clean
    jump = np.where(np.arange(rec.frames)[:, None] >= 60, (0.0, SPAN, 0.0), 0.0)
    fig, fails = _failures(_with(rec, body_center=rec.body_center + jump), plane_bvh)
    assert fig["max_jump_S"] == pytest.approx(np.hypot(1.0, 1 / FPS))
    assert any("jumps" in f for f in fails)


def test_nan_is_caught(plane_bvh, clean):
    rec, _ = clean
    joints = rec.leg_joints.copy()
    joints[70, 3, 2] = np.nan
    fig, fails = _failures(_with(rec, leg_joints=joints), plane_bvh)
    assert fig["any_nan"] is True
    assert any("NaN" in f for f in fails)
    centre = rec.body_center.copy()
    centre[-1] = np.nan
    fig, fails = _failures(_with(rec, body_center=centre), plane_bvh)
    assert fig["any_nan"] and fig["reached"] is False
    assert any("NaN" in f for f in fails) and any("target" in f for f in fails)


def test_tilt_and_turns_are_caught(plane_bvh, clean):
    rec, _ = clean
    a = np.radians(40.0)
    up = np.broadcast_to((0.0, np.sin(a), np.cos(a)), rec.body_up.shape)
    fig, fails = _failures(_with(rec, body_up=up), plane_bvh)
    assert fig["tilt_share_30"] == 0.0 and fig["mean_tilt_deg"] == pytest.approx(40.0)
    assert fig["max_turn_deg"] == pytest.approx(0.0, abs=1e-5)
    assert len(fails) == 1 and "30 degrees" in fails[0]
    # A 20 degree yaw for one frame turns the body twice by 20 degrees.
    fwd = rec.body_forward.copy()
    b = np.radians(20.0)
    fwd[50] = (np.cos(b), np.sin(b), 0.0)
    fig, fails = _failures(_with(rec, body_forward=fwd), plane_bvh)
    assert fig["max_turn_deg"] == pytest.approx(20.0)
    assert len(fails) == 1 and "turns" in fails[0]


def test_tilt_uses_the_spiders_side_inside_a_sphere():
    scene = scenes.sphere_inside(SPAN)
    bvh = scenes.scene_bvh(scene)
    centre = np.array([[0.0, 0.0, -1.7 * SPAN], [0.0, 0.0, 1.7 * SPAN]])
    up = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])  # standing on the bottom, hanging from the top
    rec = make_walk(frames=2)
    rec = dataclasses.replace(rec, body_center=centre, body_up=up, body_points=centre[:, None],
                              leg_joints=np.broadcast_to(centre[:, None, None], (2, 8, 6, 3)))
    fig = metrics.walk_figures(rec, bvh)
    assert fig["tilt_share_30"] == 1.0 and fig["mean_tilt_deg"] < 10.0  # the facets near the poles


def test_feet_off_the_surface_are_caught(plane_bvh, clean):
    rec, _ = clean
    joints = rec.leg_joints.copy()
    joints[:30, :, 5, 2] += 0.05 * SPAN  # all feet hover for a quarter of the walk
    fig, fails = _failures(_with(rec, leg_joints=joints), plane_bvh)
    assert fig["contact4_share"] == pytest.approx(90 / 120) and fig["contact3_share"] == pytest.approx(90 / 120)
    assert fig["planted_gap_max_S"] == pytest.approx(0.05, abs=1e-4)
    assert sum(">= 4 feet" in f or ">= 3 feet" in f for f in fails) == 2


def test_missing_the_target_is_caught(plane_bvh, clean):
    rec, _ = clean
    far = rec.body_center[-1] * (1, 1, 0) + (3.0 * SPAN, 0.0, 0.0)
    fig, fails = _failures(dataclasses.replace(rec, target=far), plane_bvh)
    assert fig["reached"] is False and fig["frames_to_reach"] is None
    assert fig["target_error_S"] == pytest.approx(3.0, abs=0.01)
    assert len(fails) == 1 and "target" in fails[0]
    fig = metrics.walk_figures(dataclasses.replace(rec, target=None), plane_bvh)
    assert fig["target_error_S"] is None and fig["reached"] is None
    assert metrics.check_issue_targets(fig) == []


def test_neighbouring_legs_swinging_together_are_counted(plane_bvh):
    # L1 and L2 in the same group: they swing together in every swing of that group.
    groups = ((0, 1, 5, 7), (4, 2, 6, 3))
    rec = make_walk(frames=40, groups=groups, period=20)
    fig = metrics.walk_figures(rec, plane_bvh)
    swing = ~rec.contact
    # L1-L2 and L2-R2 swing together in the first group, L3-L4 and L3-R3 in the second: every swing frame.
    assert fig["neighbour_swing_frames"] == int(swing.any(axis=1).sum()) == 32
    assert fig["max_swinging"] == 4 and fig["mean_swinging"] == pytest.approx(swing.sum(1).mean())


# --------------------------------------------------------------------------------------------------------------
# Leg clearance (issue #12)

from arachnid_addon.sim.body_mesh import build_body_mesh  # noqa: E402
from arachnid_addon.sim.skeleton import build_skeleton, leg_fk  # noqa: E402
from evaluation import clearance  # noqa: E402


def _two_legs(second_leg: np.ndarray, frames: int = 4) -> metrics.Recording:
    """Two legs of two bones (hip, knee, foot), legs 0 and 1 being left/right partners (coxa-coxa pairs not
    measured). Leg 0 lies along x at height 0.2 S; ``second_leg`` (3, 3) is leg 1's chain, in spans."""
    S = SPAN
    first = np.array([[-0.3, 0.0, 0.2], [-0.1, 0.0, 0.2], [0.3, 0.0, 0.2]])
    joints = S * np.stack([first, np.asarray(second_leg, float)])[None].repeat(frames, axis=0)
    centre = np.tile([0.0, 0.0, 0.5 * S], (frames, 1))
    return metrics.Recording(centre, np.tile([0.0, 0.0, 1.0], (frames, 1)), np.tile([0.0, 1.0, 0.0], (frames, 1)),
                             centre[:, None], joints, np.ones((frames, 2), bool), span=S, fps=FPS)


RADII_S = np.array([0.01, 0.02])  # per bone: the coxa-like first bone, the long second bone


def test_crossing_legs_have_negative_clearance_and_touch_in_every_frame(plane_bvh):
    # Leg 1's second bone crosses leg 0's second bone square on, 0.01 S above it: their centre lines are 0.01 S
    # apart where their radii add up to 0.04 S.
    rec = _two_legs([[0.1, -0.6, 0.21], [0.1, -0.3, 0.21], [0.1, 0.3, 0.21]])
    fig = metrics.walk_figures(rec, plane_bvh, leg_radii=RADII_S)
    assert fig["leg_clearance_min_spans"] == pytest.approx(0.01 - 0.04)
    assert fig["legs_touching_share"] == 1.0
    assert fig["legs_touching_beyond_hips_share"] == 1.0
    assert fig["leg_clearance_min_bones"] == "L1.b1/R1.b1" and fig["leg_clearance_min_frame"] == 0
    assert any("legs touch" in f for f in metrics.check_clearance_targets(fig))
    assert not any("touch" in f for f in metrics.check_issue_targets(fig))  # #12 is kept apart
    # The same legs, the second one through the first: the centre lines meet.
    through = metrics.clearance_figures(_two_legs([[0.1, -0.6, 0.2], [0.1, -0.3, 0.2], [0.1, 0.3, 0.2]]), RADII_S)
    assert through["leg_clearance_min_spans"] == pytest.approx(-0.04, abs=1e-12)


def test_separated_legs_have_the_exact_clearance():
    # Leg 1 parallel to leg 0, 0.1 S beside it: clearance 0.1 - 2 * 0.02 between the long bones.
    rec = _two_legs([[-0.3, 0.1, 0.2], [-0.1, 0.1, 0.2], [0.3, 0.1, 0.2]])
    fig = metrics.clearance_figures(rec, RADII_S)
    assert fig["leg_clearance_min_spans"] == pytest.approx(0.1 - 0.04)
    assert fig["legs_touching_share"] == 0.0 and fig["leg_clearance_min_bones"] == "L1.b1/R1.b1"
    # Per leg and bone radii (L, B): leg 1 thicker.
    fig = metrics.clearance_figures(rec, np.array([[0.01, 0.02], [0.01, 0.05]]))
    assert fig["leg_clearance_min_spans"] == pytest.approx(0.1 - 0.07)
    # A skew pair: leg 1's long bone 0.25 S above leg 0's, at 60 degrees to it, crossing above its middle.
    a = np.radians(60.0)
    u = np.array([np.cos(a), np.sin(a), 0.0])
    mid = np.array([0.1, 0.0, 0.45])
    rec = _two_legs([mid - 0.5 * u + (0, 0, 0.3), mid - 0.4 * u, mid + 0.4 * u])
    fig = metrics.clearance_figures(rec, np.array([0.0, 0.0]))
    assert fig["leg_clearance_min_spans"] == pytest.approx(0.25, abs=1e-12)
    with pytest.raises(ValueError, match="leg_radii"):
        metrics.clearance_figures(rec, np.zeros(3))


def test_clearance_is_between_segments_not_between_their_ends():
    # An X: the long bones cross 0.05 S apart at their middles, while every joint is 0.2 S or more from the
    # other leg's joints; and a T: leg 1's foot 0.05 S beside the middle of leg 0's long bone.
    x_shape = _two_legs([[0.1, -0.6, 0.25], [0.1, -0.3, 0.25], [0.1, 0.3, 0.25]])
    t_shape = _two_legs([[0.1, 0.6, 0.2], [0.1, 0.4, 0.2], [0.1, 0.05, 0.2]])
    for rec in (x_shape, t_shape):
        joints = rec.leg_joints[0] / SPAN
        ends = np.linalg.norm(joints[0][:, None] - joints[1][None], axis=-1)
        assert ends.min() > 0.15
        fig = metrics.clearance_figures(rec, np.array([0.0, 0.0]))
        assert fig["leg_clearance_min_spans"] == pytest.approx(0.05, abs=1e-12)
    # The closest points against brute force on random segments, parallel and zero-length ones included.
    rng = np.random.default_rng(5)
    p1, q1, p2, q2 = (rng.normal(size=(400, 3)) for _ in range(4))
    q2[:50] = p2[:50] + 0.7 * (q1[:50] - p1[:50])  # parallel
    q1[50:60] = p1[50:60]  # a point
    dist, s, t = clearance.segment_distance(p1, q1, p2, q2)
    u = np.linspace(0.0, 1.0, 801)[:, None]
    for k in range(0, 400, 9):
        a, b = p1[k] + u * (q1[k] - p1[k]), p2[k] + u * (q2[k] - p2[k])
        brute = np.linalg.norm(a[:, None] - b[None], axis=-1).min()
        assert dist[k] <= brute + 1e-12 and dist[k] == pytest.approx(brute, abs=2e-4)
        assert np.linalg.norm(p1[k] + s[k] * (q1[k] - p1[k]) - p2[k] - t[k] * (q2[k] - p2[k])) == pytest.approx(
            dist[k], abs=1e-12)


def _rest_recording(species: str, frames: int = 3) -> metrics.Recording:
    """A generated spider standing in its rest pose (body frame = world frame), S = SPAN."""
    skel = build_skeleton(SPAN, species)
    joints, _ = leg_fk(skel.hips, skel.mounts, skel.lengths, skel.rest_angles)
    centre = np.tile([0.0, 0.0, skel.body_height], (frames, 1))
    return metrics.Recording(centre, np.tile([0.0, 0.0, 1.0], (frames, 1)), np.tile([0.0, 1.0, 0.0], (frames, 1)),
                             np.repeat(skel.body_points()[None], frames, axis=0),
                             np.repeat(joints[None], frames, axis=0), np.ones((frames, skel.n_legs), bool),
                             span=SPAN, fps=FPS)


def test_default_radii_are_the_render_meshs_leg_tubes():
    skel = build_skeleton(SPAN, "huntsman")
    radii = clearance.leg_bone_radii(skel) * SPAN
    mesh = build_body_mesh(skel)
    bones = {b.name: b for b in skel.bones}
    for leg, leg_name in enumerate(skel.legs.names):
        for seg, seg_name in enumerate(skel.segment_names):
            bone = bones[f"{leg_name}.{seg_name}"]
            verts = mesh.vertices[mesh.vertex_bone == mesh.bone_names.index(bone.name)]
            r = clearance.segment_distance(bone.head, bone.tail, verts, verts)[0]
            inside = r <= radii[leg, seg] * (1.0 + 1e-9)
            # The tube's largest ring has exactly this radius; only the spines stand out of it.
            assert r[inside].max() == pytest.approx(radii[leg, seg], rel=1e-9)
            assert inside.mean() > 0.75
    # About 0.008 S at the knee (the femur's distal end is thinner than its bulged head), thicker hind legs.
    assert 0.0075 < clearance.leg_bone_radii(skel)[1, 2] < 0.0095
    # A recording of a generated species gets that species' radii; anything else the default style's.
    for species in ("huntsman", "wolf", "harvestman", "ant"):
        rec = _rest_recording(species)
        assert clearance.identify_species(rec.leg_joints, SPAN) == species
        assert_allclose(clearance.default_leg_radii(rec.leg_joints, SPAN),
                        clearance.leg_bone_radii(build_skeleton(1.0, species)))
    other = make_walk(frames=5)
    assert clearance.identify_species(other.leg_joints, SPAN) is None
    assert clearance.default_leg_radii(other.leg_joints, SPAN).shape == (8, 5)


def test_the_rest_pose_counts_which_bones(plane_bvh):
    """Standing at rest, the coxae of neighbouring legs nearly touch inside the carapace (not counted) and
    nothing else of two legs touches; no leg bone's centre line is inside the body."""
    skel = build_skeleton(1.0, "huntsman")
    rest = _rest_recording("huntsman")
    radii = clearance.leg_bone_radii(skel) * SPAN
    first, second = clearance.bone_pairs(skel.legs, 5)
    coxa_pairs = (first % 5 == 0) & (second % 5 == 0)
    assert len(first) == 28 * 25 - 10 and coxa_pairs.sum() == 28 - 10
    everything = clearance.leg_clearance(rest.leg_joints, radii, clearance._all_pairs(8, 5))
    assert everything.gap.min() < 0.005 * SPAN  # L2-L3 coxae
    fig = metrics.walk_figures(rest, plane_bvh)
    assert fig["legs_touching_share"] == 0.0 and fig["leg_clearance_min_spans"] > 0.01
    assert fig["leg_body_through_share"] == 0.0 and fig["leg_body_min_bone"] == "L4.femur"
    assert metrics.check_clearance_targets(fig) == []


def test_a_leg_through_the_body_is_caught():
    rest = _rest_recording("huntsman")
    skel = build_skeleton(SPAN, "huntsman")
    # The body shells come back from the posed body points, with the render mesh's heights.
    centre, _axes, semi = clearance.body_ellipsoids(rest.body_points)
    assert_allclose(centre[0, 0], [0.0, 0.0, skel.body_height], atol=1e-12)
    a, b, c = skel.cephalothorax
    assert_allclose(semi[0][:, 0], [b, a, 0.85 * c, 0.75 * c])
    # R1 stretched straight along -x, its tibia-tarsus joint 0.3 c above the carapace's centre (bone lengths
    # kept, so it is still recognised as a huntsman's leg).
    joints = rest.leg_joints.copy()
    top = np.array([0.0, 0.0, skel.body_height + 0.3 * c])
    offsets = np.concatenate([np.cumsum(skel.lengths[4, 3::-1])[::-1], [0.0, -skel.lengths[4, 4]]])
    joints[:, 4] = top + offsets[:, None] * (1.0, 0.0, 0.0)
    fig = metrics.clearance_figures(dataclasses.replace(rest, leg_joints=joints))
    assert fig["leg_body_through_share"] == 1.0 and fig["leg_body_min_bone"] == "R1.tibia"
    radius = clearance.leg_bone_radii(skel)[4, 3]
    assert fig["leg_body_clearance_min_spans"] == pytest.approx(-(0.85 - 0.3) * c / SPAN - radius, rel=1e-6)
    assert any("through the body" in f for f in metrics.check_clearance_targets(fig))


def test_clearance_targets_and_their_sentences():
    fig = {"legs_touching_share": 0.0, "leg_body_through_share": None, "neighbour_swing_frames": 0,
           "slip_ratio": 0.02, "max_foot_depth_S": 0.005}
    assert metrics.check_clearance_targets(fig) == []
    fig.update(neighbour_swing_frames=3, slip_ratio=0.021, max_foot_depth_S=0.0051)
    fails = metrics.check_clearance_targets(fig)
    assert len(fails) == 3 and "swing together in 3 frames" in fails[0]
    assert metrics.IssueTargets().slip_ratio == 0.10  # the old targets are unchanged


def test_clearance_figures_are_fast():
    rec = _rest_recording("huntsman", frames=240)
    rng = np.random.default_rng(2)
    rec = dataclasses.replace(rec, leg_joints=rec.leg_joints + rng.normal(scale=0.01 * SPAN,
                                                                          size=rec.leg_joints.shape))
    metrics.clearance_figures(rec)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        metrics.clearance_figures(rec)
        best = min(best, time.perf_counter() - t0)
    assert best < 0.2  # about 30 ms on the 2-core CI machine
