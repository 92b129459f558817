"""A user's rig as a walking creature: its legs fitted by the simulation's leg model (a hip joint of up to
three degrees of freedom and hinges in the leg's plane), its body frame, size and joint limits.

The rig's rest pose is read in armature space (its units); :func:`creature_build` turns it into a
:class:`CreatureBuild` in the creature's **body frame** (+X right, +Y forward, +Z up, origin on the plane of
the feet under the hips' centre; still in armature units), plain hashable data that travels in the walk's
settings. :func:`adopted_skeleton` scales it to metres and makes the :class:`~.skeleton.Skeleton` the walk
runs on. Fitted rest angles reproduce the rig's rest chain exactly when each leg lies in a plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rig_detect import BACK_WORDS, Adoption, RestBone, has_word
from .skeleton import Skeleton, Species, leg_fk, leg_layout
from .skin_radii import chain_radii

ADOPTED_TOP_SPEED_SPANS = 1.0
"""The top cruising speed of an adopted rig, leg spans per second (every adopted test rig holds every walk
figure at it; the generated spiders reach 1.5)."""


@dataclass(frozen=True)
class LegRanges:
    """How far a leg's joints may move from the rig's rest pose, degrees.

    hip_deg : the hip's yaw and pitch either way (its roll: ``hip_roll_deg``).  knee_deg : each hinge either way.
    hip_comfort_deg / knee_comfort_deg : the comfortable range either way (yaw, pitch, roll / each hinge),
    where the IK's springs leave the joints alone.
    """

    hip_deg: float = 50.0
    knee_deg: float = 60.0
    hip_roll_deg: float = 20.0
    hip_comfort_deg: tuple[float, float, float] = (14.0, 10.0, 4.0)
    knee_comfort_deg: float = 13.0


def default_ranges(n_bones: int) -> LegRanges:
    """Joint ranges for a leg of ``n_bones`` bones: with fewer knees each joint must move further (a
    two-bone leg walking into a room's corner needs a hip swinging 85° and rolling 45°, a knee 100°)."""
    if n_bones == 2:
        return LegRanges(hip_deg=85.0, hip_roll_deg=45.0, knee_deg=100.0)
    return LegRanges(knee_deg=70.0 if n_bones == 3 else 60.0)


@dataclass(frozen=True)
class AdoptedLeg:
    """One leg of an adopted rig.

    name : ``L1`` ...  bones : its bones, hip to foot.
    points : (B + 1) chain points (heads of its bones, then the last tail), body frame, armature units.
    hip_free : whether the hip may yaw, pitch and roll (a hinge hip has one True).
    ranges : its joint ranges.
    radii : each bone's skin radius (one per bone of ``bones``), armature units (see ``skin_radii``), or None
        when its skin is not known (the walk then gives it a generated spider's leg thickness).
    """

    name: str
    bones: tuple[str, ...]
    points: tuple[tuple[float, float, float], ...]
    hip_free: tuple[bool, bool, bool]
    ranges: LegRanges
    radii: tuple[float, ...] | None = None


@dataclass(frozen=True)
class CreatureBuild:
    """An adopted rig's creature, in its body frame (armature units; see the module docstring).

    body_bone : the bone that carries the body.
    origin : (3,) the body frame's origin, armature space.  axes : 3 x 3 rows are the body frame's right,
        forward and up in armature space.
    legs : left legs front to back, then right ones.
    span : the tip-to-tip leg span of the rest pose, armature units.
    body_box : (front, back, half width, half height) of the body's bones, body frame, armature units.
    abdomen_bone : the bone the abdomen bend turns (a part of the body behind the legs; '' for none).
    pedicel_y : where it joins the body (its head's forward coordinate), body frame, armature units.
    """

    body_bone: str
    origin: tuple[float, float, float]
    axes: tuple[tuple[float, float, float], ...]
    legs: tuple[AdoptedLeg, ...]
    span: float
    body_box: tuple[float, float, float, float]
    abdomen_bone: str = ""
    pedicel_y: float = 0.0

    @property
    def n_bones(self) -> int:
        """B: the most bones of any leg (legs with fewer are padded with zero-length tips)."""
        return max(len(leg.bones) for leg in self.legs)

    @property
    def layout(self) -> tuple[int, int]:
        """(leg pairs, bones a leg): creatures alike in these are simulated in one batch."""
        return len(self.legs) // 2, self.n_bones


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def creature_build(adoption: Adoption, bones: list[RestBone], ranges: dict[str, LegRanges] | None = None,
                   hip_hinges: dict[str, bool] | None = None, abdomen_bone: str | None = None,
                   bone_radii: dict[str, float] | None = None) -> CreatureBuild:
    """The creature of a rig, from what :func:`~.rig_detect.detect` found (or the user set) and its rest
    bones. ``ranges``: per leg name, joint ranges (default :func:`default_ranges`). ``hip_hinges``: per leg
    name, whether its hip is a hinge (default: where the hip bone's pose channels lock two rotation axes).
    ``abdomen_bone``: the bone the abdomen bend turns ('' for none; None: find it, see :func:`find_abdomen`).
    ``bone_radii``: per bone name, its skin radius, armature units (:func:`.skin_radii.chain_radii` fills a leg's
    unmeasured bones; a leg with none keeps ``radii`` None)."""
    by_name = {b.name: b for b in bones}
    up = _unit(adoption.up)
    fwd = _unit(adoption.forward - np.dot(adoption.forward, up) * up)
    right = np.cross(fwd, up)
    axes = np.stack([right, fwd, up])  # rows
    chains = [np.array([by_name[n].head for n in leg.bones] + [by_name[leg.bones[-1]].tail]) for leg in adoption.legs]
    hips = np.array([c[0] for c in chains])
    tips = np.array([c[-1] for c in chains])
    foot_level = float(np.median(tips @ up))
    centre = hips.mean(axis=0)
    origin = centre - (float(centre @ up) - foot_level) * up
    legs = []
    for leg, chain in zip(adoption.legs, chains, strict=True):
        local = (chain - origin) @ axes.T
        rng = (ranges or {}).get(leg.name) or default_ranges(len(leg.bones))
        hinge = (hip_hinges or {}).get(leg.name)
        free = _hip_freedom(by_name[leg.bones[0]], axes, local, hinge)
        legs.append(AdoptedLeg(leg.name, leg.bones, tuple(tuple(map(float, p)) for p in local), free, rng,
                               chain_radii(bone_radii or {}, leg.bones)))
    span = float(np.max(np.linalg.norm(tips[:, None] - tips[None], axis=-1)))
    leg_bones = {n for leg in adoption.legs for n in leg.bones}
    body_parts = _descendants(adoption.body_bone, bones) - leg_bones
    pts = np.array([p for n in body_parts for p in (by_name[n].head, by_name[n].tail)]) if body_parts else hips
    local = (np.vstack([pts, hips]) - origin) @ axes.T
    hip_local = (hips - origin) @ axes.T
    body_box = (float(local[:, 1].max()), float(local[:, 1].min()), float(np.abs(hip_local[:, 0]).max()),
                float(max(np.ptp(local[:, 2]) / 2, 1e-3 * span)))
    if abdomen_bone is None:
        abdomen_bone = find_abdomen(adoption.body_bone, bones, leg_bones, float(hip_local[:, 1].min()), origin, axes)
    pedicel = float(((by_name[abdomen_bone].head - origin) @ axes.T)[1]) if abdomen_bone else 0.0
    return CreatureBuild(adoption.body_bone, tuple(map(float, origin)), tuple(tuple(map(float, r)) for r in axes),
                         tuple(legs), span, body_box, abdomen_bone, pedicel)


def find_abdomen(body: str, bones: list[RestBone], leg_bones: set[str], rear_hip_y: float, origin: np.ndarray,
                 axes: np.ndarray) -> str:
    """The bone that carries the abdomen: a child of the body bone (not a leg) reaching behind the rearmost
    hip (``rear_hip_y``, body frame), the one named abdomen / gaster / tail ... first, else the one reaching
    farthest back; '' when no part of the body lies behind the legs."""
    best, best_key = "", None
    for b in bones:
        if b.parent != body or b.name in leg_bones:
            continue
        ys = (np.array([b.head, b.tail]) - origin) @ axes[1]
        if ys.min() >= rear_hip_y or ys[1] >= ys[0]:  # not behind the legs, or pointing forward
            continue
        key = (has_word(b.name, BACK_WORDS), -float(ys.min()))
        if best_key is None or key > best_key:
            best, best_key = b.name, key
    return best


def _descendants(root: str, bones: list[RestBone]) -> set[str]:
    kids: dict[str | None, list[str]] = {}
    for b in bones:
        kids.setdefault(b.parent, []).append(b.name)
    out, todo = {root}, [root]
    while todo:
        for k in kids.get(todo.pop(), []):
            out.add(k)
            todo.append(k)
    return out


def _hip_freedom(bone: RestBone, axes: np.ndarray, local: np.ndarray, hinge: bool | None) -> tuple[bool, bool, bool]:
    """Which of yaw, pitch and roll a leg's hip may turn: all three for a ball joint; for a hinge (the hip
    bone locks two of its rotation axes, or ``hinge``), the one whose axis lies nearest the free one."""
    free_axes = [i for i in range(3) if not bone.locked[i]]
    if hinge is None:
        hinge = len(free_axes) == 1
    if not hinge:
        return True, True, True
    y = _unit(bone.tail - bone.head)
    z = _unit(bone.z_axis - np.dot(bone.z_axis, y) * y)
    local_axes = np.stack([np.cross(y, z), y, z])  # the bone's X, Y, Z, armature space
    free = axes @ local_axes[free_axes[0] if len(free_axes) == 1 else 0]  # body frame
    mount, r1 = _leg_frames(local)
    scores = [abs(free @ mount[:, 2]), abs(free @ r1[:, 0]), abs(free @ r1[:, 1])]  # yaw, pitch, roll axes
    best = int(np.argmax(scores))
    return tuple(i == best for i in range(3))


def _leg_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mount frame and the first bone's frame (3, 3) (columns X, Y, Z) of a leg chain ``points``
    (K, 3), body frame: the mount's Y points from the hip toward the foot seen from above, its Z up; the
    bone frame's Y along the first bone, its X the normal of the leg's plane."""
    hip, tip = points[0], points[-1]
    out = tip - hip
    out[2] = 0.0
    if np.linalg.norm(out) < 1e-9 * max(np.linalg.norm(tip - hip), 1e-30):
        out = np.array([hip[0], hip[1], 0.0]) if np.linalg.norm(hip[:2]) > 0 else np.array([1.0, 0.0, 0.0])
    my = _unit(out)
    mz = np.array([0.0, 0.0, 1.0])
    mount = np.stack([np.cross(my, mz), my, mz], -1)
    segs = np.diff(points, axis=0)
    y1 = _unit(segs[np.argmax(np.linalg.norm(segs, axis=1) > 0)])
    centred = points - points.mean(axis=0)
    _u, s, vt = np.linalg.svd(centred)
    normal = vt[-1] if len(s) > 1 and s[1] > 1e-6 * s[0] else mount[:, 0]
    normal = normal - np.dot(normal, y1) * y1
    if np.linalg.norm(normal) < 1e-9:
        normal = mount[:, 0] - np.dot(mount[:, 0], y1) * y1
    x1 = _unit(normal)
    if np.dot(x1, mount[:, 0]) < 0 or (abs(np.dot(x1, mount[:, 0])) < 1e-6 and np.dot(x1, np.cross(y1, mz)) < 0):
        x1 = -x1
    return mount, np.stack([x1, y1, np.cross(x1, y1)], -1)


def fit_leg(points: np.ndarray, n_bones: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The leg model of a chain ``points`` (K, 3) (K - 1 bones), body frame: its mount frame (3, 3), bone
    lengths (n_bones,) (zero past the chain's own bones) and rest joint angles (n_bones + 2,) radians, whose
    forward kinematics put the joints back on ``points`` when the chain lies in a plane."""
    mount, r1 = _leg_frames(points)
    segs = np.diff(points, axis=0)
    lengths = np.zeros(n_bones)
    lengths[: len(segs)] = np.linalg.norm(segs, axis=1)
    m = mount.T @ r1  # = Rz(yaw) Rx(pitch) Ry(roll)
    angles = np.zeros(n_bones + 2)
    angles[0] = np.arctan2(-m[0, 1], m[1, 1])
    angles[1] = np.arcsin(np.clip(m[2, 1], -1.0, 1.0))
    angles[2] = np.arctan2(-m[2, 0], m[2, 2])
    cum = np.arctan2(segs @ r1[:, 2], segs @ r1[:, 1])
    hinges = np.diff(cum)
    angles[3: 3 + len(hinges)] = (hinges + np.pi) % (2.0 * np.pi) - np.pi
    return mount, lengths, angles


def leg_radii(build: CreatureBuild, scale: float, default: np.ndarray) -> np.ndarray:
    """(L, B) each leg bone's radius at world size, metres: the skin radii of ``build`` (armature units)
    times ``scale``, and 0 for the zero-length bones that pad a leg of fewer than B bones; a leg whose skin is
    not known keeps its row of ``default`` (L, B) metres."""
    out = np.array(default, dtype=np.float64)
    if out.shape != (len(build.legs), build.n_bones):
        raise ValueError(f"default must have shape ({len(build.legs)}, {build.n_bones}), got {out.shape}")
    for row, leg in zip(out, build.legs, strict=True):
        if leg.radii is not None:
            row[:] = 0.0
            row[: len(leg.radii)] = np.asarray(leg.radii) * scale
    return out


def adopted_skeleton(build: CreatureBuild, scale: float) -> Skeleton:
    """The skeleton of ``build`` at world size (armature units times ``scale``, metres)."""
    B = build.n_bones
    n_legs = len(build.legs)
    layout = leg_layout(n_legs // 2)
    hips, mounts, lengths, rest = [], [], [], []
    lo, hi, c_lo, c_hi = [], [], [], []
    for leg in build.legs:
        pts = np.array(leg.points) * scale
        mount, length, angles = fit_leg(pts, B)
        hips.append(pts[0])
        mounts.append(mount)
        lengths.append(length)
        rest.append(angles)
        r = leg.ranges
        half = np.radians([r.hip_deg, r.hip_deg, r.hip_roll_deg] + [r.knee_deg] * (B - 1))
        comfort = np.radians([*r.hip_comfort_deg] + [r.knee_comfort_deg] * (B - 1))
        fixed = np.array([not f for f in leg.hip_free] + [False] * (B - 1))
        real = np.arange(B - 1) < len(leg.bones) - 1  # hinges of padded (zero-length) bones stay put
        fixed[3:] |= ~real
        half[fixed], comfort[fixed] = 0.0, 0.0
        half, comfort = np.maximum(half, comfort), np.minimum(comfort, half)
        lo.append(angles - half)
        hi.append(angles + half)
        c_lo.append(angles - comfort)
        c_hi.append(angles + comfort)
    hips, mounts, lengths, rest = map(np.array, (hips, mounts, lengths, rest))
    joints, _frames = leg_fk(hips, mounts, lengths, rest)
    neutral = joints[:, -1].copy()
    neutral[:, 2] = 0.0
    S = build.span * scale
    front, back, half_width, half_height = (v * scale for v in build.body_box)
    hip_y = np.abs(hips[:, 1]).max()
    body_height = float(max(hips[:, 2].mean(), 1e-3 * S))
    a_ct = max(1.1 * hip_y, 0.02 * S)
    ct = (a_ct, max(0.9 * half_width, 0.02 * S), min(max(half_height, 0.2 * a_ct), 0.8 * body_height))
    pedicel = build.pedicel_y * scale if build.abdomen_bone else -a_ct
    rear = max(pedicel - back, 0.0)
    ab = (max(0.5 * rear, 1e-3 * S), max(0.8 * ct[1], 1e-3 * S), ct[2]) if rear > 0.02 * S else (
        1e-3 * S, 1e-3 * S, 1e-3 * S)
    pair_len = lengths.sum(axis=1).reshape(2, -1).mean(axis=0)
    species = Species(
        name="adopted", body_length=float((max(front, a_ct) - min(back, -a_ct)) / S), cephalothorax_share=0.5,
        leg_lengths=tuple(float(v / S) for v in pair_len), segment_shares=tuple([1.0 / B] * B),
        splay_deg=tuple([90.0] * len(pair_len)), comfort_deg=tuple([0.0] * B),
        segment_names=tuple(f"bone{i + 1}" for i in range(B)), hinge_half_range_deg=tuple([13.0] * (B - 1)),
        hinge_limits_deg=tuple([(-60.0, 60.0)] * (B - 1)), stride_share=float(0.5 * pair_len.mean() / S),
        top_speed_spans=ADOPTED_TOP_SPEED_SPANS)
    return Skeleton(
        species=species, span=S, legs=layout, body_height=body_height, hips=hips, mounts=mounts, lengths=lengths,
        joint_min=np.array(lo), joint_max=np.array(hi), comfort_min=np.array(c_lo), comfort_max=np.array(c_hi),
        rest_angles=rest, neutral_feet=neutral, cephalothorax=ct, abdomen=ab, pedicel_y=min(pedicel, -1e-3 * S))
