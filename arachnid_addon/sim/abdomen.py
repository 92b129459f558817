"""The abdomen phase of a step: the bend at the pedicel from the front/back feet elevation (the paper),
bent dorsally further where its underside would touch the surface."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from mathutils import Vector

from .leg_table import leg_table


@dataclass(frozen=True)
class AbdomenSettings:
    """The abdomen's bend.

    elevation_gain : bend per radian of the front feet's elevation over the back feet's.
    ventral_max_rad / dorsal_max_rad : the most it bends down (a concave corner: it would touch the floor)
        and up (following the back feet over a crest, about 30 degrees).
    ease : share of the way to the wanted bend it moves per step.
    """

    elevation_gain: float = 0.8
    ventral_max_rad: float = 0.12
    dorsal_max_rad: float = 0.5
    ease: float = 0.35


if TYPE_CHECKING:
    from .model import Spider, SpiderState
    from .world import World


def bend_abdomens(world: World, spiders: list[Spider], states: list[SpiderState], feet: np.ndarray,
                  frames: np.ndarray) -> None:
    """Body details after the IK: the abdomen bend from the front/back feet elevation difference, then
    bent up further where its underside would touch the surface (a low-slung abdomen at a concave corner).

    feet : (N, 8, 3) world, metres; frames : (N, 3, 3) body frames of the N ``states``.
    """
    # Mean of the front feet minus mean of the back feet, in the body frame (y forward, z up).
    legs = spiders[0].skeleton.legs  # one layout for all spiders stepped together (see leg_table)
    rel = (feet[:, legs.front].sum(axis=1) - feet[:, legs.back].sum(axis=1)) / len(legs.front)
    dy = np.einsum("ni,ni->n", rel, frames[:, :, 1])
    dz = np.einsum("ni,ni->n", rel, frames[:, :, 2])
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


def _abdomen_clear(world: World, spider: Spider, state: SpiderState, pitch: float) -> float:
    """``pitch`` (radians), or bent dorsally (more negative) in steps until the abdomen's underside is
    ``abdomen_clearance_share`` S clear of the surface: two BVH queries on open ground."""
    t = spider.tuning
    clearance = t.abdomen_clearance_share * spider.S
    origin, frame = Vector(state.origin), state.frame
    axes = Vector(frame[:, 0]), Vector(frame[:, 1]), Vector(frame[:, 2])
    centre = origin + axes[2] * spider.h
    pivot_y, pivot_z = spider.skeleton.pedicel_y, spider.h
    for _ in range(t.abdomen_clear_steps + 1):
        c, s = math.cos(pitch), math.sin(pitch)
        clear = True
        for _x, y, z in spider.abdomen_underside:
            # The point bent about the pedicel's X axis, in world space.
            dy, dz = y - pivot_y, z - pivot_z
            point = origin + axes[1] * (pivot_y + c * dy - s * dz) + axes[2] * (pivot_z + s * dy + c * dz)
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
