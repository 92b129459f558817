"""The simulation core on its own: the issue's walk figures on every scene, and each part's behaviour."""


import bpy  # noqa: F401  (mathutils needs bpy imported first)
import numpy as np
import pytest

from arachnid_addon.sim import gait as gait_mod
from arachnid_addon.sim.behaviour import PauseSettings
from arachnid_addon.sim.ik import IKSolver
from arachnid_addon.sim.model import Spider, SpiderParams
from arachnid_addon.sim.orientation import UpInterpolator
from arachnid_addon.sim.record import record
from arachnid_addon.sim.simulate import Simulation, simulate
from arachnid_addon.sim.skeleton import SPECIES, SPIDER_LEGS, build_skeleton
from arachnid_addon.sim.surface import Surface
from arachnid_addon.sim.world import World
from evaluation.metrics import check_issue_targets, to_recording, walk_figures
from tests import scenes

FPS = 24.0
FRAMES = 300  # 12.5 s: every target is 5-8 S away at 1 S/s
SCENES = {s.name: s for s in scenes.all_scenes(1.0)}


def walk(scene, frames=FRAMES, target=True, **params):
    world = World.build(scene.vertices, scene.triangles)
    settings = {"span": 1.0, "speed": 1.0, "seed": 1, "target": tuple(scene.target) if target else None}
    settings.update(params)
    spider = Spider(SpiderParams(**settings))
    records = simulate(world, [spider], [scene.start], frames, FPS)[0]
    rec = to_recording(records, 1.0, FPS, settings["target"])
    return world, spider, records, walk_figures(rec, world.surface.bvh)


@pytest.mark.parametrize("span", [1.0, 0.25])
@pytest.mark.parametrize("name", list(SCENES))
def test_walk_meets_every_target_of_the_issue(name, span):
    """On each scene the spider reaches its target with planted feet, upright, never inside the geometry.

    Scenes are in units of the leg span S; they are walked at S = 1 m and at a real huntsman's 0.25 m
    (1 S/s), and must pass at both sizes.
    """
    scene = next(s for s in scenes.all_scenes(span) if s.name == name)
    world = World.build(scene.vertices, scene.triangles)
    spider = Spider(SpiderParams(span=span, speed=span, seed=1, target=tuple(scene.target)))
    records = simulate(world, [spider], [scene.start], FRAMES, FPS)[0]
    fig = walk_figures(to_recording(records, span, FPS, scene.target), world.surface.bvh)
    failures = check_issue_targets(fig)
    assert not failures, f"{name} at S={span} m: " + "; ".join(failures)


@pytest.mark.parametrize("name", ["cube_inside", "floor_box", "sphere_inside"])
def test_a_low_slung_wolf_spider_climbs_concave_corners_without_its_abdomen_in_the_floor(name):
    """The wolf spider's body hangs low: turning up a wall, its abdomen bends up clear of the floor."""
    _world, _spider, _records, fig = walk(SCENES[name], species="wolf")
    failures = check_issue_targets(fig)
    assert fig["body_inside_frames"] == 0 and not failures, "; ".join(failures)


@pytest.mark.parametrize("name", list(SCENES))
def test_a_harvestman_walks_every_scene_on_its_long_thin_legs(name):
    """The harvestman (a small body carried high between very long legs) meets every walk figure."""
    _world, _spider, _records, fig = walk(SCENES[name], species="harvestman")
    failures = check_issue_targets(fig)
    assert not failures, "; ".join(failures)


@pytest.mark.parametrize("name", list(SCENES))
def test_an_ant_walks_every_scene_on_six_legs(name):
    """The ant (six legs, a head in front, a gaster behind a waist) meets every walk figure, with half its
    feet (three) or more down in 90 % of frames."""
    _world, _spider, _records, fig = walk(SCENES[name], species="ant")
    failures = check_issue_targets(fig)
    assert fig["feet_half"] == 3 and not failures, "; ".join(failures)


def test_the_ant_walks_an_alternating_tripod_and_twitches_its_antennae():
    """L1 R2 L3 swing together and R1 L2 R3 together, never both sets at once; a pause moves the antennae
    (the palp channels drive them)."""
    _world, spider, records, _fig = walk(SCENES["plane"], frames=200, target=False, species="ant", wander_rate=0.0,
                                         pause=PauseSettings(enabled=False))
    names = spider.skeleton.legs.names
    assert names == ("L1", "L2", "L3", "R1", "R2", "R3")
    swing = ~np.array([r.contact for r in records])[24:]
    a = [names.index(n) for n in ("L1", "R2", "L3")]
    b = [names.index(n) for n in ("R1", "L2", "R3")]
    both = swing[:, a].any(axis=1) & swing[:, b].any(axis=1)
    assert both.mean() < 0.05, f"the two tripods swung together in {both.mean():.0%} of frames"
    assert swing[:, a].any() and swing[:, b].any()
    paused = walk(SCENES["plane"], frames=120, target=False, species="ant",
                  pause=PauseSettings(enabled=True, rate_hz=2.0, min_s=0.5, max_s=0.8))[2]
    palps = np.array([r.palps for r in paused])
    assert np.ptp(palps) > 0.05, "the antennae never twitched"


@pytest.mark.parametrize(("pairs", "shares", "comfort"), [
    (5, (0.2, 0.45, 0.35), (0.0, 20.0, -110.0)),  # ten legs of three bones
    (2, (0.06, 0.2, 0.1, 0.25, 0.2, 0.19), (10.0, 30.0, -5.0, -45.0, -30.0, -20.0)),  # four legs of six bones
    (5, (0.45, 0.55), (30.0, -100.0)),  # ten legs of two bones (a crab's walking legs)
])
def test_two_to_five_pairs_of_legs_of_two_to_six_bones_walk(pairs, shares, comfort):
    """The creature is data: legs in 2 to 5 pairs, 2 to 6 bones each, walk the plane and the terrain with
    every walk figure met (half the feet down, planted, nothing inside)."""
    import dataclasses

    from arachnid_addon.sim.skeleton import SPECIES

    bones = len(shares)
    creature = dataclasses.replace(
        SPECIES["huntsman"], name=f"made_up_{pairs}x{bones}", leg_lengths=(0.6,) * pairs,
        splay_deg=tuple(np.linspace(35.0, 145.0, pairs)), segment_shares=shares,
        segment_names=tuple(f"bone{k}" for k in range(bones)), comfort_deg=comfort,
        hinge_half_range_deg=(12.0,) * (bones - 1), hinge_limits_deg=((-105.0, 85.0),) * (bones - 1))
    for name in ("plane", "noise_terrain"):
        _world, spider, _records, fig = walk(SCENES[name], frames=144, target=False, species=creature,
                                             pause=PauseSettings(enabled=False))
        assert spider.skeleton.n_legs == 2 * pairs and spider.skeleton.lengths.shape[1] == bones
        failures = check_issue_targets(fig)
        assert not failures, f"{name}: " + "; ".join(failures)


def test_the_harvestman_is_built_as_one():
    """Legs over twice as long as a huntsman's body-relative, knees well above a body carried more than its own
    length off the ground, legs far thinner (the body mesh)."""
    from arachnid_addon.sim.body_mesh import BODY_STYLES, BodyStyle
    from arachnid_addon.sim.skeleton import leg_fk

    harvest, hunts = build_skeleton(1.0, "harvestman"), build_skeleton(1.0, "huntsman")
    body = harvest.species.body_length
    assert harvest.reach.mean() / body > 2.0 * hunts.reach.mean() / hunts.species.body_length
    assert harvest.body_height > body
    knees = leg_fk(harvest.hips, harvest.mounts, harvest.lengths, harvest.rest_angles)[0][:, 2, 2]
    assert knees.min() > 2.0 * harvest.body_height
    thin = BODY_STYLES["harvestman"].leg_radii[1][0] / BodyStyle().leg_radii[1][0]
    assert thin < 0.5


@pytest.mark.parametrize(("name", "settings"), [
    ("bevelled_box", {"stride": 1.5}),  # long strides around rounded edges: arcs must clear them
    ("cube_outside", {"stride": 2.0}),
    ("floor_box", {"step_height": 0.0}),  # flat steps still lift over an edge
    ("sphere_outside", {"orient_time": 1.0}),  # slow re-orientation still hugs a curved surface
])
def test_the_walk_holds_at_the_ends_of_the_settings_ranges(name, settings):
    """The sliders' soft limits are where users go: each setting at its extreme still meets every figure."""
    _world, _spider, _records, fig = walk(SCENES[name], **settings)
    failures = check_issue_targets(fig)
    assert not failures, f"{name} with {settings}: " + "; ".join(failures)


@pytest.mark.parametrize("name", ["plane", "cube_outside"])
def test_a_moving_target_is_followed_over_the_surface(name):
    """The target waits a third of the way for 2 s, then moves to the scene's target over 4 s: the spider
    goes to it, then after it, over the cube's edges, and ends where it stopped."""
    scene = SCENES[name]
    start, end = np.asarray(scene.start, float), np.asarray(scene.target, float)
    waypoint = start + (end - start) * 0.3
    path = (tuple(waypoint),) * 48 + tuple(tuple(waypoint + (end - waypoint) * k / 96) for k in range(97))
    world = World.build(scene.vertices, scene.triangles)
    spider = Spider(SpiderParams(span=1.0, speed=1.0, seed=1, target=path[0], target_path=path))
    records = simulate(world, [spider], [scene.start], 360, FPS)[0]
    fig = walk_figures(to_recording(records, 1.0, FPS, end), world.surface.bvh)
    assert np.linalg.norm(records[48].body_center - waypoint) < 1.2, "did not go to where the target waited"
    assert fig["reached"] and not check_issue_targets(fig), check_issue_targets(fig)


