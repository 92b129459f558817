"""The bodies phase of a step: behaviour and steering set each body's desired velocity, the point mass
travels over the surface (forward Euler, on the surface-following walker), the polygon sensor tests every
few steps, then each body is re-oriented to the surface."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from mathutils import Vector

from .behaviour import pause_step
from .leg_table import leg_table
from .orientation import orient_body
from .steering import desired_velocity, integrate, tangent
from .surface import clamp

if TYPE_CHECKING:
    from .model import Spider, SpiderState
    from .world import World


def leg_strains(spiders: list[Spider], states: list[SpiderState]) -> list[float]:
    """N floats 0..1, one per spider: how close its worst planted foot is to leaving its reach (or how far
    the IK missed it). Uses the stretch the legs' bookkeeping measured at the end of the last step (same
    body, same feet)."""
    c = leg_table(spiders)
    planted = ~np.array([st.gait.swinging for st in states])
    stretch = np.array([st.stretch for st in states])
    residual = np.array([st.residual for st in states])
    # Limiting to 0..1 never reorders two numbers, so the worst of the limited shares is the worst share
    # limited: one clamp per spider instead of np.clip over every leg (microseconds a call).
    worst = np.where(planted, np.maximum((stretch - c.strain_start) / c.strain_span, residual / c.miss_strain),
                     0.0).max(axis=1)
    return [clamp(w, 0.0, 1.0) for w in worst.tolist()]


def advance_bodies(world: World, spiders: list[Spider], states: list[SpiderState], dt: float) -> None:
    """Behaviour, steering, locomotion and orientation of the bodies for one step of ``dt`` seconds (the
    polygon sensor's tests for all of them together)."""
    strains = leg_strains(spiders, states)
    speeds = [_move_body(world, sp, st, dt, strain) for sp, st, strain in zip(spiders, states, strains, strict=True)]
    # The polygon test runs every few steps, as in the paper ("every set number of simulation steps").
    sensing = []
    for k, (sp, st) in enumerate(zip(spiders, states, strict=True)):
        st.steps += 1
        every = sp.tuning.sense_every
        if st.steps % every == 1 % every or st.tracker_tri < 0:
            sensing.append(k)
    if sensing:
        found = world.tracker.sense_many(
            [states[k].walker.center for k in sensing], [states[k].up.current for k in sensing],
            [states[k].frame[:, 0] for k in sensing], [states[k].tracker_tri for k in sensing],
            [3.0 * spiders[k].ball for k in sensing])
        for k, (hit, _scanned) in zip(sensing, found, strict=True):
            st = states[k]
            st.tracker_normal = st.walker.normal if hit is None else Vector(hit.normal)
            if hit is not None:
                st.tracker_tri = hit.index
    for sp, st, strain, speed in zip(spiders, states, strains, speeds, strict=True):
        orient_body(world, sp, st, dt, strain, speed)


def _move_body(world: World, spider: Spider, state: SpiderState, dt: float, strain: float) -> float:
    """Behaviour, steering and the body's travel over the surface; returns the speed (m/s).

    ``strain`` (0..1) is how close the legs are to leaving their reach: the body waits for them.
    """
    p = spider.params
    cruise = spider.cruise(state.steps + 1)
    walking = state.velocity.length > spider.tuning.walking_share * cruise
    # Standing on a keyed stop (Speed 0) or waiting at a waypoint, the pause-and-twitch idles: bouts of
    # twitching now and then; at a waypoint none outlasts the wait (it counts down after this, in steering).
    wait = state.course.wait_left if state.course is not None else 0.0
    idle = not walking and (wait > 0.0 or cruise <= 0.0 and p.speed_keys is not None)
    paused = pause_step(state.pause, p.pause, state.rng, dt, walking, idle,
                        wait - dt if wait > 0.0 else math.inf)
    desired = desired_velocity(world, spider, state, dt, paused)
    walker = state.walker
    if not (paused or state.arrived or cruise <= 0.0) and state.crowd_push.length_squared > 0.0:
        desired = desired + tangent(state.crowd_push, walker.normal) * (p.tuning.crowd_push_gain * p.speed)
    # The body waits for its legs: when a planted foot is near the end of its reach, slow down and turn less.
    t = spider.tuning
    desired = desired * (1.0 - t.strain_speed * strain)
    # Turning off a convex edge it rides along is not slowed by strain: riding it strains the legs more.
    turn_scale = 1.0 if state.leaving_edge else 1.0 - t.strain_turn * strain
    state.velocity = integrate(state.velocity, desired, walker.normal, dt, max(cruise, 0.0), p.steering,
                               turn_scale=turn_scale, accel_speed=p.speed)
    speed = state.velocity.length
    old_normal = walker.normal
    if speed > 1e-9:
        direction = walker.advance(world.surface, state.velocity / speed, speed * dt)
        state.velocity = direction * speed
    else:
        walker.settle(world.surface, 1)
    if old_normal.dot(walker.normal) < 1.0 - 1e-12:
        state.wander_heading = old_normal.rotation_difference(walker.normal) @ state.wander_heading
    return speed
