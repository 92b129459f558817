"""Legs kept out of the body: an IK term that moves a leg's joint out of the body's shells, the foot kept on its
target (issue #12: no leg bone passes through the body).

The body is the render mesh's shells (:func:`.body_mesh.body_shells`), each taken as an ellipsoid with a
height above and below its equator; the abdomen's shells turn with the abdomen's bend about the pedicel.
A leg bone (from the femur on: the coxa is rooted in the body) whose tube comes within
:attr:`BodyClearanceSettings.margin_share` of a shell has the chain point at its nearer end moved out along
the shell's normal, in the foot task's null space (:meth:`.ik.IKSolver.clear_joint`); the new pose is kept only
where the foot stays within :attr:`BodyClearanceSettings.slack_share` of where it was. On open ground a hind
leg's femur runs beside the abdomen when the foot is far behind, and most of all as the foot lifts from there:
that is where the term acts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import einsum, flatnonzero
from .body_mesh import body_shells
from .ik import IKSolver
from .skeleton import Skeleton, abdomen_rotation


@dataclass(frozen=True)
class BodyClearanceSettings:
    """How far the legs are kept from the body (shares of the leg span S)."""

    trigger_share: float = 0.0
    """Bones whose tube comes closer than this to a shell are moved (0: touching it)."""
    margin_share: float = 0.006
    """The clearance they are moved out to, between the bone's tube and the shell."""
    push_share: float = 0.004
    """Moved this much beyond the margin, so one null-space solve gets clear."""
    slack_share: float = 0.004
    """The most a planted foot may miss its target more than before for the body's sake."""
    swing_slack_share: float = 0.03
    """The same for a swinging foot (on its way along an arc: the arc may give)."""
    min_lever: float = 0.25
    """A joint is moved at most 1 / min_lever times as far as the point of its bone nearest the shell must."""
    iterations: int = 6
    """Null-space iterations of each solve (:meth:`.ik.IKSolver.clear_joint`)."""
    rounds: int = 2
    """Solves per step (the null-space step moves a joint only part of the way)."""


BODY_CLEARANCE = BodyClearanceSettings()

BONE_SAMPLES = 9
"""Points evenly along a bone (ends included) at which its distance from a shell is estimated, besides the
bone's point nearest the shell's centre."""
_SAMPLES = np.linspace(0.0, 1.0, BONE_SAMPLES)
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False
_XY_TOP, _XY_BOTTOM = np.array([0, 1, 2]), np.array([0, 1, 3])  # a shell's semi-axes above / below its equator


