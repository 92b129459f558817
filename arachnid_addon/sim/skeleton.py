"""The spider model as data: a huntsman-like skeleton, its joint limits and its forward kinematics.

Conventions, used throughout ``sim``:

* The **body frame** has its origin on the surface under the cephalothorax centre, +X to the spider's
  right, +Y forward, +Z dorsal (away from the surface). It is also the rig's armature space.
* Lengths are in metres; angles in radians; rotation matrices act on column vectors.
* Legs are ordered left front to back, then right front to back (``L1..L4, R1..R4`` for a spider,
  index 0..7; see :class:`LegLayout`); the skeleton says how many.
* A leg has a 3-DOF ball joint at the hip (yaw about the leg frame's Z, pitch about X, roll about Y)
  and four hinges about the leg plane's X axis, joining five bones: coxa, femur, patella, tibia,
  tarsus. Joint vector per leg, shape ``(7,)``: ``[yaw, pitch, roll, femur, patella, tibia, tarsus]``;
  a positive pitch or hinge angle lifts the bone distally (rotates its +Y toward +Z).
* Every bone points along its local +Y; its local +Z is the leg plane's "up". The rest frame of each
  bone is exactly what Blender builds from (head, tail, z axis), so pose rotations carry over.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SEGMENT_NAMES: tuple[str, ...] = ("coxa", "femur", "patella", "tibia", "tarsus")
"""The bones of a generated spider's leg, hip to foot."""


@dataclass(frozen=True)
class LegLayout:
    """How a creature's legs are arranged and named: left legs front to back, then right legs front to
    back (``L1..Ln, R1..Rn``; 1 is the front pair).

    n_pairs : number of left/right pairs.  names : (2 n_pairs,) leg names.
    side : (L,) 0 for a left leg, 1 for a right one.  pair : (L,) 0 for the front pair .. n_pairs - 1.
    front, back : indices of the legs of the front half and of the back half of the pairs (the middle pair
        of an odd count is in neither).
    neighbour_pairs : legs that should not swing at once: same-side neighbours, and left/right partners.
    """

    n_pairs: int
    names: tuple[str, ...]
    side: np.ndarray
    pair: np.ndarray
    front: np.ndarray
    back: np.ndarray
    neighbour_pairs: tuple[tuple[int, int], ...]

    @property
    def n_legs(self) -> int:
        return 2 * self.n_pairs


def leg_layout(n_pairs: int) -> LegLayout:
    """The layout of ``n_pairs`` leg pairs (see :class:`LegLayout`)."""
    if n_pairs < 1:
        raise ValueError(f"a creature needs at least one pair of legs, got {n_pairs}")
    n = int(n_pairs)
    legs = np.arange(2 * n)
    side, pair = legs // n, legs % n
    half = n // 2
    same_side = [(s * n + j, s * n + j + 1) for s in (0, 1) for j in range(n - 1)]
    partners = [(j, n + j) for j in range(n)]
    return LegLayout(
        n_pairs=n, names=tuple(f"{'LR'[s]}{j + 1}" for s, j in zip(side, pair, strict=True)), side=side,
        pair=pair, front=legs[pair < half], back=legs[pair >= n - half],
        neighbour_pairs=tuple(same_side + partners))


SPIDER_LEGS = leg_layout(4)
"""The eight legs of the generated spiders."""