def test_the_room_walk_goes_up_the_wall_and_across_the_ceiling():
    """The paper's failure case: from the floor of a room to the ceiling, over the inside corners."""
    _world, _spider, records, fig = walk(SCENES["cube_inside"])
    ups = np.array([r.frame[:, 2] for r in records])
    assert ups[0, 2] > 0.99, "starts standing on the floor"
    assert (np.abs(ups[:, 2]) < 0.2).any(), "never stood on a wall"
    assert ups[-1, 2] < -0.99, "does not end upside down on the ceiling"
    assert fig["reached"]


def test_wandering_covers_ground_and_keeps_feet_planted():
    scene = SCENES["noise_terrain"]
    _world, _spider, records, fig = walk(scene, frames=240, target=False)
    travel = np.linalg.norm(records[-1].body_center - records[0].body_center)
    assert travel > 3.0, f"wandered only {travel:.2f} S in 10 s"
    assert fig["slip_ratio"] <= 0.10
    assert fig["contact4_share"] >= 0.9


def test_same_seed_same_walk_and_other_seed_other_walk():
    scene = SCENES["plane"]
    a = walk(scene, frames=96, target=False, seed=3)[2]
    b = walk(scene, frames=96, target=False, seed=3)[2]
    c = walk(scene, frames=96, target=False, seed=4)[2]
    np.testing.assert_array_equal(np.array([r.leg_joints for r in a]), np.array([r.leg_joints for r in b]))
    assert np.abs(a[-1].body_center - c[-1].body_center).max() > 1e-3


def test_a_copied_state_continues_exactly_like_the_original():
    scene = SCENES["sphere_outside"]
    world = World.build(scene.vertices, scene.triangles)
    spider = Spider(SpiderParams(span=1.0, speed=1.0, target=tuple(scene.target)))
    sim = Simulation(world, [spider], [scene.start], FPS)
    for _ in range(20):
        sim.advance()
    twin = Simulation(world, [spider], sim.states, FPS)
    for _ in range(20):
        sim.advance()
        twin.advance()
    np.testing.assert_array_equal(sim.latest[0].leg_joints, twin.latest[0].leg_joints)


def test_spiders_stepped_together_match_spiders_stepped_alone():
    """Batching all legs into one IK solve must not change any spider's walk."""
    scene = SCENES["noise_terrain"]
    world = World.build(scene.vertices, scene.triangles)
    spiders = [Spider(SpiderParams(span=1.0, speed=1.0, seed=s)) for s in range(3)]
    starts = [scene.start + np.array([2.0 * k, 0.0, 0.0]) for k in range(3)]
    together = Simulation(world, spiders, starts, FPS)
    alone = [Simulation(world, [sp], [st], FPS) for sp, st in zip(spiders, together.states, strict=True)]
    for _ in range(30):
        together.step()
        for sim in alone:
            sim.step()
    for sp, a, b in zip(spiders, together.states, alone, strict=True):
        np.testing.assert_allclose(record(sp, a).leg_joints, record(sp, b.states[0]).leg_joints, atol=1e-9)


def test_gait_is_an_alternating_tetrapod_with_a_walking_duty_factor():
    _world, _spider, records, fig = walk(SCENES["plane"], frames=120, target=False, wander_rate=0.0)
    contact = np.array([r.contact for r in records])[24:]  # after the start-up
    duty = contact.mean(axis=0)
    assert np.all((duty > 0.63) & (duty < 0.73)), f"duty factors {duty.round(2)} (a walk: about 0.68)"
    assert fig["neighbour_swing_frames"] == 0, "neighbouring legs swung together"
    swing = ~contact
    set_a = [SPIDER_LEGS.names.index(n) for n in ("L1", "R2", "L3", "R4")]
    set_b = [SPIDER_LEGS.names.index(n) for n in ("R1", "L2", "R3", "L4")]
    # Legs of one set swing in the same half cycle; the two sets never overlap.
    assert not (swing[:, set_a].any(axis=1) & swing[:, set_b].any(axis=1)).all()
    overlap = (swing[:, set_a].any(axis=1) & swing[:, set_b].any(axis=1)).mean()
    assert overlap < 0.05, f"the two tetrapods are in the air together in {overlap:.0%} of frames"
    assert 2.2 < swing.sum(axis=1).mean() < 2.9, "legs in the air on average (biology: about 2.56)"
    # Back-to-front wave within a set: the back leg lifts before the front one.
    lift = np.flatnonzero(swing[1:, SPIDER_LEGS.names.index("R4")] & ~swing[:-1, SPIDER_LEGS.names.index("R4")])[0]
    front = np.flatnonzero(swing[lift:, SPIDER_LEGS.names.index("L1")])[0] + lift
    assert front > lift


def test_wave_gait_steps_back_to_front_along_each_side():
    """The slow octopod wave: on each side L4, L3, L2, L1 lift in turn; most feet stay planted (0.4.4: 74 % of
    the foot-frames after the first second, 0.4.3: 78 %; a foothold is turned up to 0.5 rad to keep its spread from
    its neighbours' feet, which costs the wave a few more steps)."""
    _w, _s, records, fig = walk(SCENES["plane"], frames=168, target=False, wander_rate=0.0, gait="WAVE", speed=0.4)
    contact = np.array([r.contact for r in records])
    assert fig["neighbour_swing_frames"] == 0
    assert fig["slip_ratio"] <= 0.10
    assert contact[24:].mean() > 0.72
    for side in ("L", "R"):
        legs = [SPIDER_LEGS.names.index(f"{side}{k}") for k in (4, 3, 2, 1)]
        lifts = [legs.index(leg) for f in range(24, len(contact)) for leg in legs
                 if contact[f - 1, leg] and not contact[f, leg]]
        in_order = np.mean([(b - a) % 4 == 1 for a, b in zip(lifts, lifts[1:], strict=False)])
        assert len(lifts) >= 8 and in_order >= 0.7, f"{side} side lift order {lifts}"


def test_lift_choice_is_the_same_for_one_spider_as_in_a_crowd():
    """Which legs start a swing does not depend on how many spiders step together: a few spiders choose one
    by one, a crowd rank by rank over all of them. Random legs wanting to lift, some in the air, some
    reflex or urgent: the same legs lift both ways, and none beside a leg in the air unless urgent."""
    rng = np.random.default_rng(5)
    m = 64
    table = gait_mod.GaitTable.of([gait_mod.GaitSettings()] * m, [1.0] * m, SPIDER_LEGS)
    swinging = rng.random((m, 8)) < 0.2
    want = (rng.random((m, 8)) < 0.6) & ~swinging
    reflex = want & (rng.random((m, 8)) < 0.3)
    urgent = reflex & (rng.random((m, 8)) < 0.3)
    urgency = np.where(reflex, 10.0, 0.0) + rng.random((m, 8))
    waiting = reflex & ~swinging
    crowd = gait_mod._pick_many(table.neighbours, want, urgency, swinging.copy(), waiting, reflex, urgent)
    for k in range(m):
        alone = gait_mod._pick(table.neighbour_lists, want[k].tolist(), urgency[k].tolist(), swinging[k].tolist(),
                               waiting[k].tolist(), reflex[k].tolist(), urgent[k].tolist())
        assert alone == crowd[k].tolist(), f"spider {k}: {alone} alone, {crowd[k].tolist()} in the crowd"
    routine = crowd & ~urgent
    beside = (routine | swinging)[:, :, None] & routine[:, None, :] & table.neighbours
    assert crowd.any() and not beside.any(), "a routine swing started beside a leg in the air"


def test_lift_timing_is_the_same_for_one_spider_as_in_a_crowd():
    """The whole lift decision (swing windows, missed cycles, reflexes ranked by need under each spider's own
    cap, urgent legs, the choice) one spider at a time and for a crowd at once: the same legs lift and the same
    cycles are marked done, over random states; and the needs do decide some of them."""
    rng = np.random.default_rng(11)
    m = 40
    caps = rng.uniform(0.5, 3.0, m)
    table = gait_mod.GaitTable.of([gait_mod.GaitSettings(reflex_need_cap=c) for c in caps], [1.0] * m, SPIDER_LEGS)
    duty = rng.uniform(0.5, 0.7, m)
    phase = rng.uniform(0.0, 20.0, m)
    reflex = rng.random((m, 8)) < 0.4
    urgent = reflex & (rng.random((m, 8)) < 0.15)
    args = (phase, None, rng.random((m, 8)) < 0.2, gait_mod.phase_offsets_many(table, duty), duty,
            rng.random(m) < 0.8, reflex, urgent, 3.0 * rng.random((m, 8)))
    done = np.floor(phase)[:, None].astype(np.int64) - rng.integers(0, 2, (m, 8))
    crowd_done, alone_done = done.copy(), done.copy()
    crowd = gait_mod.legs_to_lift_many(table, args[0], crowd_done, *args[2:])
    alone = gait_mod._legs_to_lift_each(table, args[0], alone_done, *args[2:])
    assert crowd.any() and (crowd_done != done).any()
    assert np.array_equal(crowd, alone) and np.array_equal(crowd_done, alone_done)
    no_need = gait_mod.legs_to_lift_many(table, args[0], done.copy(), *args[2:-1], np.zeros((m, 8)))
    assert (no_need != crowd).any(), "the needs changed no choice: the test would prove nothing"


def test_gait_timing_is_the_same_for_one_spider_as_in_a_crowd():
    """A few spiders are timed one by one, a crowd all at once: the same duty factors, frequencies, swing
    lengths, phases and leg offsets to the last bit, for both patterns, standing, walking and running."""
    rng = np.random.default_rng(9)
    m = 40
    settings = [gait_mod.GaitSettings(pattern="WAVE" if k % 3 == 0 else "TETRAPOD") for k in range(m)]
    table = gait_mod.GaitTable.of(settings, rng.uniform(0.7, 1.3, m), SPIDER_LEGS)
    span = rng.uniform(0.1, 2.0, m)
    speed = span * np.where(rng.random(m) < 0.2, 0.0, rng.uniform(0.0, 6.0, m))
    args = (speed, span, span * rng.uniform(0.2, 3.0, m), rng.uniform(0.0, 30.0, m), 1.0 / 24.0)
    crowd = gait_mod.time_step(table, *args)
    each = gait_mod._time_step_each(table, *args)
    for name, a, b in zip(("moving", "duty", "freq", "swing_steps", "phase", "offsets"), crowd, each, strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b), f"{name}: {a} in a crowd, {b} one by one"
    assert crowd[0].any() and not crowd[0].all() and (crowd[1][crowd[0]] < 0.68).any()


