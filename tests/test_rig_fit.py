"""Adopting a user's rig, in the pure core: finding its body, legs, sides, order and front; fitting its legs;
and posing its own bones so that they stand exactly where the simulation put the legs.

Rigs here are plain bone lists built as people build them (any leg count and bone count, random rolls,
armature data in any orientation under any object transform); Blender's pose evaluation is reproduced in
numpy (``pose = parent pose @ parent rest⁻¹ @ rest @ basis``) so the test checks the channels as Blender
would read them.
"""

import bpy  # noqa: F401  (mathutils needs bpy imported first)
import numpy as np
import pytest
from mathutils import Euler, Matrix, Quaternion, Vector

from arachnid_addon.sim.behaviour import PauseSettings
from arachnid_addon.sim.model import Spider, SpiderParams
from arachnid_addon.sim.rig_detect import AXES, AdoptError, RestBone, detect, name_rank, name_side
from arachnid_addon.sim.rig_fit import adopted_skeleton, creature_build
from arachnid_addon.sim.rig_pose import AdoptedPoseMapper
from arachnid_addon.sim.simulate import simulate
from arachnid_addon.sim.skeleton import leg_fk
from arachnid_addon.sim.world import World
from evaluation.metrics import check_issue_targets, to_recording, walk_figures
from tests import scenes

MODES = ("QUATERNION", "XYZ", "ZYX", "YXZ", "AXIS_ANGLE", "XZY", "ZXY", "YZX")


def _rot(axis: str, deg: float) -> np.ndarray:
    return np.array(Matrix.Rotation(np.radians(deg), 3, axis))


def creature(pairs: int, bones: int, seed: int, names: str = "dotted") -> list[dict]:
    """A creature in the canonical frame (+Y forward, +X right, +Z up, feet on z = 0, span about 1):
    a root on the ground, a body bone pointing forward, ``pairs`` leg pairs of ``bones`` bones each, in a
    vertical plane through the leg's splay direction, knees up. ``names``: 'dotted' (``leg2_c.L``),
    'tags' (``femur_fl``) or 'none' (``b17``). Bones as dicts: name, parent, head, tail, roll (radians)."""
    rng = np.random.default_rng(seed)
    out = [{"name": "root", "parent": None, "head": np.zeros(3), "tail": np.array([0.0, 0.1, 0.0])},
           {"name": "body", "parent": "root", "head": np.array([0.0, -0.08, 0.12]),
            "tail": np.array([0.0, 0.08, 0.12])}]
    splays = np.linspace(35.0, 145.0, pairs)
    tags = "fmb" if pairs == 3 else None
    for side, sx in (("L", -1.0), ("R", 1.0)):
        for p, splay in enumerate(splays):
            a = np.radians(splay)
            d = np.array([sx * np.sin(a), np.cos(a), 0.0])
            hip = np.array([0.0, 0.0, 0.12]) + 0.04 * d
            reach = 0.42 + 0.04 * rng.uniform(-1, 1)
            # A knee-up chain: rising, then falling to the ground at the foot.
            t = np.linspace(0.0, 1.0, bones + 1)
            horiz = 0.04 + reach * (0.15 + 0.85 * t) * (t > 0) + 0.0
            horiz[0] = 0.04
            height = 0.12 + 0.08 * np.sin(np.pi * np.minimum(t * 1.4, 1.0)) - 0.12 * t ** 1.5
            height[-1] = 0.0
            pts = [np.array([d[0] * h, d[1] * h, z]) for h, z in zip(horiz, height, strict=True)]
            pts[0] = hip
            parent = "body"
            for k in range(bones):
                if names == "dotted":
                    name = f"leg{p + 1}_{'abcdefgh'[k]}.{side}"
                elif names == "tags":
                    name = f"seg{k}_{(tags or 'fmb')[min(p, 2)] if tags else p}{side.lower()}"
                else:
                    name = f"b{len(out)}"
                out.append({"name": name, "parent": parent, "head": pts[k], "tail": pts[k + 1],
                            "roll": rng.uniform(-np.pi, np.pi)})
                parent = name
    return out


def rest_bones(design: list[dict], data_rot: np.ndarray, data_scale: float) -> list[RestBone]:
    """The design's bones as armature data: rotated by ``data_rot`` (3, 3) and divided by ``data_scale``."""
    out = []
    for b in design:
        head, tail = data_rot @ b["head"] / data_scale, data_rot @ b["tail"] / data_scale
        y = (tail - head) / np.linalg.norm(tail - head)
        ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        z = ref - (ref @ y) * y
        z = np.array(Matrix.Rotation(b.get("roll", 0.0), 3, Vector(y)) @ Vector(z / np.linalg.norm(z)))
        out.append(RestBone(b["name"], b["parent"], head, tail, z))
    return out


