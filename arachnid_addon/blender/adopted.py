"""The user's own rig as a walker: reading its rest bones and its skin, adopting it (``rig.arachnid`` filled
from what ``sim.rig_detect`` finds and ``sim.skin_radii`` measures), and the creature and pose mapping a walk of
it uses.

Reads the rig; only :func:`adopt` writes, and only ``rig.arachnid``.
"""

from __future__ import annotations

import math

import bpy
import numpy as np

from ..sim.rig_detect import AdoptError, Adoption, LegChain, RestBone, detect, mapped
from ..sim.rig_fit import CreatureBuild, LegRanges, creature_build, default_ranges
from ..sim.rig_pose import AdoptedPoseMapper, posed_bones
from ..sim.skin_radii import bone_radii
from . import scene_io  # a module import: scene_io imports this module too

#: Constraint types on a mapped bone that set its rotation or location, fighting the bake's keys.
FIGHTING_CONSTRAINTS = {"IK", "COPY_ROTATION", "COPY_LOCATION", "COPY_TRANSFORMS", "DAMPED_TRACK", "TRACK_TO",
                        "LOCKED_TRACK", "STRETCH_TO", "CHILD_OF", "TRANSFORMATION", "ARMATURE", "ACTION",
                        "SPLINE_IK", "FLOOR", "CLAMP_TO", "FOLLOW_PATH", "PIVOT", "SHRINKWRAP", "LIMIT_ROTATION",
                        "LIMIT_LOCATION", "LIMIT_DISTANCE"}


def is_adopted(rig) -> bool:
    return bool(rig.arachnid.adopted)


def rest_bones(rig) -> list[RestBone]:
    """Every bone of ``rig`` in its rest pose, armature space, with its pose channels' rotation locks."""
    out = []
    pose = rig.pose.bones
    for bone in rig.data.bones:
        m = np.array(bone.matrix_local, dtype=np.float64)
        pb = pose.get(bone.name)
        locked = tuple(bool(v) for v in pb.lock_rotation) if pb is not None else (False, False, False)
        out.append(RestBone(bone.name, bone.parent.name if bone.parent else None, np.array(bone.head_local),
                            np.array(bone.tail_local), m[:3, 2].copy(), locked))
    return out


def up_hint(rig) -> np.ndarray:
    """World up (+Z) in ``rig``'s armature space, unit (3,); raises InputError for a rig whose transform
    has no inverse (a zero scale: it has no armature space to walk in)."""
    m = np.array(rig.matrix_world, dtype=np.float64)[:3, :3]
    try:
        up = np.linalg.solve(m, np.array([0.0, 0.0, 1.0]))
    except np.linalg.LinAlgError as exc:
        raise scene_io.InputError(f"{rig.name}: its transform has a zero scale; set its scale (Object "
                                  "Properties > Transform) before adopting it") from exc
    return up / np.linalg.norm(up)


def leg_chain(rig, leg) -> tuple[str, ...]:
    """The bones of ``leg`` (an item of ``rig.arachnid.legs``) from its root bone down to its tip bone."""
    bones = rig.data.bones
    for attr in ("root_bone", "tip_bone"):
        if bones.get(getattr(leg, attr)) is None:
            what = "first" if attr == "root_bone" else "last"
            raise scene_io.InputError(f"{rig.name}: leg {leg.name}'s {what} bone '{getattr(leg, attr)}' is not in the "
                             "armature; pick it again in the sidebar or press Detect")
    chain, bone = [], bones[leg.tip_bone]
    while bone is not None and bone.name != leg.root_bone:
        chain.append(bone.name)
        bone = bone.parent
    if bone is None:
        raise scene_io.InputError(f"{rig.name}: leg {leg.name}'s last bone '{leg.tip_bone}' is not below its "
                                  f"first bone '{leg.root_bone}'")
    chain.append(bone.name)
    return tuple(reversed(chain))


def skins(rig) -> list:
    """The meshes ``rig`` deforms: mesh objects with an Armature modifier on ``rig`` that uses vertex groups."""
    return [obj for obj in bpy.data.objects if obj.type == "MESH" and any(
        m.type == "ARMATURE" and m.object == rig and m.use_vertex_groups for m in obj.modifiers)]


