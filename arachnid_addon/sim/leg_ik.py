"""The leg IK phase of a step: every leg of every spider solved in one batch toward its foot target,
feet out of reach drawn toward the hip, feet kept outside the surface, knees lifted out of edges, and the
residual the gait and the body's strain see."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .arrays import einsum, flatnonzero
from .body_clearance import keep_legs_off_body, posed_shells, swinging_feet_off_body
from .ik import IKSolver
from .leg_table import BonePairs, leg_table
from .surface import Surface, norm3

if TYPE_CHECKING:
    from .model import Spider, SpiderState
    from .world import World


def solve_legs(world: World, spiders: list[Spider], states: list[SpiderState], solver: IKSolver,
               feet: np.ndarray, origins: np.ndarray, frames: np.ndarray,
               iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Solve every leg toward its foot target and store the angles (N*8, 7) and residuals in the states.

    feet : (N, 8, 3) world, metres; origins (N, 3); frames (N, 3, 3) body frames (columns right, forward, up).
    Returns the legs' chains at the stored angles, (N * L, B + 1, 3) body frame, metres, and (N * L,) bool the
    legs the body term may have left against the body (:func:`.body_clearance.keep_legs_off_body`'s pressed).
    """
    c = leg_table(spiders)
    n = c.legs.n_legs
    angles = np.concatenate([s.angles for s in states])
    targets = np.matmul(feet - origins[:, None, :], frames).reshape(-1, 3)  # feet in each body frame
    swinging = np.concatenate([st.gait.swinging for st in states])
    pitch = np.array([st.abdomen_pitch for st in states])
    sway = np.array([st.abdomen_sway for st in states])
    # The body's shells at this bend and sway, posed once for both body terms below (the abdomen moves only
    # after the IK, in abdomen.bend_abdomens).
    posed = posed_shells(c.shells, pitch, sway) if np.count_nonzero(c.shells.active) else None
    # A swinging foot whose arc runs into the body is put outside it (the arc gives way).
    targets = swinging_feet_off_body(c.shells, pitch, sway, c.tube_radii, c.span, targets, swinging, posed=posed)
    wanted = targets.copy()
    # A foot left out of reach is drawn toward its hip (so the leg lifts clear instead of diving through
    # the surface) until the gait's reflex steps it.
    reach = (c.reach_clamp * solver.reach.reshape(len(states), n)).reshape(-1)
    rel = targets - solver.hips
    dist = np.sqrt(einsum("ij,ij->i", rel, rel))
    far = dist > reach
    if np.count_nonzero(far):
        targets[far] = solver.hips[far] + rel[far] * (reach[far] / dist[far])[:, None]
    # The chain (N*L, B + 1, 3) body frame at the current angles: the solve's own, kept up to date by every
    # phase below that solves legs again (each reads it instead of computing the legs' FK once more).
    joints = np.empty((len(angles), solver.lengths.shape[1] + 1, 3))
    angles, residual = solver.solve(angles, targets, iterations=iterations, joints_out=joints)
    angles, residual = _keep_feet_outside(world, spiders, states, solver, angles, targets, residual, joints)
    angles, residual, pressed = keep_legs_off_body(c.shells, pitch, sway, c.tube_radii, c.span, solver, angles,
                                                   targets, residual, joints, swinging, posed=posed)
    angles, residual = _keep_knees_apart(spiders, solver, angles, targets, residual, joints, swinging)
    angles, residual = _lift_legs_out_of_edges(world, spiders, states, solver, angles, targets, residual, frames,
                                               joints)
    # The terms above may move a foot off its target by their slack, in a corner into the other face (and a
    # foot left out of reach may still be in it): the feet are put outside once more, last.
    angles, residual = _keep_feet_outside(world, spiders, states, solver, angles, targets, residual, joints)
    # The residual the gait and the strain see: how far each foot is from where it should be, not from
    # the eased target the solver was given (the two differ only where the target was moved).
    moved = flatnonzero((targets != wanted).any(axis=1))
    if moved.size:
        off = joints[moved, -1] - wanted[moved]
        residual[moved] = np.sqrt(einsum("ij,ij->i", off, off))
    for k, state in enumerate(states):
        state.angles = angles[k * n:(k + 1) * n]
        state.residual = residual[k * n:(k + 1) * n]
    return joints, pressed