def rest_matrix(b: RestBone) -> np.ndarray:
    y = (b.tail - b.head) / b.length
    z = b.z_axis - (b.z_axis @ y) * y
    z /= np.linalg.norm(z)
    m = np.eye(4)
    m[:3, :3] = np.stack([np.cross(y, z), y, z], -1)
    m[:3, 3] = b.head
    return m


def pose_tips(bones: list[RestBone], channels: list, frame: int, rig_matrix: np.ndarray, legs) -> np.ndarray:
    """World foot tips (L, 3) at ``frame`` of the rig posed by ``channels``, evaluated as Blender does."""
    by = {b.name: b for b in bones}
    basis = {b.name: {"loc": np.zeros(3), "rot": {}} for b in bones}
    for path, index, values in channels:
        name = path.split('"')[1]
        prop = path.rsplit(".", 1)[1]
        if prop == "location":
            basis[name]["loc"][index] = values[frame]
        else:
            basis[name]["rot"].setdefault(prop, [0.0] * (4 if prop != "rotation_euler" else 3))[index] = values[frame]
    modes = MODES_OF

    def basis_matrix(name):
        m = np.eye(4)
        rot = basis[name]["rot"]
        if "rotation_quaternion" in rot:
            m[:3, :3] = np.array(Quaternion(rot["rotation_quaternion"]).normalized().to_matrix())
        elif "rotation_axis_angle" in rot:
            a = rot["rotation_axis_angle"]
            m[:3, :3] = np.array(Matrix.Rotation(a[0], 3, Vector(a[1:])))
        elif "rotation_euler" in rot:
            m[:3, :3] = np.array(Euler(rot["rotation_euler"], modes[name]).to_matrix())
        m[:3, 3] = basis[name]["loc"]
        return m

    posed = {}

    def pose(name):
        if name not in posed:
            b = by[name]
            local = rest_matrix(b) @ basis_matrix(name)
            if b.parent is not None:
                local = pose(b.parent) @ np.linalg.inv(rest_matrix(by[b.parent])) @ local
            posed[name] = local
        return posed[name]

    tips = []
    for leg in legs:
        m = pose(leg.bones[-1])
        tips.append((rig_matrix @ m @ np.array([0.0, by[leg.bones[-1]].length, 0.0, 1.0]))[:3])
    return np.array(tips)


MODES_OF: dict[str, str] = {}

# (data rotation, the forward axis it makes in armature space): facing +Y, -Y (Blender's front), and a
# Y-up FBX import (+Z forward in the data, the object turned 90 degrees about X).
ORIENTATIONS = [(np.eye(3), "POS_Y"), (_rot("Z", 180.0), "NEG_Y"), (_rot("X", -90.0), "NEG_Z"),
                (_rot("Z", 90.0), "NEG_X")]


@pytest.mark.parametrize(("pairs", "bones", "seed", "names", "orient"), [
    (4, 4, 1, "dotted", 1), (3, 3, 2, "tags", 0), (4, 5, 3, "dotted", 2), (5, 2, 4, "none", 3),
    (2, 6, 5, "dotted", 0), (3, 4, 6, "none", 1)])