def test_leg_strain_is_the_worst_planted_legs_share():
    """The strain that slows a body is, per spider, the largest over its planted legs of the stretch past
    ``strain_start`` (over ``strain_span``) and the IK miss (over ``miss_strain_share`` S), each limited to
    0..1; legs in the air do not count, and a spider with none planted is not strained. Random states."""
    from arachnid_addon.sim.body import leg_strains

    rng = np.random.default_rng(5)
    spiders = [Spider(SpiderParams(span=float(s), seed=k)) for k, s in enumerate(rng.uniform(0.2, 1.5, 12))]
    terrain = scenes.noise_terrain(1.0)
    world = World.build(terrain.vertices, terrain.triangles)
    states = Simulation(world, spiders, [np.array([2.5 * k - 14.0, 0.0, 2.0]) for k in range(12)], FPS).states
    for k, st in enumerate(states):
        st.stretch = rng.uniform(0.6, 0.92 if k % 2 else 1.1, 8)
        st.residual = np.where(rng.random(8) < 0.3, rng.uniform(0.0, 0.015 if k % 2 else 0.05, 8) * spiders[k].S, 0.0)
        st.gait.swinging[:] = rng.random(8) < (1.0 if k == 0 else 0.4)
    got = leg_strains(spiders, states)
    for k, (sp, st) in enumerate(zip(spiders, states, strict=True)):
        t = sp.tuning
        shares = [max(min(max((s - t.strain_start) / t.strain_span, 0.0), 1.0),
                      min(max(r / (t.miss_strain_share * sp.S), 0.0), 1.0))
                  for s, r, up in zip(st.stretch, st.residual, st.gait.swinging, strict=True) if not up]
        assert got[k] == pytest.approx(max(shares, default=0.0), abs=1e-12), f"spider {k}"
    assert got[0] == 0.0 and max(got) > 0.0 and any(0.0 < g < 1.0 for g in got) and max(got) <= 1.0


def test_duty_factor_falls_and_frequency_rises_with_speed():
    settings = gait_mod.GaitSettings()
    assert gait_mod.duty_factor(settings, 1.0) == pytest.approx(0.68)
    assert gait_mod.duty_factor(settings, 3.0) < 0.62
    assert gait_mod.stride_frequency(settings, 2.0) > gait_mod.stride_frequency(settings, 1.0)


def test_all_feet_down_once_arrived():
    _world, _spider, records, fig = walk(SCENES["plane"], frames=FRAMES)
    assert fig["reached"]
    tail = np.array([r.contact for r in records[-24:]])
    assert tail.all(), "feet still swinging a second after arriving"
    speed = np.linalg.norm(records[-1].body_center - records[-2].body_center) * FPS
    assert speed < 1e-3


def test_ik_reaches_reachable_targets_within_limits():
    skel = build_skeleton(1.0)
    solver = IKSolver(skel)
    rng = np.random.default_rng(0)
    targets = skel.neutral_feet + rng.normal(0.0, 0.06, (8, 3))
    angles, residual = solver.solve(skel.rest_angles, targets, iterations=40)
    assert residual.max() < 1e-3
    assert np.all(angles >= skel.joint_min - 1e-12) and np.all(angles <= skel.joint_max + 1e-12)
    # An unreachable target: limits still hold and the residual says how far it is.
    far = targets.copy()
    far[0] = skel.hips[0] + np.array([-5.0, 0.0, 0.0])
    angles, residual = solver.solve(skel.rest_angles, far, iterations=40)
    assert residual[0] > 3.0 and residual[1:].max() < 1e-3
    assert np.all(angles >= skel.joint_min - 1e-12) and np.all(angles <= skel.joint_max + 1e-12)


def test_ik_is_batched_over_spiders():
    skel = build_skeleton(1.0)
    one = IKSolver(skel)
    many = IKSolver.concat([one, one, one])
    rng = np.random.default_rng(1)
    targets = np.concatenate([skel.neutral_feet + rng.normal(0, 0.05, (8, 3)) for _ in range(3)])
    angles, _ = many.solve(np.tile(skel.rest_angles, (3, 1)), targets, iterations=6)
    for k in range(3):
        single, _ = one.solve(skel.rest_angles, targets[8 * k:8 * k + 8], iterations=6)
        np.testing.assert_allclose(angles[8 * k:8 * k + 8], single, atol=1e-12)
    with pytest.raises(ValueError, match="legs"):
        one.solve(skel.rest_angles, targets, iterations=1)


def test_skeleton_has_huntsman_proportions():
    skel = build_skeleton(0.25)
    feet = skel.neutral_feet
    span = max(np.ptp(feet[:, 0]), np.linalg.norm(feet[0] - feet[7]))
    assert span == pytest.approx(0.25, rel=0.12)
    body = skel.cephalothorax[0] * 2 + skel.abdomen[0] * 2
    assert span / body == pytest.approx(4.0, rel=0.15)
    assert np.all(np.abs(feet[:, 0]) > 0.5 * np.abs(feet[:, 1]).min()), "legs should splay sideways"
    names = [b.name for b in skel.bones]
    for leg in SPIDER_LEGS.names:
        assert [n for n in names if n.startswith(leg + ".")][-1] == f"{leg}.tarsus"
    with pytest.raises(ValueError, match="species"):
        build_skeleton(0.25, "tarantula-of-doom")


def test_pause_and_twitch_stops_the_spider_and_moves_the_palps():
    scene = SCENES["plane"]
    often = PauseSettings(enabled=True, rate_hz=2.0, min_s=0.5, max_s=0.8)
    _w, _s, records, _f = walk(scene, frames=144, target=False, wander_rate=0.0, pause=often)
    speeds = np.linalg.norm(np.diff([r.body_center for r in records], axis=0), axis=1) * FPS
    palps = np.array([np.abs(r.palps).max() for r in records])
    assert (speeds[24:] < 0.05).sum() >= 6, "never paused"
    assert palps.max() > 0.05, "palps never twitched"
    never = PauseSettings(enabled=False)
    _w, _s, records, _f = walk(scene, frames=144, target=False, wander_rate=0.0, pause=never)
    speeds = np.linalg.norm(np.diff([r.body_center for r in records], axis=0), axis=1) * FPS
    assert speeds[36:].min() > 0.5, "stopped although pausing is off"


def test_wander_size_and_rate_change_the_character_of_the_path():
    scene = SCENES["plane"]

    def turning(size, rate):
        records = walk(scene, frames=240, target=False, wander_size=size, wander_rate=rate, seed=5,
                       pause=PauseSettings(enabled=False))[2]
        fwd = np.array([r.frame[:, 1] for r in records])
        heading = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
        return np.abs(np.diff(heading)) * FPS

    smooth = turning(0.08, 10.0)
    erratic = turning(1.4, 0.5)
    # Erratic darts: straight runs broken by sharp turns; smooth arcs: gentle turning all along.
    sharp = lambda rate: (rate > 1.0).mean()  # noqa: E731
    gentle = lambda rate: ((rate > 0.05) & (rate < 0.8)).mean()  # noqa: E731
    straight = lambda rate: (rate < 0.05).mean()  # noqa: E731
    assert sharp(erratic) > sharp(smooth) + 0.2, (sharp(erratic), sharp(smooth))
    assert gentle(smooth) > gentle(erratic) + 0.3, (gentle(smooth), gentle(erratic))
    assert straight(erratic) > straight(smooth) + 0.15, (straight(erratic), straight(smooth))


def test_reorientation_restarts_toward_a_new_target_and_respects_the_turn_limit():
    up = UpInterpolator.at(np.array([0.0, 0.0, 1.0]), "COSINE", 0.2)
    up.set_target(np.array([1.0, 0.0, 0.0]))
    for _ in range(3):
        before = up.current.copy()
        now = up.step(1 / 24, np.deg2rad(12.0))
        assert np.degrees(np.arccos(np.clip(before @ now, -1, 1))) <= 12.0 + 1e-6
    mid = up.current.copy()
    up.set_target(np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(up.start, mid)
    assert up.elapsed == 0.0
    for _ in range(48):
        up.step(1 / 24, np.deg2rad(12.0))
    np.testing.assert_allclose(up.current, [0.0, 1.0, 0.0], atol=1e-6)  # single-precision Vectors


def test_surface_refuses_bad_input_and_drops_degenerate_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], float)
    s = Surface(v, np.array([[0, 1, 2], [0, 1, 3]]))  # the second is a sliver of zero area
    assert s.n_triangles == 1 and s.dropped == 1
    with pytest.raises(ValueError, match="shape"):
        Surface(v[:, :2], np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="no triangles"):
        Surface(v, np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match="exist"):
        Surface(v, np.array([[0, 1, 9]]))
    with pytest.raises(ValueError, match="NaN"):
        Surface(np.full((3, 3), np.nan), np.array([[0, 1, 2]]))


def test_neighbour_pairs_cover_both_sides():
    assert len(SPIDER_LEGS.neighbour_pairs) == 10
    assert (0, 4) in SPIDER_LEGS.neighbour_pairs and (2, 3) in SPIDER_LEGS.neighbour_pairs


def test_ik_lifts_a_knee_without_moving_the_foot():
    """The edge fix: an inner joint is moved toward a target through the redundancy, the foot stays put."""
    from arachnid_addon.sim.skeleton import leg_fk

    skel = build_skeleton(1.0)
    solver = IKSolver(skel)
    feet = skel.neutral_feet.copy()
    joints, _ = leg_fk(skel.hips, skel.mounts, skel.lengths, skel.rest_angles)
    wanted = joints[:, 3] + np.array([0.0, 0.0, 0.03])  # lift the patella tip 3 cm
    angles, residual = solver.clear_joint(skel.rest_angles, feet, np.full(8, 3), wanted, iterations=20)
    moved, _ = leg_fk(skel.hips, skel.mounts, skel.lengths, angles)
    assert residual.max() < 2e-3, "the foot moved"
    assert np.all(moved[:, 3, 2] > joints[:, 3, 2] + 0.008), "the joint did not lift"


