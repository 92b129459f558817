"""Issue #12: no leg bone passes through the body. The body's shells as the IK sees them
(:mod:`arachnid_addon.sim.body_clearance`) against the render mesh and the metric's measure of them, and the
IK term that keeps the legs out of them."""

import bpy  # noqa: F401  (mathutils needs bpy imported first)
import numpy as np
import pytest

from arachnid_addon.sim import body_clearance as bc
from arachnid_addon.sim.body_mesh import body_shells, build_body_mesh
from arachnid_addon.sim.leg_table import leg_table
from arachnid_addon.sim.model import Spider, SpiderParams
from arachnid_addon.sim.record import FrameRecord
from arachnid_addon.sim.skeleton import SPECIES, build_skeleton
from evaluation import clearance


def posed_shells(spider: Spider, pitch: float):
    table = leg_table([spider]).shells
    centre, rot = bc.posed_shells(table, np.array([pitch]), np.zeros(1))
    return table, centre, rot


@pytest.mark.parametrize("species", list(SPECIES))
def test_the_shells_hold_the_body_mesh_of_every_species(species):
    """The shells the IK keeps the legs out of are the render mesh's: every vertex of the carapace and belly
    (of an insect: thorax, head and gaster) lies nearer the shell it belongs to than the clearance the IK keeps
    (0.006 S)."""
    skeleton = build_skeleton(0.25, species)
    mesh = build_body_mesh(skeleton)
    shells = body_shells(skeleton)
    assert len(shells) == (3 if species == "ant" else 2)
    for shell, _bone in shells.values():
        verts, _loops, _starts = shell.mesh(32, 16)
        local = verts - shell.center
        semi = np.array([shell.b, shell.a, shell.c_top, shell.c_bottom])
        dist = clearance.ellipsoid_distance(local, np.broadcast_to(semi, local.shape[:-1] + (4,)))
        assert np.abs(dist).max() < bc.BODY_CLEARANCE.margin_share * skeleton.span, np.abs(dist).max()
        # and those vertices are the mesh's own
        near = np.linalg.norm(mesh.vertices[:, None] - verts[None, ::37], axis=-1).min(axis=0)
        assert near.max() < 1e-9


def test_bone_gaps_agree_with_the_metric_and_the_screen_leaves_no_close_leg_out():
    """On 4,000 random leg poses round a wolf spider's body (abdomen bent up to 0.3 rad): the IK's estimate
    of each bone's clearance from the body is the walk metric's (the same estimate at the same points along
    each bone) wherever the metric finds the bone within 0.05 S of the body, and the cheap screen the IK runs
    first never leaves out a leg that the estimate puts within reach."""
    rng = np.random.default_rng(7)
    spider = Spider(SpiderParams(span=1.0, species="wolf"))
    skel = spider.skeleton
    radii = leg_table([spider]).tube_radii  # (1, 8, 5)
    for trial in range(50):
        pitch = rng.uniform(-0.3, 0.3)
        table, centre, rot = posed_shells(spider, pitch)
        legs = np.tile(np.arange(8), 10)
        angles = rng.uniform(skel.joint_min[legs], skel.joint_max[legs])
        joints = spider.solver.joints(legs, angles)
        n = len(joints)
        gap, _u, normal = bc.bone_shell_gaps(np.repeat(centre, n, 0), np.repeat(rot, n, 0),
                                             np.repeat(table.gauge, n, 0), np.repeat(table.active, n, 0), joints,
                                             radii[0, legs], 1)
        assert np.allclose(np.linalg.norm(normal, axis=-1), 1.0)
        # The metric, on the same bones as one frame each, with the body points of a frame bent the same way
        # (a record at the body frame's origin, so its world space is the body frame).
        points = FrameRecord(skel, np.zeros(3), np.eye(3), skel.rest_angles, pitch, None, None).body_points
        metric = clearance.leg_body_clearance(joints[None], radii[0, legs], points[None])[0]
        near = metric < 0.05
        assert np.abs(gap - metric)[near].max() < 1e-6 * skel.span, (trial, np.abs(gap - metric)[near].max())
        reach = radii[0, legs][:, 1:] + 0.01
        screened = bc.legs_near(table, centre, rot, joints[None], reach[None], 1)[0]
        assert screened[(gap < 0.01).any(axis=1)].all(), trial