def test_an_adopted_rig_is_found_and_its_bones_stand_where_the_walk_puts_the_legs(pairs, bones, seed, names, orient):
    """Any leg and bone count, any names, any orientation of the armature data and object: the body bone,
    every leg (L1..Ln front to back, then R1..Rn) and the forward axis are found; the fitted legs reproduce
    the rest chain; and the rig's own bones, posed by the bake's channels in every rotation mode, put each
    foot tip where the simulation put it, on every frame of a walk (to 1e-6 S)."""
    data_rot, axis = ORIENTATIONS[orient]
    scale = [1.0, 0.01, 2.5, 1.0, 0.3, 1.0][seed - 1]
    design = creature(pairs, bones, seed, names)
    bones_list = rest_bones(design, data_rot, scale)
    rig_matrix = np.eye(4)
    rig_matrix[:3, :3] = _rot("Z", 30.0 * seed) @ data_rot.T * scale
    rig_matrix[:3, 3] = (0.2, -0.1, 0.0)
    up_hint = np.linalg.solve(rig_matrix[:3, :3], [0.0, 0.0, 1.0])
    found = detect(bones_list, up_hint)
    assert found.body_bone == "body"
    assert found.forward_axis == axis
    legs = [b for b in design if b["parent"] == "body"]
    want_left = [b["name"] for b in legs[:pairs]]
    want_right = [b["name"] for b in legs[pairs:]]
    assert [leg.bones[0] for leg in found.legs] == want_left + want_right
    assert all(len(leg.bones) == bones for leg in found.legs)

    build = creature_build(found, bones_list)
    skel = adopted_skeleton(build, scale)
    joints, _f = leg_fk(skel.hips, skel.mounts, skel.lengths, skel.rest_angles)
    np.testing.assert_allclose(joints, np.array([leg.points for leg in build.legs]) * scale, atol=1e-9 * scale)
    assert build.span * scale == pytest.approx(_span(design), rel=1e-9)

    span = build.span * scale
    world_scene = scenes.plane(span)
    world = World.build(world_scene.vertices, world_scene.triangles)
    params = SpiderParams(span=span, speed=0.8 * span, seed=seed, creature=build, pause=PauseSettings(enabled=False))
    records = simulate(world, [Spider(params)], [world_scene.start], 72, 24.0)[0]
    fig = walk_figures(to_recording(records, span, 24.0), world.surface.bvh)
    assert not check_issue_targets(fig), check_issue_targets(fig)
    MODES_OF.clear()
    MODES_OF.update({b.name: MODES[i % len(MODES)] for i, b in enumerate(bones_list)})
    spider = Spider(params)
    mapper = AdoptedPoseMapper(spider.skeleton, build, rig_matrix, {b.name: rest_matrix(b) for b in bones_list},
                               MODES_OF, rest=spider.rig_skeleton)
    channels = mapper.bake(records)
    for prop in ("rotation_quaternion", "rotation_euler", "rotation_axis_angle"):
        assert any(path.endswith(prop) for path, _i, _v in channels), f"no {prop} channel"
    for f in (0, 17, 40, 71):
        tips = pose_tips(bones_list, channels, f, rig_matrix, found.legs)
        np.testing.assert_allclose(tips, records[f].leg_joints[:, -1], atol=1e-6 * span)


def _span(design) -> float:
    tips = np.array([b["tail"] for b in design if b["tail"][2] == 0.0 and b["parent"] not in (None,)])
    return float(np.max(np.linalg.norm(tips[:, None] - tips[None], axis=-1)))


@pytest.mark.parametrize(("name", "side", "rank"), [
    ("leg1_a.L", 0, 1.0), ("Leg_3.R", 1, 3.0), ("femur_fl", 0, 0.0), ("tibia_br", 1, 2.0), ("coxa_ml", 0, 1.0),
    ("LeftFrontLeg", 0, 0.0), ("RightHindLeg2", 1, 2.0), ("L2.tibia", 0, 2.0), ("R4.tarsus", 1, 4.0),
    ("b17", None, None), ("Bone.017", None, None), ("thigh_rf", 1, 0.0), ("leg_hind_l", 0, 2.0)])
def test_leg_names_tell_their_side_and_place(name, side, rank):
    assert name_side(name) == side
    assert name_rank(name) == rank


def _bones(design):
    return rest_bones(design, np.eye(3), 1.0)


def test_refusals_name_the_bones_involved():
    """Fewer than two pairs, a leg without a partner, a one-bone leg, a leg of seven bones, a body bone
    inside a leg: each refused with the bones named."""
    up = np.array([0.0, 0.0, 1.0])
    one_pair = creature(1, 3, 1)
    with pytest.raises(AdoptError, match="1 leg pair.*leg1_a"):
        detect(_bones(one_pair), up)
    seven = [b for b in creature(4, 3, 1) if not b["name"].startswith("leg3_") or not b["name"].endswith(".R")]
    with pytest.raises(AdoptError, match=r"left leg leg3_a\.L has no partner"):
        detect(_bones(seven), up)
    stub = creature(3, 3, 1)
    stub = [b for b in stub if b["name"] not in ("leg2_b.L", "leg2_c.L")]
    with pytest.raises(AdoptError, match=r"leg2_a\.L is a single bone"):
        detect(_bones(stub), up)
    long = creature(2, 7, 1)
    with pytest.raises(AdoptError, match=r"leg1_a\.L > .* has 7 bones"):
        detect(_bones(long), up)
    with pytest.raises(AdoptError, match=r"body bone 'leg2_b\.R' is inside the leg chain leg2_a\.R > leg2_b\.R"):
        detect(_bones(creature(4, 4, 1)), up, body_bone="leg2_b.R")
    with pytest.raises(AdoptError, match="no bone 'spine'"):
        detect(_bones(creature(4, 4, 1)), up, body_bone="spine")


def test_a_forward_axis_set_by_the_user_decides_the_sides():
    """With the forward axis given, legs are sided by where they stand, whatever their names say."""
    design = creature(4, 3, 2, names="none")
    found = detect(_bones(design), np.array([0.0, 0.0, 1.0]), forward_axis="NEG_Y")
    assert found.forward_axis == "NEG_Y"
    # Facing -Y, the creature's left is +X: the design's right legs (x > 0) become its left ones.
    for leg in found.legs[:4]:
        assert next(b for b in design if b["name"] == leg.bones[0])["tail"][0] > 0
    assert set(AXES) >= {found.forward_axis}