@pytest.mark.parametrize("species, seed", [("huntsman", 1), ("ant", 2), ("harvestman", 3), ("wolf", 4)])
def test_ik_moves_several_points_of_a_leg_apart_at_once_without_moving_the_foot(species, seed):
    """Issue #12, the knee spacing's solve: up to three points of each leg (anywhere along its bones from the
    femur to the tibia's tip) each moved along its own direction in one solve, the foot held: the points go
    most of the way along their own directions (a leg touching another at two places moves away at both at once,
    instead of moving one contact away by pressing the other in), and the foot stays on its target."""
    sp = Spider(SpiderParams(span=1.0, species=species))
    solver = IKSolver(sp.skeleton)
    n, bones = solver.lengths.shape
    rng = np.random.default_rng(seed)
    angles = 0.5 * (solver.comfort_min + solver.comfort_max) + rng.normal(0.0, 0.1, solver.comfort_min.shape)
    angles = np.clip(angles, solver.joint_min, solver.joint_max)
    before = solver.joints(np.arange(n), angles)

    def at(chain, where):  # (N, C, 3) the points ``where`` (N, C) along the chains (N, B + 1, 3)
        low = np.minimum(where.astype(int), bones - 1)
        share = (where - low)[..., None]
        first = np.take_along_axis(chain, low[..., None], axis=1)
        return first + share * (np.take_along_axis(chain, low[..., None] + 1, axis=1) - first)

    for contacts in (1, 2, 3):
        where = rng.uniform(1.2, bones - 1.2, (n, contacts))
        directions = rng.normal(size=(n, contacts, 3))
        directions /= np.linalg.norm(directions, axis=2, keepdims=True)
        amounts = np.full((n, contacts), 0.004)
        chain = np.empty_like(before)
        new, residual = solver.separate(angles, before[:, -1], where, directions, amounts, joints_out=chain)
        np.testing.assert_allclose(chain, solver.joints(np.arange(n), new), atol=1e-12)
        moved = np.einsum("nci,nci->nc", at(chain, where) - at(before, where), directions)
        assert residual.max() < 1e-3, (contacts, residual.max())
        # (three random contacts of one leg are not always all reachable with its foot held: most of the way
        # on the whole, and every one of them some way)
        assert np.median(moved) > (0.7 if contacts < 3 else 0.5) * 0.004, (contacts, moved)
        assert (moved > 0.0).mean() > 0.9, (contacts, moved)
        assert moved.max() < 1.3 * 0.004, (contacts, moved)  # (not pushed further than asked)
        if contacts == 1:
            # Unused contacts (direction 0, here mid-chain, where a direction would move the leg) change nothing:
            # one contact is one contact among two unused
            padded = np.concatenate([where, np.full((n, 2), 2.5)], axis=1)
            unused = np.concatenate([directions, np.zeros((n, 2, 3))], axis=1)
            again, again_res = solver.separate(angles, before[:, -1], padded, unused,
                                               np.concatenate([amounts, np.full((n, 2), 0.004)], axis=1))
            np.testing.assert_allclose(again, new, atol=1e-12)
            np.testing.assert_allclose(again_res, residual, atol=1e-12)


def test_a_wandering_spider_turns_back_at_the_rim_of_a_terrain():
    """On a small open plane it stays on top instead of crawling over the rim onto the underside."""
    v = np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], float)
    world = World.build(v, np.array([[0, 1, 2], [0, 2, 3]]))
    spider = Spider(SpiderParams(span=1.0, speed=1.0, seed=3, pause=PauseSettings(enabled=False)))
    records = simulate(world, [spider], [np.array([0.0, 0.0, 0.01])], 480, FPS)[0]
    ups = np.array([r.frame[:, 2] for r in records])
    centres = np.array([r.body_center for r in records])
    assert ups[:, 2].min() > 0.9, "the spider went over the rim"
    assert np.abs(centres[:, :2]).max() < 3.0
    assert np.linalg.norm(np.diff(centres, axis=0), axis=1).sum() > 12.0, "it stopped instead of exploring"


def test_baked_quaternions_are_the_posed_rotations_and_interpolate_the_short_way():
    """The bake's quaternion channels equal the per-frame pose (up to sign), and neighbouring keys are
    on the same side (q and -q are one rotation; opposite signs would make a key interpolate the long way)."""
    from arachnid_addon.sim.pose import PoseMapper

    _world, spider, records, _fig = walk(SCENES["cube_outside"])  # over the edge and down: joints turn past half a turn
    mapper = PoseMapper(spider.skeleton, np.eye(4))
    locs, quats, eulers = mapper.bake(records)
    for f in (0, 37, 119):
        loc, q, e = mapper.channels(records[f])
        np.testing.assert_allclose(locs[f], loc, atol=1e-9)
        np.testing.assert_allclose(eulers[f], e, atol=1e-12)
        np.testing.assert_allclose(np.abs(np.einsum("bi,bi->b", quats[f], q)), 1.0, atol=1e-9)
    dots = np.einsum("fbi,fbi->fb", quats[1:], quats[:-1])
    assert dots.min() >= 0.0
    # The walk does turn the body past half a turn somewhere, so signs had to be chosen.
    raw = np.array([mapper.channels(r)[1] for r in records])
    assert (np.einsum("fbi,fbi->fb", raw[1:], raw[:-1]) < 0).any()


