"""The leg IK phase of a step: every leg of every spider solved in one batch toward its foot target,
feet out of reach drawn toward the hip, feet kept outside the surface, knees lifted out of edges, and the
residual the gait and the body's strain see."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .body_clearance import keep_legs_off_body
from .ik import IKSolver
from .leg_table import leg_table
from .surface import Surface, norm3

if TYPE_CHECKING:
    from .model import Spider, SpiderState
    from .world import World


def solve_legs(world: World, spiders: list[Spider], states: list[SpiderState], solver: IKSolver,
               feet: np.ndarray, origins: np.ndarray, frames: np.ndarray, iterations: int = 8) -> None:
    """Solve every leg toward its foot target and store the angles (N*8, 7) and residuals in the states.

    feet : (N, 8, 3) world, metres; origins (N, 3); frames (N, 3, 3) body frames (columns right, forward, up).
    """
    c = leg_table(spiders)
    n = c.legs.n_legs
    angles = np.concatenate([s.angles for s in states])
    targets = np.matmul(feet - origins[:, None, :], frames).reshape(-1, 3)  # feet in each body frame
    wanted = targets.copy()
    # A foot left out of reach is drawn toward its hip (so the leg lifts clear instead of diving through
    # the surface) until the gait's reflex steps it.
    reach = (c.reach_clamp * solver.reach.reshape(len(states), n)).reshape(-1)
    rel = targets - solver.hips
    dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    far = dist > reach
    if np.count_nonzero(far):
        targets[far] = solver.hips[far] + rel[far] * (reach[far] / dist[far])[:, None]
    angles, residual = solver.solve(angles, targets, iterations=iterations)
    angles, residual = _keep_feet_outside(world, spiders, states, solver, angles, targets, residual)
    angles, residual = keep_legs_off_body(c.shells, np.array([st.abdomen_pitch for st in states]), c.tube_radii,
                                          c.span, solver, angles, targets, residual)
    angles, residual = _keep_knees_apart(spiders, states, solver, angles, targets, residual)
    angles, residual = _lift_legs_out_of_edges(world, spiders, states, solver, angles, targets, residual, frames)
    # The residual the gait and the strain see: how far each foot is from where it should be, not from
    # the eased target the solver was given (the two differ only where the target was moved).
    moved = np.flatnonzero((targets != wanted).any(axis=1))
    if moved.size:
        off = solver.joints(moved, angles[moved])[:, -1] - wanted[moved]
        residual[moved] = np.sqrt(np.einsum("ij,ij->i", off, off))
    for k, state in enumerate(states):
        state.angles = angles[k * n:(k + 1) * n]
        state.residual = residual[k * n:(k + 1) * n]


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


def _keep_feet_outside(world: World, spiders, states, solver: IKSolver, angles, targets, residual):
    """Legs that missed their target may have pushed the foot through the surface: re-aim those just
    outside the point where the distal leg meets the surface and solve them again (up to three rays per
    missing leg and round; a second round catches a foot the first re-aim left just short)."""
    c = leg_table(spiders)
    n = c.legs.n_legs
    scale = np.repeat(c.span, n)
    candidates = np.flatnonzero(residual.reshape(len(states), n) > c.edge_miss)
    for _round in range(2 if candidates.size else 0):
        if candidates.size == 0:
            break
        joints = solver.joints(candidates, angles[candidates])
        redo = []
        for row, leg in enumerate(candidates.tolist()):
            state = states[leg // n]
            # The distal leg: its last three bones at most, never the first (for a spider, from the femur's
            # tip to the foot; for a two-bone leg, its last bone).
            crossing = _first_crossing(world.surface, state.origin + joints[row] @ state.frame.T,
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
        angles[mask], residual[mask] = sub.solve(angles[mask], targets[mask], iterations=6, restart=False)
        candidates = np.asarray(redo)
    return angles, residual


@dataclass(frozen=True)
class KneeSpacing:
    """Tunables of keeping neighbouring legs apart in the leg solve.

    margin_share : the bones of two same-side neighbouring legs (from the femur on) are kept this far (S)
        beyond touching (their render tubes' radii summed).
    push_share : a leg is moved apart by its half of the overlap plus this (S), so it clears with some room.
    slack_share : a leg moved apart may miss its foot target by up to this much more (S) than it did.
    rounds : at most this many rounds of moving apart per step.
    """

    margin_share: float = 0.002
    push_share: float = 0.004
    slack_share: float = 0.004
    rounds: int = 2


KNEE_SPACING = KneeSpacing()


def segment_gaps(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> tuple:
    """Closest points of segments ``p0``-``p1`` and ``q0``-``q1`` (broadcast (..., 3) arrays, metres):
    (distance (...), point on p (..., 3), point on q (..., 3), s (...) 0..1 along p). Degenerate segments count
    as points."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    denom = a * e - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(denom > 1e-30 * np.maximum(a * e, 1e-300), np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = np.where(e > 1e-30, (b * s + f) / e, 0.0)
        s = np.where(t < 0.0, np.where(a > 1e-30, np.clip(-c / a, 0.0, 1.0), 0.0), s)
        s = np.where(t > 1.0, np.where(a > 1e-30, np.clip((b - c) / a, 0.0, 1.0), 0.0), s)
    t = np.clip(t, 0.0, 1.0)
    cp = p0 + d1 * s[..., None]
    cq = q0 + d2 * t[..., None]
    return np.sqrt(np.einsum("...i,...i->...", cp - cq, cp - cq)), cp, cq, s


def _keep_knees_apart(spiders, states, solver: IKSolver, angles, targets, residual):
    """Same-side neighbouring legs whose bones (from the femur on, as the render mesh's tubes) come within
    ``margin_share`` of touching: move each leg's joint nearest the contact apart by its half of the overlap,
    keeping its foot where it is (the foot task first, the joint in its null space), when that costs the foot
    at most ``slack_share`` more miss. The legs of every spider are checked together; only legs that come
    close are solved again (two rounds: the null-space step moves a joint only part of the way)."""
    c = leg_table(spiders)
    n_spiders, n = len(states), c.legs.n_legs
    pairs = c.same_side_pairs
    if pairs.size == 0:
        return angles, residual
    allowed = residual + np.repeat(KNEE_SPACING.slack_share * c.span, n)  # (N*L,) the most each foot may miss
    for _round in range(KNEE_SPACING.rounds):
        angles, residual, close = _knees_apart_round(c, pairs, n_spiders, solver, angles, targets, residual,
                                                     allowed)
        if not close:
            break
    return angles, residual


def _knees_apart_round(c, pairs, n_spiders: int, solver: IKSolver, angles, targets, residual, allowed):
    """One round of :func:`_keep_knees_apart` (``pairs`` (P, 2) the same-side neighbours; ``allowed`` (N*L,)
    metres, the most each foot may miss); returns (angles, residual, whether any leg was close)."""
    n = c.legs.n_legs
    joints = solver.joints(np.arange(n_spiders * n), angles)
    k = joints.shape[1]
    if k < 3:
        return angles, residual, False
    legs = joints.reshape(n_spiders, n, k, 3)
    first = 1 if k > 3 else 0  # from the femur on (a spider's coxae meet inside the carapace)
    seg0, seg1 = legs[:, :, first:-1], legs[:, :, first + 1:]  # (N, L, M, 3) the bones counted
    radii = c.tube_radii[:, :, first:]  # (N, L, M)
    a, b = pairs[:, 0], pairs[:, 1]
    # Every bone of leg a against every bone of leg b: (N, P, M, M).
    dist, pa, pb, s = segment_gaps(seg0[:, a, :, None], seg1[:, a, :, None], seg0[:, b, None], seg1[:, b, None])
    gap = dist - (radii[:, a, :, None] + radii[:, b, None, :])
    m = gap.shape[-1]
    flat = gap.reshape(n_spiders, len(pairs), m * m)
    worst = flat.argmin(axis=2)  # (N, P)
    worst_gap = np.take_along_axis(flat, worst[..., None], axis=2)[..., 0]
    span = c.span[:, None]
    close = worst_gap < KNEE_SPACING.margin_share * span
    if not close.any():
        return angles, residual, False
    rows, joint, goal = [], [], []
    taken = set()
    for spider, pair in zip(*np.nonzero(close), strict=True):
        ia, ib = divmod(int(worst[spider, pair]), m)
        p_a = pa[spider, pair].reshape(m * m, 3)[worst[spider, pair]]
        p_b = pb[spider, pair].reshape(m * m, 3)[worst[spider, pair]]
        away = p_a - p_b
        length = float(np.sqrt(away @ away))
        if length < 1e-12:
            continue
        away /= length
        push = 0.5 * (KNEE_SPACING.margin_share * c.span[spider] - worst_gap[spider, pair]) \
            + KNEE_SPACING.push_share * c.span[spider]
        s_a = float(s[spider, pair].reshape(m * m)[worst[spider, pair]])
        for leg, bone, sign, s_here in ((a[pair], ia, 1.0, s_a), (b[pair], ib, -1.0, None)):
            row = spider * n + int(leg)
            if row in taken:
                continue
            # The chain point nearest the contact on that bone, never the hip or the foot.
            if s_here is None:
                end = legs[spider, leg, first + bone + 1] - legs[spider, leg, first + bone]
                to = p_b - legs[spider, leg, first + bone]
                s_here = float(np.clip(to @ end / max(float(end @ end), 1e-30), 0.0, 1.0))
            point = int(np.clip(first + bone + (1 if s_here >= 0.5 else 0), max(first + 1, 1), k - 2))
            taken.add(row)
            rows.append(row)
            joint.append(point)
            goal.append(joints[row, point] + sign * push * away)
    if not rows:
        return angles, residual, False
    order = np.argsort(rows)
    rows_sorted = np.asarray(rows)[order]
    mask = np.zeros(len(angles), dtype=bool)
    mask[rows_sorted] = True
    sub = solver.subset(mask)
    new, res = sub.clear_joint(angles[mask], targets[mask], np.asarray(joint)[order], np.asarray(goal)[order])
    keep = res <= allowed[mask]
    idx = rows_sorted[keep]
    angles[idx], residual[idx] = new[keep], res[keep]
    return angles, residual, True


def _lift_legs_out_of_edges(world: World, spiders, states, solver: IKSolver, angles, targets, residual, frames):
    """Planted legs whose bones pass through the surface (a knee dipping into an edge): lift the joint
    out, keeping the foot where it is, and mark the leg so the gait steps it next (a reflex).

    Only legs at risk are tested (a foot on a surface turned away from the body, or a missed target): on
    open ground this costs nothing; at an edge it is up to four rays per leg. ``frames`` (N, 3, 3): the
    body frames of the ``states``.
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
    risky = (np.einsum("nlk,nlk->nl", normals, ups) < c.edge_check_dot) \
        | (residual.reshape(len(states), n) > c.edge_miss)
    for k in np.flatnonzero(risky.any(axis=1)).tolist():
        spider, state = spiders[k], states[k]
        t = spider.tuning
        legs = np.flatnonzero(risky[k])
        rows = k * n + legs
        world_joints = state.origin + solver.joints(rows, angles[rows]) @ state.frame.T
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
        mask = np.zeros(len(angles), dtype=bool)
        mask[fix_rows] = True
        order = np.argsort(fix_rows)
        sub = solver.subset(mask)
        new, res = sub.clear_joint(angles[mask], targets[mask], np.asarray(fix_joint)[order],
                                   np.asarray(fix_target)[order])
        slack = np.repeat([sp.tuning.knee_fix_slack_share * sp.S for sp in spiders], n)
        keep = res <= residual[mask] + slack[mask]
        idx = np.flatnonzero(mask)[keep]
        angles[idx], residual[idx] = new[keep], res[keep]
    return angles, residual