def test_a_hip_that_locks_two_axes_is_a_hinge_and_only_turns_about_its_free_axis():
    """A hip bone whose pose channels lock X and Z (free about its own Y: it rolls the leg) walks with the
    hip's other two angles held at rest."""
    design = creature(3, 3, 3)
    bones_list = []
    for b in _bones(design):
        locked = (True, False, True) if b.parent == "body" else (False, False, False)
        bones_list.append(RestBone(b.name, b.parent, b.head, b.tail, b.z_axis, locked))
    build = creature_build(detect(bones_list, np.array([0.0, 0.0, 1.0])), bones_list)
    assert all(leg.hip_free == (False, False, True) for leg in build.legs)
    skel = adopted_skeleton(build, 1.0)
    np.testing.assert_array_equal(skel.joint_min[:, :2], skel.joint_max[:, :2])
    sc = scenes.noise_terrain(build.span)
    world = World.build(sc.vertices, sc.triangles)
    params = SpiderParams(span=build.span, speed=0.5 * build.span, seed=1, creature=build)
    records = simulate(world, [Spider(params)], [sc.start], 48, 24.0)[0]
    angles = np.array([r.angles for r in records])
    np.testing.assert_allclose(angles[:, :, :2], np.broadcast_to(skel.rest_angles[:, :2], angles[:, :, :2].shape),
                               atol=1e-12)
    assert np.ptp(angles[:, :, 2]) > 1e-3, "the free roll never moved"


def test_anatomical_crab_leg_names_are_legs():
    """Words match whole unless long: 'propodus' and 'merus' are crab leg segments, not a 'prop'."""
    design = creature(4, 3, 4)
    for b in design:
        if b["name"].startswith("leg"):
            pair, seg_side = b["name"][3], b["name"].split("_")[1]
            b["name"] = f"{('merus', 'carpus', 'propodus')['abc'.index(seg_side[0])]}_{pair}.{seg_side[-1]}"
    for b, parent in zip(design, [None] + [d["name"] for d in design[:-1]], strict=True):
        if b["parent"] not in (None, "root", "body"):
            b["parent"] = parent
    found = detect(_bones(design), np.array([0.0, 0.0, 1.0]))
    assert found.body_bone == "body" and len(found.legs) == 8


def test_legs_named_for_another_forward_axis_are_refused_until_detected_again():
    """The user flips Forward in the sidebar: the legs named L now stand on the right; the walk refuses
    (naming them) rather than key contact_L1 on a right leg."""
    from arachnid_addon.sim.rig_detect import mapped

    bones = _bones(creature(4, 3, 1))
    found = detect(bones, np.array([0.0, 0.0, 1.0]))
    assert mapped(found.body_bone, list(found.legs), bones, np.array([0.0, 0.0, 1.0]), found.forward_axis)
    flipped = {"POS_Y": "NEG_Y", "NEG_Y": "POS_Y"}[found.forward_axis]
    with pytest.raises(AdoptError, match="L1, L2, L3, L4, R1, R2, R3, R4 stand on the other side.*Detect"):
        mapped(found.body_bone, list(found.legs), bones, np.array([0.0, 0.0, 1.0]), flipped)
    shared = [found.legs[0], type(found.legs[1])(found.legs[1].name, found.legs[0].bones)] + list(found.legs[2:])
    with pytest.raises(AdoptError, match="is in leg L1 and in leg L2"):
        mapped(found.body_bone, shared, bones, np.array([0.0, 0.0, 1.0]), found.forward_axis)


def test_a_hind_foot_just_past_the_rear_midline_bears_past_half_a_turn():
    """Bearings are measured within half a turn of the leg's rest bearing: a right hind foot 5 degrees past
    straight back bears 185 degrees (not -175), so spreading it from its neighbour turns it the right way."""
    from arachnid_addon.sim.stepping import _bearing

    right, forward = Vector((1.0, 0.0, 0.0)), Vector((0.0, 1.0, 0.0))
    behind = Vector((-np.sin(np.radians(5.0)), -np.cos(np.radians(5.0)), 0.0))
    assert np.degrees(_bearing(1.0, behind, right, forward, np.radians(146.0))) == pytest.approx(185.0)
    across = Vector((-np.sin(np.radians(5.0)), np.cos(np.radians(5.0)), 0.0))  # a front foot just across the nose
    assert np.degrees(_bearing(1.0, across, right, forward, np.radians(38.0))) == pytest.approx(-5.0)