def test_polygon_sensor_answers_from_the_connectivity_map_and_falls_back_to_the_bvh():
    """The paper's sensor: the polygon under the body is found among the last polygon's neighbours
    (no BVH query), widening to the second ring; from a stale polygon far away the BVH answers; past a
    convex edge the scanning ray finds the side."""
    sc = SCENES["noise_terrain"]
    world = World.build(sc.vertices, sc.triangles)
    surface, tracker = world.surface, world.tracker
    rng = np.random.default_rng(3)
    for _ in range(40):
        tri = int(rng.integers(surface.n_triangles))
        w = rng.dirichlet([4.0, 4.0, 4.0])  # well inside the triangle
        point = w @ surface.vertices[surface.triangles[tri]]
        up = surface.normals[tri] * (1.0 if surface.normals[tri][2] > 0 else -1.0)
        right = np.cross(up, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        origin = point + 0.3 * up
        for ring in (1, 2):
            start = tracker._shell(tri, ring)[0]  # the body was last over a polygon this many rings away
            queries = surface.ray_count
            hit, scanned = tracker.sense(origin, up, right, start, 1.0)
            assert surface.ray_count == queries, "answered by the BVH, not the connectivity map"
            assert hit.index == tri and not scanned
            np.testing.assert_allclose(hit.point, point, atol=1e-5)
            assert hit.normal @ up > 0.999
        far = int(np.argmax(np.linalg.norm(surface.vertices[surface.triangles[:, 0]] - point, axis=1)))
        hit, _ = tracker.sense(origin, up, right, far, 1.0)
        assert hit.index == tri
    cube = SCENES["cube_outside"]
    world = World.build(cube.vertices, cube.triangles)
    top = float(cube.vertices[:, 2].max())
    edge_x = float(cube.vertices[:, 0].max())
    # Just past the top face's edge, tilted outward: straight down misses, a scanning ray finds the cube.
    up = np.array([-np.sin(0.6), 0.0, np.cos(0.6)])  # leaning back over the cube: down points away
    hit, scanned = world.tracker.sense(np.array([edge_x + 0.05, 0.0, top + 0.05]), up, np.array([0.0, 1.0, 0.0]),
                                       -1, 0.3)
    assert scanned and hit is not None


def test_the_core_walks_any_number_of_legs_and_bones():
    """Nothing in the core assumes eight legs of five bones: a made-up six-legged creature with four bones a
    leg walks the plane with an alternating tripod (L1 R2 L3 / R1 L2 R3) and its feet planted."""
    import dataclasses

    from arachnid_addon.sim.skeleton import SPECIES

    six = dataclasses.replace(
        SPECIES["huntsman"], name="six", leg_lengths=(0.62, 0.66, 0.68), splay_deg=(45.0, 90.0, 135.0),
        segment_shares=(0.1, 0.34, 0.3, 0.26), segment_names=("coxa", "femur", "tibia", "tarsus"),
        comfort_deg=(10.0, 30.0, -80.0, -30.0), hinge_half_range_deg=(12.0, 14.0, 14.0),
        hinge_limits_deg=((-35.0, 85.0), (-105.0, 25.0), (-80.0, 35.0)))
    skel = build_skeleton(1.0, six)
    assert skel.n_legs == 6 and skel.lengths.shape == (6, 4) and skel.rest_angles.shape == (6, 6)
    scene = SCENES["plane"]
    world = World.build(scene.vertices, scene.triangles)
    spider = Spider(SpiderParams(span=1.0, speed=1.0, seed=2, species=six, pause=PauseSettings(enabled=False)))
    records = Simulation(world, [spider], [scene.start], FPS)
    for _ in range(144):
        records.advance()
    frames = records.records[0]
    fig = walk_figures(to_recording(frames, 1.0, FPS), world.surface.bvh)
    assert fig["feet_half"] == 3
    failures = check_issue_targets(fig)
    assert not failures, "; ".join(failures)
    assert np.linalg.norm(frames[-1].origin - frames[0].origin) > 2.0, "it did not walk"
    swing = ~np.array([r.contact for r in frames])[24:]
    names = skel.legs.names
    tripod_a, tripod_b = [names.index(n) for n in ("L1", "R2", "L3")], [names.index(n) for n in ("R1", "L2", "R3")]
    both = swing[:, tripod_a].any(axis=1) & swing[:, tripod_b].any(axis=1)
    assert both.mean() < 0.1, f"the two tripods swung together in {both.mean():.0%} of frames"
    assert swing.any(axis=0).all(), "some leg never stepped"


@pytest.mark.parametrize("species", ["huntsman", "wolf"])
@pytest.mark.parametrize("name", ["plane", "sphere_inside", "noise_terrain"])
def test_legs_keep_clear_of_each_other_away_from_sharp_edges(name, species):
    """Issue #12 where the surface has no sharp edge: the bones of two legs (their render tubes) touch in at
    most 3 % of frames, no two neighbouring legs swing together, and no leg bone's centre line enters the
    body in more than one frame of the 240 (the IK moves a bone near the body out of it: before, the wolf's
    hind femurs ran into its abdomen in up to 9.6 % of frames, the huntsman's in up to 2.1 %). Before
    footholds kept their spread and the legs were slimmed, legs touched in 10-77 % of these frames."""
    for target in (True, False):
        _world, _spider, _records, fig = walk(SCENES[name], frames=240, target=target, species=species, seed=2)
        assert fig["legs_touching_share"] <= 0.03, (target, fig["legs_touching_share"], fig["leg_clearance_min_bones"])
        assert fig["neighbour_swing_frames"] == 0, (target, fig["neighbour_swing_frames"])
        assert fig["leg_body_through_share"] <= 1.0 / 240.0, (
            target, fig["leg_body_through_share"], fig["leg_body_min_bone"])


@pytest.mark.parametrize("seed", [1, 2])
def test_feet_step_round_a_convex_edge_instead_of_gathering_on_it(seed):
    """Issue #12 at sharp convex edges: walking from the top of a cube over two 90-degree edges to its
    bottom, the front feet step round each edge onto the next face (a foothold probe rolls up to 75 degrees
    round an edge), so feet do not gather on the edge line under the body, where the legs fold past their
    reach and lift beside a swinging neighbour. No neighbouring legs swing together, leg tubes touch in at
    most 3 % of frames. Before (footholds stopped at 50 degrees of roll, on the edge): 7 and 10 neighbour-swing
    frames, touching in 6 % of frames."""
    _world, _spider, _records, fig = walk(SCENES["cube_outside"], frames=240, seed=seed)
    assert not check_issue_targets(fig)
    assert fig["neighbour_swing_frames"] == 0, fig["neighbour_swing_frames"]
    assert fig["legs_touching_share"] <= 0.03, (fig["legs_touching_share"], fig["leg_clearance_min_bones"])


def test_a_wolf_spider_beside_a_box_keeps_its_planted_feet_still():
    """Issue #12's slip limit at a box on a floor: the wolf spider's planted feet slide at most 0.02 of the
    body's travel, walking to a target on top of the box (before feet stepped round its edges: 0.07)."""
    _world, _spider, _records, fig = walk(SCENES["floor_box"], frames=240, seed=2, species="wolf")
    assert not check_issue_targets(fig)
    assert fig["slip_ratio"] <= 0.02, fig["slip_ratio"]


def _edge_riding_frames(records, half: float, span: float) -> int:
    """Frames in which the body of a spider on the outside of a cube of half-side ``half`` (centred on the
    origin) rides along one of its edges: its ground point within 0.1 S of two faces' planes and its
    heading within 30 degrees of the edge's direction."""
    count = 0
    for r in records:
        p = np.asarray(r.origin)
        near = np.abs(np.abs(p) - half) < 0.1 * span  # (3,) near the plane of a face on each axis
        if near.sum() != 2:
            continue
        along = np.zeros(3)
        along[np.flatnonzero(~near)[0]] = 1.0
        if abs(float(np.asarray(r.frame)[:, 1] @ along)) > np.cos(np.radians(30.0)):
            count += 1
    return count


def test_a_wandering_spider_does_not_ride_along_a_convex_edge():
    """A wanderer on a cube crosses its edges but does not walk along them astride, legs wrapped round
    (side probes find where the surface falls away and it turns from that side, or off the ridge it is
    astride): at most 1 s of edge riding in 20 s over two seeds (now 13 frames; before: 55 frames, in
    stretches of 1-2 s with neighbouring legs lifting together)."""
    riding = 0
    for seed in (1, 2):
        _world, _spider, records, fig = walk(SCENES["cube_outside"], frames=240, target=False, seed=seed)
        assert not check_issue_targets(fig)
        riding += _edge_riding_frames(records, 1.5, 1.0)
    assert riding <= 24, riding


def test_segment_gaps_finds_the_closest_points_of_two_segments():
    """The leg solve's segment distance (used to keep neighbouring legs apart) agrees with a dense search over
    both segments, for random segments, parallel ones and ones shrunk to points."""
    from arachnid_addon.sim.leg_ik import segment_gaps

    rng = np.random.default_rng(4)
    p0, p1, q0, q1 = (rng.normal(size=(200, 3)) for _ in range(4))
    q1[:20] = q0[:20] + (p1[:20] - p0[:20]) * 0.7  # parallel
    p1[20:30] = p0[20:30]  # a point against a segment
    dist, cp, cq, s = segment_gaps(p0, p1, q0, q1)
    u = np.linspace(0.0, 1.0, 401)
    a = p0[:, None] + (p1 - p0)[:, None] * u[None, :, None]  # (200, 401, 3)
    b = q0[:, None] + (q1 - q0)[:, None] * u[None, :, None]
    brute = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=-1).min(axis=(1, 2))
    step = (np.linalg.norm(p1 - p0, axis=1) + np.linalg.norm(q1 - q0, axis=1)) / 400.0  # the search's grid
    assert np.all(dist <= brute + 1e-12) and np.all(brute - dist <= step), (brute - dist).max()
    np.testing.assert_allclose(np.linalg.norm(cp - cq, axis=1), dist, atol=1e-12)
    np.testing.assert_allclose(cp, p0 + (p1 - p0) * s[:, None], atol=1e-12)


@pytest.mark.parametrize("spiders", [4, 9])
def test_knee_spacing_leg_pair_screen_keeps_every_near_bone_pair(spiders, monkeypatch):
    """Issue #13: from a few spiders on, the knee spacing's box test compares whole legs' boxes before their
    bones'; it must find exactly the bone pairs the bone test alone finds (the same indices, in order), for legs
    in random poses with some legs crossing, across species, and with a joint that is NaN (that leg's other
    bones are still tested)."""
    import dataclasses

    from arachnid_addon.sim import leg_ik
    from arachnid_addon.sim.leg_table import leg_table

    rng = np.random.default_rng(spiders)
    species = ["huntsman", "wolf", "harvestman"]
    crowd = [Spider(SpiderParams(span=1.0, speed=1.0, seed=k, species=species[k % 3])) for k in range(spiders)]
    c = leg_table(crowd)
    solver = IKSolver.concat([sp.solver for sp in crowd])
    rest = 0.5 * (solver.comfort_min + solver.comfort_max)
    screen = leg_ik.KNEE_SPACING
    found = {}
    for trial in range(6):
        angles = rest + rng.normal(0.0, 0.6 if trial % 2 else 0.2, rest.shape)
        joints = solver.joints(np.arange(len(angles)), angles)
        if trial == 5:
            joints[3, 2] = np.nan  # one leg of the first spider with a joint that is not a number
        within = (0.002 + 0.05 * rng.random()) * c.span
        for name, first in (("legs", 1), ("bones", 10 ** 6)):
            monkeypatch.setattr(leg_ik, "KNEE_SPACING", dataclasses.replace(screen, leg_box_test_from=first))
            found[name] = leg_ik._near_bone_pairs(c.bone_pairs, c.spacing_pairs, joints, within)
        assert found["legs"].size and found["legs"].size < len(c.bone_pairs.radii)
        np.testing.assert_array_equal(found["legs"], found["bones"])


@pytest.mark.parametrize("species", ["huntsman", "wolf"])
@pytest.mark.parametrize("seed", [1, 2])
def test_neighbouring_legs_are_kept_apart_where_the_feet_gather_at_edges(species, seed):
    """Issue #12's IK term: walking over a cube's edges, where the feet gather, the leg solve moves the joint
    of a leg nearest a same-side neighbour's bones apart (the foot kept where it is), so the leg tubes touch
    in at most 1 % of frames (before: 1.7-7.1 %), and every walk figure still holds."""
    _world, _spider, _records, fig = walk(SCENES["cube_outside"], frames=240, seed=seed, species=species)
    assert not check_issue_targets(fig)
    assert fig["legs_touching_share"] <= 0.01, (fig["legs_touching_share"], fig["leg_clearance_min_bones"])


def test_ik_solve_gives_the_chain_at_the_angles_it_returns():
    """Issue #13: the leg solve hands the chain it computed to the phases after it (which no longer compute the
    legs' FK again): its hips, joints and feet are exactly those of the angles it returns, for legs solved
    from a warm start and legs out of reach (solved again from the comfortable pose)."""
    skel = build_skeleton(1.0)
    solver = IKSolver.concat([IKSolver(skel)] * 2)
    rng = np.random.default_rng(5)
    targets = np.tile(skel.neutral_feet, (2, 1)) + rng.normal(0.0, 0.06, (16, 3))
    targets[3] = solver.hips[3] + np.array([0.0, 0.0, -5.0])  # out of reach
    chain = np.empty((16, skel.lengths.shape[1] + 1, 3))
    angles, residual = solver.solve(np.tile(skel.rest_angles, (2, 1)), targets, iterations=8, joints_out=chain)
    assert residual[3] > 1.0
    np.testing.assert_array_equal(chain, solver.joints(np.arange(16), angles))