@dataclass(frozen=True)
class Species:
    """Proportions of a spider, relative to its leg span S (the tip-to-tip extent of the standing spider).

    Attributes
    ----------
    body_length : float
        Cephalothorax plus abdomen length, in S (huntsman: about a quarter).
    cephalothorax_share : float
        Fraction of the body length taken by the cephalothorax.
    leg_lengths : tuple of P floats
        Length of the legs of pairs 1..P (sum of their bones), in S: P pairs of legs (4 for a spider).
    segment_shares : tuple of B floats
        The bones of a leg, hip to foot, as fractions of the leg length (sum 1): B bones (5 for a spider:
        coxa, femur, patella, tibia, tarsus, named by ``segment_names``).
    splay_deg : tuple of P floats
        Rest direction of the legs of pairs 1..P seen from above, degrees from forward (laterigrade: sideways).
    comfort_deg : tuple of B floats
        The comfortable hip pitch and the B - 1 hinge angles (degrees) that shape the standing leg.
    hip_half_range_deg, hinge_half_range_deg : the comfortable range either side of the comfort pose, per
        hip angle (yaw, pitch, roll) and per hinge (B - 1), degrees.
    hip_limits_deg, hinge_limits_deg : the hard limits (low, high) per hip angle and per hinge, degrees.
    stride_share : the natural stride length (foot travel per cycle) at a walk, in S (see gait.GaitSettings).
    head_length, waist_share : an insect's head in front of its thorax, and the waist (petiole) between
        thorax and abdomen, as shares of the body length (0 for a spider: its head is its cephalothorax).
    thorax_shape, abdomen_shape : (half-width, half-height) of thorax and abdomen, shares of their length.
    top_speed_spans : float
        The fastest cruising speed, in leg spans per second, at which the walk holds every figure on every
        test scene (faster settings are capped to it).
    """

    name: str = "huntsman"
    body_length: float = 0.265
    cephalothorax_share: float = 0.45
    leg_lengths: tuple[float, float, float, float] = (0.65, 0.69, 0.58, 0.63)
    segment_shares: tuple[float, float, float, float, float] = (0.07, 0.28, 0.12, 0.27, 0.26)
    splay_deg: tuple[float, float, float, float] = (38.0, 78.0, 112.0, 146.0)
    comfort_deg: tuple[float, float, float, float, float] = (10.0, 30.0, -5.0, -75.0, -30.0)
    segment_names: tuple[str, ...] = SEGMENT_NAMES
    hip_half_range_deg: tuple[float, float, float] = (14.0, 10.0, 4.0)
    hinge_half_range_deg: tuple[float, ...] = (12.0, 12.0, 14.0, 14.0)
    hip_limits_deg: tuple[tuple[float, float], ...] = ((-55.0, 55.0), (-45.0, 70.0), (-20.0, 20.0))
    hinge_limits_deg: tuple[tuple[float, float], ...] = ((-35.0, 85.0), (-70.0, 35.0), (-105.0, 25.0), (-80.0, 35.0))
    stride_share: float = 0.34
    head_length: float = 0.0
    waist_share: float = 0.06  # the pedicel: the abdomen clear of the hind legs' femurs
    thorax_shape: tuple[float, float] = (0.40, 0.22)
    abdomen_shape: tuple[float, float] = (0.36, 0.30)
    top_speed_spans: float = 1.5

    def check(self) -> None:
        """Raises ValueError when the per-pair or per-bone tuples do not agree in length."""
        pairs, bones = len(self.leg_lengths), len(self.segment_shares)
        if len(self.splay_deg) != pairs or pairs < 1:
            raise ValueError(f"{self.name}: {pairs} leg lengths but {len(self.splay_deg)} splay angles")
        per_bone = {"segment_names": len(self.segment_names), "comfort_deg": len(self.comfort_deg),
                    "hinge_half_range_deg + 1": len(self.hinge_half_range_deg) + 1,
                    "hinge_limits_deg + 1": len(self.hinge_limits_deg) + 1}
        wrong = {k: v for k, v in per_bone.items() if v != bones}
        if bones < 2 or wrong:
            raise ValueError(f"{self.name}: {bones} bones a leg (segment_shares) but {wrong}")


SPECIES: dict[str, Species] = {
    "huntsman": Species(),
    # A wolf-spider-like build: heavier body, shorter legs pointing more fore and aft, lower knees.
    "wolf": Species(
        name="wolf",
        body_length=0.345,
        waist_share=0.07,
        cephalothorax_share=0.42,
        leg_lengths=(0.52, 0.50, 0.48, 0.58),
        segment_shares=(0.08, 0.28, 0.13, 0.26, 0.25),
        splay_deg=(28.0, 68.0, 114.0, 150.0),
        stride_share=0.28,  # shorter legs than the huntsman's: a shorter stride keeps neighbours apart
        comfort_deg=(8.0, 32.0, -6.0, -76.0, -30.0),
    ),
    # An ant: six legs on a narrow thorax (front legs reaching forward, hind legs back), a head with
    # mandibles and elbowed antennae in front, a round gaster behind a thin waist.
    "ant": Species(
        name="ant",
        body_length=0.5,
        cephalothorax_share=0.5,
        leg_lengths=(0.40, 0.44, 0.52),
        segment_names=("coxa", "trochanter", "femur", "tibia", "tarsus"),
        segment_shares=(0.12, 0.05, 0.33, 0.28, 0.22),
        splay_deg=(35.0, 90.0, 145.0),
        comfort_deg=(0.0, 40.0, 0.0, -100.0, -20.0),
        head_length=0.22,
        waist_share=0.07,
        thorax_shape=(0.2, 0.24),
        abdomen_shape=(0.36, 0.28),
        stride_share=0.24,
        top_speed_spans=0.8,  # at 1.0 S/s its short legs put a joint into a box edge in 1.25 % of frames
    ),
    # A harvestman (Opiliones): a small round body carried high between eight very long, thin legs that
    # arch up from the hips, the second pair the longest.
    "harvestman": Species(
        name="harvestman",
        body_length=0.09,
        waist_share=0.0,  # cephalothorax and abdomen fused into one round body
        cephalothorax_share=0.5,
        leg_lengths=(0.60, 0.74, 0.62, 0.68),
        segment_shares=(0.04, 0.31, 0.07, 0.30, 0.28),
        splay_deg=(40.0, 76.0, 110.0, 144.0),
        comfort_deg=(30.0, 30.0, -55.0, -65.0, 20.0),
    ),
}


