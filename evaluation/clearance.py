"""How close a spider's legs come to each other and to its body, measured on the bones' centre lines.

Every leg bone is taken as a capsule: its centre line (joint to joint, from the recording's ``leg_joints``)
and one radius, the largest radius of its tube in the render mesh (:func:`leg_bone_radii`, read from
``arachnid_addon.sim.body_mesh``), so the capsule encloses the tube (the thin spines left out). The tubes
taper and bulge at the joints, so this is conservative by up to 0.003 S a bone at the knees (huntsman femur:
0.0157 S at its head, 0.0127 S at the knee) and 0.0045 S at a foot tip. Two bones touch when the exact
distance between their centre-line segments is less than the sum of their radii; the *clearance* is that
distance minus the two radii (negative: touching or through each other).

Which bone pairs count: every pair of bones of two different legs, except the coxa-coxa pairs of
neighbouring legs (same-side neighbours and left/right partners, ``LegLayout.neighbour_pairs``). The coxae
start inside the carapace, on the hip ellipse, and those of neighbouring legs already overlap in the rest
pose (huntsman: L2-L3 by 0.009 S, L1-L2 by 0.006 S; wolf: L4-R4 by 0.001 S), where the meshes meet inside
the body. A coxa against any other bone of another leg counts, and so do the coxae of legs that are not
neighbours (at rest every counted pair is clear: huntsman by 0.012 S or more, wolf 0.022 S). Contacts whose
two closest points both lie at the coxa-femur joints (on a coxa, or on a femur within its radius of the
joint: :attr:`LegClearance.at_hips`) are flagged, so the hip joints of neighbours bumping beside the body can
be told from legs crossing further out.

The body: the cephalothorax and abdomen shells of the render mesh as ellipsoids (:func:`body_ellipsoids`),
each split at its equator into an upper and a lower half with its own height, as the shells are (the
shells are blunter than ellipsoids: their vertices lie up to 0.005 S (huntsman) / 0.006 S (wolf) outside).
Bones from the femur on are measured against them (the coxa is rooted inside the carapace). The distance
from a point to an ellipsoid is the first-order estimate ``k0 (k0 - 1) / k1`` (``k0 = |x / a|``,
``k1 = |x / a^2|``): exact on the surface and along the axes, and within a few per cent of the gap in the
range that matters (a few hundredths of a span); a segment is evaluated at 9 points plus its point nearest
the ellipsoid centre in the ellipsoid's scaled space, so a centre line that enters the body is found. At
rest the hind femur is the closest bone (huntsman: capsule clearance -0.005 S, centre line 0.010 S outside
the abdomen; wolf: -0.026 S, its centre line 0.01 S inside the abdomen mesh over its first 15 %).

Lengths are metres unless suffixed ``_S`` (spans). Everything is vectorised over frames x bone pairs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from arachnid_addon.sim.body_mesh import BodyStyle, leg_thickness, leg_tube_radii, style_tube_radii
from arachnid_addon.sim.skeleton import SPECIES, LegLayout, build_skeleton, leg_layout

#: Shares of the skeleton's semi-axes the render mesh's shells use (``body_mesh._add_cephalothorax`` and
#: ``_add_abdomen``): (length, width, height above, height below), and the abdomen shell's forward shift
#: (in abdomen semi-lengths) from the centre of the skeleton's abdomen ellipsoid.
CEPHALOTHORAX_SHELL = (1.0, 1.0, 0.85, 0.75)
ABDOMEN_SHELL = (1.04, 1.0, 0.80, 0.85)
ABDOMEN_SHELL_SHIFT = 0.04
#: Points along a bone at which the leg-body distance is evaluated (plus the one nearest the centre).
BODY_SAMPLES = 9
#: Recorded bone lengths must match a species' to within this share to be taken for it.
SPECIES_MATCH_TOL = 0.02


#: The render mesh's leg tube radii (the sim's own, :mod:`arachnid_addon.sim.body_mesh`): style_radii (B,) and
#: leg_bone_radii (L, B), in spans.
style_radii = style_tube_radii
leg_bone_radii = leg_tube_radii


@cache
def _species_table(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(bone lengths (L, B), radii (L, B)) of a species, both in spans."""
    skel = build_skeleton(1.0, name)
    return skel.lengths.copy(), leg_bone_radii(skel)


def _recorded_lengths(leg_joints: np.ndarray, span: float) -> np.ndarray:
    """(L, B) median recorded bone lengths, in spans."""
    lengths = np.linalg.norm(np.diff(np.asarray(leg_joints, float), axis=2), axis=-1)  # (F, L, B)
    with np.errstate(invalid="ignore"):
        return np.nanmedian(lengths, axis=0) / span