@dataclass(frozen=True)
class ShellTable:
    """The body shells of N spiders, padded to E shells each (rest body frame, metres).

    centre (N, E, 3); semi (N, E, 4) the semi-axes x (width), y (length), z above and z below the equator;
    on_abdomen (N, E) bool, turned with the abdomen's bend about ``pivot`` (N, 3), the pedicel; active (N, E) bool
    (False: padding, or a rig without shells). Worked out from those (:meth:`padded`): bound (N, E, 3) the
    semi-axes of the ellipsoid bounding each shell (its taller half-height both ways; see :func:`legs_near`) and
    bound_min (N, E) the smallest of them; extent (N,) the radius about the pedicel of a sphere holding every
    shell however the abdomen bends or sways (it turns about the pedicel); band (N, 3) the band the rest shells
    cover seen from above: y_back, y_front and the half-width about the midline (zeros without shells); offset
    (N, E, 3) each rest centre from the pivot; gauge (N, E, 11) what :func:`bone_shell_gaps` reads of the
    semi-axes (:func:`shell_gauge`); full, every shell active (no padding: nothing to mask).
    """

    centre: np.ndarray
    semi: np.ndarray
    on_abdomen: np.ndarray
    active: np.ndarray
    pivot: np.ndarray
    bound: np.ndarray
    bound_min: np.ndarray
    extent: np.ndarray
    band: np.ndarray
    offset: np.ndarray
    gauge: np.ndarray
    full: bool

    @classmethod
    def of(cls, skeletons: list[Skeleton]) -> ShellTable:
        shells = [list(body_shells(sk).values()) for sk in skeletons]
        n, e = len(skeletons), max([len(s) for s in shells] + [1])
        centre, semi = np.zeros((n, e, 3)), np.ones((n, e, 4))
        on_abdomen, active = np.zeros((n, e), dtype=bool), np.zeros((n, e), dtype=bool)
        for k, parts in enumerate(shells):
            for j, (shell, bone) in enumerate(parts):
                centre[k, j] = shell.center
                semi[k, j] = (shell.b, shell.a, shell.c_top, shell.c_bottom)
                on_abdomen[k, j] = bone == "abdomen"
                active[k, j] = True
        pivot = np.array([[0.0, sk.pedicel_y, sk.body_height] for sk in skeletons])
        return cls.padded(centre, semi, on_abdomen, active, pivot)

    @classmethod
    def padded(cls, centre, semi, on_abdomen, active, pivot) -> ShellTable:
        """The table of these arrays (shapes as the class states), the rest worked out."""
        bound = np.concatenate([semi[..., :2], np.maximum(semi[..., 2:3], semi[..., 3:4])], axis=-1)
        off = centre - pivot[:, None]
        extent = np.where(active, np.sqrt(einsum("nei,nei->ne", off, off)) + bound.max(axis=-1), 0.0).max(axis=1)
        y, some = centre[..., 1], active.any(axis=1)[:, None]
        band = np.where(some, np.stack([np.where(active, y - bound[..., 1], np.inf).min(axis=1),
                                        np.where(active, y + bound[..., 1], -np.inf).max(axis=1),
                                        np.where(active, bound[..., 0], 0.0).max(axis=1)], axis=1), 0.0)
        return cls(centre, semi, on_abdomen, active, pivot, bound, bound.min(axis=-1), extent, band, off,
                   shell_gauge(semi), bool(active.all()))

    def active_of(self, of) -> np.ndarray | None:
        """The ``active`` rows of spiders ``of`` (an index array, or ``slice(None)`` for all), as
        :func:`bone_shell_gaps` takes them: None where every shell is active (nothing to mask)."""
        return None if self.full else self.active[of]

    def abdomen(self) -> ShellTable | None:
        """The abdomen's shells alone (padded to the most a spider has; the abdomen sways them), or None where
        no spider has one."""
        on = self.on_abdomen & self.active
        e = int(on.sum(axis=1).max()) if on.size else 0
        if not e:
            return None
        n = len(on)
        centre, semi, active = np.zeros((n, e, 3)), np.ones((n, e, 4)), np.zeros((n, e), dtype=bool)
        for k in range(n):
            idx = np.flatnonzero(on[k])
            centre[k, :len(idx)], semi[k, :len(idx)], active[k, :len(idx)] = self.centre[k, idx], \
                self.semi[k, idx], True
        return ShellTable.padded(centre, semi, active, active, self.pivot)


def shell_gauge(semi: np.ndarray) -> np.ndarray:
    """(..., 11) what :func:`bone_shell_gaps` reads of shells' semi-axes ``semi`` (..., 4) (x, y, z above, z
    below, metres), worked out once a table instead of every call: [0:3] the scale the bone's nearest point is
    found in (x, y and the mean half-height), [3:6] and [6:9] the semi-axes above and below the equator, [9] and
    [10] the smallest of each."""
    top, bottom = semi.take(_XY_TOP, axis=-1), semi.take(_XY_BOTTOM, axis=-1)
    return np.concatenate([semi[..., :2], 0.5 * (semi[..., 2:3] + semi[..., 3:4]), top, bottom,
                           top.min(axis=-1)[..., None], bottom.min(axis=-1)[..., None]], axis=-1)