@pytest.mark.parametrize("species", ["huntsman", "wolf"])
def test_the_ik_moves_a_hind_femur_out_of_the_abdomen_and_keeps_the_foot(species):
    """A hind leg posed with its femur swept back into the abdomen, the foot planted behind: the IK term
    moves the femur out (its tube within 0.002 S of the shell or clear of it) while the foot stays within
    0.004 S of where it was; a leg clear of the body is not moved at all."""
    spider = Spider(SpiderParams(span=1.0, species=species))
    skel = spider.skeleton
    solver = spider.solver
    table, centre, rot = posed_shells(spider, 0.0)
    radii = leg_table([spider]).tube_radii
    angles = skel.rest_angles.copy()
    hind = 3  # L4
    # Sweep the hind hip back (yaw) until its femur's centre line is inside the abdomen.
    for yaw in np.linspace(0.0, 0.9, 46):
        angles[hind] = skel.rest_angles[hind]
        angles[hind, 0] = skel.rest_angles[hind, 0] - np.sign(skel.mounts[hind, 1, 1] + 1e-12) * yaw
        joints = solver.joints(np.arange(8), angles)
        gap, _u, _n = bc.bone_shell_gaps(np.repeat(centre, 8, 0), np.repeat(rot, 8, 0), np.repeat(table.gauge, 8, 0),
                                         np.repeat(table.active, 8, 0), joints, radii[0], 1)
        if gap[hind, 0] + radii[0, hind, 1] < 0.0:
            break
    assert gap[hind, 0] + radii[0, hind, 1] < 0.0, "could not pose a femur into the abdomen"
    targets = joints[:, -1].copy()
    residual = np.zeros(8)
    chain = joints.copy()
    new, res, _pressed = bc.keep_legs_off_body(table, np.array([0.0]), np.zeros(1), radii, np.array([1.0]), solver,
                                               angles, targets, residual, chain, np.zeros(8, dtype=bool))
    after = solver.joints(np.arange(8), new)
    assert np.allclose(chain, after, atol=1e-12)  # the chains kept in step with the angles
    gap2, _u, _n = bc.bone_shell_gaps(np.repeat(centre, 8, 0), np.repeat(rot, 8, 0), np.repeat(table.gauge, 8, 0),
                                      np.repeat(table.active, 8, 0), after, radii[0], 1)
    assert gap2[hind].min() >= -0.002, gap2[hind]
    assert np.linalg.norm(after[hind, -1] - targets[hind]) <= 0.004
    assert res[hind] <= 0.004
    clear = gap.min(axis=1) > 0.0
    assert np.array_equal(new[clear], angles[clear])


def _abdomen_room(spider: Spider, pitch: float, sway: float, joints: np.ndarray) -> np.ndarray:
    """(8, M) each leg bone's clearance (metres) from the abdomen's shells at this bend and sway (the IK's full
    estimate, samples along each bone included)."""
    table = leg_table([spider]).shells
    on = table.on_abdomen & table.active
    abdomen = bc.ShellTable.padded(table.centre, table.semi, on, on, table.pivot)
    centre, rot = bc.posed_shells(abdomen, np.array([pitch]), np.array([sway]))
    radii = leg_table([spider]).tube_radii[0]
    gap, _u, _n = bc.bone_shell_gaps(np.repeat(centre, 8, 0), np.repeat(rot, 8, 0), np.repeat(abdomen.gauge, 8, 0),
                                     np.repeat(abdomen.active, 8, 0), joints, radii, 1)
    return gap