def _first_crossing(surface: Surface, chain: np.ndarray, first: int, last: int):
    """The first bone of a leg chain (K, 3) world, between points ``first`` and ``last``, that passes
    through the surface: (index of the bone's end point, Hit), or None."""
    for j in range(first, last):
        seg = chain[j + 1] - chain[j]
        length = norm3(seg)
        if length > 1e-12:
            hit = surface.ray(chain[j], seg / length, length)
            if hit is not None:
                return j + 1, hit
    return None


def _keep_feet_outside(world: World, spiders, states, solver: IKSolver, angles, targets, residual, joints):
    """Legs that missed their target may have pushed the foot through the surface: re-aim those just
    outside the point where the distal leg meets the surface and solve them again (up to three rays per
    missing leg and round; a second round catches a foot the first re-aim left just short). ``joints``
    (N*L, B + 1, 3): the chain at ``angles``, updated with them."""
    c = leg_table(spiders)
    n = c.legs.n_legs
    scale = c.span.repeat(n)
    candidates = flatnonzero(residual.reshape(len(states), n) > c.edge_miss)
    for _round in range(2 if candidates.size else 0):
        if candidates.size == 0:
            break
        redo = []
        for leg in candidates.tolist():
            state = states[leg // n]
            # The distal leg: its last three bones at most, never the first (for a spider, from the femur's
            # tip to the foot; for a two-bone leg, its last bone).
            crossing = _first_crossing(world.surface, state.origin + joints[leg] @ state.frame.T,
                                       max(1, joints.shape[1] - 4), joints.shape[1] - 1)
            if crossing is not None:
                # The distal leg passes through the surface: aim the foot just outside where it does.
                hit = crossing[1]
                outside = hit.point + hit.normal * (spiders[leg // n].tuning.outside_margin_share * scale[leg])
                targets[leg] = (outside - state.origin) @ state.frame
                redo.append(leg)
        if not redo:
            break
        mask = np.zeros(len(angles), dtype=bool)
        mask[redo] = True
        sub = solver.subset(mask)
        chain = np.empty((len(redo),) + joints.shape[1:])
        angles[mask], residual[mask] = sub.solve(angles[mask], targets[mask], iterations=6, restart=False,
                                                 joints_out=chain)
        joints[mask] = chain
        candidates = np.asarray(redo)
    return angles, residual


@dataclass(frozen=True)
class KneeSpacing:
    """Tunables of keeping the legs apart in the leg solve.

    margin_share : the bones of any two legs (all but coxa against coxa) are kept this far (S)
        beyond touching (their radii summed: Spider.leg_radii, the render tubes or an adopted rig's skin).
    push_share : a leg is moved apart by its half of the overlap plus this (S), so it clears with some room;
        a leg moved apart is also pushed off its other contacts closer than the margin plus twice this, out
        to that gap (moving one contact away alone may press another one in: with the closest contact alone,
        rounds went back and forth between the two).
    slack_share : a leg moved apart may miss its foot target by up to this much more (S) than it did;
        swing_slack_share : a swinging leg's (its foot is on its way along an arc, not planted), S.
    rounds : at most this many rounds of moving apart per step (they run only while legs are close; measured
        on the 512 walks of the issue #12 sweep before swinging feet gave way: with 5 rounds 28 walks had legs
        touching in some frame, with 8 rounds 25).
    stall_rounds : a spider whose closest gap, measured at the start of each round, has not widened at this
        many measurements in a row takes no more rounds that step (its legs cannot all be parted with their
        feet held). The mask for a round is set before that round measures, so a spider stalled at the
        measurements of rounds 2 and 3 still moves in round 3 and stops from round 4. Per spider, not per pair
        of legs: one pair that cannot part stops the spider's other pairs too. Measured on the 512-walk sweep
        (with swinging feet giving way): with 1, progress being uneven, 47 walks touched in some frame; with 2,
        21 (no stop: 19); without a stop a spider far larger than its surface ran every round in every frame.
    box_slack_share : bone pairs whose bounding boxes are farther apart than the margin and twice the push
        plus this (S) are left out of the exact distance test (far above rounding, so leaving them out never
        changes what it finds).
    box_test_from : the box test runs only on at least this many bone pairs at once (under it the exact test
        over every pair costs less than the box test: numpy's per-call cost dominates such small arrays;
        measured on the Clouds grid of issue #13 when only same-side neighbours were paired, 150 bone pairs a
        spider; with every two legs paired an eight-legged spider has 700, so it always runs the box test).
    leg_box_test_from : from this many spiders on, the box test first compares the legs' boxes (each the union
        of its bones'), and the bones' boxes of near legs only (measured on noise terrain: about 17 % of the leg
        pairs are near; with fewer spiders the extra calls cost more than the bone pairs they leave out).
    """

    margin_share: float = 0.002
    push_share: float = 0.008
    slack_share: float = 0.004
    swing_slack_share: float = 0.03
    rounds: int = 8
    stall_rounds: int = 2
    box_slack_share: float = 1e-6
    box_test_from: int = 400
    leg_box_test_from: int = 4


KNEE_SPACING = KneeSpacing()


def _unit(x: np.ndarray) -> np.ndarray:
    """``x`` clamped to 0..1 (the numbers of np.clip, without its wrapper's cost on small arrays)."""
    return np.minimum(np.maximum(x, 0.0), 1.0)


def segment_gaps(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> tuple:
    """Closest points of segments ``p0``-``p1`` and ``q0``-``q1`` (broadcast (..., 3) arrays, metres):
    (distance (...), point on p (..., 3), point on q (..., 3), s (...) 0..1 along p). Degenerate segments count
    as points."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = einsum("...i,...i->...", d1, d1)
    e = einsum("...i,...i->...", d2, d2)
    f = einsum("...i,...i->...", d2, r)
    c = einsum("...i,...i->...", d1, r)
    b = einsum("...i,...i->...", d1, d2)
    ae = a * e
    denom = ae - b * b
    # A degenerate divisor (a segment shrunk to a point, parallel segments) is replaced by infinity, so its
    # ratio is 0 without a warning: s from p0, t from q0.
    s = _unit((b * f - c * e) / np.where(denom > 1e-30 * np.maximum(ae, 1e-300), denom, np.inf))
    t = (b * s + f) / np.where(e > 1e-30, e, np.inf)
    t_in = _unit(t)
    # Where the point on q fell off its segment: s again, nearest the end of q it was clamped to.
    s = np.where(t != t_in, _unit((b * t_in - c) / np.where(a > 1e-30, a, np.inf)), s)
    cp = p0 + d1 * s[..., None]
    cq = q0 + d2 * t_in[..., None]
    return np.sqrt(einsum("...i,...i->...", cp - cq, cp - cq)), cp, cq, s


def _near_bone_pairs(bones: BonePairs, pairs: np.ndarray, joints: np.ndarray, within: np.ndarray) -> np.ndarray:
    """The entries of ``bones`` (indices into its E bone pairs, ascending) whose two tubes' bounding boxes (each
    bone's segment grown by its tube radius) are less than ``within`` (N,) metres (the entry's spider's) apart
    along every axis: the only bone pairs whose tubes can be that close (a gap is at least the boxes'
    distance along any axis). ``pairs`` (P, 2): the legs paired; ``joints`` (N*L, B + 1, 3): the chains,
    body frame, metres."""
    m = joints.shape[1] - 1
    # Each bone's box (6, M, N * L): its low corner, then its high corner; component- and bone-major, so that
    # every difference and reduction below runs over rows of legs (numpy is slow over short inner axes).
    chain = joints.transpose(2, 1, 0).copy()
    boxes = np.concatenate([np.minimum(chain[:, :-1], chain[:, 1:]) - bones.bone_radii,
                            np.maximum(chain[:, :-1], chain[:, 1:]) + bones.bone_radii])
    # First the leg pairs (N * P), for many spiders: a leg's box is the union of its bones' boxes, so two legs'
    # boxes are at most as far apart along an axis as any bone of one from any bone of the other (the same
    # differences of corners at least as far out; rounding keeps the order): legs whose boxes are not near have
    # no bone pair near. (fmin / fmax: a leg with a NaN joint keeps the box of its other bones, which are tested
    # as they would be without this first step.)
    first_legs, second_legs = bones.legs  # (N * P,) each, as rows of the N * L legs
    by_legs = len(within) >= KNEE_SPACING.leg_box_test_from
    if by_legs:
        legs = np.concatenate([np.fmin.reduce(boxes[:3], axis=1), np.fmax.reduce(boxes[3:], axis=1)])  # (6, N * L)
        first, second = legs.take(first_legs, axis=1), legs.take(second_legs, axis=1)
        apart = np.maximum(first[:3] - second[3:], second[:3] - first[3:])  # (3, N * P) metres, negative: overlap
        farthest = np.maximum(np.maximum(apart[0], apart[1]), apart[2])
        near_legs = flatnonzero(farthest.reshape(len(within), -1) < within[:, None])  # (Q,) ascending
        first_legs, second_legs = first_legs[near_legs], second_legs[near_legs]
        within = within[near_legs // len(pairs)]  # (Q,)
    else:
        within = within.repeat(len(pairs))
    # Then every bone of one leg of each of those pairs against every bone of the other, (3, M, M, Q)
    first, second = boxes.take(first_legs, axis=2), boxes.take(second_legs, axis=2)
    apart = np.maximum(first[:3, :, None] - second[3:, None], second[:3, None] - first[3:, :, None])
    farthest = np.maximum(np.maximum(apart[0], apart[1]), apart[2])
    # (Q * M * M in the entries' order: leg pair by leg pair, then bone by bone; every leg pair's: the entries)
    hits = flatnonzero((farthest < within).transpose(2, 0, 1))
    return near_legs[hits // (m * m)] * (m * m) + hits % (m * m) if by_legs else hits


def _keep_knees_apart(spiders, solver: IKSolver, angles, targets, residual, joints, swinging):
    """Any two legs whose bones (all but coxa against coxa, as the legs' tubes) come within
    ``margin_share`` of touching: move each such leg away from its (up to three) closest contacts at once,
    each contact's point by its half of the overlap plus ``push_share``, keeping its foot where it is (the
    foot task first, the contacts in its null space; a swinging foot's target gives way along them), when
    that costs the foot at most ``slack_share`` (``swing_slack_share``) more miss. The legs of every spider
    are checked together; only legs that come close are solved again (``rounds`` rounds: the null-space step
    moves a point only part of the way). ``joints`` (N*L, B + 1, 3): the chain at ``angles``, updated with
    them."""
    c = leg_table(spiders)
    n = c.legs.n_legs
    if c.spacing_pairs.size == 0 or joints.shape[1] < 3:
        return angles, residual
    # (N*L,) the most each foot may miss: a swinging foot's arc may give more than a planted foot
    slack = np.where(swinging, KNEE_SPACING.swing_slack_share, KNEE_SPACING.slack_share)
    allowed = residual + slack * c.span.repeat(n)
    # Each spider's widest closest gap at a round's start so far (N,) metres, and at how many such measurements
    # in a row it has not widened: from stall_rounds on the spider is left as it is (its legs cannot all be
    # parted with their feet held; more rounds would only trade one contact for another).
    best = np.full(len(spiders), -np.inf)
    stalled = np.zeros(len(spiders), dtype=int)
    for _round in range(KNEE_SPACING.rounds):
        angles, residual, closest = _knees_apart_round(c, solver, angles, targets, residual, allowed, joints,
                                                       swinging, stalled < KNEE_SPACING.stall_rounds)
        if closest is None:
            break
        stalled = np.where(closest > best, 0, stalled + 1)
        best = np.maximum(best, closest)
    return angles, residual


def _leg_gaps(c, joints: np.ndarray, within: np.ndarray) -> tuple | None:
    """The bone pairs of different legs (Spider.leg_radii apart: as the legs' tubes; all but coxa against coxa)
    that may be less than ``within`` (N,) metres apart (the rest are left out: their boxes are farther), or None
    when there are none. ``joints`` (N*L, B + 1, 3) the chains, body frame.

    Returns (entry (Q,) int: each pair's entry in ``c.bone_pairs``, spider (Q,) int, gap (Q,) metres between
    the tubes (negative: overlapping), the closest points on the first and on the second leg's bone (Q, 3)
    each, and s (Q,) 0..1: how far along the first leg's bone that point is)."""
    bones, pairs = c.bone_pairs, c.spacing_pairs
    # Only bone pairs whose boxes come within ``within`` can be that close; the rest are left out of the exact
    # test (with an allowance far above rounding, so the test finds just what it would over every pair).
    if len(bones.radii) >= KNEE_SPACING.box_test_from:
        near = _near_bone_pairs(bones, pairs, joints, within + KNEE_SPACING.box_slack_share * c.span)
        near = near[np.isfinite(bones.radii[near])]  # (a coxa against a coxa is never close: not tested)
        if near.size == 0:
            return None
        ends, radii, spider = bones.ends[:, near], bones.radii[near], bones.spider[near]
    else:
        near, ends, radii, spider = bones.every, bones.ends, bones.radii, bones.spider
    # (Q, 3) each: the two bones' ends, of every bone pair tested
    dist, pa, pb, s = segment_gaps(*joints.reshape(-1, 3)[ends])
    return near, spider, dist - radii, pa, pb, s


def _knees_apart_round(c, solver: IKSolver, angles, targets, residual, allowed, joints, swinging, going):
    """One round of :func:`_keep_knees_apart` (``allowed`` (N*L,) metres, the most each foot may miss;
    ``joints`` (N*L, B + 1, 3) the chains, updated for the legs moved; ``swinging`` (N*L,) bool; ``going``
    (N,) bool, the spiders whose legs may move). Returns (angles, residual, each spider's closest gap at the
    round's start (N,) metres, +inf where no legs are close), or None in its place when no leg moved (the next
    round would see the same legs)."""
    n = c.legs.n_legs
    pairs = c.spacing_pairs
    m = joints.shape[1] - 1  # the bones counted a leg: all of them
    margin = KNEE_SPACING.margin_share * c.span  # (N,) metres
    clear = margin + 2.0 * KNEE_SPACING.push_share * c.span  # (N,) the gap a pushed contact is left at
    # First whether any legs are close (the narrow screen: most steps none are), then, for the spiders with
    # legs close only, every contact near enough to matter.
    found = _leg_gaps(c, joints, margin)
    if found is None:
        return angles, residual, None
    spider, gap = found[1], found[2]
    closest = np.full(len(c.span), np.inf)
    hit = gap < margin[spider]
    np.minimum.at(closest, spider[hit], gap[hit])
    close_spiders = flatnonzero((closest < np.inf) & going)
    if not close_spiders.size:
        return angles, residual, None
    if len(c.bone_pairs.radii) >= KNEE_SPACING.box_test_from:
        within = np.full(len(c.span), -np.inf)
        within[close_spiders] = clear[close_spiders]
        found = _leg_gaps(c, joints, within)
    entry, spider, gap, pa, pb, s = found  # (without the box screen: every bone pair was tested already)
    close = (gap < margin[spider]) & going[spider]
    # Every contact of a leg that touches another: its close bone pairs, and with them the pairs near enough
    # that moving the close ones apart could press them in (within the gap a push leaves, margin plus twice
    # push_share: pushed out to it too); each leg is moved away from up to three of them at once (moving one
    # contact away alone may press another one in, and the next round would move that one back).
    pair_of = entry // (m * m) % len(pairs)
    first_bone, second_bone = entry % (m * m) // m, entry % m
    rows_a = spider * n + pairs[pair_of, 0]
    rows_b = spider * n + pairs[pair_of, 1]
    movers = np.zeros(len(angles), dtype=bool)
    movers[rows_a[close]] = True
    movers[rows_b[close]] = True
    want = flatnonzero((gap < clear[spider]) & (movers[rows_a] | movers[rows_b]))
    contacts: dict[int, dict] = {}  # leg row -> {(bone, other leg row): (gap, chain point, direction, amount)}
    for q in want.tolist():
        away = pa[q] - pb[q]
        length = float(np.sqrt(away @ away))
        if length < 1e-12:
            continue
        away = away / length
        sp = int(spider[q])
        amount = 0.5 * (clear[sp] - gap[q])
        for row, other, bone, sign, s_here in ((int(rows_a[q]), int(rows_b[q]), int(first_bone[q]), 1.0,
                                                float(s[q])),
                                               (int(rows_b[q]), int(rows_a[q]), int(second_bone[q]), -1.0, None)):
            if not movers[row]:
                continue
            # Where on that bone the contact is (a share of the way along it)
            if s_here is None:
                end = joints[row, bone + 1] - joints[row, bone]
                to = pb[q] - joints[row, bone]
                s_here = float(np.clip(to @ end / max(float(end @ end), 1e-30), 0.0, 1.0))
            mine = contacts.setdefault(row, {})
            key = (bone, other)
            if key not in mine or gap[q] < mine[key][0]:
                mine[key] = (float(gap[q]), bone + s_here, sign * away, amount)
    if not contacts:
        return angles, residual, None
    rows_sorted = np.array(sorted(contacts))
    points = np.zeros((len(rows_sorted), 3))
    directions = np.zeros((len(rows_sorted), 3, 3))
    amounts = np.zeros((len(rows_sorted), 3))
    for i, row in enumerate(rows_sorted.tolist()):
        # The three closest contacts of the leg
        nearest = sorted(contacts[row].values(), key=lambda item: item[0])[:3]
        for col, (_gap, point, direction, amount) in enumerate(nearest):
            points[i, col], directions[i, col], amounts[i, col] = point, direction, amount
    sub = solver.subset(rows_sorted)
    chain = np.empty((len(rows_sorted),) + joints.shape[1:])
    # A swinging foot (on its way through the air) gives way too: its target moved along each contact by the
    # contact's share of the bones from the hip (by bone count, not length: a contact at the hip moves it not
    # at all, one at the coxa's tip by 1 / B of the amount).
    aims = targets[rows_sorted]
    give = swinging[rows_sorted]
    if np.count_nonzero(give):
        toward_foot = points[give] / m  # (G, 3)
        aims[give] += einsum("gc,gci->gi", toward_foot * amounts[give], directions[give])
    new, res = sub.separate(angles[rows_sorted], aims, points, directions, amounts, joints_out=chain)
    if np.count_nonzero(give):
        off = chain[:, -1] - targets[rows_sorted]
        res = np.sqrt(einsum("ij,ij->i", off, off))
    keep = res <= allowed[rows_sorted]
    idx = rows_sorted[keep]
    angles[idx], residual[idx] = new[keep], res[keep]
    joints[idx] = chain[keep]
    return angles, residual, closest if idx.size else None


def _lift_legs_out_of_edges(world: World, spiders, states, solver: IKSolver, angles, targets, residual, frames,
                            joints):
    """Planted legs whose bones pass through the surface (a knee dipping into an edge): lift the joint
    out, keeping the foot where it is (within ``knee_fix_slack_share`` S, and a planted foot no deeper than
    ``knee_fix_depth_share`` S under the plane of its face), and mark the leg so the gait steps it next: one
    lifted out while its foot moved at most ``knee_fix_wait_share`` S further off its target is ``leg_lifted``
    (a reflex that may wait for a neighbour about to land), any other ``leg_blocked`` (it steps at once, beside
    a swinging neighbour if need be). Both marks are worked out afresh every step.

    Only legs at risk are tested (a foot on a surface turned away from the body, or a missed target): on
    open ground this costs nothing; at an edge it is up to four rays per leg. ``frames`` (N, 3, 3): the
    body frames of the ``states``; ``joints`` (N*L, B + 1, 3): the chain at ``angles``, updated with them.
    """
    fix_rows, fix_joint, fix_target = [], [], []
    # Planted legs on a face turned away from the body, or that missed their target; swinging legs
    # bound for such a face (their knee can dip into the corner on the way). All spiders at once.
    ups = frames[:, None, :, 2]  # (N, 1, 3)
    swinging = np.array([st.gait.swinging for st in states])
    normals = np.where(swinging[:, :, None], np.array([st.swing_end_normal for st in states]),
                       np.array([st.foot_normals for st in states]))
    c = leg_table(spiders)
    n = c.legs.n_legs
    for state in states:
        state.leg_blocked[:] = False
        state.leg_lifted[:] = False
    risky = (einsum("nlk,nlk->nl", normals, ups) < c.edge_check_dot) \
        | (residual.reshape(len(states), n) > c.edge_miss)
    for k in flatnonzero(risky.any(axis=1)).tolist():
        spider, state = spiders[k], states[k]
        t = spider.tuning
        legs = flatnonzero(risky[k])
        rows = k * n + legs
        world_joints = state.origin + joints[rows] @ state.frame.T
        for row, leg in enumerate(legs.tolist()):
            # From the coxa's tip to the last joint above the foot (the tibia's tip for a spider); a leg of
            # two bones from its hip to its knee.
            first = 0 if world_joints.shape[1] <= 3 else 1
            crossing = _first_crossing(world.surface, world_joints[row], first, world_joints.shape[1] - 2)
            if crossing is not None:
                joint, hit = crossing
                state.leg_blocked[leg] = not swinging[k, leg]
                lifted = hit.point + hit.normal * (t.knee_clearance_share * spider.S)
                fix_rows.append(k * n + leg)
                fix_joint.append(joint)
                fix_target.append((lifted - state.origin) @ state.frame)
    if fix_rows:
        rows = np.asarray(fix_rows)  # ascending: built spider by spider, leg by leg
        fix_joint, fix_target = np.asarray(fix_joint), np.asarray(fix_target)
        chain = np.empty((len(rows),) + joints.shape[1:])
        new, res = solver.subset(rows).clear_joint(angles[rows], targets[rows], fix_joint, fix_target,
                                                   joints_out=chain)
        spider_of = rows // n
        slack, depth = c.knee_fix_slack[spider_of], c.knee_fix_depth[spider_of]
        # A planted foot's face normal in its body frame, (M, 3): the foot may leave its target (on the face),
        # not go under it. (A swinging foot's target is in the air on its arc; a swinging foot left in the
        # surface is put outside by the solve's last pass.)
        face = einsum("mi,mij->mj", normals.reshape(-1, 3)[rows], frames[spider_of])
        planted = ~swinging.reshape(-1)[rows]
        under = np.where(planted, einsum("mi,mi->m", targets[rows] - chain[:, -1], face), 0.0)
        deep = (res <= residual[rows] + slack) & (under > depth)
        if np.count_nonzero(deep):
            # Lifted that way the foot went under its face: lift the joint again with the foot aimed as far
            # above its target as it went under, so that the way off target ends on the face.
            again = rows[deep]
            aim = targets[again] + face[deep] * under[deep, None]
            redo = np.empty((len(again),) + joints.shape[1:])
            new2, _res2 = solver.subset(again).clear_joint(angles[again], aim, fix_joint[deep], fix_target[deep],
                                                           joints_out=redo)
            off = redo[:, -1] - targets[again]
            new[deep], chain[deep] = new2, redo
            res[deep] = np.sqrt(einsum("mi,mi->m", off, off))
            under[deep] = einsum("mi,mi->m", -off, face[deep])
        keep = (res <= residual[rows] + slack) & (under <= depth)
        # A planted leg lifted out of the surface with its foot moved at most knee_fix_wait_share further off
        # its target is no longer a visible fault: it steps as a reflex that waits for a neighbour landing
        # within urgent_wait_s, not at once beside it as a leg left through the surface (or a foot pulled off
        # its target: a foot sliding) does.
        for row in rows[keep & (res <= residual[rows] + c.knee_fix_wait[spider_of])].tolist():
            state, leg = states[row // n], row % n
            if state.leg_blocked[leg]:  # (only planted legs are: a swinging leg lifted out is not marked)
                state.leg_blocked[leg], state.leg_lifted[leg] = False, True
        idx = rows[keep]
        angles[idx], residual[idx] = new[keep], res[keep]
        joints[idx] = chain[keep]
    return angles, residual
