"""Where a foot lands and how it gets there: stride targets on the real topography, spaced from the other feet,
and swing arcs, and the legs phase of a step (``advance_legs``: gait timing, swings moved on, reflexes, new
swings started).

World space, metres. Single points are mathutils Vectors inside (cheap for 3-vectors); inputs may be numpy.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from mathutils import Quaternion, Vector

from . import gait as gait_mod
from .arrays import einsum, flatnonzero
from .body_clearance import BODY_CLEARANCE, band_half_width, points_body_gap
from .leg_table import leg_table
from .orientation import frame_axes
from .surface import Hit, Surface, clamp
from .walker import Walker

if TYPE_CHECKING:
    from .model import Spider, SpiderState
    from .world import World


_MAX_ROLL = math.radians(75.0)  # the foothold probe stops rolling over a convex edge past this
_FLAT_COS = math.cos(math.radians(5.0))  # ground this flat under a whole stride is crossed in one probe step
#: Eased parameters of the six arc samples checked for clearance (progress 0, 0.2, ... 1).
_ARC_EASED = (0.5 - 0.5 * np.cos(np.pi * np.linspace(0.0, 1.0, 6))).tolist()
#: The square of the widest step between those samples.
_ARC_DU2 = float(np.max(np.diff(_ARC_EASED)) ** 2)


_STRIDE_SCALES = (1.0, 0.75, 0.5, 0.25)  # shares of the stride tried in turn by find_foothold


def find_foothold(surface: Surface, ground, normal, offset, hip, reach: float, probe_radius: float) -> Hit | None:
    """The end of a stride: walk ``offset`` (3,) over the surface from ``ground``, then ray along ±up.

    Parameters
    ----------
    ground : (3,) surface point under the body.  normal : (3,) its normal (facing the spider).
    offset : (3,) where the foot should go relative to ``ground``, in the body's tangent plane.
    hip : (3,) the hip's world position when the foot lands.  reach : longest usable hip-to-foot distance.
    probe_radius : how far above the surface the probe travels, metres.
    Vectors may be numpy arrays or mathutils Vectors.

    The probe follows the surface (it climbs a wall in the way and wraps over an edge) instead of
    projecting in a straight line, so the foothold is never in mid-air or inside geometry. When the
    stride would land out of reach, or where the hip cannot see it (around an edge, behind a bump), it is
    shortened; only the shortest stride's hidden foothold is replaced by the surface point in the way (that
    point can lie right under the hip, among the other legs). Returns a Hit of mathutils Vectors (see
    Surface.cast), or None when no stride works (every one out of reach).
    """
    normal, offset, hip = Vector(normal), Vector(offset), Vector(hip)
    start = Vector(ground) + normal * probe_radius
    length = offset.length
    direction = offset / length if length > 1e-9 else None
    for scale in _STRIDE_SCALES:
        walker = Walker(start, normal, probe_radius)  # the walker replaces, never mutates, its vectors
        if direction is not None and not walker.glide(surface, direction, length * scale, _FLAT_COS):
            walker.advance(surface, direction, length * scale, max_step=3.0 * probe_radius, max_roll=_MAX_ROLL)
        hit = surface.foothold(walker.ground, walker.normal, 2.0 * probe_radius)
        if hit is None:
            near = surface.nearest(walker.center)
            if near is None:
                continue
            hit = Hit(Vector(near.point), Vector(near.normal), near.index, near.distance)
        to_foot = hit.point - hip
        dist = to_foot.length
        if dist < 1e-9:
            continue
        shortest = scale == _STRIDE_SCALES[-1]
        blocker = surface.cast(hip, to_foot / dist, dist)
        if blocker is not None and blocker.distance < dist - 0.5 * probe_radius:
            if not shortest:
                continue
            hit = blocker
            dist = blocker.distance
        elif not shortest:
            # A foot just around an edge the leg would have to wrap: the raised knee needs some room
            # above the foothold as seen from the hip. Otherwise try a shorter stride.
            above = hit.point + hit.normal * (2.0 * probe_radius) - hip
            room = above.length
            if surface.cast(hip, above / room, room) is not None:
                continue
        if dist <= reach:
            return hit
    return None


def swing_control(surface: Surface, start, end, n_start, n_end, height: float, hip,
                  edge_height: float = 0.0) -> np.ndarray:
    """(3,) control point of the quadratic swing arc from ``start`` to ``end``, lifted ``height`` metres.

    The arc lies in the plane of the start and end points and their mean normal, its apex ``height``
    above the chord. When the chord cuts through geometry (a foot stepping around an edge), the apex is
    pulled back toward the ``hip`` (which sees both footholds) until it is ``height`` clear of the surface.
    The arc is then checked and raised further until no part of it passes through the surface and it leaves
    the start face and lands on the end face from outside them (:func:`_chords_clear`, :func:`_ends_outside`);
    around an edge it is lifted at least ``edge_height`` metres (so that even flat steps clear edges). Where no
    raised arc passes, the arc over both faces' planes is taken if its chords clear, else the last raised one
    (untested).
    Inputs are (3,) numpy arrays or Vectors.
    """
    start, end, n_start, n_end, hip = Vector(start), Vector(end), Vector(n_start), Vector(n_end), Vector(hip)
    mid = 0.5 * (start + end)
    n = n_start + n_end
    norm = n.length
    n = n / norm if norm > 1e-9 else n_start
    apex = mid + n * height
    to_apex = apex - hip
    dist = to_apex.length
    blocked = False
    if dist > 1e-9:
        hit = surface.cast(hip, to_apex / dist, dist + height)
        if hit is not None:
            apex = hip + to_apex / dist * max(hit.distance - height, 0.0)
            blocked = True
    ctrl = 2.0 * apex - mid
    if not blocked and n_start.dot(n_end) > 0.98:
        return np.array(ctrl)  # a step across open, nearly flat ground: the lifted arc is clear
    height = max(height, edge_height)
    lift = hip - mid
    lift_len = lift.length
    lift = lift / lift_len if lift_len > 1e-9 else n
    eps = 1e-3 * max(height, 1e-6)
    raised = ctrl
    for _ in range(4):
        if _ends_outside(start, raised, end, n_start, n_end) and _chords_clear(surface, start, raised, end, eps):
            return np.array(raised)
        raised = raised + lift * height
    # Still through the surface (a long stride around an edge, where raising toward the hip tips the arc
    # into the face it leaves): an arc over both faces' planes, which clears any one edge, convex or
    # concave (see _over_both_planes). Where even its ends do not pass (faces turned right back on each other,
    # as round the edge of a thin slab, leave no quadratic arc that both leaves and lands from outside), it is
    # taken if its chords at least clear.
    over = _over_both_planes(start, end, n_start, n_end, height)
    return np.array(over if _chords_clear(surface, start, over, end, eps) else raised)


def _ends_outside(start: Vector, ctrl: Vector, end: Vector, n_start: Vector, n_end: Vector) -> bool:
    """Whether the swing arc leaves ``start`` off ``n_start``'s side and comes down on ``end`` from ``n_end``'s
    side (unit normals: the start face's, or the body's up where the foot's is unknown, and the end face's): an
    arc that leaves or lands through the face has its crossings in the end slivers :func:`_chords_clear`
    skips. (A quadratic arc's ends run along ctrl - start and end - ctrl.)"""
    return (ctrl - start).dot(n_start) > 0.0 and (end - ctrl).dot(n_end) < 0.0


def _chords_clear(surface: Surface, start: Vector, ctrl: Vector, end: Vector, eps: float) -> bool:
    """Whether no chord between the swing arc's samples passes through the surface (a sliver ``eps`` metres
    long at each end is skipped: the arc touches the surface there by design)."""
    pts = [_arc_point(start, ctrl, end, u) for u in _ARC_EASED]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        seg = b - a
        seg_len = seg.length
        if seg_len > 4 * eps:
            d = seg / seg_len
            if surface.cast(a + d * eps, d, seg_len - 2 * eps) is not None:
                return False
    return True


def _over_both_planes(start: Vector, end: Vector, n_start: Vector, n_end: Vector, height: float) -> Vector:
    """The control point ``H`` above both the start face's plane and the end face's plane.

    A quadratic arc with that control point stays above the start plane for its first half and above the
    end plane for its second, once ``H`` is at least half of how far each end lies behind the other's
    plane: so it clears the edge between the two faces, whether the solid is convex there (outside one
    plane is outside the solid) or the free space is (inside both planes is free).
    """
    mid = 0.5 * (start + end)
    behind = max(-(end - start).dot(n_start), -(start - end).dot(n_end), 0.0)
    lift = max(2.0 * height, 0.5 * behind + height)
    c = n_start.dot(n_end)
    det = 1.0 - c * c
    if det < 1e-6:
        return mid + n_start * lift
    # ctrl = mid + x n_start + y n_end with (ctrl - start) . n_start = (ctrl - end) . n_end = lift
    r1 = lift - (mid - start).dot(n_start)
    r2 = lift - (mid - end).dot(n_end)
    x, y = (r1 - c * r2) / det, (r2 - c * r1) / det
    return mid + n_start * x + n_end * y


#: How far a swing arc that would pass through the body is lowered toward its chord, in turn (shares of its
#: lift): a step from under the head over a convex edge lifts no higher than the head leaves room for.
_ARC_LOWERED = (0.6, 0.35, 0.15)


def _arc_off_body(surface: Surface, spider: Spider, state: SpiderState, leg: int, start: Vector, ctrl: Vector,
                  end: Vector, n_start: Vector, n_end: Vector, body_at: Vector, swing_time: float,
                  axes: tuple[Vector, Vector, Vector]) -> np.ndarray:
    """(3,) the swing arc's control point ``ctrl``, or lowered toward the chord (:data:`_ARC_LOWERED`) where
    the arc would pass through the body (its shells, the body frame moved to ``body_at``, where the body is
    mid-swing, and turned as it turns by then over the ``swing_time`` seconds; the arc measured at its samples,
    the margin widened by how far it may sag between them): the first lowered arc that keeps the foot's tube
    ``BODY_CLEARANCE.margin_share`` S off the body, leaves and lands from outside the faces (unit normals
    ``n_start``, ``n_end``, as :func:`swing_control` took them) and passes no chord through the surface;
    ``ctrl`` where none does. ``axes``: the body's right, forward and up now (``state.frame``'s columns)."""
    if not spider.has_shells:
        return np.array(ctrl)
    table = spider.shells
    radius = float(spider.foot_radii[leg])
    margin = BODY_CLEARANCE.margin_share * spider.S
    # Seen from above, an arc can meet the body only where its triangle (start, control, end) crosses the body's
    # band (widened by the foot's tube, the margin, the abdomen's sway and the body's turn by mid-swing): most
    # steps are measured no further.
    right, forward, up = axes
    y_back, y_front, half = spider.arc_band
    yaw = 0.5 * state.yaw_rate * swing_time  # radians the body turns by mid-swing
    wide = float(band_half_width(y_back, y_front, half, state.abdomen_sway, yaw, radius + margin))
    hull = [(p - body_at) for p in (start, ctrl, end)]  # the arc lies in their triangle
    if not _meets_band([p.dot(right) for p in hull], [p.dot(forward) for p in hull], y_back, y_front, wide):
        return np.array(ctrl)
    origin = np.array(body_at[:])
    # The body frame mid-swing: turned on about its up by half the swing's turn.
    turn = Quaternion(up, yaw)
    frame = np.array([(turn @ right)[:], (turn @ forward)[:], up[:]]).T

    def clear(c: Vector) -> bool:
        pts = np.array([_arc_point(start, c, end, u)[:] for u in _ARC_EASED])
        # Between samples the arc leaves its chord by at most |B''| du^2 / 8, B'' = 2 (start - 2 c + end).
        sag = 0.25 * (start - 2.0 * c + end).length * _ARC_DU2
        return points_body_gap(table, state.abdomen_pitch, state.abdomen_sway, (pts - origin) @ frame,
                               radius) >= margin + sag

    if clear(ctrl):
        return np.array(ctrl)
    mid = 0.5 * (start + end)
    eps = 1e-3 * spider.step_height
    for share in _ARC_LOWERED:
        lowered = mid + (ctrl - mid) * share
        if clear(lowered) and _ends_outside(start, lowered, end, n_start, n_end) \
                and _chords_clear(surface, start, lowered, end, eps):
            return np.array(lowered)
    return np.array(ctrl)


def _meets_band(xs: list[float], ys: list[float], y0: float, y1: float, half: float) -> bool:
    """Whether the polygon of points (xs, ys) (plane coordinates, metres) may come within ``half`` of the midline
    segment x = 0, y0 <= y <= y1: conservative, by its x- and y-ranges against the band's."""
    if max(ys) < y0 - half or min(ys) > y1 + half:
        return False
    return not (min(xs) > half or max(xs) < -half)


def _arc_point(start: Vector, ctrl: Vector, end: Vector, u: float) -> Vector:
    """The quadratic arc's point at eased parameter ``u`` (see :func:`swing_point`)."""
    return (1 - u) ** 2 * start + (2 * u * (1 - u)) * ctrl + u ** 2 * end


def swing_point(start: np.ndarray, ctrl: np.ndarray, end: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points on the swing arcs at progress ``t`` (N,) in [0, 1], eased to start and land softly.

    start, ctrl, end : (N, 3), or (1, 3) to sample one arc at every ``t``. Returns (N, 3).
    """
    # (np.minimum of np.maximum is np.clip's result for a fraction of its per-call cost)
    u = (0.5 - 0.5 * np.cos(np.pi * np.minimum(np.maximum(t, 0.0), 1.0)))[:, None]
    v = 1 - u
    return v ** 2 * start + 2 * u * v * ctrl + u ** 2 * end


def _move_swings(states: list[SpiderState], feet: np.ndarray, swinging: np.ndarray, dt: float) -> None:
    """Swinging feet move along their arcs, and land (plant) at the arc's end; ``feet`` (N, L, 3) and
    ``swinging`` (N, L) are updated in place, and so are the states."""
    gaits = [st.gait for st in states]
    swing_t = np.array([g.swing_t for g in gaits])
    swing_end = np.array([st.swing_end for st in states])
    t = swing_t[swinging] + dt / np.array([g.swing_time for g in gaits])[swinging]  # (M,) the swinging legs'
    swing_t[swinging] = t
    feet[swinging] = swing_point(np.array([st.swing_start for st in states])[swinging],
                                 np.array([st.swing_ctrl for st in states])[swinging], swing_end[swinging], t)
    landed = swinging & (swing_t >= 1.0 - 1e-9)
    feet[landed] = swing_end[landed]
    swinging &= ~landed
    for k, (state, g, any_landed) in enumerate(zip(states, gaits, landed.any(axis=1).tolist(), strict=True)):
        g.swing_t[:] = swing_t[k]
        g.swinging[:] = swinging[k]
        state.feet[:] = feet[k]
        if any_landed:
            state.foot_normals[landed[k]] = state.swing_end_normal[landed[k]]


def advance_legs(world: World, spiders: list[Spider], states: list[SpiderState],
                 dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The legs phase of N spiders for one step (the IK comes after, batched): gait timing, swings moved on
    and landed, reflexes, and new swings started (a foothold ahead and the arc to it). The bookkeeping runs
    on (N, L) arrays, the foothold search only for legs that lift.

    Returns the feet (N, L, 3), origins (N, 3) and body frames (N, 3, 3) it worked on, stacked, for the IK.
    """
    c = leg_table(spiders)
    gaits = [st.gait for st in states]
    # Feet must keep up with turning as well as travel: a turn on the spot moves them too.
    foot_speed = np.array([st.velocity.length for st in states]) \
        + np.abs([st.yaw_rate for st in states]) * c.turn_lever
    table = c.gait
    moving, duty, freq, swing_steps, phase, offsets = gait_mod.time_step(
        table, foot_speed, c.span, c.cruise, np.array([gs.phase for gs in gaits]), dt)
    for gs, ph in zip(gaits, phase.tolist(), strict=True):
        gs.phase = ph
    stride_len = np.where(moving, foot_speed / freq, 0.0)
    lag = (np.maximum(c.drift_stride * stride_len, c.drift_min) + c.drift_slack)[:, None]
    swinging = np.array([g.swinging for g in gaits])
    feet = np.array([st.feet for st in states])
    if np.count_nonzero(swinging):
        _move_swings(states, feet, swinging, dt)
    # Reflex: planted feet near the end of their reach, or far behind where they should be.
    origins = np.array([st.origin for st in states])
    frames = np.array([st.frame for st in states])
    frames_t = frames.transpose(0, 2, 1)
    hips_world = origins[:, None, :] + np.matmul(c.hips, frames_t)
    to_hip = feet - hips_world
    dist = np.sqrt(einsum("nij,nij->ni", to_hip, to_hip))
    stretch = dist / c.reach
    to_neutral = feet - (origins[:, None, :] + np.matmul(c.neutral, frames_t))
    drift = np.sqrt(einsum("nij,nij->ni", to_neutral, to_neutral))
    blocked = np.array([st.leg_blocked for st in states])
    lifted = np.array([st.leg_lifted for st in states])
    residual = np.array([st.residual for st in states])
    # How badly each leg must step: its largest ratio to a reflex threshold (reach, miss, drift); past 1 it does.
    need = np.maximum(np.maximum(drift / lag, dist / c.reflex_reach), residual / c.miss_reflex)
    reflex = ~swinging & (blocked | lifted | (need > 1.0))
    reflex &= moving[:, None] | (drift > c.drift_still)
    # A foot missed by more than the urgent share, or a leg just lifted out of an edge, steps beside a swinging
    # neighbour, unless that one lands within urgent_wait_s (then it waits the frame or two, and never longer than
    # urgent_wait_s in all: back-to-back swings of its neighbours do not hold it).
    missed = ((residual > c.miss_urgent) | lifted) & ~swinging
    waited = np.array([g.waited for g in gaits])  # (N, L) seconds
    waiting = np.zeros(swinging.shape, dtype=bool)
    if np.count_nonzero(swinging) and np.count_nonzero(missed):
        left = np.array([(1.0 - g.swing_t) * g.swing_time for g in gaits])  # (N, L) seconds of swing left
        landing_soon = (swinging & (left <= c.urgent_wait[:, None])).astype(float) @ table.neighbours > 0.0
        waiting = missed & landing_soon & (waited < c.urgent_wait[:, None] - 1e-9)
    now_waited = np.where(waiting, waited + dt, 0.0)
    for k in flatnonzero((now_waited != waited).any(axis=1)).tolist():  # (most steps: none)
        gaits[k].waited[:] = now_waited[k]
    urgent = (blocked | (missed & ~waiting)) & ~swinging
    done_cycle = np.array([g.done_cycle for g in gaits])
    lift = gait_mod.legs_to_lift_many(table, phase, done_cycle, swinging, offsets, duty, moving, reflex, urgent,
                                      need)
    lifting = lift.any(axis=1).tolist()
    for k, (spider, state) in enumerate(zip(spiders, states, strict=True)):
        state.stretch = stretch[k]
        state.gait.done_cycle[:] = done_cycle[k]
        if lifting[k]:
            _lift_legs(world, spider, state, flatnonzero(lift[k]), hips_world[k], dt, bool(moving[k]),
                       float(duty[k]), float(freq[k]), int(swing_steps[k]))
    return feet, origins, frames


def _bearing(sign: float, d: Vector, right: Vector, forward: Vector, rest: float) -> float:
    """The angle of ``d`` from ``forward`` toward the leg's own side (``sign`` -1 left, +1 right), radians,
    within half a turn of the leg's ``rest`` bearing (a hind foot just past the rear midline is past pi, not
    below -pi)."""
    angle = math.atan2(sign * d.dot(right), d.dot(forward))
    return rest + (angle - rest + math.pi) % (2.0 * math.pi) - math.pi


def _spread(spider: Spider, feet: list, leg: int, offset: Vector, ground: Vector, origin: Vector,
            axes: tuple[Vector, Vector, Vector]) -> Vector:
    """``offset`` (the foot's place relative to ``ground``) turned about the leg's hip so that, seen from
    above, the leg keeps ``spread_keep`` of its rest angle to each same-side neighbour's foot (``feet``, L rows
    of three floats, metres: where each is planted or will land) when the foot lands: the body then stands at
    ``origin`` with ``axes``."""
    right, forward, up = axes
    sign = spider.side_sign[leg]
    hx, hy, hz = spider.hip_rows[leg]
    hip = origin + right * hx + forward * hy + up * hz
    d = ground + offset - hip
    bearing = _bearing(sign, d, right, forward, spider.rest_bearing[leg])
    lo, hi = -math.pi, math.pi
    keep = spider.tuning.spread_keep
    for other, is_front in ((spider.front_leg[leg], True), (spider.back_leg[leg], False)):
        if other < 0:
            continue
        foot = Vector(feet[other])
        hx, hy, hz = spider.hip_rows[other]
        theirs = _bearing(sign, foot - (origin + right * hx + forward * hy + up * hz), right, forward,
                          spider.rest_bearing[other])
        gap = keep * abs(spider.rest_bearing[leg] - spider.rest_bearing[other])
        if is_front:
            lo = max(lo, theirs + gap)
        else:
            hi = min(hi, theirs - gap)
    if lo > hi:  # no room between the neighbours: leave the foothold where the stride puts it
        return offset
    turn = spider.tuning.spread_turn_max_rad
    wanted = min(max(bearing, lo, bearing - turn), hi, bearing + turn)
    if abs(wanted - bearing) < 1e-9:
        return offset
    turned = Quaternion(up, -sign * (wanted - bearing)) @ d
    return hip + turned - ground


def _plan_basis(up) -> np.ndarray:
    """(2, 3) two unit vectors spanning the plane normal to unit ``up`` (3,): seen from above."""
    ux, uy, uz = np.asarray(up, dtype=np.float64).tolist()  # (the same floats as float(c) for c in up, quicker)
    # e1 = up x (x axis, or y when up is near it), normalised; e2 = up x e1
    e1 = (0.0, uz, -uy) if abs(ux) < 0.9 else (-uz, 0.0, ux)
    norm = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    ax, ay, az = e1[0] / norm, e1[1] / norm, e1[2] / norm
    return np.array([[ax, ay, az], [uy * az - uz * ay, uz * ax - ux * az, ux * ay - uy * ax]])


class FootSpacing:
    """The spacing a new foothold of ``leg`` keeps from the spider's other legs (L of them) when it lands.

    hips, feet : (L, 3) metres, where the legs' hips are and where their feet stand (planted, or where a
        swinging foot lands) then.  need : (L,) metres, the spacing from each leg (the leg's own is not used).
    same_side : (L,) bool, the legs whose lines are compared seen from above (the plane normal to the body's
        unit ``up`` (3,)).  line_from : a line counts from this share of its length from the hip on (where two
        legs could meet).

    Three kinds of spacing, L of each: the foothold from each other foot; for the ``same_side`` legs, seen from
    above, the foothold on its own side of each one's line from hip to foot, and that leg's foot on its own side
    of the new line from ``leg``'s hip to the foothold (two legs whose lines cross touch, however far apart
    their feet are), beside a line's outer part only. Seen from above is worked in 2-D plan coordinates.
    """

    def __init__(self, leg: int, hips: np.ndarray, feet: np.ndarray, need: np.ndarray, same_side: np.ndarray,
                 up: np.ndarray, line_from: float, basis: np.ndarray | None = None, hips2: np.ndarray | None = None):
        self.leg, self.feet, self.need, self.line_from = leg, feet, need, line_from
        # (``basis``, :func:`_plan_basis` of ``up``, and ``hips2``, the hips in it (L, 2), when known already)
        self.basis = basis = _plan_basis(up) if basis is None else basis
        hips2 = hips @ basis.T if hips2 is None else hips2
        feet2 = feet @ basis.T  # (L, 2)
        self.same_side = same_side.copy()
        self.same_side[leg] = False
        hip2 = self.hip2 = hips2[leg]
        # The other legs' lines (L, 2): directions over squared lengths, unit normals toward this leg's hip,
        # and the hips' offsets along both (a point's place along and across a line is one product each).
        u = feet2 - hips2
        len2 = np.maximum(einsum("ij,ij->i", u, u), 1e-24)
        n = np.stack([-u[:, 1], u[:, 0]], axis=1) / np.sqrt(len2)[:, None]
        n *= np.where(einsum("ij,ij->i", n, hip2 - hips2) < 0.0, -1.0, 1.0)[:, None]
        self.n = n
        self.along_rows = np.concatenate([u / len2[:, None], n], axis=0).T  # (2, 2 L)
        self.along_at_hips = np.concatenate([einsum("ij,ij->i", hips2, u) / len2,
                                             einsum("ij,ij->i", hips2, n)])
        self.feet_from_hip2 = feet2 - hip2  # (L, 2) for the new line, from this leg's hip
        self.hips_from_hip2 = hips2 - hip2
        self.away_hips = hips[leg] - hips  # (L, 3) from a foot on the very spot: away from that leg's hip

    def shortfalls(self, point: np.ndarray, with_ways: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """How far a foothold ``point`` (3,) is short of each spacing, (3 L,) metres (positive: too close; the
        ``leg``'s own and the lines not compared are -inf), and with ``with_ways`` the (3 L, 3) unit directions
        it would move to gain each (away from the other foot, or from its leg's hip when they coincide; across
        the lines)."""
        need, n_legs, line_from = self.need, len(self.need), self.line_from
        d = point - self.feet
        dist = np.sqrt(einsum("ij,ij->i", d, d))
        near = need - dist
        near[self.leg] = -np.inf
        p2 = self.basis @ point
        # The foothold against the other legs' lines: how far along each, and across it toward this leg's side.
        placed = p2 @ self.along_rows - self.along_at_hips
        along, side = placed[:n_legs], placed[n_legs:]
        across = np.where(self.same_side & (along > line_from) & (along < 1.0), need - side, -np.inf)
        # Their feet against the new line, its normal toward each one's hip.
        mine = p2 - self.hip2
        mine_len2 = max(float(mine @ mine), 1e-24)
        mine_n = np.array([-mine[1], mine[0]]) / math.sqrt(mine_len2)
        sign = np.where(self.hips_from_hip2 @ mine_n < 0.0, -1.0, 1.0)
        along = (self.feet_from_hip2 @ mine) / mine_len2
        theirs = np.where(self.same_side & (along > line_from) & (along < 1.0),
                          need - sign * (self.feet_from_hip2 @ mine_n), -np.inf)
        short = np.concatenate([near, across, theirs])
        if not with_ways:
            return short, None
        away = np.where((dist > 1e-9 * np.max(need))[:, None], d, self.away_hips)
        away /= np.maximum(np.sqrt(einsum("ij,ij->i", away, away)), 1e-12)[:, None]
        return short, np.concatenate([away, self.n @ self.basis, -(sign[:, None] * mine_n) @ self.basis])

    def worst(self, point: np.ndarray) -> float:
        """The largest shortfall of a foothold ``point`` (3,), metres (at most 0: spaced well enough)."""
        return float(self.shortfalls(point)[0].max())

    def moves(self, point: np.ndarray, normal: np.ndarray, step: float) -> list[np.ndarray]:
        """Moves (3,) of ``step`` metres of a foothold ``point`` (3,) on a surface of unit ``normal`` (3,) that
        would gain spacing, the most promising first: the way that gains the largest shortfall, the second
        largest or both (a foothold between two legs), in the surface's tangent plane, ranked by the largest
        shortfall left once moved, and only those that would lessen it."""
        short, dirs = self.shortfalls(point, with_ways=True)
        first, second = np.argsort(short)[::-1][:2]
        worst = short[first]
        ways = [dirs[first]] + ([dirs[second], dirs[first] + dirs[second]] if short[second] > 0.0 else [])
        found = []
        for way in ways:
            way = way - normal * (way @ normal)
            length = math.sqrt(way @ way)
            if length < 1e-9:
                continue
            way = way * (step / length)
            left = self.worst(point + way)
            if left < worst:
                found.append((left, way))
        found.sort(key=lambda item: item[0])
        return [way for _left, way in found]


class Landing(NamedTuple):
    """How the spider stands when its lifting feet land, for :func:`keep_feet_apart`: ``hips`` (L, 3) metres
    world; the body's unit ``right`` and ``up`` (3,); each leg's foot radius (``Spider.foot_radii``) (L,) metres;
    each leg's side, -1 left, +1 right (L,); seen from above, the plane's (2, 3) basis (:func:`_plan_basis`) and
    the hips in it (L, 2), and both again as lists of rows of Python floats (for :func:`_clearly_spaced`)."""

    hips: np.ndarray
    right: np.ndarray
    up: np.ndarray
    radii: np.ndarray
    sides: np.ndarray
    basis: np.ndarray
    hips2: np.ndarray
    basis_rows: list
    hips2_rows: list

    @classmethod
    def of(cls, hips: np.ndarray, right: np.ndarray, up: np.ndarray, spider: Spider) -> Landing:
        basis = _plan_basis(up)
        hips2 = hips @ basis.T
        # (sides is the spider's own array: nothing writes to a Landing's arrays)
        return cls(hips, right, up, spider.foot_radii, spider.side_signs, basis, hips2, basis.tolist(),
                   hips2.tolist())


def _clearly_spaced(leg: int, point: np.ndarray, feet, need: np.ndarray, same_side: np.ndarray,
                    landing: Landing, line_from: float, room: float) -> bool:
    """Whether a foothold ``point`` (3,) of ``leg`` keeps every spacing of :class:`FootSpacing` (the same
    ``feet`` (L, 3) metres, rows of Python floats or an array, ``need`` (L,) metres, ``same_side`` (L,) and
    ``line_from``, the plane of ``landing``) by more than ``room`` metres: :meth:`FootSpacing.worst` below
    ``-room``, worked out in Python numbers (for eight legs several times quicker than the arrays; ``room`` far
    above their rounding difference, and a line's ends widened by 1e-9 of its length, so that no spacing the
    arrays would count is left out here: both hold while world coordinates stay within about 1e6 lines' lengths
    of the origin). A NaN anywhere is never spaced."""
    px, py, pz = point.tolist()
    (ax, ay, az), (bx, by, bz) = landing.basis_rows
    p2x, p2y = ax * px + ay * py + az * pz, bx * px + by * py + bz * pz
    hips2 = landing.hips2_rows
    hx, hy = hips2[leg]
    mx, my = p2x - hx, p2y - hy  # the new line, from this leg's hip, seen from above
    m_len2 = max(mx * mx + my * my, 1e-24)
    m_len = math.sqrt(m_len2)
    mnx, mny = -my / m_len, mx / m_len
    limit = -room
    for i, ((fx, fy, fz), r, side_i, (gx, gy)) in enumerate(zip(feet, need.tolist(), same_side.tolist(),
                                                                 hips2, strict=True)):
        if i == leg:
            continue
        dx, dy, dz = px - fx, py - fy, pz - fz
        if not r - math.sqrt(dx * dx + dy * dy + dz * dz) < limit:  # (not <: a NaN is never spaced)
            return False
        if not side_i:
            continue
        f2x, f2y = ax * fx + ay * fy + az * fz, bx * fx + by * fy + bz * fz
        # The foothold against leg i's line from its hip to its foot.
        ux, uy = f2x - gx, f2y - gy
        u_len2 = max(ux * ux + uy * uy, 1e-24)
        u_len = math.sqrt(u_len2)
        nx, ny = -uy / u_len, ux / u_len
        if nx * (hx - gx) + ny * (hy - gy) < 0.0:
            nx, ny = -nx, -ny
        along = ((p2x - gx) * ux + (p2y - gy) * uy) / u_len2
        if line_from - 1e-9 < along < 1.0 + 1e-9 and not r - ((p2x - gx) * nx + (p2y - gy) * ny) < limit:
            return False
        # Leg i's foot against the new line.
        sign = -1.0 if (gx - hx) * mnx + (gy - hy) * mny < 0.0 else 1.0
        ex, ey = f2x - hx, f2y - hy
        along = (ex * mx + ey * my) / m_len2
        if line_from - 1e-9 < along < 1.0 + 1e-9 and not r - sign * (ex * mnx + ey * mny) < limit:
            return False
    return True


def keep_feet_apart(surface: Surface, spider: Spider, leg: int, hit: Hit, hip, reach: float, landing: Landing,
                    feet: list) -> Hit:
    """The foothold ``hit`` of ``leg``, moved over the surface until it keeps its spacing from the spider's
    other legs (:class:`FootSpacing`): at least ``foot_gap_share`` S plus both legs' foot radii from each other
    foot that is planted and from where each swinging foot will land (``feet``: L rows of three floats, metres),
    and as far on the
    right side of the same-side legs' lines seen from above, on ground that faces the body's up (so the two legs'
    distal bones do not meet), the spider standing as ``landing`` says.

    A foothold short of its spacing is moved along the surface by the largest shortfall, the way that gains
    it (in the surface's tangent plane), and re-probed by :func:`find_foothold` (so it stays on the surface,
    within ``reach`` metres of ``hip`` (3,) and seen from it), at most ``foot_gap_moves`` times; a move is
    kept only while it lessens the largest shortfall and leaves the foothold ``foot_gap_outside_share`` S outside
    its hip across the body (or no further in than it was: a foot under the body has its leg through it), and
    the moves take it at most ``foot_gap_move_share`` S from where it was. Returns ``hit`` itself when it is
    spaced well enough.
    """
    t = spider.tuning
    hips, up = landing.hips, landing.up
    point = start = np.array(hit.point[:])
    normal = np.array(hit.normal[:])
    # (lines are compared seen from above only where the foothold's ground faces the body's up: around an
    # edge they are not)
    same_side = spider.same_side[leg] if float(normal @ up) >= t.foot_gap_line_dot else spider.no_legs
    need = spider.foot_gaps[leg]
    # Most footholds are spaced well enough: that is told in plain numbers first, and only a foothold within
    # rounding of its spacing, or short of it, is measured and moved by the full FootSpacing.
    if _clearly_spaced(leg, point, feet, need, same_side, landing, t.foot_gap_line_from, 1e-9 * spider.S):
        return hit
    spacing = FootSpacing(leg, hips, np.array(feet), need, same_side, up, t.foot_gap_line_from, landing.basis,
                          landing.hips2)
    worst = spacing.worst(point)
    if worst <= 0.0:
        return hit
    outward = landing.right * landing.sides[leg]
    inside = min(float((point - hips[leg]) @ outward), t.foot_gap_outside_share * spider.S)
    for _ in range(t.foot_gap_moves):
        budget = t.foot_gap_move_share * spider.S - float(np.linalg.norm(point - start))
        if worst <= 0.0 or budget <= 1e-3 * spider.S:
            break
        for way in spacing.moves(point, normal, min(worst, budget)):
            moved = find_foothold(surface, hit.point, hit.normal, Vector(way.tolist()), hip, reach,
                                  spider.probe_radius)
            if moved is None:
                continue
            moved_point = np.array(moved.point[:])
            if (moved_point - hips[leg]) @ outward < inside:
                continue  # not under the body: a leg there goes through it
            moved_worst = spacing.worst(moved_point)
            if moved_worst < worst:
                hit, point, normal, worst = moved, moved_point, np.array(moved.normal[:]), moved_worst
                break
        else:
            break  # no move gains anything
    return hit


def _lift_legs(world: World, spider: Spider, state: SpiderState, legs: np.ndarray, hips_world: np.ndarray,
               dt: float, moving: bool, duty: float, freq: float, swing_steps: int) -> None:
    """Start the swings of ``legs``: a foothold ahead for each, and the arc to it (hips_world (8, 3))."""
    t, g = spider.tuning, state.gait
    reach = spider.reach
    swing_time = swing_steps * dt
    stance_time = duty / freq if moving else 0.0
    lead = state.velocity * (swing_time + 0.5 * stance_time)
    origin = Vector(state.origin.tolist())  # (numpy rows reach Vectors quicker through lists)
    future_origin = origin + lead
    landing = origin + state.velocity * swing_time  # where the body is when the foot lands
    right, forward, up = (Vector(axis) for axis in state.frame.T.tolist())
    # Turning: aim where the neutral foot will be once the body has turned on.
    yaw = clamp(state.yaw_rate * (swing_time + 0.5 * stance_time), -t.turn_lead_max_rad, t.turn_lead_max_rad)
    right_f, forward_f, up_f = frame_axes(up, Quaternion(up, yaw) @ forward, forward)
    # How the body stands when the foot lands (the neighbours' feet are judged from there).
    yaw_land = clamp(state.yaw_rate * swing_time, -t.turn_lead_max_rad, t.turn_lead_max_rad)
    land_axes = frame_axes(up, Quaternion(up, yaw_land) @ forward, forward)
    surface, walker = world.surface, state.walker
    ground = walker.ground  # (the body's walker does not move while its feet are placed)
    hips_rows = hips_world.tolist()
    # Through a turn onto another face the body's up lags the walker's normal (by up to about 60 degrees; on a
    # sphere about 10): the strides, laid out in the body's plane, are carried onto the walker's by the turn
    # between the two planes, not squashed onto it (which swings a side foot's bearing round by as much as 40
    # degrees). (Not past 120 degrees: toward half a turn the shortest turn's axis is arbitrary, and could mirror
    # them.)
    tilt = up.dot(walker.normal)
    carry = up.rotation_difference(walker.normal) if -0.5 < tilt < math.cos(math.radians(t.stride_carry_deg)) \
        else None
    stance = Landing.of(hips_world + np.array((landing - origin)[:]), np.array(land_axes[0][:]),
                        np.array(land_axes[2][:]), spider)
    # Where each foot stands when the lifting ones land (planted, or where a swinging foot lands), L rows of three
    # floats: kept as legs lift, rather than gathered again for each.
    feet_then = np.where(g.swinging[:, None], state.swing_end, state.feet).tolist()
    for leg in legs.tolist():
        nx, ny, nz = spider.neutral_rows[leg]
        hx, hy, hz = spider.hip_rows[leg]
        offset = right_f * nx + forward_f * ny + up_f * nz + lead
        hip_now = Vector(hips_rows[leg])
        hip_future = future_origin + right_f * hx + forward_f * hy + up_f * hz
        # The prediction is a straight line: at a wall it can end inside the geometry. Then judge the
        # foothold from the hip as it is now (it is always on the spider's side).
        ahead = hip_future - hip_now
        ahead_len = ahead.length
        # (cast: the same BVH query as ray, on the Vectors as they are, and only whether it hits is used)
        if ahead_len > 1e-9 and surface.cast(hip_now, ahead / ahead_len, ahead_len) is not None:
            hip_future = hip_now
        offset = _spread(spider, feet_then, leg, offset, ground, landing, land_axes)
        if carry is not None:
            offset = carry @ offset
        hit = find_foothold(surface, ground, walker.normal, offset, hip_future, t.reach_land * reach[leg],
                            spider.probe_radius)
        if hit is None:
            continue
        hit = keep_feet_apart(surface, spider, leg, hit, hip_future, t.reach_land * reach[leg], stance, feet_then)
        foot = state.feet[leg]
        foot_v = Vector(foot.tolist())
        if (hit.point - foot_v).length < t.settled_share * spider.S:
            continue  # already there: no step needed
        g.swinging[leg] = True
        g.swing_t[leg] = 0.0
        g.swing_time[leg] = swing_time
        state.swing_start[leg] = foot
        state.swing_end[leg] = hit.point[:]  # (a tuple: quicker into numpy than the Vector itself)
        feet_then[leg] = hit.point[:]  # (the floats swing_end's row now holds)
        state.swing_end_normal[leg] = hit.normal[:]
        height = spider.step_height * (1.0 if moving else t.standing_step_height)
        n_start = Vector(state.foot_normals[leg].tolist())
        if not n_start.dot(up) > -0.5:
            n_start = up
        ctrl = swing_control(surface, foot_v, hit.point, n_start, hit.normal, height, hip_now,
                             edge_height=0.5 * t.step_height_share * spider.S)
        state.swing_ctrl[leg] = _arc_off_body(surface, spider, state, leg, foot_v, Vector(ctrl), hit.point,
                                              n_start, hit.normal, origin + 0.5 * state.velocity * swing_time,
                                              swing_time, (right, forward, up))