@dataclass(frozen=True)
class BoneSpec:
    """One bone of the rig in its rest pose, body frame (metres)."""

    name: str
    parent: str | None
    head: np.ndarray
    tail: np.ndarray
    z_axis: np.ndarray


@dataclass
class Skeleton:
    """The rig's geometry for one spider of a given size.

    Attributes
    ----------
    span : float
        Leg span S in metres.
    body_height : float
        Height of the hips (and the cephalothorax centre) above the surface, metres.
    hips : (8, 3) ndarray
        Hip joint positions in the body frame, metres.
    mounts : (8, 3, 3) ndarray
        Leg base frames: columns are the leg frame's X, Y (outward), Z (up) in the body frame.
    lengths : (8, 5) ndarray
        Bone lengths, metres.
    joint_min, joint_max : (8, 7) ndarray
        Hard joint limits, radians.
    comfort_min, comfort_max : (8, 7) ndarray
        The comfortable range, radians; the IK's springs pull back into it.
    rest_angles : (8, 7) ndarray
        Joint angles of the standing rest pose (feet on the ground plane z = 0).
    neutral_feet : (8, 3) ndarray
        Foot tips of the rest pose in the body frame, metres (z = 0).
    bones : list of BoneSpec
        Every bone in parent-before-child order.
    legs : LegLayout
        How many legs there are and how they are named and paired (L below: its ``n_legs``).
    segment_names : tuple of str
        The names of a leg's bones, hip to foot (B below: their number).

    The arrays above are shown for the spider's eight legs of five bones: in general (8, ...) is (L, ...),
    the (8, 5) lengths are (L, B) and the (8, 7) joint vectors (L, B + 2).
    """

    species: Species
    span: float
    legs: LegLayout
    body_height: float
    hips: np.ndarray
    mounts: np.ndarray
    lengths: np.ndarray
    joint_min: np.ndarray
    joint_max: np.ndarray
    comfort_min: np.ndarray
    comfort_max: np.ndarray
    rest_angles: np.ndarray
    neutral_feet: np.ndarray
    cephalothorax: tuple[float, float, float]
    abdomen: tuple[float, float, float]
    pedicel_y: float
    bones: list[BoneSpec] = field(default_factory=list)

    @property
    def n_legs(self) -> int:
        return self.legs.n_legs

    @property
    def segment_names(self) -> tuple[str, ...]:
        return self.species.segment_names

    @property
    def reach(self) -> np.ndarray:
        """(L,) the fully stretched leg length, metres."""
        return self.lengths.sum(axis=1)

    def body_points(self) -> np.ndarray:
        """(P, 3) points on the body surface in the rest body frame: used to check the body stays outside."""
        cy, cz = 0.0, self.body_height
        a_ct, b_ct, c_ct = self.cephalothorax
        a_ab, b_ab, c_ab = self.abdomen
        ab_center = self.pedicel_y - a_ab
        pts = [
            (0.0, cy + a_ct, cz), (0.0, cy - a_ct, cz), (b_ct, cy, cz), (-b_ct, cy, cz),
            (0.0, cy, cz - c_ct), (0.0, cy, cz + c_ct),
            (0.0, ab_center - a_ab, cz), (0.0, ab_center, cz - c_ab), (0.0, ab_center, cz + c_ab),
            (b_ab, ab_center, cz), (-b_ab, ab_center, cz),
            (0.0, ab_center - 0.7 * a_ab, cz - 0.7 * c_ab),
        ]
        head = self.species.head_length * self.species.body_length * self.span
        if head > 0.0:  # an insect's head in front of the thorax: its front, top and underside
            hz = cz + 0.1 * head
            pts += [(0.0, a_ct + head, hz), (0.0, a_ct + 0.5 * head, hz + 0.35 * head),
                    (0.0, a_ct + 0.5 * head, hz - 0.3 * head)]
        return np.array(pts)