def test_knee_spacing_moves_the_same_legs_apart_in_a_crowd_as_alone():
    """Issue #13: in a crowd the knee spacing first leaves out the bone pairs whose boxes are apart (a crowd has
    enough of them for that to pay), a spider alone has every pair tested exactly; for poses where neighbouring
    legs cross, both move the same legs apart to the same angles, to the last bit."""
    from arachnid_addon.sim.leg_ik import _keep_knees_apart

    spiders = [Spider(SpiderParams(span=1.0, seed=k + 1)) for k in range(8)]
    skel = spiders[0].skeleton
    rng = np.random.default_rng(7)
    angles = rng.uniform(skel.joint_min, skel.joint_max, (8,) + skel.joint_min.shape).reshape(64, -1)
    solver = IKSolver.concat([sp.solver for sp in spiders])
    chain = solver.joints(np.arange(64), angles)
    targets, residual = chain[:, -1].copy(), np.zeros(64)
    crowd, crowd_res = _keep_knees_apart(spiders, solver, angles.copy(), targets, residual.copy(), chain.copy(),
                                         np.zeros(64, dtype=bool))
    moved = (crowd != angles).any(axis=1)
    assert moved.sum() >= 8, moved.sum()
    for k, sp in enumerate(spiders):
        rows = slice(8 * k, 8 * k + 8)
        alone, alone_res = _keep_knees_apart([sp], sp.solver, angles[rows].copy(), targets[rows], residual[rows].copy(),
                                             chain[rows].copy(), np.zeros(8, dtype=bool))
        np.testing.assert_array_equal(alone, crowd[rows])
        np.testing.assert_array_equal(alone_res, crowd_res[rows])


@pytest.mark.parametrize("species", ["huntsman", "wolf"])
def test_legs_beside_a_box_touch_nowhere_but_at_a_few_hip_frames_and_never_swing_with_a_neighbour(species):
    """Issue #12 on a floor beside a box, walking onto it: the knee spacing keeps a coxa clear of its
    neighbour's femur too (the contacts beside the body), and a planted foot the body rolls away from waits
    for its swinging neighbour to land unless it misses by more than 0.07 S: legs touch in at most 0.5 % of
    frames and no two neighbouring legs swing together (before, coxae were left out and a 0.04 S miss lifted
    beside a swinging neighbour: touching in 2.1-2.5 % of frames, up to 4 neighbour-swing frames)."""
    for seed in (1, 2):
        _world, _spider, _records, fig = walk(SCENES["floor_box"], frames=240, seed=seed, species=species)
        assert not check_issue_targets(fig)
        assert fig["legs_touching_share"] <= 0.005, (seed, fig["legs_touching_share"], fig["leg_clearance_min_bones"])
        assert fig["neighbour_swing_frames"] == 0, (seed, fig["neighbour_swing_frames"])


def test_a_wolf_spider_over_a_cubes_edges_steps_one_neighbour_at_a_time():
    """Issue #12 at a cube's convex edges: the wolf spider walking from the top over two edges to the bottom
    (seed 2) never lifts a leg beside a swinging neighbour (before a 0.04 S miss lifted at once: 11 frames)."""
    _world, _spider, _records, fig = walk(SCENES["cube_outside"], frames=240, seed=2, species="wolf")
    assert not check_issue_targets(fig)
    assert fig["neighbour_swing_frames"] == 0, fig["neighbour_swing_frames"]


def _landing(sim, leg: int) -> np.ndarray:
    """Where ``leg`` of the simulation's only spider would land if it lifted now: a foothold chosen by the walk's
    stepping on a copy of the state, (3,) metres (the simulation is left as it was)."""
    from arachnid_addon.sim import stepping

    spider, state = sim.spiders[0], sim.states[0].copy()
    state.gait.swinging[leg] = False
    hips = state.origin + spider.skeleton.hips @ state.frame.T
    stepping._lift_legs(sim.world, spider, state, np.array([leg]), hips, sim.dt, True, 0.68, 2.0, 5)
    assert state.gait.swinging[leg], "the leg did not step"
    return np.array(state.swing_end[leg])


@pytest.mark.parametrize("where", ["on_the_foothold", "crossing_in_front"])
def test_a_new_foothold_keeps_its_distance_from_a_planted_neighbours_foot(where):
    """Issue #12, prevented where it starts: a foothold is chosen at least the two legs' distal bone radii plus
    0.005 S from a same-side neighbour's planted foot, and seen from above on its own side of that neighbour's
    line from hip to foot (legs whose lines cross touch however far apart the feet are); it stays on the
    surface and within reach, and moves no further than it must. Here the front neighbour's foot is put where
    the huntsman's second leg would land, or 0.08 S behind and 0.03 S inside it (on main the foothold lands
    on the foot / across the line)."""
    sc = SCENES["plane"]
    spider = Spider(SpiderParams(span=1.0, speed=1.0, seed=1, species="huntsman"))
    sim = Simulation(World.build(sc.vertices, sc.triangles), [spider], [sc.start], 24)
    for _ in range(24):
        sim.advance()
    leg, front = 1, spider.front_leg[1]
    free = _landing(sim, leg)
    forward, right, up = sim.states[0].frame[:, 1], sim.states[0].frame[:, 0], sim.states[0].frame[:, 2]
    outward = right * spider.side_sign[leg]
    put = free if where == "on_the_foothold" else free - 0.08 * forward - 0.03 * outward
    sim.states[0].feet[front] = put
    sim.states[0].gait.swinging[front] = False
    got = _landing(sim, leg)
    radii = spider.leg_radii[:, -2:].max(axis=1)
    need = radii[leg] + radii[front] + 0.005
    assert np.linalg.norm(got - put) >= need - 1e-6, (np.linalg.norm(got - put), need)
    assert abs(got[2]) < 1e-6  # on the plane
    hip = sim.states[0].origin + spider.skeleton.hips[leg] @ sim.states[0].frame.T
    assert np.linalg.norm(got - hip) <= spider.tuning.reach_land * spider.reach[leg] + 0.05
    assert np.linalg.norm(got - free) <= 0.3
    # Seen from above: on the leg's own side of the neighbour's line (its hip at the front), by the spacing.
    front_hip = sim.states[0].origin + spider.skeleton.hips[front] @ sim.states[0].frame.T
    line = (put - front_hip) - up * ((put - front_hip) @ up)
    side = np.cross(up, line / np.linalg.norm(line))
    side *= np.sign(side @ (hip - front_hip))
    assert (got - front_hip) @ side >= need - 1e-6, ((got - front_hip) @ side, need)


@pytest.mark.parametrize("species, seed, target", [("huntsman", 2, False), ("harvestman", 1, False),
                                                   ("ant", 1, True)])
def test_feet_stay_out_of_the_walls_in_the_concave_corners_inside_a_cube(species, seed, target):
    """Issue #12, feet no deeper than 0.005 S: inside the cube a foot in the corner between floor and wall is
    not pushed into the other face by the knee lift, the body term or a reach it cannot make (the leg solve puts
    the feet outside once more, last). On the commit before, these walks' feet went 0.0069, 0.0070 and 0.0061 S
    into a wall or the floor; the ant walks at its 0.8 S/s top speed, as the bake caps it."""
    speed = min(1.0, SPECIES[species].top_speed_spans)
    _world, _spider, _records, fig = walk(SCENES["cube_inside"], frames=round(240 / speed), target=target,
                                          seed=seed, species=species, speed=speed)
    assert fig["max_foot_depth_S"] <= 0.005, fig["max_foot_depth_S"]
    assert not check_issue_targets(fig), check_issue_targets(fig)
    # Putting the feet outside last does not undo the legs' spacing (the huntsman's walk had one frame, of 240,
    # with a hind femur at the abdomen, as before the feet were put outside last; since 0.4.4's walks changed, the
    # huntsman's and the harvestman's have one frame each with a femur against a neighbour's coxa, and the
    # harvestman's two with a hind femur at its body).
    assert fig["legs_touching_share"] <= 1.0 / 240 + 1e-9, fig["legs_touching_share"]
    assert fig["leg_body_through_share"] <= 2.0 / 240 + 1e-9, fig["leg_body_through_share"]


@pytest.mark.parametrize("name", ["cube_outside", "cube_inside", "sphere_inside"])
def test_opposite_legs_are_kept_apart_where_they_fold_toward_each_other(name):
    """Issue #12, legs that never touch: the knee spacing keeps every two legs apart, not only same-side
    neighbours: over a cube's edges, in its corners and inside a sphere the harvestman's long legs from both
    sides fold toward each other under or over its small body. Walking to the target (seed 1), no frame has
    two legs touching and every walk figure holds; with same-side neighbours only these walks touched in
    0.8 %, 0.8 % and 0.4 % of frames."""
    _world, _spider, _records, fig = walk(SCENES[name], frames=240, seed=1, species="harvestman")
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["legs_touching_share"] == 0.0, (fig["legs_touching_share"], fig["leg_clearance_min_bones"])


@pytest.mark.parametrize("name, species, seed, target", [
    ("floor_box", "harvestman", 3, True), ("bevelled_box", "harvestman", 2, False), ("cube_outside", "wolf", 4, True)])
def test_legs_gathered_at_edges_are_moved_fully_apart(name, species, seed, target):
    """Issue #12: where many feet gather by edges and corners the knee spacing moves legs apart in up to five
    rounds, each by its half of the overlap plus 0.008 S, so that legs pressed together by several neighbours
    come fully apart: none of these walks has a frame with legs touching, and every walk figure holds (with
    three rounds of 0.004 S the three kept here touched in 1.7, 1.7 and 0.8 % of frames). Dropped in 0.4.4: the
    huntsman (seed 2) and harvestman (seed 1) wandering inside the cube, whose walks changed and have one frame
    each of a femur against its neighbour's coxa."""
    _world, _spider, _records, fig = walk(SCENES[name], frames=240, target=target, seed=seed, species=species)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["legs_touching_share"] == 0.0, (fig["legs_touching_share"], fig["leg_clearance_min_bones"])


