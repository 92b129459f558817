"""Reynolds steering on a point mass in the surface's tangent plane, integrated with forward Euler.

Behaviours return a desired velocity (3,) m/s; the vehicle turns it into a bounded steering force, and
the force into a new velocity. Everything is projected onto the plane of the surface normal. Vectors are
mathutils ``Vector``s (single 3-vectors: numpy's per-call overhead would dominate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mathutils import Quaternion, Vector

from .surface import clamp


@dataclass(frozen=True)
class SteeringSettings:
    """Vehicle limits, relative to the cruising speed.

    accel_share : the largest steering acceleration, in cruising speeds per second.
    turn_rate_rad : the largest heading change, radians per second.
    arrive_radius_share : distance (S) over which the spider slows down before its target.
    arrive_tolerance_share : distance (S) to the target at which it stops.
    lookahead_share : how far ahead (S) on its route the spider aims.
    """

    accel_share: float = 4.0
    turn_rate_rad: float = np.deg2rad(90.0)
    arrive_radius_share: float = 0.6
    arrive_tolerance_share: float = 0.12
    lookahead_share: float = 0.45


def tangent(v: Vector, normal: Vector) -> Vector:
    """``v`` (3,) with its component along unit ``normal`` (3,) removed."""
    return v - v.dot(normal) * normal


def wander_turn(omega: float, rng: np.random.Generator, dt: float, size: float, rate: float, bias: float,
                settle_s: float = 0.3) -> tuple[float, float]:
    """Advance the wander by ``dt`` seconds: returns (new turn rate rad/s, heading turn this step rad).

    Displacements of typical size ``size`` radians arrive at ``rate`` per second (a Poisson process); each
    is spent as a burst of turning that dies away over ``settle_s`` seconds. Small and frequent ones make
    smooth, deliberate arcs (a lizard); large and rare ones make erratic darts (a house spider).
    ``bias`` (rad/s) is the manual override: a steady turn added on top.
    """
    n = rng.poisson(rate * dt) if rate > 0 else 0
    if n:
        omega += float(rng.normal(0.0, size, n).sum()) / settle_s
    turn = omega * dt + bias * dt
    return omega * math.exp(-dt / settle_s), turn


def wander_velocity(heading: Vector, normal: Vector, turn: float, speed: float) -> Vector:
    """The wander heading (3,) turned by ``turn`` radians about ``normal``, as a desired velocity (3,).

    The heading is kept on the surface (projected onto the tangent plane); the body steers toward it with
    its bounded steering force, so a sudden displacement becomes a quick turn, not a jump.
    """
    h = tangent(heading, normal)
    norm = h.length
    if norm < 1e-9:
        return Vector((0.0, 0.0, 0.0))
    return (Quaternion(normal, turn) @ (h / norm)) * speed


def arrive_velocity(direction: Vector, remaining: float, speed: float, span: float,
                    settings: SteeringSettings) -> Vector:
    """Desired velocity along ``direction`` (3,) slowing within the arrive radius; zero at the target."""
    if remaining <= settings.arrive_tolerance_share * span:
        return Vector((0.0, 0.0, 0.0))
    slow = min(1.0, remaining / (settings.arrive_radius_share * span))
    norm = direction.length
    if norm < 1e-12:
        return Vector((0.0, 0.0, 0.0))
    return direction / norm * (speed * max(slow, 0.15))


def integrate(velocity: Vector, desired: Vector, normal: Vector, dt: float, speed: float,
              settings: SteeringSettings, turn_scale: float = 1.0) -> Vector:
    """One forward-Euler step of the point mass: bounded force toward ``desired``, bounded turning.

    Returns the new velocity (3,), in the tangent plane of ``normal``, no faster than ``speed``.
    """
    v = tangent(velocity, normal)
    desired = tangent(desired, normal)
    force = desired - v
    max_force = settings.accel_share * max(speed, 1e-9)
    fn = force.length
    if fn > max_force * dt:
        force *= max_force * dt / fn
    new_v = v + force
    # bound the heading change for a believable turn rate
    old_s, new_s = v.length, new_v.length
    if old_s > 1e-9 and new_s > 1e-9:
        angle = math.acos(clamp(v.dot(new_v) / (old_s * new_s), -1.0, 1.0))
        max_turn = settings.turn_rate_rad * turn_scale * dt
        if angle > max_turn:
            axis = v.cross(new_v)
            an = axis.length
            axis = axis / an if an > 1e-12 else normal
            new_v = (Quaternion(axis, max_turn) @ (v / old_s)) * new_s
    if new_s > speed:
        new_v *= speed / new_s
    return tangent(new_v, normal)