def posed_shells(table: ShellTable, pitch: np.ndarray, sway: np.ndarray,
                 of: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The shells at abdomen bends ``pitch`` (Q,) and sways ``sway`` (Q,) radians: centres (Q, E, 3) and rotations
    (Q, E, 3, 3) (columns: the shell's axes in the body frame), Q = the table's N spiders, or with ``of`` (Q,)
    int the table's spiders these are (repeats allowed: the same numbers as a table of just those rows)."""
    on_abdomen, pivot, offset = table.on_abdomen, table.pivot, table.offset
    if of is not None:
        on_abdomen, pivot, offset = on_abdomen[of], pivot[of], offset[of]
    rot = abdomen_rotation(pitch, sway)
    rot = np.where(on_abdomen[:, :, None, None], rot[:, None], _EYE3)
    centre = pivot[:, None, :] + einsum("neij,nej->nei", rot, offset)
    return centre, rot


def legs_near(table: ShellTable, centre: np.ndarray, rot: np.ndarray, joints: np.ndarray, reach: np.ndarray,
          first: int) -> np.ndarray:
    """(N, L) bool: legs with a bone (from ``first`` on) that may come within ``reach`` (N, L, M) metres of a
    shell; a cheap, conservative screen (no leg it leaves out is that close).

    Each shell is bounded by the ellipsoid with its taller half-height both ways; in that ellipsoid's scaled
    space a segment's nearest point to the centre has scaled radius k0, and every point there is at least
    (k0 - 1) times the smallest semi-axis from the ellipsoid. ``centre`` (N, E, 3), ``rot`` (N, E, 3, 3) posed
    shells; ``joints`` (N, L, K, 3) body frame, metres.
    """
    n, n_legs, k = joints.shape[:3]
    to_scaled = rot / table.bound[:, :, None, :]  # (N, E, 3, 3): body-frame offsets to the shell's scaled space
    scaled = (joints.reshape(n, 1, n_legs * k, 3) - centre[:, :, None, :]) @ to_scaled
    scaled = scaled.reshape(n, -1, n_legs, k, 3)
    h = scaled[:, :, :, first:-1]
    back = h - scaled[:, :, :, first + 1:]  # each bone reversed (as in bone_shell_gaps: no negation needed)
    dd = einsum("...i,...i->...", back, back)
    u = np.minimum(np.maximum(einsum("...i,...i->...", h, back) / np.maximum(dd, 1e-30), 0.0), 1.0)
    q = h - u[..., None] * back
    k0 = np.sqrt(einsum("...i,...i->...", q, q))  # (N, E, L, M)
    near = (k0 - 1.0) * table.bound_min[:, :, None, None] < reach[:, None]
    if not table.full:
        near &= table.active[:, :, None, None]
    return np.logical_or.reduce(near, axis=(1, 3))  # (= .any(axis=(1, 3)), without its wrapper)


def bone_shell_gaps(centre: np.ndarray, rot: np.ndarray, gauge: np.ndarray, active: np.ndarray | None,
                    joints: np.ndarray, radii: np.ndarray, first: int, samples: bool = True, normals: bool = True):
    """Each bone's clearance from the body's shells, for R legs.

    Parameters
    ----------
    centre : (R, E, 3), rot (R, E, 3, 3) the posed shells of each leg's spider (:func:`posed_shells`), body frame;
        gauge (R, E, 11) their semi-axes as :func:`shell_gauge` lays them out (:attr:`ShellTable.gauge`,
        metres); active (R, E) bool, or None where every shell is (:attr:`ShellTable.full`).
    joints : (R, K, 3) leg chain points (hip .. foot) in the body frame, metres; the bones from point ``first``
        on are measured (M of them).
    radii : (R, K - 1) each bone's tube radius, metres.
    samples : also measure at :data:`BONE_SAMPLES` along each bone (False: at the nearest point alone, cheaper,
        enough to tell a leg against a shell).
    normals : also find ``u`` and ``normal`` below (False: the gaps alone, None for those two).

    Returns
    -------
    gap : (R, M) the distance from each bone's centre line to the nearest shell minus its radius, metres
        (negative: into the body; the smallest ellipsoid distance estimate, k0 (k0 - 1) / k1, at the bone's
        point nearest the shell's centre in its scaled space and at :data:`BONE_SAMPLES` along it); inf with no
        shell.
    u : (R, M) where on the bone that point is (0 head .. 1 tail).
    normal : (R, M, 3) unit outward normal of that shell there, body frame.
    """
    # (These arrays are small: numpy's per-call cost is most of the time, so the calls are kept few. The bone
    # is carried reversed, tail to head, ``back``: IEEE negation is exact, so -(h . d) is h . back and
    # h + t d is h - t back, the same numbers without a negation, but for the sign of a zero, which no result
    # here depends on.)
    # Every bone in every shell's own frame: (R, E, M, 3).
    local = (joints[:, None] - centre[:, :, None]) @ rot
    h = local[:, :, first:-1]
    back = h - local[:, :, first + 1:]
    gauge = gauge[:, :, None, :]  # (R, E, 1, 11)
    scale = gauge[..., 0:3]
    hs, bs = h / scale, back / scale
    dd = einsum("...i,...i->...", bs, bs)
    u = np.minimum(np.maximum(einsum("...i,...i->...", hs, bs) / np.where(dd > 0.0, dd, 1.0), 0.0), 1.0)
    # The distance is estimated at that point and at BONE_SAMPLES evenly along the bone: (R, E, M, T).
    t = np.empty(u.shape + ((BONE_SAMPLES + 1) if samples else 1,))
    if samples:
        t[..., :-1] = _SAMPLES
    t[..., -1] = u
    q = h[..., None, :] - t[..., None] * back[..., None, :]  # (R, E, M, T, 3)
    # Each point's semi-axes (R, E, M, T, 3): x, y and the z of the half it is in (above or below the equator).
    gauge = gauge[..., None, :]  # (R, E, 1, 1, 11)
    above = q[..., 2] >= 0.0
    axes = np.where(above[..., None], gauge[..., 3:6], gauge[..., 6:9])
    g = q / axes
    k0 = np.sqrt(einsum("...i,...i->...", g, g))
    g = g / axes  # the gradient of the scaled radius, (q / axes^2)
    k1 = np.sqrt(einsum("...i,...i->...", g, g))
    dist = k0 * (k0 - 1.0)
    ok = k1 > 0.0
    if np.count_nonzero(ok) == ok.size:  # (nearly always: the point at a shell's very centre has no gradient)
        dist = dist / k1
    else:  # there, minus the smallest semi-axis of its half
        dist = np.where(ok, dist / np.where(ok, k1, 1.0), -np.where(above, gauge[..., 9], gauge[..., 10]))
    if active is not None:
        dist = np.where(active[:, :, None, None], dist, np.inf)
    r, e, m, n_t = dist.shape
    flat = dist.transpose(0, 2, 1, 3).reshape(r, m, e * n_t)
    if not normals:  # (the nearest distance is the least: the same number argmin would point at)
        return flat.min(axis=2) - radii[:, first:], None, None
    best = flat.argmin(axis=2)  # (R, M): the shell and sample nearest
    shell, sample = np.divmod(best, n_t)
    rows, bones = np.arange(r)[:, None], np.arange(m)[None, :]
    gap = flat[rows, bones, best] - radii[:, first:]
    normal = einsum("rmij,rmj->rmi", rot[rows, shell], g[rows, shell, bones, sample])
    length = np.sqrt(einsum("...i,...i->...", normal, normal))
    return gap, t[rows, shell, bones, sample], normal / np.where(length > 0.0, length, 1.0)[..., None]


def band_half_width(y_back, y_front, half, sway, yaw, pad):
    """The half-width (metres) of the band seen from above that holds a body whose rest shells cover
    ``y_back`` .. ``y_front`` within ``half`` of the midline (:attr:`ShellTable.band`, metres) with its abdomen
    swayed by ``sway`` and the whole turned by ``yaw`` about the body's origin (radians), padded by ``pad``
    metres; floats or (R,) arrays alike. Each point moves sideways at most its distance from the pivot (the
    abdomen's length) times the sway, and its distance from the origin times the turn."""
    return half + pad + abs(sway) * np.maximum(-y_back, 0.0) + abs(yaw) * (np.maximum(-y_back, y_front) + half)


def swinging_feet_off_body(table: ShellTable, pitch: np.ndarray, sway: np.ndarray, radii: np.ndarray,
                           span: np.ndarray, targets: np.ndarray, swinging: np.ndarray,
                           settings: BodyClearanceSettings = BODY_CLEARANCE,
                           posed: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Swinging feet whose arc would take them into the body (a front foot stepping from under the head over a
    convex edge, its arc rising through the head) put outside it instead, ``margin_share`` S clear along the
    shell's normal: the arc gives way (the next step's point is on the arc again, and checked again).

    table : the N spiders' shells; pitch, sway (N,) the abdomens' bends and sways, radians; radii (N, L, B) bone
    tube radii, metres (the foot's bone's is the foot's); span (N,) S, metres; targets (N * L, 3) feet in each
    body frame, metres; swinging (N * L,) bool; posed, :func:`posed_shells` at this pitch and sway where the
    caller has them already (else worked out here when needed). Returns the targets, a copy where one was moved.
    """
    n_spiders, n_legs, n_bones = radii.shape
    rows = flatnonzero(swinging)
    if not rows.size or not np.count_nonzero(table.active):
        return targets
    sp = rows // n_legs
    # Screen: only feet over the band the body covers seen from above (widened by the foot's tube, the margin
    # and the abdomen's sway) are measured.
    band = table.band[sp]
    wide = band_half_width(band[:, 0], band[:, 1], band[:, 2], sway[sp], 0.0,
                           radii[sp, rows % n_legs, -1] + settings.margin_share * span[sp])
    foot = targets[rows]
    near = (np.abs(foot[:, 0]) <= wide) & (foot[:, 1] >= band[:, 0] - wide) & (foot[:, 1] <= band[:, 1] + wide)
    if not np.count_nonzero(near):
        return targets
    rows, sp = rows[near], sp[near]
    centre, rot = posed_shells(table, pitch, sway) if posed is None else posed
    moved = False
    for _pass in range(2):  # (the distance estimate is first-order inside a shell: measured again once)
        point = targets[rows][:, None, :].repeat(2, axis=1)  # each foot as a bone of no length
        gap, _u, normal = bone_shell_gaps(centre[sp], rot[sp], table.gauge[sp],
                                          table.active_of(sp), point,
                                          radii[sp, rows % n_legs, -1:], 0)
        need = settings.margin_share * span[sp] - gap[:, 0]
        inside = need > 0.0
        if not np.count_nonzero(inside):
            break
        if not moved:
            targets, moved = targets.copy(), True
        targets[rows[inside]] += normal[inside, 0] * need[inside, None]
        rows, sp = rows[inside], sp[inside]
    return targets


def points_body_gap(table: ShellTable, pitch: float, sway: float, points: np.ndarray, radius: float) -> float:
    """The least clearance (metres; negative: into it) of a polyline ``points`` (P, 3), body frame, metres, with
    a tube of ``radius`` metres round it, from one spider's body shells (``table`` of one spider) at this
    abdomen bend and sway; inf where no point comes within the shells' bounding sphere widened by the radius
    and the longest segment (so no segment can reach in between its points)."""
    rel = points - table.pivot[0]
    seg = np.diff(points, axis=0)
    reach = table.extent[0] + radius + float(np.sqrt(einsum("pi,pi->p", seg, seg).max()))
    if not np.count_nonzero(einsum("pi,pi->p", rel, rel) < reach * reach):
        return np.inf
    centre, rot = posed_shells(table, np.array([pitch]), np.array([sway]))
    gap, _u, _n = bone_shell_gaps(centre, rot, table.gauge, table.active_of(slice(None)), points[None],
                                  np.full((1, len(points) - 1), radius), 0, normals=False)
    return float(gap.min())


def keep_legs_off_body(table: ShellTable, pitch: np.ndarray, sway: np.ndarray, radii: np.ndarray, span: np.ndarray,
                       solver: IKSolver, angles: np.ndarray, targets: np.ndarray, residual: np.ndarray,
                       joints: np.ndarray, swinging: np.ndarray, settings: BodyClearanceSettings = BODY_CLEARANCE,
                       posed: tuple[np.ndarray, np.ndarray] | None = None):
    """Move leg bones that come near the body out of it, feet kept on their targets.

    Parameters
    ----------
    table : the N spiders' shells.  pitch, sway : (N,) abdomen bends and sways, radians.
    radii : (N, L, B) bone tube radii, m.
    span : (N,) leg spans S, metres.  solver : the legs' IK (N * L legs).
    angles : (N * L, B + 2) radians; targets (N * L, 3) feet in each body frame, metres; residual (N * L,) m.
    joints : (N * L, B + 1, 3) the legs' chains at ``angles`` (body frame, metres), updated in place for the
        legs moved.  swinging : (N * L,) bool, legs in the air (their feet may miss by ``swing_slack_share``).
    posed : :func:`posed_shells` at this pitch and sway where the caller has them already (else worked out here).

    Returns
    -------
    (angles, residual, pressed) : angles and residual, updated copies where a leg was moved (others as given);
    pressed (N * L,) bool, the legs the term may have left closer to a shell than the trigger (it could not
    move them out, or moved them in its last round without measuring them again): where the abdomen may have
    to give way (:func:`.abdomen.sway_abdomens`).
    """
    n_spiders, n_legs, n_bones = radii.shape
    pressed = np.zeros(len(angles), dtype=bool)
    if n_bones < 2 or not np.count_nonzero(table.active):
        return angles, residual, pressed
    first = 1 if n_bones > 2 else 0  # from the femur on (a spider's coxa is rooted in its body)
    centre, rot = posed_shells(table, pitch, sway) if posed is None else posed
    trigger = settings.trigger_share * span
    k = joints.shape[1]
    near = legs_near(table, centre, rot, joints.reshape(n_spiders, n_legs, k, 3),
                 radii[:, :, first:] + trigger[:, None, None], first).reshape(-1)
    rows = flatnonzero(near)
    if not rows.size:
        return angles, residual, pressed
    # Each leg's numbers below, for the legs near only (rows stay in ascending order: each round keeps a subset).
    radii_rows = radii.reshape(-1, n_bones)
    given_residual = residual
    for _round in range(settings.rounds):
        if not rows.size:
            break
        sp = rows // n_legs  # each leg's spider
        gap, u, normal = bone_shell_gaps(centre[sp], rot[sp], table.gauge[sp],
                                         table.active_of(sp), joints[rows], radii_rows[rows],
                                         first)
        bone = gap.argmin(axis=1)  # each leg's nearest bone
        at = np.arange(len(rows))
        worst = gap[at, bone]
        close = worst < trigger[sp]
        if not np.count_nonzero(close):
            rows = rows[:0]
            break
        rows, bone, at, worst, sp = rows[close], bone[close], at[close], worst[close], sp[close]
        # The chain point at the bone's nearer end: never the hip, the coxa's tip (rooted in the body) or the foot.
        where = u[at, bone]
        point = np.minimum(np.maximum(first + bone + (where >= 0.5), 2), k - 2)
        # The bone turns about its other end: the point at ``where`` moves ``lever`` times as far as the joint.
        lever = np.where(point > first + bone, where, 1.0 - where)
        move = (settings.margin_share * span[sp] - worst + settings.push_share * span[sp]) \
            / np.maximum(lever, settings.min_lever)
        goal = joints[rows, point] + normal[at, bone] * move[:, None]
        chain = np.empty((len(rows), k, 3))
        new, res = solver.subset(rows).clear_joint(angles[rows], targets[rows], point, goal,
                                                   iterations=settings.iterations, joints_out=chain)
        # (The most each foot may miss: a swinging foot's arc may give more than a planted foot.)
        slack = np.where(swinging[rows], settings.swing_slack_share, settings.slack_share)
        keep = res <= given_residual[rows] + slack * span[sp]
        pressed[rows[~keep]] = True
        idx = rows[keep]
        angles, residual = angles.copy(), residual.copy()
        angles[idx], residual[idx], joints[idx] = new[keep], res[keep], chain[keep]
        rows = idx  # only the legs just moved can have changed: the others are as they were
    pressed[rows] = True  # moved in the last round, not measured since
    return angles, residual, pressed