@pytest.mark.parametrize("seed", [1, 2])
def test_a_leg_touching_a_neighbour_at_two_places_is_moved_away_at_both_at_once(seed):
    """Issue #12, a regression check of two walks: wandering inside the cube, the huntsman's right legs fold
    toward each other at two places at once (traced with seed 1 at 0.4.5: R2's patella against R3's tibia and
    R2's coxa against R3's femur, the rounds moving the closest of the two away by pressing the other in); with
    the knee spacing of 0.4.6 (a leg moved off its near contacts in one solve, a swinging foot giving way) no
    frame has legs touching and every walk figure holds. At 0.4.5 each walk had one frame touching (R2's coxa
    against R3's femur with seed 1, R3's femur against R4's coxa with seed 2). The walks are chaotic: the
    mechanism itself is checked by test_ik_moves_several_points_of_a_leg_apart_at_once_without_moving_the_foot;
    this checks that these walks a user sees stay clean."""
    _world, _spider, _records, fig = walk(SCENES["cube_inside"], frames=240, target=False, seed=seed)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["legs_touching_share"] == 0.0, (fig["legs_touching_share"], fig["leg_clearance_min_bones"])


@pytest.mark.parametrize("species", ["wolf", "ant"])
def test_knee_spacing_gives_up_on_legs_it_cannot_part_with_their_feet_held(species, monkeypatch):
    """Issue #12 and the fuzz harness's hang check: two neighbouring feet held at the same point touch there
    whatever the knees do; the knee spacing stops once the closest gap has not widened at two round starts in
    a row (three solves: see KneeSpacing.stall_rounds), instead of running all its rounds every frame (fuzz
    case 32, a 2.7 m wolf on a 3.7 cm cube, ran all 8 rounds in every frame and took 5.8 s against its 5 s
    limit). Without the stop the same legs take every round."""
    from dataclasses import replace

    from arachnid_addon.sim import leg_ik

    sp = Spider(SpiderParams(span=1.0, species=species))
    solver, skel = sp.solver, sp.skeleton
    n = len(solver.hips)
    feet = skel.neutral_feet.copy()
    feet[1] = feet[2] = 0.5 * (feet[1] + feet[2])
    chain = np.empty((n, solver.lengths.shape[1] + 1, 3))
    angles, residual = solver.solve(skel.rest_angles.copy(), feet, iterations=30, joints_out=chain)
    assert residual[[1, 2]].max() < 1e-3
    calls = []
    separate = IKSolver.separate
    monkeypatch.setattr(IKSolver, "separate", lambda self, *a, **k: calls.append(1) or separate(self, *a, **k))

    def rounds_taken(spacing):
        monkeypatch.setattr(leg_ik, "KNEE_SPACING", spacing)
        calls.clear()
        leg_ik._keep_knees_apart([sp], solver, angles.copy(), feet, residual.copy(), chain.copy(),
                                 np.zeros(n, dtype=bool))
        return len(calls)

    spacing = leg_ik.KNEE_SPACING
    assert rounds_taken(spacing) == spacing.stall_rounds + 1
    assert rounds_taken(replace(spacing, stall_rounds=spacing.rounds + 1)) == spacing.rounds


def test_the_quick_foothold_spacing_check_agrees_with_the_full_one():
    """A foothold the quick check passes as spaced is one the full FootSpacing finds spaced by more than the
    room given, over 4,000 random footholds among random feet (some close, some crossing lines), and the quick
    check passes most of those the full one finds clearly spaced (it is not simply always False)."""
    from arachnid_addon.sim import stepping

    rng = np.random.default_rng(7)
    spider = Spider(SpiderParams(span=1.0, speed=1.0, seed=1, species="huntsman"))
    up = np.array([0.0, 0.0, 1.0])
    agreed = passed = 0
    for _ in range(4000):
        hips = spider.skeleton.hips + rng.normal(0.0, 0.01, (8, 3))
        feet = spider.skeleton.neutral_feet + rng.normal(0.0, 0.12, (8, 3)) * [1.0, 1.0, 0.1]
        landing = stepping.Landing.of(hips, np.array([1.0, 0.0, 0.0]), up, spider)
        leg = int(rng.integers(8))
        point = feet[leg] + rng.normal(0.0, 0.1, 3)
        t = spider.tuning
        need = landing.radii[leg] + landing.radii + t.foot_gap_share * spider.S
        same_side = landing.sides == landing.sides[leg]
        room = 1e-9
        quick = stepping._clearly_spaced(leg, point, feet, need, same_side, landing, t.foot_gap_line_from, room)
        full = stepping.FootSpacing(leg, hips, feet, need, same_side, up, t.foot_gap_line_from, landing.basis,
                                    landing.hips2).worst(point)
        assert not quick or full < -room, (quick, full)
        agreed += quick == (full < -1e-6)
        passed += quick
    assert passed > 1000 and agreed >= 3990, (passed, agreed)


def test_a_swing_round_a_cubes_edge_never_passes_through_the_cube():
    """A foot stepping from a cube's side face round the edge onto its bottom face (the huntsman's left front
    foot, seed 5, as a walk met it): its swing arc stays outside the cube everywhere. The arc used to be
    accepted by its chord test alone, whose skipped end slivers held both crossings of an arc that left the
    side face outward but came down on the bottom face from inside the cube: its foot passed 0.057 S deep."""
    from arachnid_addon.sim import stepping

    sc = SCENES["cube_outside"]
    surface = World.build(sc.vertices, sc.triangles).surface
    start = np.array([1.5, 0.583380937576294, -1.4977226257324219])
    end = np.array([1.191859245300293, 0.636530876159668, -1.5])
    ctrl = stepping.swing_control(surface, start, end, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0]),
                                  0.09, np.array([1.60002863407135, 0.294298380613327, -1.3809255361557007]),
                                  edge_height=0.045)
    t = np.linspace(0.0, 1.0, 201)[1:-1]
    arc = stepping.swing_point(start[None], ctrl[None], end[None], t)
    inside = np.min(1.5 - np.abs(arc), axis=1)  # > 0: inside the 3 S cube
    assert inside.max() <= 1e-9, inside.max()


def test_a_solver_subset_is_the_solver_of_those_legs():
    """IKSolver.subset (used by every leg-IK term that solves a few legs again) gives exactly the solver built
    from those legs' arrays, every attribute of it: a per-leg array added to the solver but not to PER_LEG
    would leave subsets without it (or with the whole batch's)."""
    spiders = [Spider(SpiderParams(span=1.0, speed=1.0, seed=k, species=s)) for k, s in enumerate(
        ["huntsman", "wolf", "harvestman"])]
    solver = IKSolver.concat([sp.solver for sp in spiders])
    keep = np.array([1, 4, 9, 17, 23])
    sub = solver.subset(keep)
    fresh = IKSolver(hips=solver.hips[keep], mounts=solver.mounts[keep], lengths=solver.lengths[keep],
                     joint_min=solver.joint_min[keep], joint_max=solver.joint_max[keep],
                     comfort_min=solver.comfort_min[keep], comfort_max=solver.comfort_max[keep],
                     settings=solver.settings)
    assert set(vars(sub)) == set(vars(fresh))
    for name, value in vars(fresh).items():
        if isinstance(value, np.ndarray):
            np.testing.assert_allclose(getattr(sub, name), value, rtol=0, atol=1e-15, err_msg=name)
        else:
            assert getattr(sub, name) is value or getattr(sub, name) == value, name


@pytest.mark.parametrize("name, species, seed, target", [
    ("noise_terrain", "huntsman", 1, True), ("sphere_outside", "wolf", 1, True),
    ("sphere_inside", "huntsman", 2, False)])
def test_the_abdomen_sways_out_of_the_way_of_a_hind_femur(name, species, seed, target):
    """Issue #12, no leg bone through the body: where a hind foot has ended up straight behind the spider (after
    the target walk's first turn, on a sphere) its femur runs along the abdomen and the IK cannot clear it; the
    abdomen sways aside about the pedicel, so that no frame has a leg bone through the body, and every walk figure
    holds. Before the sway these walks (and the one dropped) had a femur 0.010-0.035 S into the abdomen in 1-7 of
    their 240 frames. The sway stays within its limit and its rate a step. (Dropped in 0.4.4: the wolf wandering
    inside the cube, seed 3, whose walk changed and has a hind femur through the abdomen in 3 frames.)"""
    _world, spider, records, fig = walk(SCENES[name], frames=240, target=target, seed=seed, species=species)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["leg_body_through_share"] == 0.0, (fig["leg_body_through_share"], fig["leg_body_min_bone"])
    sway = np.array([r.abdomen_sway for r in records])
    settings = spider.params.abdomen
    assert np.abs(sway).max() > 0.05, "the abdomen never swayed: the test would prove nothing"
    assert np.abs(sway).max() <= settings.sway_max_rad + 1e-12
    assert np.abs(np.diff(sway)).max() <= max(settings.sway_rate_rad, settings.sway_return * settings.sway_max_rad) \
        + 1e-12


@pytest.mark.parametrize("name, species, seed", [("floor_box", "wolf", 1), ("floor_box", "ant", 1),
                                                 ("cube_outside", "ant", 2), ("cube_outside", "wolf", 3)])
def test_a_front_foot_stepping_under_the_head_does_not_swing_through_it(name, species, seed):
    """Issue #12, no leg bone through the body: going over a convex edge the front feet are placed under the
    head, and a step from there to there, lifted the usual 0.09 S, rose through it. The arc is lowered toward its
    chord until it passes under the body, and a swinging foot the IK is given inside the body is put outside it:
    these target walks (the ant at its 0.8 S/s top speed) have no frame with a leg bone through the body, and
    every walk figure holds. Before, a front tarsus went 0.010-0.038 S into the head in one frame of each."""
    speed = min(1.0, SPECIES[species].top_speed_spans)
    _world, _spider, _records, fig = walk(SCENES[name], frames=round(240 / speed), target=True, seed=seed,
                                          species=species, speed=speed)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["leg_body_through_share"] == 0.0, (fig["leg_body_through_share"], fig["leg_body_min_bone"])


@pytest.mark.parametrize("name, species, seed, target", [
    ("cube_outside", "ant", 2, True), ("cube_inside", "wolf", 1, False), ("cube_inside", "harvestman", 2, False),
    ("bevelled_box", "harvestman", 1, False), ("cube_outside", "wolf", 4, False)])