@pytest.mark.parametrize("species, hind", [("huntsman", 3), ("wolf", 7)])
def test_the_abdomen_sways_away_from_a_hind_femur_and_back_when_it_has_gone(species, hind):
    """Issue #12, no leg bone through the body: a hind femur swept back into the abdomen (its centre line
    0.004 S inside by the walk metric, where the hip's roll limit leaves the IK no room) makes the abdomen sway
    away from it about the pedicel, at most ``sway_rate_rad`` a step and within ``sway_max_rad``, leaving the
    legs more room by the IK's measure and by the walk metric on the frame's record (its body points, which
    the bake's rig follows). With the leg moved away the abdomen sways back to exactly straight; a spider whose
    legs the IK did not leave against the body is not measured or swayed. (This femur runs close by the pedicel,
    where the sway moves the abdomen least: the walks in ``test_core`` show it clearing the body.)"""
    from arachnid_addon.sim.abdomen import sway_abdomens

    spider = Spider(SpiderParams(span=1.0, species=species))
    skel, solver, settings = spider.skeleton, spider.solver, spider.params.abdomen
    angles = skel.rest_angles.copy()

    def swept(yaw):  # the hind hip turned by ``yaw`` about its up: the femur swept along the abdomen
        a = skel.rest_angles.copy()
        a[hind, 0] += yaw
        return a

    def through(a, sway=0.0):  # the walk metric's deepest leg centre line in the body (metres; < 0: through)
        rec = FrameRecord(skel, np.zeros(3), np.eye(3), a, 0.0, None, None, sway)
        radii = clearance.default_leg_radii(rec.leg_joints[None], 1.0)
        gap = clearance.leg_body_clearance(rec.leg_joints[None], radii, rec.body_points[None])[0]
        return (gap + np.broadcast_to(radii, (8, radii.shape[-1]))[:, 1:]).min()

    # The hip turned from rest, one way then the other, until the femur's centre line is 0.004 S inside the
    # abdomen by the walk metric (as deep as the walks' femurs went: 0.005-0.015 S).
    yaws = [y for way in (1.0, -1.0) for y in way * np.linspace(0.0, 1.5, 151)]
    yaw = next((y for y in yaws if through(swept(y)) < -0.004), None)
    assert yaw is not None, "could not pose a femur into the abdomen"
    angles = swept(yaw)
    joints = solver.joints(np.arange(8), angles)
    class State:  # the two numbers sway_abdomens reads and writes
        abdomen_pitch, abdomen_sway = 0.0, 0.0

    state = State()
    room_before = _abdomen_room(spider, 0.0, 0.0, joints).min()
    pressed = np.zeros(8, dtype=bool)
    sway_abdomens([spider], [state], joints, pressed)
    assert state.abdomen_sway == 0.0  # nothing pressed, straight: not measured, not moved
    pressed[hind] = True
    sways = [0.0]
    for _step in range(12):
        sway_abdomens([spider], [state], joints, pressed)
        sways.append(state.abdomen_sway)
    sways = np.array(sways)
    assert np.abs(np.diff(sways)).max() <= settings.sway_rate_rad + 1e-12
    assert np.abs(sways).max() <= settings.sway_max_rad + 1e-12
    # Away from the femur: its middle left of the midline (-X) sways the rear tip right (+X: positive).
    assert np.sign(sways[-1]) == -np.sign(joints[hind, 1:3, 0].mean()), sways
    room = _abdomen_room(spider, 0.0, state.abdomen_sway, joints)
    assert room.min() > room_before + 0.003, (room.min(), room_before)
    assert through(angles, state.abdomen_sway) > through(angles) + 0.002, (through(angles, state.abdomen_sway),
                                                                           through(angles))
    # The leg back at rest: the abdomen comes back to straight, exactly.
    rest = solver.joints(np.arange(8), skel.rest_angles)
    pressed[:] = False
    for _step in range(60):
        sway_abdomens([spider], [state], rest, pressed)
    assert state.abdomen_sway == 0.0, state.abdomen_sway


@pytest.mark.parametrize("species", ["huntsman", "ant"])
def test_the_arc_screen_never_skips_an_arc_that_meets_the_body(species):
    """The swing arc's quick look from above (``stepping._meets_band``: the triangle of its start, control and
    end points against the band the body covers) skips no arc that the full measure finds within the clearance
    of the body, over 3,000 random arcs round the body at random abdomen sways, and skips most of the arcs of
    ordinary steps out to the side (it is not simply always True)."""
    from mathutils import Vector

    from arachnid_addon.sim import stepping

    rng = np.random.default_rng(11)
    spider = Spider(SpiderParams(span=1.0, species=species))
    y_back, y_front = spider.shells.band[0, :2]
    margin = bc.BODY_CLEARANCE.margin_share * spider.S
    radius = float(spider.foot_radii.max())
    met = skipped = 0
    for _ in range(3000):
        sway, yaw = rng.uniform(-0.45, 0.45), rng.uniform(-0.25, 0.25)
        start, end = rng.uniform([-0.5, -0.6, 0.0], [0.5, 0.5, 0.0], (2, 3))
        ctrl = 0.5 * (start + end) + rng.uniform([-0.1, -0.1, 0.0], [0.1, 0.1, 0.3])
        pts = np.array([stepping._arc_point(Vector(start), Vector(ctrl), Vector(end), u)[:]
                        for u in stepping._ARC_EASED])
        c, s = np.cos(yaw), np.sin(yaw)
        turned = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # the body's axes turned by yaw
        near = bc.points_body_gap(spider.shells, 0.0, sway, pts @ turned, radius) < margin
        wide = bc.band_half_width(*spider.shells.band[0], sway, yaw, radius + margin)
        screened = stepping._meets_band([start[0], ctrl[0], end[0]], [start[1], ctrl[1], end[1]], y_back, y_front,
                                        wide)
        assert screened or not near, (start, ctrl, end, sway)
        met += near
        skipped += not screened
    assert met > 50 and skipped > 500, (met, skipped)