def identify_species(leg_joints: np.ndarray, span: float) -> str | None:
    """The generated species whose bone lengths (in spans) the recorded legs (F, L, K, 3) have, or None."""
    lengths = _recorded_lengths(leg_joints, span)
    for name in SPECIES:
        ref, _ = _species_table(name)
        if ref.shape == lengths.shape and np.all(np.abs(lengths - ref) <= SPECIES_MATCH_TOL * ref):
            return name
    return None


def default_leg_radii(leg_joints: np.ndarray, span: float) -> np.ndarray:
    """(L, B) bone radii in spans for a recording: the matching generated species' (:func:`identify_species`),
    otherwise the default (huntsman) body style's, resampled to B bones and thickened by each leg's recorded
    reach as the mesh does."""
    name = identify_species(leg_joints, span)
    if name is not None:
        return _species_table(name)[1].copy()
    lengths = _recorded_lengths(leg_joints, span)
    reach = lengths.sum(axis=1)
    thickness = leg_thickness(reach) if np.all(reach > 0.0) else np.ones(len(reach))
    return thickness[:, None] * style_radii(BodyStyle(), lengths.shape[1])[None, :]


def bone_names(n_legs: int, n_bones: int, species: str | None) -> list[str]:
    """``"L1.coxa"`` ... per bone (leg-major), or ``"L1.b0"`` ... when the species is unknown."""
    legs = leg_layout(n_legs // 2).names if n_legs % 2 == 0 and n_legs else [f"leg{k}" for k in range(n_legs)]
    segs = SPECIES[species].segment_names if species else ()
    if len(segs) != n_bones:
        segs = tuple(f"b{k}" for k in range(n_bones))
    return [f"{leg}.{seg}" for leg in legs for seg in segs]


# --------------------------------------------------------------------------------------------------------------
# Segment geometry


def segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray,
                     q2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact distance between segments ``p1 q1`` and ``p2 q2`` (broadcast arrays (..., 3)).

    The closest points of two segments (Ericson, *Real-Time Collision Detection*, 5.1.9), handling
    parallel and zero-length segments. Returns (distance (...,), s (...,), t (...,)): the closest points are
    ``p1 + s (q1 - p1)`` and ``p2 + t (q2 - p2)``, ``s, t`` in [0, 1].
    """
    p1, q1, p2, q2 = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (p1, q1, p2, q2)))
    d1, d2 = np.moveaxis(q1 - p1, -1, 0), np.moveaxis(q2 - p2, -1, 0)
    r = np.moveaxis(p1 - p2, -1, 0)
    return _closest(d1, d2, r, _dot(d1, d1), _dot(d2, d2))


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Dot products of component-first arrays (3, ...)."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _closest(d1: np.ndarray, d2: np.ndarray, r: np.ndarray, a: np.ndarray,
             e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment-segment distance from component-first directions ``d1, d2`` (3, ...), the start offset
    ``r = p1 - p2`` and the squared lengths ``a = |d1|^2, e = |d2|^2``.

    s is first the closest point of the two lines on segment 1 (clamped; 0 for parallel lines), t the point of
    segment 2 nearest it (clamped), then s the point of segment 1 nearest that: Ericson's closest points (his
    cases all end at the s that is optimal for the clamped t). Zero-length segments give s or t = 0.
    """
    b, c, f = _dot(d1, d2), _dot(d1, r), _dot(d2, r)
    denom = a * e
    denom -= b * b
    a_safe = np.where(a > 0.0, a, 1.0)
    e_safe = np.where(e > 0.0, e, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = b * f
        s -= c * e
        s /= np.where(denom > 0.0, denom, 1.0)
        s[~(denom > 1e-12 * a * e)] = 0.0
    np.clip(s, 0.0, 1.0, out=s)
    t = b * s
    t += f
    t /= e_safe
    np.clip(t, 0.0, 1.0, out=t)
    s = b * t
    s -= c
    s /= a_safe
    np.clip(s, 0.0, 1.0, out=s)
    dist2 = np.zeros_like(s)
    for k in range(3):
        g = s * d1[k]
        g += r[k]
        g -= t * d2[k]
        g *= g
        dist2 += g
    return np.sqrt(dist2, out=dist2), s, t


def bone_pairs(layout: LegLayout, n_bones: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (into leg-major bones, leg * B + bone) of the bone pairs :func:`leg_clearance` measures:
    bones of different legs, without the coxa-coxa pairs of neighbouring legs (see the module docstring)."""
    n_legs = layout.n_legs
    neighbours = {tuple(sorted(p)) for p in layout.neighbour_pairs}
    first, second = [], []
    for la in range(n_legs):
        for lb in range(la + 1, n_legs):
            for ba in range(n_bones):
                for bb in range(n_bones):
                    if ba == 0 and bb == 0 and (la, lb) in neighbours:
                        continue
                    first.append(la * n_bones + ba)
                    second.append(lb * n_bones + bb)
    return np.array(first, dtype=np.int64), np.array(second, dtype=np.int64)


@dataclass
class LegClearance:
    """Clearances of the bone pairs of :func:`leg_clearance`, per frame (F) and pair (P); lengths in metres.

    Attributes
    ----------
    gap : (F, P) distance between the two centre lines minus the two radii (NaN where a point is NaN).
    first, second : (P,) leg-major bone indices (leg * B + bone) of each pair.
    s, t : (F, P) where the closest points lie along the first and the second bone (0 head, 1 tail).
    at_hips : (F, P) both closest points at the hips: on the coxa, or on the femur within its radius of the
        coxa-femur joint (the bulged joint balls of neighbouring legs, next to the body).
    """

    gap: np.ndarray
    first: np.ndarray
    second: np.ndarray
    s: np.ndarray
    t: np.ndarray
    at_hips: np.ndarray


def leg_clearance(leg_joints: np.ndarray, radii: np.ndarray,
                  pairs: tuple[np.ndarray, np.ndarray] | None = None) -> LegClearance:
    """The clearance of every counted pair of bones of different legs, in every frame.

    Parameters
    ----------
    leg_joints : (F, L, K, 3) float array, metres: the hip, inner joints and foot tip of each leg (B = K - 1 bones).
    radii : (B,) or (L, B) float array, metres.
    pairs : the bone pairs (leg-major indices), default :func:`bone_pairs` of the L legs.
    """
    joints = np.asarray(leg_joints, dtype=np.float64)
    n, n_legs, k = joints.shape[:3]
    n_bones = k - 1
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n_legs, n_bones)).reshape(-1)
    if pairs is None:
        pairs = bone_pairs(leg_layout(n_legs // 2), n_bones) if n_legs % 2 == 0 else _all_pairs(n_legs, n_bones)
    xyz = np.moveaxis(joints, -1, 0)  # (3, F, L, K), component first: dot products without a sum over axis 3
    heads = np.ascontiguousarray(xyz[..., :-1]).reshape(3, n, n_legs * n_bones)
    bones = np.ascontiguousarray(xyz[..., 1:]).reshape(3, n, n_legs * n_bones) - heads
    length2 = _dot(bones, bones)
    i, j = pairs
    dist, s, t = _closest(bones[:, :, i], bones[:, :, j], heads[:, :, i] - heads[:, :, j], length2[:, i],
                          length2[:, j])
    seg = np.arange(n_legs * n_bones) % n_bones
    gap = dist
    gap -= (radii[i] + radii[j])[None, :]
    # At the hips: both closest points on a coxa, or on a femur within its radius of the coxa-femur joint.
    at_hips = np.zeros(gap.shape, dtype=bool)
    near = np.flatnonzero((seg[i] <= 1) & (seg[j] <= 1))
    if near.size:
        with np.errstate(invalid="ignore", divide="ignore"):
            ball = radii[None, :] / np.sqrt(length2)  # the femur's share of its length within its radius
        ii, jj = i[near], j[near]
        end_i = (seg[ii] == 0)[None, :] | (s[:, near] <= ball[:, ii])
        end_j = (seg[jj] == 0)[None, :] | (t[:, near] <= ball[:, jj])
        at_hips[:, near] = end_i & end_j
    return LegClearance(gap=gap, first=i, second=j, s=s, t=t, at_hips=at_hips)


def _all_pairs(n_legs: int, n_bones: int) -> tuple[np.ndarray, np.ndarray]:
    legs = np.repeat(np.arange(n_legs), n_bones)
    i, j = np.triu_indices(n_legs * n_bones, k=1)
    keep = legs[i] != legs[j]
    return i[keep], j[keep]


# --------------------------------------------------------------------------------------------------------------
# Body


def body_ellipsoids(body_points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The cephalothorax and abdomen shells of a generated spider as ellipsoids, from its body points.

    ``body_points`` (F, P, 3) are ``Skeleton.body_points()`` posed (P = 12, or 15 with an insect's head): the
    extremes of the skeleton's cephalothorax (0-5: front, back, right, left, bottom, top) and abdomen
    (6-11: rear tip, bottom, top, right, left, underside) ellipsoids, each moving with its bone. Returns
    ``(centre (F, 2, 3), axes (F, 2, 3, 3) unit columns x, y, z, semi (2, 4, F): x, y, z above, z below)``
    with the shells' shares (:data:`CEPHALOTHORAX_SHELL`, :data:`ABDOMEN_SHELL`) applied, or None when the
    points are not in that layout.
    """
    pts = np.asarray(body_points, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[1] not in (12, 15):
        return None
    centres, axes, semis = [], [], []
    for (front, back, right, left, bottom, top), shell, shift in (
            ((0, 1, 2, 3, 4, 5), CEPHALOTHORAX_SHELL, 0.0), ((None, 6, 9, 10, 7, 8), ABDOMEN_SHELL,
                                                               ABDOMEN_SHELL_SHIFT)):
        c = 0.5 * (pts[:, right] + pts[:, left])
        x = 0.5 * (pts[:, right] - pts[:, left])
        z = 0.5 * (pts[:, top] - pts[:, bottom])
        y = 0.5 * (pts[:, front] - pts[:, back]) if front is not None else c - pts[:, back]
        lengths = [np.linalg.norm(v, axis=-1) for v in (x, y, z)]
        if not all(np.all(v > 0.0) for v in lengths):
            return None
        unit = np.stack([v / ln[:, None] for v, ln in zip((x, y, z), lengths, strict=True)], axis=-1)
        centres.append(c + shift * y)
        axes.append(unit)
        semis.append(np.stack([shell[1] * lengths[0], shell[0] * lengths[1], shell[2] * lengths[2],
                               shell[3] * lengths[2]]))
    return np.stack(centres, axis=1), np.stack(axes, axis=1), np.stack(semis)


def ellipsoid_distance(local: np.ndarray, semi: np.ndarray) -> np.ndarray:
    """Signed distance estimate (metres; negative inside) of points ``local`` (..., 3) in an ellipsoid's own
    frame to its surface; ``semi`` (..., 4) are its x, y semi-axes and its z semi-axis above and below the
    equator. ``k0 (k0 - 1) / k1``: exact on the surface and along the axes, first-order near it."""
    local, semi = np.asarray(local, dtype=np.float64), np.asarray(semi, dtype=np.float64)
    return _ellipsoid_sdf(local[..., 0], local[..., 1], local[..., 2], semi[..., 0], semi[..., 1], semi[..., 2],
                          semi[..., 3])


def _ellipsoid_sdf(x, y, z, sx, sy, top, bottom):
    sz = np.where(z >= 0.0, top, bottom)
    ux, uy, uz = x / sx, y / sy, z / sz
    k0 = np.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / sx, uy / sy, uz / sz
    k1 = np.sqrt(ux * ux + uy * uy + uz * uz)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(k1 > 0.0, k0 * (k0 - 1.0) / np.where(k1 > 0.0, k1, 1.0), -np.minimum(sx, np.minimum(sy, sz)))


def leg_body_clearance(leg_joints: np.ndarray, radii: np.ndarray, body_points: np.ndarray,
                       first_bone: int = 1) -> np.ndarray | None:
    """(F, L, B - first_bone) distance from each leg bone's centre line to the body shells, minus its radius
    (metres; negative: into the body), or None when the body points are not a generated spider's.

    ``radii`` (B,) or (L, B) in metres; bones before ``first_bone`` (the coxa) are left out.
    """
    shells = body_ellipsoids(body_points)
    if shells is None:
        return None
    centre, axes, semi = shells
    joints = np.asarray(leg_joints, dtype=np.float64)
    n, n_legs, k = joints.shape[:3]
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n_legs, k - 1))[:, first_bone:]
    samples = np.linspace(0.0, 1.0, BODY_SAMPLES)
    best = None
    for e in range(centre.shape[1]):
        local = np.einsum("flki,fij->jflk", joints - centre[:, e, None, None], axes[:, e])  # (3, F, L, K)
        h, tail = local[:, :, :, first_bone:-1], local[:, :, :, first_bone + 1:]
        d = tail - h
        sx, sy, top, bottom = (v[:, None, None, None] for v in semi[e])
        # The segment's point nearest the centre in the ellipsoid's scaled space (mean height of the halves):
        # whether the bone enters the ellipsoid is decided there.
        sz = 0.5 * (top + bottom)
        hs = (h[0] / sx[..., 0], h[1] / sy[..., 0], h[2] / sz[..., 0])
        ds = (d[0] / sx[..., 0], d[1] / sy[..., 0], d[2] / sz[..., 0])
        dd = ds[0] * ds[0] + ds[1] * ds[1] + ds[2] * ds[2]
        with np.errstate(invalid="ignore", divide="ignore"):
            u = -(hs[0] * ds[0] + hs[1] * ds[1] + hs[2] * ds[2]) / np.where(dd > 0.0, dd, 1.0)
        u = np.clip(np.nan_to_num(u), 0.0, 1.0)
        ts = np.concatenate([np.broadcast_to(samples, u.shape + (BODY_SAMPLES,)), u[..., None]], axis=-1)
        x, y, z = (h[c][..., None] + ts * d[c][..., None] for c in range(3))
        dist = _ellipsoid_sdf(x, y, z, sx, sy, top, bottom).min(axis=-1)
        best = dist if best is None else np.minimum(best, dist)
    return best - radii[None]
