"""Reynolds steering on a point mass in the surface's tangent plane, integrated with forward Euler.

Behaviours return a desired velocity (3,) m/s (``desired_velocity``: wander with containment at open
borders and no walking astride edges, arrive along a route, a moving target followed; ``crowd_push``:
separation from other spiders); the vehicle turns it into a bounded steering force, and the force into a
new velocity. Everything is projected onto the plane of the surface normal. Vectors are
mathutils ``Vector``s (single 3-vectors: numpy's per-call overhead would dominate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from mathutils import Quaternion, Vector

from .arrays import einsum
from .path_follow import PathFollower
from .surface import clamp, norm3

if TYPE_CHECKING:
    from .model import Spider, SpiderState
    from .world import World


@dataclass(frozen=True)
class SteeringSettings:
    """Vehicle limits, relative to the cruising speed.

    accel_share : the largest steering acceleration, in cruising speeds per second.
    turn_rate_rad : the largest heading change, radians per second.
    arrive_radius_share : distance (S) over which the spider slows down before its target.
    arrive_tolerance_share : distance (S) to the target at which it stops.
    lookahead_share : how far ahead (S) on its route the spider aims.
    edge_lean_sin : a wandering body whose up is tipped more than this (sine of the angle, about 15 degrees)
        from the face under it is astride an edge.  edge_cross_cos : heading within this cosine of straight
        across the edge counts as crossing it, not following it.  edge_return_gain : how strongly one
        following an edge steers back onto its face (share of its heading).
    rim_probe_share : a wandering spider looks this far (S) to each side of its body for a convex drop-off
        (a rim: the surface tips more than ``rim_drop_cos`` from its up, or is not there within
        ``rim_depth_share`` S below the ball); walking along one, or astride it, it turns off with
        ``rim_gain`` (share of its heading), so it does not ride the edge with its legs wrapped round it.
    contain_radius_share : open borders (S) within which a wandering spider turns back.
    contain_inward_cos : headings this far (cosine) toward the inside need no turn.
    contain_ramp_share : the turn reaches full strength over this share of the radius.
    """

    accel_share: float = 4.0
    turn_rate_rad: float = np.deg2rad(90.0)
    arrive_radius_share: float = 0.6
    arrive_tolerance_share: float = 0.12
    lookahead_share: float = 0.45
    edge_lean_sin: float = 0.26
    edge_cross_cos: float = 0.35
    edge_return_gain: float = 0.6
    rim_probe_share: float = 0.35
    rim_drop_cos: float = math.cos(math.radians(30.0))
    rim_depth_share: float = 0.25
    rim_gain: float = 0.8
    contain_radius_share: float = 1.2
    contain_inward_cos: float = 0.3
    contain_ramp_share: float = 0.8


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
              settings: SteeringSettings, turn_scale: float = 1.0, accel_speed: float | None = None) -> Vector:
    """One forward-Euler step of the point mass: bounded force toward ``desired``, bounded turning.

    Returns the new velocity (3,), in the tangent plane of ``normal``, no faster than ``speed`` (m/s). The
    force is bounded in proportion to ``accel_speed`` (default ``speed``): a keyed stop brakes as hard as
    the spider's fastest cruise accelerates.
    """
    v = tangent(velocity, normal)
    desired = tangent(desired, normal)
    force = desired - v
    max_force = settings.accel_share * max(speed if accel_speed is None else accel_speed, 1e-9)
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


_ZERO = Vector((0.0, 0.0, 0.0))


def desired_velocity(world: World, spider: Spider, state: SpiderState, dt: float, paused: bool) -> Vector:
    p = spider.params
    n = state.walker.normal
    state.leaving_edge = False
    if state.course is not None:  # a path to follow, waypoints to visit: the course leads, then the target
        return _follow_course(spider, state, dt, paused)
    if p.target_path is not None:
        _follow_moving_target(world, spider, state)
    speed = spider.cruise(state.steps + 1)  # this step makes the next frame
    if paused or state.arrived or speed <= 0.0:
        return _ZERO.copy()
    if p.target is not None:
        if state.follower is None:
            return _ZERO.copy()  # no route over the surface: stay put rather than walk through things
        ground = state.walker.ground
        here = np.array(ground)
        ahead = state.follower.lookahead(here, p.steering.lookahead_share * spider.S)
        remaining = state.follower.remaining(here)
        if remaining <= p.steering.arrive_tolerance_share * spider.S:
            state.arrived = True
            return _ZERO.copy()
        return arrive_velocity(tangent(Vector(ahead) - ground, n), remaining, speed, spider.S, p.steering)
    state.wander_omega, turn = wander_turn(state.wander_omega, state.rng, dt, p.wander_size, p.wander_rate,
                                           spider.bias(state.steps + 1))
    desired = wander_velocity(state.wander_heading, n, turn, speed)
    if desired.length < 1e-12:
        desired = wander_velocity(Vector(state.frame[:, 1]), n, turn, speed)
    desired = _contain(world, spider, state, desired, n)
    desired = _leave_edge(state, desired, n, p.steering)
    desired = _shun_rims(world, spider, state, desired, n)
    state.wander_heading = desired / max(desired.length, 1e-12)
    return desired


# ------------------------------------------------------------------ following a course (a path, waypoints)

def _follow_course(spider: Spider, state: SpiderState, dt: float, paused: bool) -> Vector:
    """Along the course (``direct.Course``) as along a target route, arriving at each waypoint and standing
    there for its wait (the wait runs on through a pause or a keyed stop). At the course's end a moving
    target is routed to afresh; anything else has arrived."""
    p = spider.params
    ground = state.walker.ground
    speed = spider.cruise(state.steps + 1)
    course = state.course
    aim, remaining = course.steer(np.array(ground), dt, p.steering.arrive_tolerance_share * spider.S,
                                  p.steering.lookahead_share * spider.S, planted=not state.gait.swinging.any())
    if course.done:
        state.course = None
        if p.target_path is not None:
            state.route_goal, state.next_reroute = None, state.steps
        else:
            state.arrived = True
    if aim is None or paused or speed <= 0.0:
        return _ZERO.copy()
    return arrive_velocity(tangent(Vector(aim) - ground, state.walker.normal), remaining,
                           min(speed, course.speed_limit()), spider.S, p.steering)


def _follow_moving_target(world: World, spider: Spider, state: SpiderState) -> None:
    """A moving target: once it is ``reroute_share`` S from where the route leads, route to where it is
    now (at most every ``reroute_every`` steps; routing is an A* search). An arrived spider sets off again."""
    t, path = spider.tuning, spider.params.target_path
    if state.steps < state.next_reroute:
        return
    goal = np.asarray(path[min(state.steps + 1, len(path) - 1)], float)  # where it is on this step's frame
    if state.route_goal is not None and norm3(goal - state.route_goal) <= t.reroute_share * spider.S:
        return
    state.next_reroute = state.steps + t.reroute_every
    route = world.route(np.array(state.walker.ground), goal, t.route_reach_share * spider.S)
    if route is not None:
        state.follower, state.route_goal, state.arrived = PathFollower(route), goal, False


def _leave_edge(state: SpiderState, desired: Vector, n: Vector, settings: SteeringSettings) -> Vector:
    """A wandering spider does not walk along a sharp edge astride it: heading along an edge it is
    rolling over, it steps back onto the face its body stands on."""
    face = state.up.current
    toward = face - face.dot(n) * n  # tangent direction that rolls the walker back onto that face
    lean = toward.length
    speed = desired.length
    if lean < settings.edge_lean_sin or speed < 1e-12:  # within 15 degrees of the face: not astride an edge
        return desired
    toward /= lean
    heading = desired / speed
    if abs(heading.dot(toward)) > settings.edge_cross_cos:
        return desired  # crossing the edge, not following it
    steered = heading + settings.edge_return_gain * toward
    state.leaving_edge = True
    return steered / steered.length * speed


def _shun_rims(world: World, spider: Spider, state: SpiderState, desired: Vector, n: Vector) -> Vector:
    """A wandering spider keeps its body off the convex edges of the surface it walks along: two rays along
    -``n`` (3,) from ``rim_probe_share`` S to either side of the body's ball find where the surface falls
    away (a side blocked by a wall is a concave corner, not a drop). With a drop on one side it turns to the
    other, unless the drop lies ahead too (it is crossing the edge); astride a ridge (both sides fall away:
    the walker rolling along the edge itself) it turns onto the face nearer the body's plane. Sets
    ``state.leaving_edge`` when it turns. Returns the new desired velocity (3,), same speed."""
    settings = spider.params.steering
    speed = desired.length
    if speed < 1e-12:
        return desired
    heading = desired / speed
    side = n.cross(heading)  # left of the heading, in the tangent plane
    reach = settings.rim_probe_share * spider.S
    depth = state.walker.radius + settings.rim_depth_share * spider.S
    center, down, surface = state.walker.center, -n, world.surface
    cos = settings.rim_drop_cos
    left = _side_flatness(surface, center, side, down, n, reach, depth, cos)
    right = _side_flatness(surface, center, -side, down, n, reach, depth, cos)
    if left == right:
        return desired  # flat on both sides (or falling away alike): nothing to turn from
    # Turn to the flatter side: off a rim beside the body, or, astride a ridge (both sides falling away),
    # onto the face that lies nearer the body's plane.
    away = 1.0 if left > right else -1.0
    if max(left, right) >= cos:
        # A rim on one side: whether it also lies ahead decides crossing it or following it.
        ahead = surface.cast(center + heading * reach, down, depth)
        if ahead is None or ahead.normal.dot(n) < cos:
            return desired  # the edge is ahead as well: crossing it
    steered = heading + side * (away * settings.rim_gain)
    state.leaving_edge = True
    return steered / steered.length * speed


def _side_flatness(surface, center: Vector, side: Vector, down: Vector, n: Vector, reach: float, depth: float,
                   flat_cos: float) -> float:
    """How flat the surface is ``reach`` metres to one ``side`` (unit (3,)) of the ball at ``center`` (3,): 1.0
    where it is there within ``depth`` metres along ``down`` and within ``acos(flat_cos)`` of ``n``, or where a
    wall stands on that side (a concave corner: the surface rises, it does not fall away); otherwise the
    cosine between its normal and ``n`` (-1.0 where there is no surface)."""
    hit = surface.cast(center + side * reach, down, depth)
    if hit is not None and hit.normal.dot(n) >= flat_cos:
        return 1.0
    if surface.cast(center, side, reach) is not None:
        return 1.0
    return -1.0 if hit is None else hit.normal.dot(n)


def _contain(world: World, spider: Spider, state: SpiderState, desired: Vector, n: Vector) -> Vector:
    """Reynolds' containment: a wandering spider turns back from an open border (a terrain's rim)
    ahead of it instead of crawling over the edge onto the underside."""
    ground = state.walker.ground
    settings = spider.params.steering
    radius = settings.contain_radius_share * spider.S
    found = world.nearest_rim(ground, radius)
    if found is None:
        return desired
    co, dist = found
    away = tangent(ground - co, n)
    length = away.length
    if length < 1e-9:
        return desired
    away /= length
    speed = desired.length
    heading = desired / max(speed, 1e-12)
    if heading.dot(away) > settings.contain_inward_cos:
        return desired  # already heading inward
    weight = clamp((radius - dist) / (settings.contain_ramp_share * radius), 0.0, 1.0)
    steered = heading * (1.0 - weight) + away * weight
    return steered / max(steered.length, 1e-12) * speed


def crowd_push(spiders: list[Spider], states: list[SpiderState]) -> None:
    """Reynolds' separation: each spider is pushed away from the others within its personal space.

    Computed from everyone's position before anybody moves, so the order of the spiders does not matter.
    ``crowd_push`` (3,) Vector is a direction scaled 0..1 per neighbour by closeness; steering adds it.
    """
    origins = np.array([st.origin for st in states])  # (N, 3)
    spans = np.array([sp.S for sp in spiders])
    share = np.array([sp.tuning.personal_space_share for sp in spiders])
    d = origins[:, None, :] - origins[None, :, :]  # (N, N, 3): from each other spider to this one
    dist = np.sqrt(einsum("ijk,ijk->ij", d, d))
    space = share[:, None] * 0.5 * (spans[:, None] + spans[None, :])
    near = (dist < space) & (dist > 1e-9)
    np.fill_diagonal(near, False)
    weight = np.where(near, (1.0 - dist / space) / np.where(near, dist, 1.0), 0.0)
    push = einsum("ij,ijk->ik", weight, d)
    for state, p in zip(states, push.tolist(), strict=True):
        state.crowd_push = Vector(p)