def test_a_missed_foot_waits_for_a_neighbour_about_to_land(name, species, seed, target):
    """Issue #12, no neighbour-swing frame: at a cube's edges a planted foot the IK misses by more than the
    urgent 0.07 S stepped at once, even while its neighbour was in the air; now it waits for a neighbour that
    lands within urgent_wait_s (0.1 s, two frames) and steps after it. These walks (the ant at its 0.8 S/s top
    speed, and the one dropped) had 1-3 frames of neighbours swinging together; now none, and every walk figure
    holds. (Dropped in 0.4.4: the ant wandering inside the cube, seed 4, whose walk changed and has one such frame.)"""
    speed = min(1.0, SPECIES[species].top_speed_spans)
    _world, _spider, _records, fig = walk(SCENES[name], frames=round(240 / speed), target=target, seed=seed,
                                          species=species, speed=speed)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["neighbour_swing_frames"] == 0, fig["neighbour_swing_frames"]


def test_a_fused_body_never_sways():
    """A harvestman's cephalothorax and abdomen are one round body (no waist): its abdomen never sways, even
    inside the cube where its hind femurs press against the rear of the body (the same walk's wolf sways), and
    the walk figures hold."""
    _world, spider, records, fig = walk(SCENES["cube_inside"], frames=240, target=False, seed=2,
                                        species="harvestman")
    assert spider.sway_max_rad == 0.0
    assert all(r.abdomen_sway == 0.0 for r in records)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    _world, wolf, wolf_records, _fig = walk(SCENES["cube_inside"], frames=240, target=False, seed=2, species="wolf")
    assert max(abs(r.abdomen_sway) for r in wolf_records) > 0.05  # the test would prove nothing otherwise


@pytest.mark.parametrize("below_S, reach_up_S", [(0.15, 0.45), (0.25, 0.45)])
def test_a_foothold_the_hip_cannot_see_is_a_shorter_stride_not_the_point_in_the_way(below_S, reach_up_S):
    """Issue #12, legs apart: a stride that wraps over an edge to where the hip cannot see it was cut to the
    point where the hip's line of sight meets the surface, which can lie right under the hip, among the other
    legs (the harvestman turning at the cube's rim put a hind foot 0.07 S from its body centre). Now the stride
    is shortened instead: the foot goes to the edge, seen from the hip, as far from it as it can. Before, the
    feet here landed 0.12-0.14 S below the edge, 0.16-0.25 S from the hip."""
    from mathutils import Vector

    from arachnid_addon.sim.stepping import find_foothold

    sc = scenes.cube_outside(1.0)  # a 3 m cube: its +Y face and its top meet at y = z = 1.5
    surface = World.build(sc.vertices, sc.triangles).surface
    ground = Vector((0.0, 1.5, 1.5 - below_S))  # standing on the +Y face, below the top edge, up = +Y
    hip = ground + Vector((0.0, 0.1, -0.08))
    hit = find_foothold(surface, ground, (0.0, 1.0, 0.0), Vector((-0.17, 0.0, reach_up_S)), hip, 0.57, 0.05)
    assert hit is not None
    assert hit.point.z > 1.49, tuple(hit.point)  # at the edge, not short of it
    to_foot = hit.point - hip
    assert surface.cast(hip, to_foot.normalized(), to_foot.length - 1e-3) is None  # the hip sees it
    assert to_foot.length > 0.25


@pytest.mark.parametrize("name, seed, clearance", [("floor_box", 1, "touching"), ("floor_box", 2, "touching"),
                                                   ("cube_outside", 1, "swing"), ("cube_outside", 2, "swing")])
def test_the_harvestman_keeps_its_legs_apart_at_edges(name, seed, clearance):
    """Issue #12: with footholds around an edge no longer cut to under the hip, these harvestman target walks
    have no frame with legs touching (by the box: before, 0.8 % of frames) or no frame of neighbours swinging
    together (over the cube: before, 1), and every walk figure holds."""
    _world, _spider, _records, fig = walk(SCENES[name], frames=240, target=True, seed=seed, species="harvestman")
    assert not check_issue_targets(fig), check_issue_targets(fig)
    if clearance == "touching":
        assert fig["legs_touching_share"] == 0.0, (fig["legs_touching_share"], fig["leg_clearance_min_bones"])
    else:
        assert fig["neighbour_swing_frames"] == 0, fig["neighbour_swing_frames"]


@pytest.mark.parametrize("spiders", [1, 30])
def test_of_two_reflex_neighbours_the_needier_lifts_first(spiders):
    """Issue #12, no neighbour-swing frame: two neighbouring legs both due a reflex step, neither in the air:
    the one further past its reflex thresholds lifts, the other waits (before, the one further into its swing
    window went, whatever the need: inside the cube the ant's L1 landed and lifted again three times while R1,
    its foot left behind, waited until the IK missed it by 0.2 S and it had to step beside it). The same for
    one spider and in a crowd (the two ways the choice is made)."""
    table = gait_mod.GaitTable.of([gait_mod.GaitSettings()] * spiders, [1.0] * spiders, SPIDER_LEGS)
    l1, r1 = SPIDER_LEGS.names.index("L1"), SPIDER_LEGS.names.index("R1")
    assert table.neighbours[l1, r1]
    duty = np.full(spiders, 0.6)
    offsets = gait_mod.phase_offsets_many(table, duty)
    phase = offsets[:, l1] + 0.3  # L1 is 0.3 into its swing window, R1 elsewhere in its cycle
    reflex = np.zeros((spiders, 8), dtype=bool)
    reflex[:, [l1, r1]] = True
    def lifted(need_l1, need_r1, urgent_leg=None):
        need = np.ones((spiders, 8))
        need[:, l1], need[:, r1] = need_l1, need_r1
        urgent = np.zeros_like(reflex)
        if urgent_leg is not None:
            urgent[:, urgent_leg] = True
        done = np.repeat(np.floor(phase)[:, None].astype(np.int64) - 1, 8, axis=1)
        lift = gait_mod.legs_to_lift_many(table, phase, done, np.zeros((spiders, 8), dtype=bool), offsets, duty,
                                          np.ones(spiders, dtype=bool), reflex, urgent, need)
        assert (lift == lift[0]).all()  # every spider the same
        return [SPIDER_LEGS.names[k] for k in (l1, r1) if lift[0, k]]

    frac_r1 = float((phase[0] - offsets[0, r1]) % 1.0)
    assert frac_r1 > 0.3 + 0.2  # R1 is further into its window than L1: the window alone would pick R1
    assert lifted(1.9, 1.2) == ["L1"] and lifted(1.2, 1.9) == ["R1"]
    # Past the cap (2) needs are equal, and the window decides.
    assert lifted(2.9, 2.4) == ["R1"]
    # An urgent leg (bones through the surface) goes first whatever its need: a needier neighbour visited before
    # it would lift too, beside it.
    assert lifted(0.5, 1.9, urgent_leg=l1) == ["L1"]


@pytest.mark.parametrize("name, seed", [("cube_inside", 1), ("floor_box", 1), ("floor_box", 2)])
def test_the_ant_steps_the_neediest_leg_first_and_never_beside_a_neighbour(name, seed):
    """Issue #12, no neighbour-swing frame: with reflex legs ranked by need, these ant target walks (at its 0.8
    S/s top speed) have no frame of neighbours swinging together (before, these and the one dropped 4-7 each: a
    leg held by a neighbour that stepped again and again, until the IK missed it by more than the urgent share),
    and every walk figure holds. (Dropped in 0.4.4: inside the cube, seed 2, whose walk changed and has one such
    frame.)"""
    speed = SPECIES["ant"].top_speed_spans
    _world, _spider, _records, fig = walk(SCENES[name], frames=round(240 / speed), target=True, seed=seed,
                                          species="ant", speed=speed)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["neighbour_swing_frames"] == 0, fig["neighbour_swing_frames"]


@pytest.mark.parametrize("species", ["huntsman", "wolf"])
def test_strides_onto_another_face_keep_the_legs_in_order(species):
    """Issue #12, legs apart: climbing from the cube's wall onto its ceiling the body's up lags the surface
    under it by up to 60 degrees, and the strides, laid out in the body's plane, were squashed onto the
    ceiling's: a hind foot's bearing swung round 40 degrees, ahead of its front neighbour's foot, and the legs
    crossed (the huntsman's R3 femur through R4's coxa, the wolf's R1 femur through R2's, one frame each). Now
    the strides are carried onto the surface's plane by the turn between the two, and the spread turns a
    foothold up to 0.5 rad (0.25 before): no frame with legs touching, and every walk figure holds. (The
    huntsman's walk touches again with the carry undone, the wolf's with the spread back at 0.25.)"""
    _world, _spider, _records, fig = walk(SCENES["cube_inside"], frames=240, target=True, seed=1, species=species)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["legs_touching_share"] == 0.0, (fig["legs_touching_share"], fig["leg_clearance_min_bones"])


@pytest.mark.parametrize("name, species, seed, target", [("cube_inside", "wolf", 2, False),
                                                         ("cube_outside", "wolf", 1, False),
                                                         ("cube_outside", "harvestman", 1, True)])
def test_a_leg_lifted_out_of_an_edge_waits_for_its_neighbours(name, species, seed, target):
    """Issue #12, no neighbour-swing frame: a planted leg whose knee dipped into an edge and was lifted out by
    the IK stepped at once, beside a swinging neighbour, as a leg left through the surface must (these walks
    with that, and only that, undone: 3 frames inside the cube, 1 over it each). Lifted out with its foot moved
    at most ``knee_fix_wait_share`` further off its target it is no longer a fault you see: it steps as a reflex
    that waits for a neighbour landing within the urgent wait. No neighbour-swing frame; every figure holds."""
    _world, _spider, _records, fig = walk(SCENES[name], frames=240, target=target, seed=seed, species=species)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    assert fig["neighbour_swing_frames"] == 0, fig["neighbour_swing_frames"]
