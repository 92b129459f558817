"""The abdomen phase of a step: the bend at the pedicel from the front/back feet elevation (the paper),
bent dorsally further where its underside would touch the surface; then swayed sideways about the pedicel,
out of the way of a leg that passes it (issue #12: no leg bone through the body).

A hind leg whose foot has ended up straight behind the spider (after a turn, or lifting from there) runs its
femur along the abdomen: the hip's roll limit leaves the IK no room to clear it (:mod:`.body_clearance` moves
the leg where it can), but the abdomen can give way, as a spider's does at its narrow pedicel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from mathutils import Vector

from .arrays import einsum, flatnonzero
from .body_clearance import ShellTable, bone_shell_gaps, posed_shells
from .leg_table import leg_table


@dataclass(frozen=True)
class AbdomenSettings:
    """The abdomen's bend.

    elevation_gain : bend per radian of the front feet's elevation over the back feet's.
    ventral_max_rad / dorsal_max_rad : the most it bends down (a concave corner: it would touch the floor)
        and up (following the back feet over a crest, about 30 degrees).
    ease : share of the way to the wanted bend it moves per step.
    sway_max_rad : the most it sways sideways about the pedicel to let a leg pass (about 26 degrees; none for
        a body without a waist, whose abdomen is fused to its cephalothorax: a harvestman's). Where no sway
        clears the legs, it keeps to the side it sways to unless the other gives sway_side_share of the margin
        more room.
    sway_rate_rad : the most it sways in one step.
    sway_return : share of the way back to straight it sways a step, where the legs leave it room; below
        sway_straight_rad it is straight.
    sway_trigger_share / sway_margin_share : it sways when a leg's tube comes closer to its shells than the
        first (shares of S; 0: touching), to where they are the second clear, and back toward straight only as
        far as they stay that clear.
    """

    elevation_gain: float = 0.8
    ventral_max_rad: float = 0.12
    dorsal_max_rad: float = 0.5
    ease: float = 0.35
    sway_max_rad: float = 0.45
    sway_rate_rad: float = 0.1
    sway_return: float = 0.2
    sway_straight_rad: float = 0.005
    sway_side_share: float = 0.5
    sway_trigger_share: float = 0.0
    sway_margin_share: float = 0.002


#: Where a leg comes too close, the sways tried: the current one and ``SWAY_STEPS`` evenly each way up to
#: ``sway_rate_rad``.
SWAY_STEPS = 4
#: The sways tried where a leg comes too close, as shares of ``sway_rate_rad`` either way of the current one.
_OFFSETS = np.linspace(-1.0, 1.0, 2 * SWAY_STEPS + 1)
#: The hair by which ties between sways that clear are broken: radians of straightness per radian of distance.
SWAY_TIE = 1e-3


if TYPE_CHECKING:
    from .model import Spider, SpiderState
    from .world import World


def bend_abdomens(world: World, spiders: list[Spider], states: list[SpiderState], feet: np.ndarray,
                  frames: np.ndarray, joints: np.ndarray, pressed: np.ndarray) -> None:
    """Body details after the IK: the abdomen bend from the front/back feet elevation difference, then
    bent up further where its underside would touch the surface (a low-slung abdomen at a concave corner),
    then swayed out of the legs' way (:func:`sway_abdomens`).

    feet : (N, L, 3) world, metres; frames : (N, 3, 3) body frames of the N ``states``; joints (N * L, K, 3) the
    legs' chains as the IK left them, body frame, metres; pressed (N * L,) bool the legs the IK's body term may
    have left against the body.
    """
    # Mean of the front feet minus mean of the back feet, in the body frame (y forward, z up).
    legs = spiders[0].skeleton.legs  # one layout for all spiders stepped together (see leg_table)
    rel = (feet[:, legs.front].sum(axis=1) - feet[:, legs.back].sum(axis=1)) / len(legs.front)
    dy = einsum("ni,ni->n", rel, frames[:, :, 1])
    dz = einsum("ni,ni->n", rel, frames[:, :, 2])
    # Pitch of the line from the back feet to the front feet, in the body's sagittal plane.
    elevation = np.arctan2(dz, np.maximum(dy, 1e-6))
    # Positive pitch bends the abdomen ventrally. Following the back feet over a crest bends it up (up to
    # about 30 degrees); in a concave corner it may only droop a little, or it would touch the floor.
    c = leg_table(spiders)
    # (np.clip's arithmetic, without its Python wrappers: per step on one value a spider.)
    target = np.minimum(np.maximum(c.abdomen_gain * elevation, -c.abdomen_dorsal_max), c.abdomen_ventral_max).tolist()
    for spider, state, goal in zip(spiders, states, target, strict=True):
        ease = spider.params.abdomen.ease
        state.abdomen_pitch = _abdomen_clear(world, spider, state,
                                             state.abdomen_pitch + (goal - state.abdomen_pitch) * ease)
    sway_abdomens(spiders, states, joints, pressed)


def sway_abdomens(spiders: list[Spider], states: list[SpiderState], joints: np.ndarray,
                  pressed: np.ndarray) -> None:
    """Sway each abdomen (``state.abdomen_sway``, radians) out of the legs' way: back toward straight where the
    legs' tubes stay ``sway_margin_share`` S clear of its shells there; else kept where it is while they are
    ``sway_trigger_share`` clear; else the sway nearest the current one that leaves them the margin (at most
    ``sway_rate_rad`` a step, within ``sway_max_rad``), or the one of those that leaves them the most room.

    joints : (N * L, K, 3) the legs' chains (hip .. foot), body frame, metres. pressed : (N * L,) bool, the legs
    the IK's body term may have left against the body: only spiders with one, or with a sway to undo, are
    measured (on open ground, mostly none).
    """
    c = leg_table(spiders)
    shells = c.abdomen_shells
    n, n_legs, n_bones = c.tube_radii.shape
    if n_bones < 2 or shells is None:
        return
    sway = np.array([st.abdomen_sway for st in states])
    every = flatnonzero(pressed.reshape(n, n_legs).any(axis=1) | (sway != 0.0))
    if not every.size:
        return
    legs = joints.reshape(n, n_legs, joints.shape[1], 3)
    pitch = np.array([st.abdomen_pitch for st in states])
    sets = [sp.params.abdomen for sp in spiders]
    margin = np.array([a.sway_margin_share for a in sets]) * c.span
    trigger = np.array([a.sway_trigger_share for a in sets]) * c.span
    # The legs' room at the current sway and at the way back toward straight, in one measure.
    share = np.array([sets[k].sway_return for k in every.tolist()])
    value = sway[every] * (1.0 - share)
    straight = np.array([sets[k].sway_straight_rad for k in every.tolist()])
    value[np.abs(value) < straight] = 0.0  # straight at last (the easing alone never gets there)
    both = _room(shells, c.tube_radii, legs, pitch, every, np.stack([sway[every], value], axis=1))
    now = np.full(n, np.inf)
    now[every] = both[:, 0]
    new = sway.copy()
    # Swayed and the legs clear: back toward straight as far as they stay the margin clear there.
    ok = (sway[every] != 0.0) & (both[:, 0] >= trigger[every]) & (both[:, 1] >= margin[every])
    new[every[ok]] = value[ok]
    # A leg closer than the trigger: the sway within one step's reach nearest the current one that clears.
    rows = flatnonzero(now < trigger)
    if rows.size:
        rate = np.array([sets[k].sway_rate_rad for k in rows.tolist()])[:, None]
        limit = np.array([spiders[k].sway_max_rad for k in rows.tolist()])[:, None]
        cand = np.minimum(np.maximum(sway[rows, None] + rate * _OFFSETS, -limit), limit)  # (R, C)
        room = _room(shells, c.tube_radii, legs, pitch, rows, cand)
        clear = room >= margin[rows, None]
        # Nearest the current sway among those that clear; ties to the straighter (by a hair: SWAY_TIE). Where
        # none clears, the most room, the other side only where it gives sway_side_share of the margin more (so
        # that the abdomen does not flip from side to side on a near tie).
        score = np.where(clear, np.abs(cand - sway[rows, None]) + SWAY_TIE * np.abs(cand), np.inf)
        side = np.array([sets[k].sway_side_share for k in rows.tolist()])[:, None] * margin[rows, None]
        keep_side = room - side * ((np.sign(cand) * np.sign(sway[rows, None])) < 0.0)
        pick = np.where(clear.any(axis=1), np.argmin(score, axis=1), np.argmax(keep_side, axis=1))
        new[rows] = cand[np.arange(len(rows)), pick]
    for k in flatnonzero(new != sway).tolist():
        states[k].abdomen_sway = float(new[k])


def _room(shells: ShellTable, radii: np.ndarray, legs: np.ndarray, pitch: np.ndarray, rows: np.ndarray,
          sway: np.ndarray) -> np.ndarray:
    """(R, C) the least clearance (metres) between the legs' tubes (from the femur on) and the abdomen shells of
    spiders ``rows`` (R,) at sways ``sway`` (R, C) radians. ``shells`` the abdomen shells alone
    (:attr:`.leg_table.LegTable.abdomen_shells`); ``radii`` (N, L, B) tube radii, metres; ``legs`` (N, L, K, 3)
    chains, body frame, metres; ``pitch`` (N,) bends, radians. Each bone is measured at its point nearest the
    shell's centre alone (:func:`.body_clearance.bone_shell_gaps` without its samples along the bone)."""
    n_cand = sway.shape[1]
    n_legs, k = legs.shape[1:3]
    first = 1 if radii.shape[2] > 2 else 0  # as the body term: a spider's coxa is rooted in its body
    of = np.repeat(rows, n_cand)  # each candidate's spider
    centre, rot = posed_shells(shells, pitch[of], sway.reshape(-1), of)  # (Q, E, 3), (Q, E, 3, 3)
    each = np.repeat(np.arange(len(of)), n_legs)  # each leg's candidate
    spider = of[each]  # each leg's spider
    gap, _u, _n = bone_shell_gaps(centre[each], rot[each], shells.gauge[spider],
                                  shells.active_of(spider), legs[of].reshape(-1, k, 3),
                                  radii[of].reshape(-1, radii.shape[2]), first, samples=False, normals=False)
    return gap.reshape(len(rows), n_cand, -1).min(axis=2)


def _abdomen_clear(world: World, spider: Spider, state: SpiderState, pitch: float) -> float:
    """``pitch`` (radians), or bent dorsally (more negative) in steps until the abdomen's underside is
    ``abdomen_clearance_share`` S clear of the surface: two BVH queries on open ground."""
    t = spider.tuning
    clearance = t.abdomen_clearance_share * spider.S
    origin, frame = Vector(state.origin), state.frame
    axes = Vector(frame[:, 0]), Vector(frame[:, 1]), Vector(frame[:, 2])
    centre = origin + axes[2] * spider.h
    pivot_y, pivot_z = spider.skeleton.pedicel_y, spider.h
    cw, sw = math.cos(state.abdomen_sway), math.sin(state.abdomen_sway)
    for _ in range(t.abdomen_clear_steps + 1):
        c, s = math.cos(pitch), math.sin(pitch)
        clear = True
        for _x, y, z in spider.abdomen_underside:
            # The point bent about the pedicel's X axis, then swayed about the up (skeleton.abdomen_rotation),
            # in world space.
            dy, dz = y - pivot_y, z - pivot_z
            along = c * dy - s * dz
            point = origin + axes[0] * (-sw * along) + axes[1] * (pivot_y + cw * along) \
                + axes[2] * (pivot_z + s * dy + c * dz)
            world.surface.ray_count += 1
            loc, face, _index, dist = world.surface.ties.find_nearest(point, 2.0 * clearance)
            if loc is None:
                continue
            # Inside when on the other side of the nearest face than the body centre, or too close.
            inside = (point - loc).dot(face) * (centre - loc).dot(face) < 0.0
            if inside or dist < clearance:
                clear = False
                break
        if clear:
            return pitch
        pitch -= t.abdomen_clear_step_rad
    return pitch