def skin_bone_radii(rig, names: list[str]) -> dict[str, float]:
    """The skin radius (armature units) of each bone of ``names`` that drives vertices of ``rig``'s skins
    (:func:`skins`), measured in the rest pose by :func:`..sim.skin_radii.bone_radii`; a vertex belongs to the
    deforming bone whose vertex group gives it the largest weight. Bones that drive none are left out."""
    bones = rig.data.bones
    index = {name: i for i, name in enumerate(names)}
    deforming = {b.name for b in bones if b.use_deform}
    heads = np.array([bones[n].head_local for n in names], dtype=np.float64).reshape(-1, 3)
    tails = np.array([bones[n].tail_local for n in names], dtype=np.float64).reshape(-1, 3)
    rig_inv = np.linalg.inv(np.array(rig.matrix_world, dtype=np.float64))  # (invertible: adopt checked, up_hint)
    points, owners = [], []
    for skin in skins(rig):
        verts = skin.data.vertices
        co = np.empty(len(verts) * 3)
        verts.foreach_get("co", co)
        to_armature = rig_inv @ np.array(skin.matrix_world, dtype=np.float64)
        points.append(co.reshape(-1, 3) @ to_armature[:3, :3].T + to_armature[:3, 3])
        group_bone = [index.get(g.name, -1) if g.name in deforming else None for g in skin.vertex_groups]
        owner = np.full(len(verts), -1)
        for v in verts:
            best = 0.0
            for g in v.groups:
                bone = group_bone[g.group] if g.group < len(group_bone) else None
                if bone is not None and g.weight > best:
                    best, owner[v.index] = g.weight, bone
        owners.append(owner)
    if not points:
        return {}
    radii = bone_radii(np.concatenate(points), np.concatenate(owners), heads, tails)
    return {name: float(r) for name, r in zip(names, radii, strict=True) if np.isfinite(r)}


def adoption_of(rig) -> Adoption:
    """What ``rig.arachnid`` says of the adopted rig (body bone, legs, forward axis), checked."""
    s = rig.arachnid
    legs = [LegChain(leg.name, leg_chain(rig, leg)) for leg in s.legs]
    try:
        found = mapped(s.body_bone, legs, rest_bones(rig), up_hint(rig), s.forward_axis)
    except AdoptError as exc:
        raise scene_io.InputError(f"{rig.name}: {exc}") from exc
    _check_bones(rig, found)
    return found


def _check_bones(rig, found: Adoption) -> None:
    """Raises InputError for bones the walk cannot key as it moves them: a body bone connected to its parent
    (Blender ignores its location), bones that do not inherit their parent's rotation or scale."""
    bones = rig.data.bones
    body = bones[found.body_bone]
    if body.use_connect and body.parent is not None:
        raise scene_io.InputError(f"{rig.name}: the body bone '{body.name}' is connected to its parent "
                                  f"'{body.parent.name}', so its location cannot be keyed; disconnect it (Edit Mode, "
                                  "Armature > Parent > Disconnect Bone) or choose another body bone")
    names = [found.body_bone, *(n for leg in found.legs for n in leg.bones)]
    loose = [n for n in names if not bones[n].use_inherit_rotation or bones[n].inherit_scale != "FULL"]
    if loose:
        raise scene_io.InputError(f"{rig.name}: the bone{'s' * (len(loose) > 1)} {', '.join(loose[:6])} do not "
                                  "inherit their parent's rotation and scale (Bone properties > Relations); the "
                                  "walk keys each bone relative to its parent: turn Inherit Rotation on, Scale Full")


def creature_of(rig) -> CreatureBuild:
    """The creature a walk of adopted ``rig`` runs on, from its settings and its rest bones."""
    adoption = adoption_of(rig)
    ranges, hinges = {}, {}
    for leg, chain in zip(rig.arachnid.legs, adoption.legs, strict=True):
        base = default_ranges(len(chain.bones))  # the hip's roll range is not a setting
        ranges[leg.name] = LegRanges(hip_deg=math.degrees(leg.hip_range), knee_deg=math.degrees(leg.knee_range),
                                     hip_roll_deg=base.hip_roll_deg)
        hinges[leg.name] = leg.hip_hinge
    s = rig.arachnid
    if s.abdomen_bone and (rig.data.bones.get(s.abdomen_bone) is None or s.abdomen_bone in
                           {s.body_bone, *(n for leg in adoption.legs for n in leg.bones)}):
        raise scene_io.InputError(f"{rig.name}: the abdomen bone '{s.abdomen_bone}' is not in the armature or is "
                                  "the body or a leg bone; pick another or clear it")
    radii = {item.name: item.radius for item in s.bone_radii}
    return creature_build(adoption, rest_bones(rig), ranges, hinges, abdomen_bone=s.abdomen_bone, bone_radii=radii)


