"""Rigs built the way people build them: edit bones made by a script (or an FBX import), a skinned mesh.

Nothing here uses Arachnid: these are the user's own armatures that ``bpy.ops.arachnid.rig_adopt()`` has to
make sense of. Every builder takes ``(name, span_m, location)`` and returns ``(armature_obj, mesh_obj)``:

* :func:`spider8` - eight legs of four bones, facing -Y (Blender's front view), ``.L`` legs on +X.
* :func:`insect6` - six legs of three bones, facing +Y, a rolled thorax with a head and an abdomen.
* :func:`spider8_fbx` - :func:`spider8` as an FBX import in centimetres leaves it: armature data Y-up in cm,
  under an object rotated 90 degrees about X and scaled 0.01, so in world it stands exactly as :func:`spider8`.
* :func:`crab10` - ten sideways legs of two bones, facing +X, with names that say nothing.

Each creature is designed in a *canonical* frame (forward +Y, right +X, up +Z, feet on z = 0) in design units,
then scaled so its leg span (the largest distance between two foot tips, standing) is ``span_m``, then turned
to face its own way. The skin is a spindle per leg bone (its tail apex lies exactly on the bone's tail, so a
foot's vertex group has a vertex on the foot tip) and ellipsoid blobs for the body parts, every vertex
weighted 1 to one bone, through an Armature modifier.

:data:`EXPECTED` holds what an adoption should find for each builder: the body bone, the forward axis in
armature space, and per leg ``L1..Ln`` / ``R1..Rn`` (front to back) its first and last bone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix, Vector

__all__ = ["EXPECTED", "spider8", "insect6", "spider8_fbx", "crab10", "biped", "BUILDERS", "foot_tips", "leg_span",
           "foot_vertices", "skin_errors"]


@dataclass
class BoneDesign:
    """One bone in the canonical design frame (design units).

    ``z_axis`` fixes the roll (the bone's local Z is aligned to it); otherwise ``roll`` (radians) is set
    directly. ``radius`` > 0 gives the bone a spindle of skin; ``blobs`` are ellipsoids ``(centre, semi-axes)``
    of skin weighted to this bone.
    """

    name: str
    head: np.ndarray
    tail: np.ndarray
    parent: str | None = None
    connect: bool = False
    z_axis: np.ndarray | None = None
    roll: float = 0.0
    mode: str = "QUATERNION"
    radius: float = 0.0
    blobs: tuple = ()


def _v(*xyz) -> np.ndarray:
    return np.array(xyz, dtype=np.float64)


def _rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _leg(hip: np.ndarray, splay_deg: float, side: int, profile, k: float) -> list[np.ndarray]:
    """Joint points hip..foot of a leg in the vertical plane ``splay_deg`` from forward (canonical frame).

    ``side`` -1 left (-X), +1 right (+X); ``profile`` lists (radial distance, height) per joint after the hip,
    the last one on the ground (height 0); radial distances are scaled by ``k``.
    """
    a = math.radians(splay_deg)
    direction = _v(side * math.sin(a), math.cos(a), 0.0)
    points = [hip.copy()]
    for r, z in profile:
        p = hip + k * r * direction
        p[2] = z
        points.append(p)
    return points


def _random_z(rng: np.random.Generator, head: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """A random unit vector square to the bone: a random roll."""
    axis = (tail - head) / np.linalg.norm(tail - head)
    while True:
        z = rng.normal(size=3)
        z -= z.dot(axis) * axis
        if np.linalg.norm(z) > 0.1:
            return z / np.linalg.norm(z)


# --------------------------------------------------------------------------------------------------------------
# The creatures, canonical frame (forward +Y, right +X, up +Z), design units (about 1 = leg span)

SPIDER_SPLAY = (35.0, 75.0, 112.0, 150.0)  # front legs reach forward, back legs backward
SPIDER_REACH = (1.0, 1.08, 0.92, 1.02)
SPIDER_H = 0.09  # hip height


def spider8_leg_names(pair: int, side: str) -> list[str]:
    """``leg<pair>_a.<side>`` .. ``leg<pair>_d.<side>``, pair 1 = front, side 'L' or 'R'."""
    return [f"leg{pair}_{s}.{side}" for s in "abcd"]


def _spider_design(seed: int) -> list[BoneDesign]:
    """The eight-legged spider, canonical frame. Left legs (``.L``) are on -X here, +X once it faces -Y."""
    rng = np.random.default_rng(seed)
    h = SPIDER_H
    up = _v(0, 0, 1)
    bones = [
        BoneDesign("root", _v(0, 0, 0), _v(0, -0.12, 0), z_axis=up),  # on the ground, pointing backward
        BoneDesign("body", _v(0, -0.02, h), _v(0, 0.1, h), parent="root", z_axis=up,
                   blobs=((_v(0, 0.04, h + 0.005), _v(0.058, 0.065, 0.036)),  # cephalothorax
                          (_v(0, -0.1, h + 0.012), _v(0.056, 0.088, 0.046)))),  # abdomen (no bone of its own)
    ]
    profile = ((0.05, h + 0.03), (0.19, h + 0.14), (0.34, h + 0.065), (0.46, 0.0))
    radii = (0.014, 0.013, 0.010, 0.006)
    for side_name, side in (("L", -1), ("R", 1)):
        for p, (splay, reach) in enumerate(zip(SPIDER_SPLAY, SPIDER_REACH, strict=True), start=1):
            a = math.radians(splay)
            hip = _v(side * 0.05 * math.sin(a), 0.04 + 0.055 * math.cos(a), h)
            pts = _leg(hip, splay, side, profile, reach)
            names = spider8_leg_names(p, side_name)
            for i, name in enumerate(names):
                bones.append(BoneDesign(
                    name, pts[i], pts[i + 1], parent="body" if i == 0 else names[i - 1],
                    # the third leg pair is chained without "connected" (as many imported rigs are)
                    connect=i > 0 and p != 3, z_axis=_random_z(rng, pts[i], pts[i + 1]), radius=radii[i]))
    return bones


INSECT_SPLAY = (40.0, 90.0, 140.0)
INSECT_REACH = (0.9, 1.0, 1.15)
INSECT_H = 0.1
INSECT_TAGS = ("f", "m", "b")  # front, middle, back


def _insect_design() -> list[BoneDesign]:
    """The insect, canonical frame (it faces +Y, right legs ``_?r`` on +X). Thorax rolled 90 degrees."""
    h = INSECT_H
    bones = [
        BoneDesign("thorax", _v(0, -0.05, h), _v(0, 0.05, h), roll=math.pi / 2, mode="XYZ",
                   blobs=((_v(0, 0, h), _v(0.032, 0.062, 0.032)),)),
        BoneDesign("head", _v(0, 0.05, h), _v(0, 0.12, h + 0.015), parent="thorax", connect=True,
                   blobs=((_v(0, 0.09, h + 0.01), _v(0.034, 0.04, 0.03)),)),
        BoneDesign("abdomen", _v(0, -0.06, h), _v(0, -0.26, h + 0.03), parent="thorax",
                   blobs=((_v(0, -0.16, h + 0.02), _v(0.05, 0.1, 0.045)),)),
    ]
    profile = ((0.04, h - 0.015), (0.2, h + 0.1), (0.42, 0.0))
    radii = (0.012, 0.010, 0.006)
    for side_name, side in (("l", -1), ("r", 1)):
        for tag, y, splay, reach in zip(INSECT_TAGS, (0.035, 0.0, -0.035), INSECT_SPLAY, INSECT_REACH, strict=True):
            hip = _v(side * 0.025, y, h - 0.01)
            pts = _leg(hip, splay, side, profile, reach)
            names = [f"{seg}_{tag}{side_name}" for seg in ("coxa", "femur", "tibia")]
            for i, name in enumerate(names):
                bones.append(BoneDesign(
                    name, pts[i], pts[i + 1], parent="thorax" if i == 0 else names[i - 1],
                    connect=i > 0 and not (tag == "m" and i == 2),  # the middle tibiae are not connected
                    mode="YXZ" if i == 0 else "XYZ", radius=radii[i]))
    return bones


CRAB_SPLAY = (55.0, 72.0, 90.0, 108.0, 125.0)
CRAB_REACH = (0.8, 1.0, 1.05, 1.0, 0.9)  # the front pair is the shortest
CRAB_H = 0.08
#: Which leg (side, pair 1 = front) gets the bones ``b{2k}``, ``b{2k+1}``: a scramble, so the names say nothing.
CRAB_LEGS = (("R", 3), ("L", 1), ("L", 4), ("R", 5), ("R", 1), ("L", 3), ("R", 2), ("L", 5), ("L", 2), ("R", 4))


def crab10_leg_bones(side: str, pair: int) -> tuple[str, str]:
    """(first, last) bone of the crab's leg; in odd-numbered legs of the scramble the first bone has the higher
    number."""
    k = CRAB_LEGS.index((side, pair))
    return (f"b{2 * k}", f"b{2 * k + 1}") if k % 2 == 0 else (f"b{2 * k + 1}", f"b{2 * k}")


def _crab_design() -> list[BoneDesign]:
    """The crab, canonical frame (right legs on +X). It turns to face +X afterwards.

    Forward cues, all pointing the same way (nothing in the names): an ``eyes`` bone with two eye blobs at the
    front edge of the carapace; the legs fan forward in front and backward behind (splay 55..125 degrees from
    forward); the front pair is the shortest. The carapace bone itself points straight up and says nothing,
    and the carapace is wider than long, so the hips spread more across than along the body.
    """
    h = CRAB_H
    up = _v(0, 0, 1)
    bones = [
        BoneDesign("carapace", _v(0, 0, h), _v(0, 0, h + 0.08), z_axis=_v(0, -1, 0),
                   blobs=((_v(0, 0, h + 0.01), _v(0.15, 0.11, 0.05)),)),
        BoneDesign("eyes", _v(0, 0.10, h + 0.02), _v(0, 0.135, h + 0.045), parent="carapace", z_axis=up,
                   blobs=((_v(-0.028, 0.125, h + 0.045), _v(0.014, 0.014, 0.014)),
                          (_v(0.028, 0.125, h + 0.045), _v(0.014, 0.014, 0.014)))),
    ]
    profile = ((0.17, h + 0.09), (0.34, 0.0))
    legs = {}
    for side_name, side in (("L", -1), ("R", 1)):
        for p, (y, splay, reach) in enumerate(zip((0.07, 0.035, 0.0, -0.035, -0.07), CRAB_SPLAY, CRAB_REACH,
                                                  strict=True), start=1):
            hip = _v(side * 0.14 * math.sqrt(1.0 - (y / 0.11) ** 2) * 0.9, y, h)
            legs[(side_name, p)] = _leg(hip, splay, side, profile, reach)
    for k, key in enumerate(CRAB_LEGS):  # bones made in the scrambled order
        pts = legs[key]
        first, last = crab10_leg_bones(*key)
        thick = 0.02 if key[1] == 1 else 0.013
        bones.append(BoneDesign(first, pts[0], pts[1], parent="carapace", z_axis=up, radius=thick,
                                mode="QUATERNION" if k % 3 else "ZXY"))
        bones.append(BoneDesign(last, pts[1], pts[2], parent=first, connect=True, z_axis=up, radius=0.009))
    return bones


# --------------------------------------------------------------------------------------------------------------
# Expected adoptions


def _expected() -> dict[str, dict]:
    spider = {"body": "body", "unmapped": ["root"],
              "legs": {f"{side}{p}": (spider8_leg_names(p, side)[0], spider8_leg_names(p, side)[-1])
                       for side in "LR" for p in range(1, 5)}}
    insect = {"body": "thorax", "forward": "POS_Y", "unmapped": ["head"],
              "legs": {f"{side.upper()}{p}": (f"coxa_{tag}{side}", f"tibia_{tag}{side}")
                       for side in "lr" for p, tag in enumerate(INSECT_TAGS, start=1)}}
    crab = {"body": "carapace", "forward": "POS_X", "unmapped": ["eyes"],
            "legs": {f"{side}{p}": crab10_leg_bones(side, p) for side in "LR" for p in range(1, 6)}}
    return {"spider8": {**spider, "forward": "NEG_Y"}, "spider8_fbx": {**spider, "forward": "POS_Z"},
            "insect6": insect, "crab10": crab}


#: Per builder name: ``body`` bone, ``forward`` axis (armature space), ``legs`` {L1: (root, tip), ...} in the
#: order L1..Ln, R1..Rn, and the ``unmapped`` bones an adoption must leave alone.
EXPECTED = _expected()


# --------------------------------------------------------------------------------------------------------------
# Building in Blender


def _spindle(head: np.ndarray, tail: np.ndarray, radius: float, n: int = 8):
    """A closed spindle along the bone: apex on the head, two rings, apex exactly on the tail."""
    axis = tail - head
    length = np.linalg.norm(axis)
    u = axis / length
    e1 = np.cross(u, (0.0, 0.0, 1.0) if abs(u[2]) < 0.9 else (1.0, 0.0, 0.0))
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    ang = 2.0 * np.pi * np.arange(n) / n
    ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
    verts = [head, *(head + 0.1 * axis + radius * ring), *(head + 0.88 * axis + 0.8 * radius * ring), tail]
    a, b, t = 1, 1 + n, 1 + 2 * n
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces.append((0, a + j, a + i))
        faces.append((a + i, a + j, b + j, b + i))
        faces.append((b + i, b + j, t))
    return np.array(verts), faces


def _ellipsoid(centre: np.ndarray, semi: np.ndarray, segments: int = 16, rings: int = 8):
    theta = np.pi * np.arange(1, rings) / rings
    phi = 2.0 * np.pi * np.arange(segments) / segments
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    verts = np.concatenate([[(0, 0, 1)], unit, [(0, 0, -1)]]) * semi + centre
    last = len(verts) - 1

    def ring(r, k):
        return 1 + r * segments + k % segments

    faces = [(0, ring(0, k), ring(0, k + 1)) for k in range(segments)]
    for r in range(rings - 2):
        faces += [(ring(r, k), ring(r + 1, k), ring(r + 1, k + 1), ring(r, k + 1)) for k in range(segments)]
    faces += [(last, ring(rings - 2, k + 1), ring(rings - 2, k)) for k in range(segments)]
    return verts, faces


def foot_tips(design: list[BoneDesign]) -> np.ndarray:
    """Tails of the leg bones that no other bone continues: the foot tips (canonical design units)."""
    parents = {b.parent for b in design}
    return np.array([b.tail for b in design if b.radius > 0 and b.name not in parents])


def leg_span(tips: np.ndarray) -> float:
    """Tip-to-tip leg span: the largest distance between two foot tips."""
    d = np.linalg.norm(tips[:, None] - tips[None, :], axis=-1)
    return float(d.max())


def _skin_material(name: str, colour) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = (*colour, 1.0)
    if mat.node_tree is None:  # Blender < 5.0 makes node trees on request
        mat.use_nodes = True
    bsdf = next((n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
        bsdf.inputs["Roughness"].default_value = 0.5
    return mat


def _build(name: str, design: list[BoneDesign], span_m: float, location, facing: np.ndarray,
           data: Matrix | None = None, rotation=(0.0, 0.0, 0.0), scale: float = 1.0,
           colour=(0.1, 0.06, 0.03), modes: dict[str, str] | None = None,
           size: float | None = None) -> tuple[bpy.types.Object, bpy.types.Object]:
    """Make the armature and its skin from a canonical ``design``.

    Points go design -> scaled to ``span_m`` -> turned by ``facing`` (3x3) -> ``data`` (4x4, the armature
    data's own units and axes, e.g. an FBX import's) -> the object's ``rotation`` (Euler XYZ) and uniform
    ``scale`` at ``location``. ``size`` (metres per design unit) replaces the scaling to ``span_m``.
    """
    s = size if size is not None else span_m / leg_span(foot_tips(design))
    m = np.eye(4)
    m[:3, :3] = facing * s
    if data is not None:
        m = np.array(data) @ m
    rot = m[:3, :3] / np.cbrt(np.linalg.det(m[:3, :3]))

    def point(p):
        return Vector(m[:3, :3] @ p + m[:3, 3])

    arm = bpy.data.armatures.new(name)
    rig = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(rig)
    rig.location = tuple(location)
    rig.rotation_euler = rotation
    rig.scale = (scale, scale, scale)
    view_layer = bpy.context.view_layer
    for obj in list(view_layer.objects.selected):
        obj.select_set(False)
    view_layer.objects.active = rig
    rig.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    for b in design:
        eb = arm.edit_bones.new(b.name)
        eb.head, eb.tail = point(b.head), point(b.tail)
        if b.z_axis is not None:
            eb.align_roll(Vector(rot @ b.z_axis))
        else:
            eb.roll = b.roll
    for b in design:
        if b.parent is not None:
            eb = arm.edit_bones[b.name]
            eb.parent = arm.edit_bones[b.parent]
            eb.use_connect = b.connect
    bpy.ops.object.mode_set(mode="OBJECT")
    for b in design:
        rig.pose.bones[b.name].rotation_mode = (modes or {}).get(b.name, b.mode)

    verts, faces, groups = [], [], {}
    for b in design:
        parts = [_ellipsoid(c, r) for c, r in b.blobs]
        if b.radius > 0:
            parts.append(_spindle(b.head, b.tail, b.radius))
        for v, f in parts:
            start = sum(len(x) for x in verts)
            verts.append(v)
            faces += [tuple(i + start for i in face) for face in f]
            groups.setdefault(b.name, []).extend(range(start, start + len(v)))
    co = np.concatenate(verts)
    co = co @ m[:3, :3].T + m[:3, 3]
    mesh = bpy.data.meshes.new(f"{name}_skin")
    mesh.from_pydata(co.tolist(), [], faces)
    mesh.update()
    mesh.shade_smooth()
    mesh.materials.append(_skin_material(f"{name}_skin", colour))
    skin = bpy.data.objects.new(f"{name}_skin", mesh)
    bpy.context.scene.collection.objects.link(skin)
    skin.parent = rig
    for bone, index in groups.items():
        skin.vertex_groups.new(name=bone).add(index, 1.0, "REPLACE")
    mod = skin.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    bpy.context.view_layer.update()
    return rig, skin


SPIDER_FACING = _rot_z(180.0)  # canonical +Y forward -> -Y
CRAB_FACING = _rot_z(-90.0)  # canonical +Y forward -> +X


def spider8(name: str = "Spider8", span_m: float = 0.25, location=(0.0, 0.0, 0.0), seed: int = 8):
    """An eight-legged spider facing -Y: ``root`` on the ground, ``body`` (child of root, pointing forward) with
    legs ``leg<1..4>_<a..d>.<L|R>`` (pair 1 in front, ``.L`` on +X) parented to it, random (seeded) rolls on
    every leg bone, knees up, feet on the ground plane at rest. Leg bones after the first are connected except
    in the third pair; no leg's first bone is connected (they start off the body bone). Quaternion rotations."""
    return _build(name, _spider_design(seed), span_m, location, SPIDER_FACING)


def spider8_fbx(name: str = "Spider8FBX", span_m: float = 0.25, location=(0.0, 0.0, 0.0), seed: int = 8):
    """:func:`spider8` as imported from an FBX in centimetres: armature data Y-up in cm (world Z = data Y,
    world -Y = data +Z, so it faces data +Z), the object rotated 90 degrees about X and scaled 0.01. In world it
    stands exactly as :func:`spider8` with the same arguments. The femurs (``_b``) and the body are in
    AXIS_ANGLE mode, the coxae (``_a``) in Euler XYZ, the rest quaternion."""
    data = Matrix.Scale(100.0, 4) @ Matrix.Rotation(-math.pi / 2, 4, "X")
    design = _spider_design(seed)
    modes = {b.name: "AXIS_ANGLE" for b in design if b.name.startswith("leg") and "_b." in b.name}
    modes.update({b.name: "XYZ" for b in design if "_a." in b.name})
    modes["body"] = "AXIS_ANGLE"
    return _build(name, design, span_m, location, SPIDER_FACING, data=data, rotation=(math.pi / 2, 0.0, 0.0),
                  scale=0.01, modes=modes)


def insect6(name: str = "Insect6", span_m: float = 0.1, location=(0.0, 0.0, 0.0)):
    """A six-legged insect facing +Y: ``thorax`` (roll 90 degrees, no root bone) with ``head`` (connected, in
    front) and ``abdomen`` (behind) as children, legs ``coxa_/femur_/tibia_`` + ``fl ml bl fr mr br`` (front,
    middle, back; left on -X). Leg bones in Euler: coxae YXZ, femurs and tibiae XYZ; the thorax XYZ."""
    return _build(name, _insect_design(), span_m, location, np.eye(3), colour=(0.03, 0.03, 0.025))


def crab10(name: str = "Crab10", span_m: float = 0.3, location=(0.0, 0.0, 0.0)):
    """A crab facing +X (left legs on +Y): ``carapace`` (vertical), an ``eyes`` bone in front, ten legs of two
    bones named ``b0``..``b19`` in a scrambled order (see :data:`CRAB_LEGS`, :func:`crab10_leg_bones`), legs
    sideways with knees up. Forward comes from geometry only: see :func:`_crab_design` for its cues."""
    return _build(name, _crab_design(), span_m, location, CRAB_FACING, colour=(0.55, 0.16, 0.05))


def _biped_design() -> list[BoneDesign]:
    """A person 1.7 design units tall facing +Y (canonical): two legs to the ground, two arms hanging."""
    up = _v(0, 0, 1)
    bones = [
        BoneDesign("hips", _v(0, 0, 0.95), _v(0, 0, 1.1), z_axis=_v(0, 1, 0),
                   blobs=((_v(0, 0, 1.0), _v(0.17, 0.11, 0.12)),)),
        BoneDesign("spine", _v(0, 0, 1.1), _v(0, 0, 1.45), parent="hips", connect=True, z_axis=_v(0, 1, 0),
                   blobs=((_v(0, 0, 1.3), _v(0.19, 0.12, 0.2)),)),
        BoneDesign("head", _v(0, 0, 1.5), _v(0, 0, 1.7), parent="spine", z_axis=_v(0, 1, 0),
                   blobs=((_v(0, 0.01, 1.6), _v(0.09, 0.1, 0.11)),)),
    ]
    for side_name, side in (("L", -1), ("R", 1)):
        x = side * 0.1
        leg = (("thigh", _v(x, 0, 0.95), _v(x, 0.03, 0.52)), ("shin", _v(x, 0.03, 0.52), _v(x, -0.02, 0.1)),
               ("foot", _v(x, -0.02, 0.1), _v(x, 0.16, 0.0)))
        arm = (("upper_arm", _v(3 * x, 0, 1.42), _v(3.4 * x, -0.02, 1.12)),
               ("forearm", _v(3.4 * x, -0.02, 1.12), _v(3.5 * x, 0.06, 0.86)))
        for chain, first_parent in ((leg, "hips"), (arm, "spine")):
            for i, (seg, head, tail) in enumerate(chain):
                bones.append(BoneDesign(f"{seg}.{side_name}", head, tail,
                                        parent=first_parent if i == 0 else f"{chain[i - 1][0]}.{side_name}",
                                        connect=i > 0, z_axis=up if seg == "foot" else _v(0, 1, 0),
                                        radius=0.06 if seg in ("thigh", "upper_arm") else 0.045))
    return bones


def biped(name: str = "Biped", height_m: float = 1.7, location=(0.0, 0.0, 0.0)):
    """A person facing +Y (a rig with one pair of legs and a pair of arms): ``hips`` > ``spine`` > ``head``,
    ``thigh/shin/foot.<L|R>`` to the ground, ``upper_arm/forearm.<L|R>`` hanging. Not a walker."""
    return _build(name, _biped_design(), 0.0, location, np.eye(3), size=height_m / 1.7, colour=(0.6, 0.45, 0.35))


#: The builders by name (the keys of :data:`EXPECTED`).
BUILDERS = {"spider8": spider8, "insect6": insect6, "spider8_fbx": spider8_fbx, "crab10": crab10}


# --------------------------------------------------------------------------------------------------------------
# Reading the skin back (needs no add-on)


def foot_vertices(rig: bpy.types.Object, skin: bpy.types.Object, bones) -> dict[str, int]:
    """Per bone, the vertex of its vertex group nearest its rest tail: the foot tip for a leg's last bone."""
    to_mesh = skin.matrix_world.inverted() @ rig.matrix_world
    out = {}
    for name in bones:
        group = skin.vertex_groups[name].index
        tail = to_mesh @ rig.data.bones[name].tail_local
        members = [v for v in skin.data.vertices if any(g.group == group and g.weight > 0 for g in v.groups)]
        out[name] = min(members, key=lambda v: (v.co - tail).length).index
    return out


def skin_errors(rig: bpy.types.Object, skin: bpy.types.Object, feet: dict[str, int],
                depsgraph=None) -> tuple[float, float]:
    """At the current frame, in metres (world): the largest distance from a foot-tip vertex of the deformed
    skin to its bone's posed tail, and the largest distance from any vertex of those bones' groups to where the
    bone carries it rigidly from its rest place."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    ev = skin.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    try:
        mw = np.array(ev.matrix_world)
        co = np.empty(3 * len(mesh.vertices))
        mesh.vertices.foreach_get("co", co)
        world = co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
    finally:
        ev.to_mesh_clear()
    rest = np.empty(3 * len(skin.data.vertices))
    skin.data.vertices.foreach_get("co", rest)
    rest = rest.reshape(-1, 3)
    rig_world = np.array(rig.matrix_world)
    skin_in_rig = np.linalg.inv(rig_world) @ np.array(skin.matrix_world)
    tip_error = group_error = 0.0
    for name, index in feet.items():
        pb = rig.pose.bones[name]
        tail = rig_world @ np.append(np.array(pb.tail), 1.0)
        tip_error = max(tip_error, float(np.linalg.norm(world[index] - tail[:3])))
        group = skin.vertex_groups[name].index
        members = [v.index for v in skin.data.vertices if any(g.group == group for g in v.groups)]
        carry = rig_world @ np.array(pb.matrix) @ np.linalg.inv(np.array(rig.data.bones[name].matrix_local))
        carried = (np.c_[rest[members], np.ones(len(members))] @ (carry @ skin_in_rig).T)[:, :3]
        group_error = max(group_error, float(np.linalg.norm(world[members] - carried, axis=1).max()))
    return tip_error, group_error