def _rot_x(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about X by angles ``a`` (...,) radians."""
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def abdomen_rotation(pitch, sway) -> np.ndarray:
    """(..., 3, 3) the abdomen's rotation about the pedicel in the body frame: bent by ``pitch`` (...,) radians
    about the body's X (positive: ventrally), then swayed by ``sway`` (...,) radians about the body's up
    (counter-clockwise seen from above: positive sways the rear tip to the spider's right, +X)."""
    p, w = np.asarray(pitch, dtype=float), np.asarray(sway, dtype=float)
    if p.shape != w.shape:  # (np.broadcast_arrays costs more than the rest on one spider's two numbers)
        p, w = np.broadcast_arrays(p, w)
    cp, sp, cw, sw = np.cos(p), np.sin(p), np.cos(w), np.sin(w)
    out = np.zeros(p.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = cw, -sw * cp, sw * sp  # Rz(sway) @ Rx(pitch)
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = sw, cw * cp, -cw * sp
    out[..., 2, 1], out[..., 2, 2] = sp, cp
    return out


def hip_rotation(mounts: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rotation of the coxa frame in the body frame.

    Parameters
    ----------
    mounts : (N, 3, 3) leg base frames.
    angles : (N, 7) joint angles, radians (only the first three are used).

    Returns
    -------
    (N, 3, 3) ndarray: ``mount @ Rz(yaw) @ Rx(pitch) @ Ry(roll)``.
    """
    return mounts @ _rot_z(angles[:, 0]) @ _rot_x(angles[:, 1]) @ _rot_y(angles[:, 2])


def planar_chain(lengths: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Joint positions of the B-bone chain in the coxa frame's Y-Z plane.

    Parameters
    ----------
    lengths : (N, B) bone lengths, metres (B = 5 for a spider).
    angles : (N, B + 2) joint angles, radians (the B - 1 hinges are used).

    Returns
    -------
    (N, B + 1, 2) ndarray: (y, z) of the hip, the inner joints and the foot tip.
    """
    n, bones = lengths.shape
    cum = np.zeros((n, bones))
    cum[:, 1:] = np.cumsum(angles[:, 3:], axis=1)
    seg = lengths[:, :, None] * np.stack([np.cos(cum), np.sin(cum)], -1)
    out = np.zeros((n, bones + 1, 2))
    out[:, 1:] = np.cumsum(seg, axis=1)
    return out


def leg_fk(hips: np.ndarray, mounts: np.ndarray, lengths: np.ndarray, angles: np.ndarray):
    """Forward kinematics of N legs in the body frame.

    Parameters
    ----------
    hips : (N, 3) hip positions, metres.  mounts : (N, 3, 3).  lengths : (N, B).  angles : (N, B + 2) radians.

    Returns
    -------
    joints : (N, B + 1, 3) hip, inner joints and foot tip, metres.
    frames : (N, B, 3, 3) rotation of each bone (columns: bone X, Y along the bone, Z).
    """
    R1 = hip_rotation(mounts, angles)
    planar = planar_chain(lengths, angles)
    joints = hips[:, None, :] + planar[..., 0, None] * R1[:, None, :, 1] + planar[..., 1, None] * R1[:, None, :, 2]
    cum = np.zeros(lengths.shape)
    cum[:, 1:] = np.cumsum(angles[:, 3:], axis=1)
    frames = R1[:, None] @ _rot_x(cum)
    return joints, frames


def _mount_frames(splay_rad: np.ndarray, left: np.ndarray) -> np.ndarray:
    """(N, 3, 3) leg base frames for legs pointing ``splay`` from forward, on the left or right side."""
    sx = np.where(left, -1.0, 1.0)
    y_axis = np.stack([sx * np.sin(splay_rad), np.cos(splay_rad), np.zeros_like(splay_rad)], -1)
    z_axis = np.tile([0.0, 0.0, 1.0], (len(splay_rad), 1))
    x_axis = np.cross(y_axis, z_axis)
    return np.stack([x_axis, y_axis, z_axis], -1)


def build_skeleton(span: float = 0.25, species: Species | str = "huntsman") -> Skeleton:
    """Build the skeleton of a spider with leg span ``span`` metres.

    The rest pose is the species' comfortable posture with each leg then solved (by the same IK as the
    walk) to put its foot on the ground plane, so the standing spider touches the surface with all eight
    feet.
    """
    if isinstance(species, str):
        if species not in SPECIES:
            raise ValueError(f"unknown species {species!r}; known: {', '.join(SPECIES)}")
        species = SPECIES[species]
    if not span > 0:
        raise ValueError(f"span must be positive, got {span!r}")
    species.check()
    S = float(span)
    body = species.body_length * S
    head_len, waist = species.head_length * body, species.waist_share * body
    ct_len = (body - head_len - waist) * species.cephalothorax_share
    ab_len = body - head_len - waist - ct_len
    (tw, th), (aw, ah) = species.thorax_shape, species.abdomen_shape
    cephalothorax = (0.5 * ct_len, tw * ct_len, th * ct_len)  # semi-axes along y, x, z
    abdomen = (0.5 * ab_len, aw * ab_len, ah * ab_len)
    pedicel_y = -0.5 * ct_len - waist

    legs = leg_layout(len(species.leg_lengths))
    n_legs = legs.n_legs
    side_left = legs.side == 0
    splay = np.deg2rad(np.tile(species.splay_deg, 2))
    mounts = _mount_frames(splay, side_left)
    # Hips on an ellipse slightly inside the cephalothorax outline.
    hx = 0.85 * cephalothorax[1] * np.sin(splay) * np.where(side_left, -1.0, 1.0)
    hy = 0.75 * cephalothorax[0] * np.cos(splay)
    leg_len = np.tile(species.leg_lengths, 2) * S
    lengths = leg_len[:, None] * np.asarray(species.segment_shares)[None, :]

    comfort = np.deg2rad(np.array([0.0, *species.comfort_deg[:1], 0.0, *species.comfort_deg[1:]]))
    comfort = np.tile(comfort, (n_legs, 1))
    half_range = np.deg2rad(np.array([*species.hip_half_range_deg, *species.hinge_half_range_deg]))
    limits = np.array([*species.hip_limits_deg, *species.hinge_limits_deg])
    limit_lo, limit_hi = np.deg2rad(limits[:, 0]), np.deg2rad(limits[:, 1])
    comfort_min = comfort - half_range
    comfort_max = comfort + half_range
    joint_min = np.minimum(np.tile(limit_lo, (n_legs, 1)), comfort_min)
    joint_max = np.maximum(np.tile(limit_hi, (n_legs, 1)), comfort_max)

    # Hip height: the mean drop of the comfortable legs, so the body sits naturally.
    zero_hips = np.zeros((n_legs, 3))
    joints, _ = leg_fk(zero_hips, mounts, lengths, comfort)
    body_height = float(-joints[:, -1, 2].mean())
    hips = np.stack([hx, hy, np.full(n_legs, body_height)], -1)
    joints, _ = leg_fk(hips, mounts, lengths, comfort)
    neutral = joints[:, -1].copy()
    neutral[:, 2] = 0.0

    skel = Skeleton(
        species=species, span=S, legs=legs, body_height=body_height, hips=hips, mounts=mounts, lengths=lengths,
        joint_min=joint_min, joint_max=joint_max, comfort_min=comfort_min, comfort_max=comfort_max,
        rest_angles=comfort.copy(), neutral_feet=neutral, cephalothorax=cephalothorax, abdomen=abdomen,
        pedicel_y=pedicel_y,
    )
    return settle_rest_pose(skel, comfort.copy())


REST_IK_ITERATIONS = 60
"""IK iterations that solve the rest pose (every foot on the ground plane z = 0)."""


def settle_rest_pose(skel: Skeleton, start: np.ndarray, bones: bool = True) -> Skeleton:
    """``skel`` with its rest angles solved from ``start`` (L, B + 2) to put every foot on its neutral
    place on the ground, and (``bones``) the rest bones of a generated rig built from them (changes
    ``skel`` and returns it)."""
    from .ik import IKSolver  # local import: ik depends on this module

    skel.rest_angles, _ = IKSolver(skel).solve(start, skel.neutral_feet, iterations=REST_IK_ITERATIONS)
    if bones:
        skel.bones = _rest_bones(skel)
    return skel


def _rest_bones(skel: Skeleton) -> list[BoneSpec]:
    """The rig's bones in the rest pose, parents first."""
    S, h = skel.span, skel.body_height
    up = np.array([0.0, 0.0, 1.0])
    a_ct = skel.cephalothorax[0]
    a_ab = skel.abdomen[0]
    bones = [
        BoneSpec("root", None, np.zeros(3), np.array([0.0, 0.12 * S, 0.0]), up),
        BoneSpec("thorax", "root", np.array([0.0, -a_ct, h]), np.array([0.0, a_ct, h]), up),
        BoneSpec("abdomen", "thorax", np.array([0.0, skel.pedicel_y, h]),
                 np.array([0.0, skel.pedicel_y - 2 * a_ab, h]), up),
    ]
    head_len = skel.species.head_length * skel.species.body_length * S
    if head_len > 0.0:
        bones += _insect_head_bones(a_ct, h, head_len, up)
        return bones + _leg_bones(skel)
    bones.append(BoneSpec("head", "thorax", np.array([0.0, 0.2 * a_ct, h + 0.3 * skel.cephalothorax[2]]),
                          np.array([0.0, a_ct, h + 0.3 * skel.cephalothorax[2]]), up))
    fang = 0.25 * a_ct
    for side, sx in (("L", -1.0), ("R", 1.0)):
        base = np.array([sx * 0.3 * skel.cephalothorax[1], a_ct * 0.95, h - 0.2 * skel.cephalothorax[2]])
        bones.append(BoneSpec(f"chelicera.{side}", "head", base, base + np.array([0.0, fang, -0.8 * fang]), up))
        pbase = np.array([sx * 0.55 * skel.cephalothorax[1], a_ct * 0.9, h - 0.1 * skel.cephalothorax[2]])
        mid = pbase + np.array([sx * 0.25 * a_ct, 0.55 * a_ct, 0.2 * a_ct])
        tip = mid + np.array([sx * 0.1 * a_ct, 0.5 * a_ct, -0.45 * a_ct])
        bones.append(BoneSpec(f"palp.{side}", "head", pbase, mid, up))
        bones.append(BoneSpec(f"palp_tip.{side}", f"palp.{side}", mid, tip, up))
    return bones + _leg_bones(skel)


def _insect_head_bones(a_ct: float, h: float, head_len: float, up: np.ndarray) -> list[BoneSpec]:
    """An insect's head in front of the thorax, its mandibles (the ``chelicera`` bones) and its elbowed
    antennae (``palp``: the scape, ``palp_tip``: the funiculus), which the pause-and-twitch moves."""
    bones = [BoneSpec("head", "thorax", np.array([0.0, a_ct, h + 0.1 * head_len]),
                      np.array([0.0, a_ct + head_len, h + 0.1 * head_len]), up)]
    front = a_ct + head_len
    for side, sx in (("L", -1.0), ("R", 1.0)):
        base = np.array([sx * 0.22 * head_len, front - 0.05 * head_len, h - 0.12 * head_len])
        bones.append(BoneSpec(f"chelicera.{side}", "head", base,
                              base + np.array([-sx * 0.18, 0.42, -0.08]) * head_len, up))
        socket = np.array([sx * 0.2 * head_len, front - 0.25 * head_len, h + 0.28 * head_len])
        elbow = socket + np.array([sx * 0.45, 0.55, 0.75]) * head_len
        tip = elbow + np.array([sx * 0.3, 1.05, -0.55]) * head_len
        bones.append(BoneSpec(f"palp.{side}", "head", socket, elbow, up))
        bones.append(BoneSpec(f"palp_tip.{side}", f"palp.{side}", elbow, tip, up))
    return bones


def _leg_bones(skel: Skeleton) -> list[BoneSpec]:
    """Every leg's bones in the rest pose, hip to foot."""
    bones = []
    joints, frames = leg_fk(skel.hips, skel.mounts, skel.lengths, skel.rest_angles)
    for leg, name in enumerate(skel.legs.names):
        parent = "thorax"
        for seg, seg_name in enumerate(skel.segment_names):
            bone = f"{name}.{seg_name}"
            bones.append(BoneSpec(bone, parent, joints[leg, seg].copy(), joints[leg, seg + 1].copy(),
                                  frames[leg, seg, :, 2].copy()))
            parent = bone
    return bones