def adopt(rig, body_bone: str = "", forward_axis: str = "") -> Adoption:
    """Find ``rig``'s body, legs and forward axis (the user's ``body_bone`` / ``forward_axis`` where given),
    measure its leg bones' skin radii, and set up ``rig.arachnid`` for them; raises InputError (nothing
    changed) when the rig cannot walk."""
    bones = rest_bones(rig)
    try:
        found = detect(bones, up_hint(rig), body_bone, forward_axis)
        build = creature_build(found, bones)
    except AdoptError as exc:
        raise scene_io.InputError(f"{rig.name}: {exc}") from exc
    _check_bones(rig, found)
    radii = skin_bone_radii(rig, [n for leg in found.legs for n in leg.bones])
    s = rig.arachnid
    s.is_spider = True
    s.adopted = True
    s.body_bone = found.body_bone
    s.forward_axis = found.forward_axis
    s.abdomen_bone = build.abdomen_bone
    s.span = build.span
    s.legs.clear()
    for leg, fitted in zip(found.legs, build.legs, strict=True):
        item = s.legs.add()
        item.name, item.root_bone, item.tip_bone = leg.name, leg.bones[0], leg.bones[-1]
        ranges = default_ranges(len(leg.bones))
        item.hip_range = math.radians(ranges.hip_deg)
        item.knee_range = math.radians(ranges.knee_deg)
        item.hip_hinge = sum(fitted.hip_free) == 1
    s.bone_radii.clear()
    for name, radius in radii.items():
        item = s.bone_radii.add()
        item.name, item.radius = name, radius
    return found


def fighting_constraints(rig, creature: CreatureBuild) -> list[str]:
    """'bone: constraint' for each enabled constraint on a bone the walk keys that would override the keys."""
    names = posed_bones(creature)
    out = []
    for name in names:
        pb = rig.pose.bones.get(name)
        for con in pb.constraints if pb is not None else ():
            if con.type in FIGHTING_CONSTRAINTS and not con.mute and con.influence > 0.0:
                out.append(f"{name}: {con.name}")
    return out


def mapper_for(rig, spider) -> AdoptedPoseMapper:
    """The pose mapping of a walk of ``spider`` (built from ``rig``'s creature) onto ``rig``'s own bones."""
    creature = spider.params.creature
    names = posed_bones(creature)
    bones, pose = rig.data.bones, rig.pose.bones
    rests = {n: np.array(bones[n].matrix_local, dtype=np.float64) for n in names}
    modes = {n: pose[n].rotation_mode for n in names}
    # The body bone's parent (a root the walk does not key) is where the user posed it, not at rest.
    parent = bones[creature.body_bone].parent
    offset = None
    if parent is not None:
        offset = np.array(pose[parent.name].matrix, dtype=np.float64) @ np.linalg.inv(
            np.array(parent.matrix_local, dtype=np.float64))
    return AdoptedPoseMapper(spider.skeleton, creature, np.array(rig.matrix_world, dtype=np.float64), rests, modes,
                             rest=spider.rig_skeleton, parent_offset=offset)


def start_pose(rig, creature: CreatureBuild) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the creature of adopted ``rig`` stands in world space: its body frame's origin (3,), forward
    (3,) and up (3,)."""
    m = np.array(rig.matrix_world, dtype=np.float64)
    axes = np.array(creature.axes)
    origin = m[:3, :3] @ np.array(creature.origin) + m[:3, 3]
    fwd, up = m[:3, :3] @ axes[1], m[:3, :3] @ axes[2]
    return origin, fwd / np.linalg.norm(fwd), up / np.linalg.norm(up)
