"""Measuring a recorded walk: grip, sliding, sinking into the surface, posture, smoothness and gait.

Conventions:

* Inputs are world-space numpy arrays in metres with the frame axis first; legs are ordered ``L1..L4, R1..R4``
  (index 0..7) as in :mod:`.skeleton`. The surface is a ``mathutils.bvhtree.BVHTree`` (BVH calls loop in
  Python; everything else is vectorised).
* Figures are plain Python values (JSON-friendly). Lengths are in leg spans S and carry the suffix ``_S``;
  speeds ``_S_per_s``; shares are fractions of frames in ``[0, 1]``.
* **Inside** is decided by the side the spider is on, never by face normals (surfaces may be open or
  one-sided, and spiders walk inside spheres and rooms). Every point has a parent chain back to the body
  centre, which is outside by construction: body points hang straight off the centre, and a leg runs
  centre -> hip -> four inner joints -> foot tip. A point is inside when the chain from the centre to it
  crosses the surface an odd number of times (BVH ray casts along every segment, all hits counted). Its
  depth is its distance to the nearest surface point; that is never more than the distance from the
  crossing to the point, and equals it when the last bone pierces the surface square on.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from arachnid_addon.sim.skeleton import leg_layout

from . import clearance

if TYPE_CHECKING:
    from mathutils.bvhtree import BVHTree

#: Tilt limit of the ``tilt_share_30`` figure, degrees.
TILT_LIMIT_DEG = 30.0
#: Foot tip index in a leg's joint chain ``(hip, 4 inner joints, foot)``.
FOOT = -1


@dataclass(frozen=True)
class MetricSettings:
    """How the figures are measured; all lengths in leg spans S (suffix ``_spans``).

    Attributes
    ----------
    contact_gap_spans : float
        A foot this close to the surface (or closer) counts as touching it.
    joint_tol_spans : float
        A hip or inner joint counts as inside only when deeper than this.
    body_tol_spans : float
        A body point counts as inside only when deeper than this.
    reach_spans : float
        The target counts as reached when the body centre's surface point is this close to it.
    crossing_eps_spans : float
        Ray-cast step past a hit, and the slack that gives each crossing to exactly one segment of a chain.
        Raised automatically to the float32 precision of the scene's coordinates.
    """

    contact_gap_spans: float = 0.03
    joint_tol_spans: float = 0.01
    body_tol_spans: float = 0.001
    reach_spans: float = 1.0
    crossing_eps_spans: float = 1e-5


@dataclass(frozen=True)
class IssueTargets:
    """Pass marks of the project issue, checked by :func:`check_issue_targets` (lengths in spans S, angles degrees)."""

    reach_spans: float = 1.0
    contact4_share: float = 0.90
    contact3_share: float = 0.99
    slip_ratio: float = 0.10
    foot_depth_spans: float = 0.02
    body_inside_frames: int = 0
    joint_inside_share: float = 0.01
    tilt_share_30: float = 0.90
    turn_deg: float = 15.0
    jump_spans: float = 0.5


@dataclass(frozen=True)
class ClearanceTargets:
    """Pass marks of issue #12 ("legs that never touch each other"), checked by :func:`check_clearance_targets`
    and kept apart from :class:`IssueTargets` (lengths in spans S).

    Attributes
    ----------
    legs_touching_share : float
        Most frames in which two bones of different legs may touch (``legs_touching_share``).
    leg_body_through_share : float
        Most frames in which a leg bone's centre line may enter the body (``leg_body_through_share``).
    neighbour_swing_frames : int
        Most frames in which two neighbouring legs may swing together.
    slip_ratio : float
        Largest planted-foot slip ratio.
    foot_depth_spans : float
        Deepest a foot tip may sink below the surface.
    """

    legs_touching_share: float = 0.0
    leg_body_through_share: float = 0.0
    neighbour_swing_frames: int = 0
    slip_ratio: float = 0.02
    foot_depth_spans: float = 0.005


@dataclass
class Recording:
    """Per-frame state of one spider's walk, world space, metres.

    Any object with these attributes can be passed to :func:`walk_figures`; it is converted to this class,
    which checks the shapes.

    Attributes
    ----------
    body_center : (F, 3) float array
        Body centre per frame: a point inside the thorax, clearly off the surface on the spider's side (not
        the body-frame origin on the surface). Every inside test starts from it, so it must be outside.
    body_up : (F, 3) float array
        Unit thorax +Z (dorsal) per frame.
    body_forward : (F, 3) float array
        Unit thorax +Y (forward) per frame.
    body_points : (F, P, 3) float array
        Points on the body surface (thorax front, abdomen tip, abdomen underside ...); P may be 0.
    leg_joints : (F, L, K, 3) float array
        Per leg (``L1..L4, R1..R4`` for a spider: L = 8): the hip, the inner joints and the foot tip, a chain
        of K - 1 bones (K = 6 for a spider's five bones).
    contact : (F, L) bool array
        Foot planted, per the simulation.
    span : float
        Leg span S in metres.
    fps : float
        Frames per second.
    target : (3,) float array or None
        Where the spider was sent, metres.
    """

    body_center: np.ndarray
    body_up: np.ndarray
    body_forward: np.ndarray
    body_points: np.ndarray
    leg_joints: np.ndarray
    contact: np.ndarray
    span: float
    fps: float = 24.0
    target: np.ndarray | None = None

    def __post_init__(self):
        def floats(name, tail):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            bad = arr.ndim != 1 + len(tail) or any(
                t is not None and s != t for s, t in zip(arr.shape[1:], tail, strict=True))
            if bad:
                want = ", ".join(["F"] + ["P" if t is None else str(t) for t in tail])
                raise ValueError(f"{name} must have shape ({want}), got {arr.shape}")
            setattr(self, name, arr)
            return arr

        centre = floats("body_center", (3,))
        n = len(centre)
        if n == 0:
            raise ValueError("a recording needs at least one frame")
        for name, tail in (("body_up", (3,)), ("body_forward", (3,)), ("body_points", (None, 3)),
                           ("leg_joints", (None, None, 3))):
            if len(floats(name, tail)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} frames, body_center has {n}")
        contact = np.asarray(self.contact, dtype=bool)
        legs = np.shape(self.leg_joints)[1]
        if contact.shape != (n, legs):
            raise ValueError(f"contact must have shape ({n}, {legs}), got {contact.shape}")
        self.contact = contact
        if self.target is not None:
            target = np.asarray(self.target, dtype=np.float64)
            if target.shape != (3,):
                raise ValueError(f"target must have shape (3,), got {target.shape}")
            self.target = target
        self.span = float(self.span)
        self.fps = float(self.fps)
        if not self.span > 0.0 or not self.fps > 0.0:
            raise ValueError(f"span and fps must be positive, got span={self.span}, fps={self.fps}")

    @property
    def frames(self) -> int:
        """Number of frames F."""
        return len(self.body_center)


# --------------------------------------------------------------------------------------------------------------
# Surface queries


def _points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    return pts


def nearest_surface(bvh: BVHTree, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest surface point of each point.

    Parameters
    ----------
    bvh : mathutils.bvhtree.BVHTree
    points : (N, 3) float array, metres.

    Returns
    -------
    location : (N, 3) float array, metres; NaN where the point is not finite or nothing was found.
    normal : (N, 3) float array, the face normal as wound (not turned toward the point); NaN likewise.
    distance : (N,) float array, metres; NaN for non-finite points, inf when the BVH found nothing.
    """
    pts = _points(points)
    n = len(pts)
    location = np.full((n, 3), np.nan)
    normal = np.full((n, 3), np.nan)
    distance = np.full(n, np.nan)
    finite = np.flatnonzero(np.isfinite(pts).all(axis=1))
    distance[finite] = np.inf
    find = bvh.find_nearest
    for i, p in zip(finite.tolist(), pts[finite].tolist(), strict=True):
        hit, nor, _index, dist = find(p)
        if hit is not None:
            location[i] = hit
            normal[i] = nor
            distance[i] = dist
    return location, normal, distance


def surface_distance(bvh: BVHTree, points: np.ndarray) -> np.ndarray:
    """Unsigned distance (N,) in metres from each of ``points`` (N, 3) to the surface (NaN if not finite)."""
    return nearest_surface(bvh, points)[2]


def _count_hits(ray_cast, a: list[float], d: list[float], length: float, eps: float) -> int:
    """Surface crossings along the segment ``a + t d``, ``eps <= t < length + eps`` (``d`` unit)."""
    count = 0
    t = 0.0
    limit = length + eps
    for _ in range(64):
        origin = (a[0] + d[0] * t, a[1] + d[1] * t, a[2] + d[2] * t)
        hit, _nor, _index, dist = ray_cast(origin, d, limit - t)
        if hit is None:
            break
        t_hit = t + dist
        if t_hit >= eps:
            count += 1
        t = t_hit + eps
        if t >= limit:
            break
    return count


def _chain_crossings(bvh: BVHTree, chains: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Inside flags (N, K-1) of chain points 1..K-1, and flags of segments crossed twice or more (N, K-1)."""
    n, k = chains.shape[:2]
    seg = np.diff(chains, axis=1)
    length = np.linalg.norm(seg, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = np.where(length[..., None] > 0.0, seg / length[..., None], 0.0)
    finite = np.isfinite(chains).all(axis=(1, 2))
    inside = np.zeros((n, k - 1), dtype=bool)
    through = np.zeros((n, k - 1), dtype=bool)
    ray_cast = bvh.ray_cast
    starts, dirs, lengths = chains[:, :-1].tolist(), direction.tolist(), length.tolist()
    for i in np.flatnonzero(finite).tolist():
        parity = False
        for j in range(k - 1):
            if lengths[i][j] > 0.0:
                hits = _count_hits(ray_cast, starts[i][j], dirs[i][j], lengths[i][j], eps)
                parity ^= bool(hits & 1)
                through[i, j] = hits >= 2
            inside[i, j] = parity
    return inside, through


def _eps(eps_spans: float, span: float, coords: np.ndarray) -> float:
    """Ray-cast slack in metres: ``eps_spans`` spans, at least the float32 resolution of the coordinates."""
    scale = np.nanmax(np.abs(coords)) if np.isfinite(coords).any() else 0.0
    return max(eps_spans * span, 4e-7 * float(scale))


def penetration_depth(bvh: BVHTree, chains: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """How deep each chain point lies inside the geometry, relative to the side the chain's root is on.

    Parameters
    ----------
    bvh : mathutils.bvhtree.BVHTree
    chains : (..., K, 3) float array, metres
        Polylines; point 0 is the root (e.g. the body centre), taken to be outside. K >= 2.
    eps : float, metres
        Ray-cast slack (see :attr:`MetricSettings.crossing_eps_spans`).

    Returns
    -------
    (..., K-1) float array, metres
        0 for points outside; for points inside (odd number of crossings from the root) the distance to
        the nearest surface point. NaN for chains with non-finite points.
    """
    chains = np.asarray(chains, dtype=np.float64)
    if chains.ndim < 2 or chains.shape[-1] != 3 or chains.shape[-2] < 2:
        raise ValueError(f"chains must have shape (..., K, 3) with K >= 2, got {chains.shape}")
    lead = chains.shape[:-2]
    flat = chains.reshape(-1, chains.shape[-2], 3)
    inside, _ = _chain_crossings(bvh, flat, eps)
    return _depths(bvh, flat, inside).reshape(*lead, flat.shape[1] - 1)


def _depths(bvh: BVHTree, flat: np.ndarray, inside: np.ndarray) -> np.ndarray:
    depth = np.zeros(inside.shape)
    depth[~np.isfinite(flat).all(axis=(1, 2))] = np.nan
    if inside.any():
        depth[inside] = surface_distance(bvh, flat[:, 1:][inside])
    return depth


# --------------------------------------------------------------------------------------------------------------
# Figures


def body_frames(up: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Rotation matrices (F, 3, 3) with columns x = right, y = forward, z = up, from (F, 3) up and forward.

    Forward is made orthogonal to up (Gram-Schmidt); neither needs to be exactly unit.
    """
    z = up / np.linalg.norm(up, axis=-1, keepdims=True)
    y = forward - (forward * z).sum(-1, keepdims=True) * z
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    return np.stack([np.cross(y, z), y, z], axis=-1)


def _nanmax(a: np.ndarray, default: float = 0.0) -> float:
    a = np.asarray(a, dtype=np.float64)
    a = a[~np.isnan(a)]
    return float(a.max()) if a.size else default


def _nanmean(a: np.ndarray, default: float = 0.0) -> float:
    a = np.asarray(a, dtype=np.float64)
    a = a[~np.isnan(a)]
    return float(a.mean()) if a.size else default


def _as_recording(rec: Any) -> Recording:
    if isinstance(rec, Recording):
        return rec
    names = [f.name for f in fields(Recording)]
    return Recording(**{name: getattr(rec, name) for name in names if hasattr(rec, name)})


def walk_figures(rec: Recording | Any, bvh: BVHTree, settings: MetricSettings | None = None,
                 leg_radii: np.ndarray | None = None) -> dict[str, Any]:
    """Everything measured about one walk.

    Parameters
    ----------
    rec : Recording, or any object with its attributes
    bvh : mathutils.bvhtree.BVHTree
        The surface walked on, world space.
    settings : MetricSettings, optional
    leg_radii : (B,) or (L, B) float array, spans S, optional
        Radius of each leg bone for the clearance figures. Default: the render mesh's
        (:func:`.clearance.default_leg_radii`: the generated species whose bone lengths the recording has,
        else the huntsman's body style).

    Returns
    -------
    dict
        Lengths in spans S, speeds in S per second, shares of frames in [0, 1]:

        * ``frames`` : int, F.
        * ``target_error_S`` : final distance from the body centre's nearest surface point to the target
          (straight line); None without a target, NaN if the last centre is NaN.
        * ``reached`` : ``target_error_S <= reach_spans`` (None without a target).
        * ``frames_to_reach`` : first frame index within ``reach_spans`` of the target, or None.
        * ``contact4_share``, ``contact3_share`` : frames with half the feet or more / half less one (>= 4 / >= 3
          of a spider's eight; ``feet_half`` the half) within ``contact_gap_spans`` of
          the surface, by measured distance whatever ``contact`` says.
        * ``planted_gap_max_S`` : farthest any foot flagged in ``contact`` is from the surface.
        * ``slip_ratio`` : mean speed of the feet planted in both of two consecutive frames over the mean
          body-centre speed; 0 when nothing moves, inf when the body stands still but planted feet slide.
        * ``foot_slip_S_per_s``, ``mean_speed_S_per_s`` : the two speeds of that ratio.
        * ``max_foot_depth_S`` : deepest foot tip inside the geometry (0 if none).
        * ``body_inside_frames`` : int, frames with a body point deeper than ``body_tol_spans``.
        * ``joint_inside_share`` : frames with a hip or inner joint deeper than ``joint_tol_spans`` (foot tips
          are left to ``max_foot_depth_S``).
        * ``bone_through_share`` : frames where a bone passes right through the geometry (two crossings).
        * ``tilt_share_30`` : frames where body_up is within 30 degrees of the surface normal at the centre's
          nearest point, turned toward the centre. The direction from that point to the centre is used: the
          face normal inside a face, the bisector at an edge or corner.
        * ``mean_tilt_deg`` : mean of that angle.
        * ``max_turn_deg`` : largest frame-to-frame rotation of the body frame (from up and forward).
        * ``max_jump_S`` : largest frame-to-frame body-centre move.
        * ``any_nan`` : bool, NaN or inf in any input array. NaN frames are left out of the other figures.
        * ``duty_factor`` : list of L shares of frames planted (``L1..L4, R1..R4`` for a spider);
          ``duty_by_leg`` the same
          keyed by leg name.
        * ``max_swinging`` : int, most legs swinging at once; ``mean_swinging`` its mean.
        * ``neighbour_swing_frames`` : int, frames where two neighbouring legs swing together
          (``skeleton.LegLayout.neighbour_pairs``: same side adjacent and left/right pairs).

        Leg clearance (issue #12; :mod:`.clearance`): every leg bone is a capsule, its centre line from joint to
        joint and its radius from ``leg_radii``. Bone pairs: any two bones of different legs, except the
        coxa-coxa pairs of neighbouring legs (they meet inside the carapace, already in the rest pose).

        * ``leg_clearance_min_spans`` : smallest over frames and bone pairs of (exact distance between the two
          centre-line segments) - (sum of their radii); negative: touching or through each other. None with
          fewer than two legs.
        * ``legs_touching_share`` : frames in which any pair's clearance is below 0.
        * ``leg_clearance_min_frame`` : frame index (0-based) of that smallest clearance;
          ``leg_clearance_min_bones`` the two bones, e.g. ``"L2.tibia/L3.femur"``.
        * ``leg_clearance_beyond_hips_min_spans``, ``legs_touching_beyond_hips_share`` : the same two figures
          without the contacts at the hips (both closest points on a coxa, or on a femur within its radius of the
          coxa-femur joint: the joint balls of neighbouring legs bumping beside the body), so legs crossing
          further out show apart; None / 0 likewise.
        * ``leg_body_clearance_min_spans`` : smallest distance from a leg bone's centre line (femur to foot:
          the coxa is rooted in the body) to the cephalothorax and abdomen shells (ellipsoids from the body
          points, :func:`.clearance.body_ellipsoids`), minus the bone's radius; None when ``body_points`` are not
          a generated spider's 12 (or an insect's 15). ``leg_body_min_bone`` names the bone.
        * ``leg_body_through_share`` : frames in which a leg bone's centre line enters a body shell (None
          likewise).
    """
    rec = _as_recording(rec)
    cfg = settings or MetricSettings()
    span, n = rec.span, rec.frames
    centre = rec.body_center
    eps = _eps(cfg.crossing_eps_spans, span, centre)
    fig: dict[str, Any] = {"frames": n}

    location, face_normal, centre_gap = nearest_surface(bvh, centre)

    # Target.
    fig["target_error_S"] = fig["reached"] = fig["frames_to_reach"] = None
    if rec.target is not None:
        error = np.linalg.norm(location - rec.target, axis=-1) / span
        fig["target_error_S"] = float(error[-1])
        fig["reached"] = bool(error[-1] <= cfg.reach_spans)
        within = np.flatnonzero(error <= cfg.reach_spans)
        fig["frames_to_reach"] = int(within[0]) if within.size else None

    # Feet on the surface.
    n_legs, n_points = rec.leg_joints.shape[1:3]
    feet = rec.leg_joints[:, :, FOOT]
    foot_gap = surface_distance(bvh, feet.reshape(-1, 3)).reshape(n, n_legs) / span
    touching = (foot_gap <= cfg.contact_gap_spans).sum(axis=1)
    half = n_legs // 2  # 4 of a spider's 8 feet, 3 of an ant's 6
    fig["feet_half"] = half
    fig["contact4_share"] = float(np.mean(touching >= half))
    fig["contact3_share"] = float(np.mean(touching >= half - 1))
    fig["planted_gap_max_S"] = _nanmax(np.where(rec.contact, foot_gap, np.nan))

    # Sliding feet.
    body_step = np.linalg.norm(np.diff(centre, axis=0), axis=-1)
    foot_step = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
    held = rec.contact[1:] & rec.contact[:-1]
    body_speed = _nanmean(body_step) * rec.fps / span
    foot_speed = _nanmean(foot_step[held]) * rec.fps / span
    fig["mean_speed_S_per_s"] = body_speed
    fig["foot_slip_S_per_s"] = foot_speed
    if body_speed > 1e-9:
        fig["slip_ratio"] = foot_speed / body_speed
    else:
        fig["slip_ratio"] = 0.0 if foot_speed <= 1e-9 else float("inf")

    # Penetration: legs as chains centre -> hip -> ... -> foot, body points straight off the centre.
    legs = np.concatenate([np.broadcast_to(centre[:, None, None], (n, n_legs, 1, 3)), rec.leg_joints], axis=2)
    legs = legs.reshape(n * n_legs, n_points + 1, 3)
    inside, through = _chain_crossings(bvh, legs, eps)
    leg_depth = _depths(bvh, legs, inside).reshape(n, n_legs, n_points) / span
    fig["max_foot_depth_S"] = _nanmax(leg_depth[:, :, FOOT])
    fig["joint_inside_share"] = float(np.mean((leg_depth[:, :, :FOOT] > cfg.joint_tol_spans).any(axis=(1, 2))))
    fig["bone_through_share"] = float(np.mean(through.reshape(n, n_legs * n_points).any(axis=1)))
    n_body = rec.body_points.shape[1]
    if n_body:
        body = np.stack([np.broadcast_to(centre[:, None], rec.body_points.shape), rec.body_points], axis=2)
        body = body.reshape(n * n_body, 2, 3)
        inside, _ = _chain_crossings(bvh, body, eps)
        body_depth = _depths(bvh, body, inside).reshape(n, n_body) / span
        fig["body_inside_frames"] = int((body_depth > cfg.body_tol_spans).any(axis=1).sum())
    else:
        fig["body_inside_frames"] = 0

    # Tilt against the surface normal at the centre's nearest point, turned toward the centre.
    up = rec.body_up / np.linalg.norm(rec.body_up, axis=-1, keepdims=True)
    offset = centre - location
    offset_len = np.linalg.norm(offset, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        toward = offset / offset_len
        flip = np.where((face_normal * up).sum(-1, keepdims=True) < 0.0, -1.0, 1.0)
        normal = np.where(offset_len > eps, toward, face_normal * flip)
        tilt = np.degrees(np.arccos(np.clip((up * normal).sum(-1), -1.0, 1.0)))
    fig["tilt_share_30"] = float(np.mean(tilt <= TILT_LIMIT_DEG))
    fig["mean_tilt_deg"] = _nanmean(tilt)

    # Smoothness.
    if n > 1:
        with np.errstate(invalid="ignore", divide="ignore"):
            frames = body_frames(rec.body_up, rec.body_forward)
            relative = np.einsum("fji,fjk->fik", frames[:-1], frames[1:])
            cos_turn = np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        fig["max_turn_deg"] = _nanmax(np.degrees(np.arccos(cos_turn)))
    else:
        fig["max_turn_deg"] = 0.0
    fig["max_jump_S"] = _nanmax(body_step) / span

    arrays = (centre, rec.body_up, rec.body_forward, rec.body_points, rec.leg_joints)
    fig["any_nan"] = bool(not all(np.isfinite(a).all() for a in arrays))

    # Gait.
    swinging = ~rec.contact
    duty = rec.contact.mean(axis=0)
    fig["duty_factor"] = [float(d) for d in duty]
    legs = leg_layout(rec.contact.shape[1] // 2)
    fig["duty_by_leg"] = {name: float(d) for name, d in zip(legs.names, duty, strict=True)}
    n_swing = swinging.sum(axis=1)
    fig["max_swinging"] = int(n_swing.max())
    fig["mean_swinging"] = float(n_swing.mean())
    pairs = np.array(legs.neighbour_pairs)
    fig["neighbour_swing_frames"] = int((swinging[:, pairs[:, 0]] & swinging[:, pairs[:, 1]]).any(axis=1).sum())
    fig.update(clearance_figures(rec, leg_radii))
    return fig


def clearance_figures(rec: Recording | Any, leg_radii: np.ndarray | None = None) -> dict[str, Any]:
    """The leg clearance figures of :func:`walk_figures` alone (no surface needed); see there."""
    rec = _as_recording(rec)
    span, joints = rec.span, rec.leg_joints
    n_legs, n_bones = joints.shape[1], joints.shape[2] - 1
    species = clearance.identify_species(joints, span)
    if leg_radii is None:
        radii = clearance.default_leg_radii(joints, span)
    else:
        radii = np.asarray(leg_radii, dtype=np.float64)
        if radii.shape not in ((n_bones,), (n_legs, n_bones)):
            raise ValueError(f"leg_radii must have shape ({n_bones},) or ({n_legs}, {n_bones}), got {radii.shape}")
    radii = np.broadcast_to(radii, (n_legs, n_bones)) * span
    names = clearance.bone_names(n_legs, n_bones, species)
    fig: dict[str, Any] = {"leg_clearance_min_spans": None, "legs_touching_share": 0.0,
                           "leg_clearance_min_frame": None, "leg_clearance_min_bones": None,
                           "leg_clearance_beyond_hips_min_spans": None, "legs_touching_beyond_hips_share": 0.0}
    if n_legs >= 2 and n_bones >= 1:
        c = clearance.leg_clearance(joints, radii)
        if c.gap.size:
            with np.errstate(invalid="ignore"):
                touching = c.gap < 0.0
            fig["legs_touching_share"] = float(np.mean(touching.any(axis=1)))
            fig["legs_touching_beyond_hips_share"] = float(np.mean((touching & ~c.at_hips).any(axis=1)))
            if np.isfinite(c.gap).any():
                frame, pair = divmod(int(np.nanargmin(c.gap)), c.gap.shape[1])
                fig["leg_clearance_min_spans"] = float(c.gap[frame, pair]) / span
                fig["leg_clearance_min_frame"] = frame
                fig["leg_clearance_min_bones"] = f"{names[c.first[pair]]}/{names[c.second[pair]]}"
            beyond = np.where(c.at_hips, np.nan, c.gap)
            if np.isfinite(beyond).any():
                fig["leg_clearance_beyond_hips_min_spans"] = float(np.nanmin(beyond)) / span
    fig["leg_body_clearance_min_spans"] = fig["leg_body_min_bone"] = fig["leg_body_through_share"] = None
    body = clearance.leg_body_clearance(joints, radii, rec.body_points) if n_bones >= 2 else None
    if body is not None and np.isfinite(body).any():
        flat = int(np.nanargmin(body))
        _frame, leg, bone = np.unravel_index(flat, body.shape)
        fig["leg_body_clearance_min_spans"] = float(body.reshape(-1)[flat]) / span
        fig["leg_body_min_bone"] = names[leg * n_bones + bone + 1]
        with np.errstate(invalid="ignore"):
            through = body + radii[None, :, 1:] < 0.0
        fig["leg_body_through_share"] = float(np.mean(through.any(axis=(1, 2))))
    return fig


def _fails(value: Any, limit: float, at_most: bool = True) -> bool:
    """True when ``value`` is missing, NaN, or on the wrong side of ``limit``."""
    if value is None:
        return True
    return not (value <= limit if at_most else value >= limit)


def check_issue_targets(fig: dict[str, Any], targets: IssueTargets | None = None) -> list[str]:
    """Failures of the figures of :func:`walk_figures` against the issue's targets, as readable sentences.

    The target check is skipped when the walk had no target. An empty list means every target is met.
    """
    t = targets or IssueTargets()
    failures: list[str] = []
    if fig.get("target_error_S") is not None and _fails(fig["target_error_S"], t.reach_spans):
        failures.append(f"target not reached: final distance {fig['target_error_S']:.2f} S > {t.reach_spans:g} S")
    half = fig.get("feet_half", 4)
    if _fails(fig["contact4_share"], t.contact4_share, at_most=False):
        failures.append(f">= {half} feet on the surface in only {fig['contact4_share']:.1%} of frames "
                        f"(needs {t.contact4_share:.0%})")
    if _fails(fig["contact3_share"], t.contact3_share, at_most=False):
        failures.append(f">= {half - 1} feet on the surface in only {fig['contact3_share']:.1%} of frames "
                        f"(needs {t.contact3_share:.0%})")
    if _fails(fig["slip_ratio"], t.slip_ratio):
        failures.append(f"planted feet slide: slip ratio {fig['slip_ratio']:.3f} > {t.slip_ratio:g}")
    if _fails(fig["max_foot_depth_S"], t.foot_depth_spans):
        failures.append(f"a foot sinks {fig['max_foot_depth_S']:.3f} S below the surface "
                        f"(limit {t.foot_depth_spans:g} S)")
    if _fails(fig["body_inside_frames"], t.body_inside_frames):
        failures.append(f"a body point is inside the geometry in {fig['body_inside_frames']} frames")
    if fig["joint_inside_share"] is None or not fig["joint_inside_share"] < t.joint_inside_share:
        failures.append(f"leg joints inside the geometry in {fig['joint_inside_share']:.1%} of frames "
                        f"(must be < {t.joint_inside_share:.0%})")
    if _fails(fig["tilt_share_30"], t.tilt_share_30, at_most=False):
        failures.append(f"body within 30 degrees of the surface normal in only {fig['tilt_share_30']:.1%} "
                        f"of frames (needs {t.tilt_share_30:.0%})")
    if _fails(fig["max_turn_deg"], t.turn_deg):
        failures.append(f"body turns {fig['max_turn_deg']:.1f} degrees in one frame (limit {t.turn_deg:g})")
    if _fails(fig["max_jump_S"], t.jump_spans):
        failures.append(f"body jumps {fig['max_jump_S']:.2f} S in one frame (limit {t.jump_spans:g} S)")
    if fig["any_nan"]:
        failures.append("the recording contains NaN or infinite values")
    return failures


def check_clearance_targets(fig: dict[str, Any], targets: ClearanceTargets | None = None) -> list[str]:
    """Failures of the figures of :func:`walk_figures` against issue #12's pass marks (:class:`ClearanceTargets`),
    as readable sentences; an empty list means every mark is met. Figures missing from ``fig`` (as from
    :func:`clearance_figures` alone) and a leg-body figure of None are not checked. Not part of
    :func:`check_issue_targets`."""
    t = targets or ClearanceTargets()
    failures: list[str] = []
    if "legs_touching_share" in fig and _fails(fig["legs_touching_share"], t.legs_touching_share):
        failures.append(f"legs touch each other in {fig['legs_touching_share']:.1%} of frames (closest "
                        f"{fig['leg_clearance_min_spans']:.4f} S, {fig['leg_clearance_min_bones']} at frame index "
                        f"{fig['leg_clearance_min_frame']})")
    through = fig.get("leg_body_through_share")
    if through is not None and _fails(through, t.leg_body_through_share):
        failures.append(f"a leg bone passes through the body in {through:.1%} of frames "
                        f"({fig['leg_body_min_bone']}, clearance {fig['leg_body_clearance_min_spans']:.4f} S)")
    if "neighbour_swing_frames" in fig and _fails(fig["neighbour_swing_frames"], t.neighbour_swing_frames):
        failures.append(f"neighbouring legs swing together in {fig['neighbour_swing_frames']} frames")
    if "slip_ratio" in fig and _fails(fig["slip_ratio"], t.slip_ratio):
        failures.append(f"planted feet slide: slip ratio {fig['slip_ratio']:.3f} > {t.slip_ratio:g}")
    if "max_foot_depth_S" in fig and _fails(fig["max_foot_depth_S"], t.foot_depth_spans):
        failures.append(f"a foot sinks {fig['max_foot_depth_S']:.4f} S below the surface "
                        f"(limit {t.foot_depth_spans:g} S)")
    return failures


def to_recording(records, span: float, fps: float, target=None) -> Recording:
    """Stack one spider's frame records (``arachnid_addon.sim`` FrameRecords, F of them) into a Recording."""
    return Recording(
        body_center=np.array([r.body_center for r in records]),
        body_up=np.array([r.frame[:, 2] for r in records]),
        body_forward=np.array([r.frame[:, 1] for r in records]),
        body_points=np.array([r.body_points for r in records]),
        leg_joints=np.array([r.leg_joints for r in records]),
        contact=np.array([r.contact for r in records]),
        span=span, fps=fps, target=None if target is None else np.asarray(target, float),
    )
