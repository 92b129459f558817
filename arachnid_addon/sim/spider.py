"""One step of the whole spider: behaviour, steering, surface-following body, orientation, gait, IK.

``World`` holds what does not change during a simulation (the surface and its queries); ``SpiderState``
holds everything that does, and is copyable with ``copy.deepcopy`` (the Blender shell caches one per
frame so that frame N always looks the same). ``step_spiders`` advances a list of spiders by ``dt``
seconds, solving all their legs in one IK batch.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
from mathutils import Quaternion, Vector

from . import gait as gait_mod
from .behaviour import PauseSettings, PauseState, pause_step
from .ik import IKSolver
from .orientation import PolygonTracker, UpInterpolator, body_frame, frame_axes, slerp_unit, wall_ahead
from .route import PathFollower, RouteGraph
from .skeleton import BACK_LEGS, FRONT_LEGS, LEG_NAMES, N_LEGS, Skeleton, build_skeleton, leg_fk
from .steering import SteeringSettings, arrive_velocity, integrate, tangent, wander_turn, wander_velocity
from .stepping import find_foothold, swing_control, swing_point
from .surface import Borders, Surface, Walker, clamp, norm3
from .topology import boundary_edges


@dataclass(frozen=True)
class SpiderTuning:
    """The numbers behind the walk's judgement calls. Lengths are shares of the leg span S.

    ball_share : radius of the ball the body rides on (its concave-corner look-ahead), S.
    step_height_share : swing lift at step height 1, S.  probe_share : foothold probe radius, S.
    route_reach_share : gap the route may bridge between separate objects, S.
    reach_land / reach_reflex : a foothold must lie within this share of the leg's reach; a planted foot
        beyond ``reach_reflex`` steps at once.
    miss_reflex_share / miss_urgent_share : a foot this far from where it should be steps at once /
        steps even beside a swinging neighbour, S.
    drift_stride / drift_min_share / drift_slack_share / drift_still_share : a planted foot that lags its
        neutral place by more than max(drift_stride * stride, drift_min) + drift_slack steps; when
        standing still, beyond drift_still.
    strain_start / strain_span : legs stretched past ``strain_start`` of their reach start to strain
        the body (fully at start + span); miss_strain_share : a miss of this many S strains fully.
    strain_speed / strain_turn / strain_orient : how much full strain slows travel, turning and
        re-orientation (shares).
    turn_rate_foot_share : lever arm (S) that turns the body's yaw rate into foot speed.
    up_turn_deg / heading_turn_deg : most the body's up / heading turns per step, degrees.
    sense_every : steps between polygon-sensor rays (the paper's "every set number of steps").
    sensor_trust_deg : the polygon normal is the target while within this angle of the walker's normal;
        beyond it the walker is rolling over an edge and the body tracks the walker's normal directly.
    wall_probe_ball / wall_ramp_ball : the forward probe's length, and the distance over which a wall
        ahead takes over the up target, in ball radii.
    edge_check_dot : feet on faces whose normal is this far (cosine) from the body's up are checked
        for legs passing through an edge.  edge_miss_share : or feet missing their target by this, S.
    knee_clearance_share : how far outside the surface a lifted joint is aimed, S.
    knee_fix_slack_share : a knee lifted out of the surface may move its foot off target by up to this, S.
    personal_space_share / crowd_push_gain : spiders keep this far apart (S, between their centres) and
        steer away from a neighbour inside it with up to this many cruising speeds.
    reroute_share / reroute_every : a moving target is followed by a new route once it is this far (S)
        from where the current route leads, checked every this many steps.
    abdomen_clearance_share / abdomen_clear_step_rad / abdomen_clear_steps : the abdomen's underside keeps
        this far (S) from the surface, bending dorsally in steps of this many radians, at most this many.
    """

    ball_share: float = 0.28
    step_height_share: float = 0.09
    probe_share: float = 0.05
    route_reach_share: float = 0.3
    reach_land: float = 0.84
    reach_reflex: float = 0.88
    miss_reflex_share: float = 0.01
    miss_urgent_share: float = 0.04
    drift_stride: float = 0.75
    drift_min_share: float = 0.12
    drift_slack_share: float = 0.08
    drift_still_share: float = 0.16
    strain_start: float = 0.82
    strain_span: float = 0.12
    miss_strain_share: float = 0.02
    strain_speed: float = 0.6
    strain_turn: float = 0.85
    strain_orient: float = 0.7
    turn_rate_foot_share: float = 0.45
    up_turn_deg: float = 12.0
    heading_turn_deg: float = 6.0
    sense_every: int = 3
    sensor_trust_deg: float = 10.0
    wall_probe_ball: float = 1.6
    wall_ramp_ball: float = 0.9
    edge_check_dot: float = 0.9
    edge_miss_share: float = 0.004
    knee_clearance_share: float = 0.03
    knee_fix_slack_share: float = 0.02
    personal_space_share: float = 1.0
    crowd_push_gain: float = 3.0
    reroute_share: float = 0.25
    reroute_every: int = 6
    abdomen_clearance_share: float = 0.008
    abdomen_clear_step_rad: float = 0.06
    abdomen_clear_steps: int = 10


@dataclass(frozen=True)
class SpiderParams:
    """A spider's settings (the Blender shell fills these from ``rig.arachnid``).

    span : leg span S, metres.  speed : cruising speed, m/s.  seed : random seed.
    target : (3,) world point to travel to, or None to wander.
    target_path : a moving target: its (3,) world position after each step, index 0 at the start (the last
        one holds after the end); ``target`` is then its first. None: the target stays at ``target``.
    wander_size : radians; wander_rate : displacements per second; wander_bias : rad/s manual turn.
    stride, step_height, body_height : multipliers of the species' natural values.
    orient_interp : LINEAR, COSINE or SMOOTH; orient_time : seconds for a 45° re-orientation.
    """

    span: float = 0.25
    species: str = "huntsman"
    speed: float = 0.25
    seed: int = 0
    target: tuple[float, float, float] | None = None
    target_path: tuple[tuple[float, float, float], ...] | None = None
    wander_size: float = 0.35
    wander_rate: float = 2.0
    wander_bias: float = 0.0
    gait: str = "TETRAPOD"
    stride: float = 1.0
    step_height: float = 1.0
    body_height: float = 1.0
    pause: PauseSettings = field(default_factory=PauseSettings)
    orient_interp: str = "SMOOTH"
    orient_time: float = 0.2
    steering: SteeringSettings = field(default_factory=SteeringSettings)
    gait_settings: gait_mod.GaitSettings | None = None
    tuning: SpiderTuning = field(default_factory=SpiderTuning)


@dataclass
class SpiderState:
    """Everything about one spider that changes from frame to frame (world space, metres, seconds).

    The body's single vectors (velocity, headings, normals) are mathutils Vectors; per-leg data, the
    frame and the origin are numpy arrays.
    """

    time: float
    walker: Walker
    velocity: Vector  # (3,) m/s
    up: UpInterpolator
    frame: np.ndarray  # (3, 3) body rotation, columns right / forward / up
    origin: np.ndarray  # (3,) the point under the body on the surface: the rig's root bone
    tracker_tri: int
    tracker_normal: Vector  # (3,) normal of the polygon under the body, from the last sensing
    wander_heading: Vector  # (3,) unit, where wandering heads; carried over edges with the body
    wander_omega: float  # rad/s, the wander heading's current turn rate
    gait: gait_mod.GaitState
    feet: np.ndarray  # (8, 3) foot targets (planted: where they landed)
    foot_normals: np.ndarray  # (8, 3)
    swing_start: np.ndarray
    swing_ctrl: np.ndarray
    swing_end: np.ndarray
    swing_end_normal: np.ndarray
    angles: np.ndarray  # (8, 7) joint angles, radians
    residual: np.ndarray  # (8,) IK residual, metres
    abdomen_pitch: float
    pause: PauseState
    rng: np.random.Generator
    steps: int = 0
    leg_blocked: np.ndarray = field(default_factory=lambda: np.zeros(N_LEGS, dtype=bool))  # bones through a surface
    crowd_push: Vector = field(default_factory=lambda: Vector((0.0, 0.0, 0.0)))  # separation from others
    stretch: np.ndarray = field(default_factory=lambda: np.zeros(N_LEGS))  # foot-hip distance / reach
    yaw_rate: float = 0.0  # rad/s about the body up, signed (counter-clockwise seen from above)
    arrived: bool = False
    follower: object | None = None
    route_found: bool = False
    route_goal: np.ndarray | None = None  # (3,) where the current route leads (a moving target moves on)
    next_reroute: int = 0  # the step from which a moving target may be routed to again

    @property
    def contact(self) -> np.ndarray:
        """(8,) bool, True while a foot is planted."""
        return ~self.gait.swinging

    def copy(self) -> SpiderState:
        return copy.deepcopy(self)


class Spider:
    """A spider's unchanging parts: its parameters, skeleton, IK solver and derived sizes."""

    def __init__(self, params: SpiderParams):
        self.params = params
        base = build_skeleton(params.span, params.species)
        self.skeleton = _scaled_height(base, params.body_height)
        self.solver = IKSolver(self.skeleton)
        S = params.span
        self.S = S
        self.h = self.skeleton.body_height
        # The body rides on a ball of this radius rolling over the surface: concave corners are sensed
        # early enough for the whole body to turn without touching the wall.
        t = self.tuning = params.tuning
        self.ball = max(t.ball_share * S, 1.2 * self.h)
        self.gait_settings = params.gait_settings or gait_mod.GaitSettings(pattern=params.gait)
        self.step_height = t.step_height_share * S * params.step_height
        self.probe_radius = t.probe_share * S
        self.reach = self.skeleton.reach  # (8,) metres
        # Per-leg body-frame rows as Python floats, for the per-leg foothold search.
        self.neutral_rows = self.skeleton.neutral_feet.tolist()
        self.hip_rows = self.skeleton.hips.tolist()
        # The abdomen's two lowest body points (its underside, rear): the first to touch a floor.
        points = self.skeleton.body_points()
        abdomen = points[points[:, 1] < self.skeleton.pedicel_y]
        self.abdomen_underside = abdomen[np.argsort(abdomen[:, 2])[:2]].tolist()


@dataclass
class World:
    """The static surface and its sensors, shared by every spider in it."""

    surface: Surface
    tracker: PolygonTracker
    route_graphs: dict = field(default_factory=dict)  # route graphs by bridge reach (see route)
    rims: dict = field(default_factory=dict)  # open-border indices by piece length (see nearest_rim)

    @classmethod
    def build(cls, vertices: np.ndarray, triangles: np.ndarray) -> World:
        surface = Surface(vertices, triangles)
        return cls(surface, PolygonTracker(surface))

    def nearest_rim(self, point, radius: float) -> tuple[Vector, float] | None:
        """The point (3,) of the surface's open borders nearest ``point`` (3,) and its distance in metres,
        if within ``radius`` metres; None otherwise or on a closed surface.

        The index of the borders is built on first use for each radius (wandering spiders avoid walking
        off a terrain's edge onto its underside), from the rim edges cut into pieces of about ``radius``
        (a bounded number per edge: its size depends on the mesh, never on the spider's size).
        """
        key = float(f"{radius:.4g}")  # spans read from Blender's single-precision settings differ in the 8th digit
        borders = self.rims.get(key, self.rims)
        if borders is self.rims:
            tris, welded = self.tracker.welded  # the connectivity map the tracker already built
            rim = boundary_edges(tris)
            borders = self.rims[key] = Borders(welded[rim[:, 0]], welded[rim[:, 1]], key) if len(rim) else None
        return None if borders is None else borders.nearest(point, radius)

    def route(self, start: np.ndarray, goal: np.ndarray, reach: float):
        """A polyline over the surface from ``start`` to ``goal`` (both (3,)), or None if unreachable.

        ``reach`` (metres) is the widest gap between separate objects the route may jump; one route graph is
        built (on first use) and kept per reach, so spiders of different sizes on one world each get theirs.
        """
        key = float(f"{reach:.4g}")
        graph = self.route_graphs.get(key)
        if graph is None:
            graph = self.route_graphs[key] = RouteGraph.build(self.surface.vertices, self.surface.triangles,
                                                              self.surface.bvh, key)
        return graph.path(start, goal)


def _scaled_height(skel: Skeleton, factor: float) -> Skeleton:
    if abs(factor - 1.0) < 1e-9:
        return skel
    # A different body height is the same skeleton with hips raised or lowered and the rest pose re-solved.
    skel = copy.deepcopy(skel)
    dz = skel.body_height * (factor - 1.0)
    skel.body_height *= factor
    skel.hips = skel.hips + np.array([0.0, 0.0, dz])
    solver = IKSolver(skel)
    skel.rest_angles, _ = solver.solve(skel.rest_angles, skel.neutral_feet, iterations=60)
    from .skeleton import _rest_bones

    skel.bones = _rest_bones(skel)
    return skel


def start_state(world: World, spider: Spider, position: np.ndarray, forward: np.ndarray | None = None,
                up_hint: np.ndarray | None = None) -> SpiderState:
    """The spider standing on the surface point nearest ``position``, oriented to that surface.

    ``forward`` (3,) is the preferred heading (projected onto the surface), ``up_hint`` which side of a
    surface to stand on when ``position`` lies exactly on it.
    """
    surface = world.surface
    position = np.asarray(position, float)
    walker = Walker.drop(surface, position, spider.ball, up_hint)
    up = walker.normal.copy()
    fwd = Vector(forward if forward is not None else (0.0, 1.0, 0.0))
    frame = body_frame(up, fwd, up.cross(_X) + up.cross(_Y))
    origin = np.array(walker.center - spider.ball * up)  # the body centre is h above this
    skel = spider.skeleton
    feet = np.empty((N_LEGS, 3))
    normals = np.empty((N_LEGS, 3))
    hips_world = origin + skel.hips @ frame.T
    for leg in range(N_LEGS):
        offset = frame @ skel.neutral_feet[leg]
        hit = find_foothold(surface, walker.ground, up, offset, hips_world[leg], 0.97 * skel.reach[leg],
                            spider.probe_radius)
        if hit is None:
            hit = surface.nearest(origin + offset)
        feet[leg] = hit.point
        normals[leg] = hit.normal
    rng = np.random.default_rng(spider.params.seed)
    state = SpiderState(
        time=0.0, walker=walker, velocity=Vector((0.0, 0.0, 0.0)),
        up=UpInterpolator.at(up, spider.params.orient_interp, spider.params.orient_time),
        frame=frame, origin=origin, tracker_tri=-1, tracker_normal=up.copy(), wander_heading=Vector(frame[:, 1]),
        wander_omega=0.0, gait=gait_mod.GaitState(),
        feet=feet, foot_normals=normals, swing_start=feet.copy(), swing_ctrl=feet.copy(), swing_end=feet.copy(),
        swing_end_normal=normals.copy(), angles=skel.rest_angles.copy(), residual=np.zeros(N_LEGS),
        abdomen_pitch=0.0, pause=PauseState(), rng=rng,
    )
    if spider.params.target is not None:
        path = world.route(np.array(walker.ground), np.asarray(spider.params.target, float),
                           spider.tuning.route_reach_share * spider.S)
        state.route_found = path is not None
        if path is not None:
            state.follower = PathFollower(path)
            state.route_goal = np.asarray(spider.params.target, float)
    local = _to_body(state, feet)
    state.angles, state.residual = spider.solver.solve(state.angles, local, iterations=30)
    return state


_X, _Y = Vector((1.0, 0.0, 0.0)), Vector((0.0, 1.0, 0.0))
_ZERO = Vector((0.0, 0.0, 0.0))


def _to_body(state: SpiderState, points: np.ndarray) -> np.ndarray:
    """World points (N, 3) into the body frame of ``state``."""
    return (points - state.origin) @ state.frame


def _desired_velocity(world: World, spider: Spider, state: SpiderState, dt: float, paused: bool) -> Vector:
    p = spider.params
    n = state.walker.normal
    if p.target_path is not None:
        _follow_moving_target(world, spider, state)
    if paused or state.arrived:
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
        return arrive_velocity(tangent(Vector(ahead) - ground, n), remaining, p.speed, spider.S, p.steering)
    state.wander_omega, turn = wander_turn(state.wander_omega, state.rng, dt, p.wander_size, p.wander_rate,
                                           p.wander_bias)
    desired = wander_velocity(state.wander_heading, n, turn, p.speed)
    if desired.length < 1e-12:
        desired = wander_velocity(Vector(state.frame[:, 1]), n, turn, p.speed)
    desired = _contain(world, spider, state, desired, n)
    desired = _leave_edge(state, desired, n)
    state.wander_heading = desired / max(desired.length, 1e-12)
    return desired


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


def _leave_edge(state: SpiderState, desired: Vector, n: Vector) -> Vector:
    """A wandering spider does not walk along a sharp edge astride it: heading along an edge it is
    rolling over, it steps back onto the face its body stands on."""
    face = state.up.current
    toward = face - face.dot(n) * n  # tangent direction that rolls the walker back onto that face
    lean = toward.length
    speed = desired.length
    if lean < 0.26 or speed < 1e-12:  # within 15 degrees of the face: not astride an edge
        return desired
    toward /= lean
    heading = desired / speed
    if abs(heading.dot(toward)) > 0.35:
        return desired  # crossing the edge, not following it
    steered = heading + 0.6 * toward
    return steered / steered.length * speed


def _contain(world: World, spider: Spider, state: SpiderState, desired: Vector, n: Vector) -> Vector:
    """Reynolds' containment: a wandering spider turns back from an open border (a terrain's rim)
    ahead of it instead of crawling over the edge onto the underside."""
    ground = state.walker.ground
    radius = 1.2 * spider.S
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
    if heading.dot(away) > 0.3:
        return desired  # already heading inward
    weight = clamp((radius - dist) / (0.8 * radius), 0.0, 1.0)
    steered = heading * (1.0 - weight) + away * weight
    return steered / max(steered.length, 1e-12) * speed


def _leg_strains(spiders: list[Spider], states: list[SpiderState]) -> np.ndarray:
    """(N,) 0..1 per spider: how close its worst planted foot is to leaving its reach (or how far the IK
    missed it). Uses the stretch the legs' bookkeeping measured at the end of the last step (same body,
    same feet)."""
    c = _leg_constants(spiders)
    planted = ~np.array([st.gait.swinging for st in states])
    stretch = np.array([st.stretch for st in states])
    residual = np.array([st.residual for st in states])
    strain = np.clip((stretch - c.strain_start) / c.strain_span, 0.0, 1.0)
    miss = np.clip(residual / c.miss_strain, 0.0, 1.0)
    return np.where(planted, np.maximum(strain, miss), 0.0).max(axis=1)


def advance_bodies(world: World, spiders: list[Spider], states: list[SpiderState], dt: float) -> None:
    """Behaviour, steering, locomotion and orientation of the bodies for one step of ``dt`` seconds (the
    polygon sensor's tests for all of them together)."""
    strains = _leg_strains(spiders, states).tolist()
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
        _orient_body(world, sp, st, dt, strain, speed)


def _move_body(world: World, spider: Spider, state: SpiderState, dt: float, strain: float) -> float:
    """Behaviour, steering and the body's travel over the surface; returns the speed (m/s).

    ``strain`` (0..1) is how close the legs are to leaving their reach: the body waits for them.
    """
    p = spider.params
    walking = state.velocity.length > 0.2 * p.speed
    paused = pause_step(state.pause, p.pause, state.rng, dt, walking)
    desired = _desired_velocity(world, spider, state, dt, paused)
    walker = state.walker
    if not (paused or state.arrived) and state.crowd_push.length_squared > 0.0:
        desired = desired + tangent(state.crowd_push, walker.normal) * (p.tuning.crowd_push_gain * p.speed)
    # The body waits for its legs: when a planted foot is near the end of its reach, slow down and turn less.
    t = spider.tuning
    desired = desired * (1.0 - t.strain_speed * strain)
    state.velocity = integrate(state.velocity, desired, walker.normal, dt, p.speed, p.steering,
                               turn_scale=1.0 - t.strain_turn * strain)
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


def _orient_body(world: World, spider: Spider, state: SpiderState, dt: float, strain: float,
                 speed: float) -> None:
    """Orientation after the body moved: the sensed polygon, a wall ahead, interpolation, the body frame."""
    p = spider.params
    t = spider.tuning
    walker = state.walker
    up = state.up.current
    center = walker.center
    # On a face the polygon under the body is the target (the paper); rolling over an edge, where the
    # polygon the sensor saw and the walker's normal part, the body follows the walker's rolling normal.
    target = state.tracker_normal
    rolling = target.dot(walker.normal) < math.cos(math.radians(t.sensor_trust_deg))
    if rolling:
        target = walker.normal
    previous_forward = Vector(state.frame[:, 1])
    heading = state.velocity / speed if speed > 1e-9 else previous_forward
    wall = wall_ahead(world.surface, center, tangent(heading, up), up, t.wall_probe_ball * spider.ball)
    if wall is not None:
        closeness = clamp((t.wall_probe_ball * spider.ball - wall.distance) / (t.wall_ramp_ball * spider.ball),
                          0.0, 1.0)
        target = slerp_unit(target, Vector(wall.normal), 0.5 * closeness)
    # Re-orientation waits for strained legs too (turning the body is what strains them at corners).
    slow = 1.0 - t.strain_orient * strain
    if rolling:
        new_up = state.up.track(target, math.radians(t.up_turn_deg) * slow)
    else:
        state.up.set_target(target)
        new_up = state.up.step(dt * slow, math.radians(t.up_turn_deg) * slow)
    right, forward, _ = frame_axes(new_up, heading if speed > 0.05 * p.speed else previous_forward,
                                   previous_forward)
    # bound the heading change per step (believable turning, no flips)
    f_old = tangent(previous_forward, new_up)
    if f_old.length > 1e-6:
        f_old.normalize()
        ang = math.acos(clamp(f_old.dot(forward), -1.0, 1.0))
        limit = math.radians(t.heading_turn_deg)
        if ang > limit:
            right, forward, _ = frame_axes(new_up, slerp_unit(f_old, forward, limit / ang), previous_forward)
    turn = previous_forward.cross(forward)
    state.yaw_rate = math.asin(clamp(turn.dot(new_up), -1.0, 1.0)) / dt if dt > 0 else 0.0
    state.frame = np.array((right, forward, new_up)).T
    # The body centre sits h above the ground under the walker's ball, along the body's up.
    state.origin = np.array(center - spider.ball * new_up)
    state.time += dt


@dataclass
class _LegConstants:
    """The spiders' unchanging per-leg numbers, stacked: hips and neutral feet (N, 8, 3) body frame, metres;
    reach (N, 8) metres; and the tuning thresholds (N, 1) in metres, for array-wide tests."""

    spiders: list
    hips: np.ndarray
    neutral: np.ndarray
    reach: np.ndarray
    reflex_reach: np.ndarray
    miss_reflex: np.ndarray
    miss_urgent: np.ndarray
    drift_still: np.ndarray
    strain_start: np.ndarray
    strain_span: np.ndarray
    miss_strain: np.ndarray
    edge_check_dot: np.ndarray
    edge_miss: np.ndarray
    gait: gait_mod.GaitTable
    span: np.ndarray  # (N,) S, metres
    cruise: np.ndarray  # (N,) cruising speed, m/s
    turn_lever: np.ndarray  # (N,) turn_rate_foot_share * S, metres
    drift_stride: np.ndarray  # (N,) and the other drift allowances (see SpiderTuning), metres
    drift_min: np.ndarray
    drift_slack: np.ndarray


_leg_constants_cache: list[_LegConstants] = []


def _leg_constants(spiders: list[Spider]) -> _LegConstants:
    cached = _leg_constants_cache[0] if _leg_constants_cache else None
    if cached is not None and len(cached.spiders) == len(spiders) and all(
            a is b for a, b in zip(cached.spiders, spiders, strict=True)):
        return cached

    def col(f):
        return np.array([[f(sp)] for sp in spiders])

    consts = _LegConstants(
        list(spiders), np.array([sp.skeleton.hips for sp in spiders]),
        np.array([sp.skeleton.neutral_feet for sp in spiders]), np.array([sp.reach for sp in spiders]),
        np.array([sp.tuning.reach_reflex * sp.reach for sp in spiders]),
        col(lambda sp: sp.tuning.miss_reflex_share * sp.S), col(lambda sp: sp.tuning.miss_urgent_share * sp.S),
        col(lambda sp: sp.tuning.drift_still_share * sp.S), col(lambda sp: sp.tuning.strain_start),
        col(lambda sp: sp.tuning.strain_span), col(lambda sp: sp.tuning.miss_strain_share * sp.S),
        col(lambda sp: sp.tuning.edge_check_dot), col(lambda sp: sp.tuning.edge_miss_share * sp.S),
        gait_mod.GaitTable.of([sp.gait_settings for sp in spiders], [sp.params.stride for sp in spiders]),
        *(np.array([f(sp) for sp in spiders], dtype=float) for f in (
            lambda sp: sp.S, lambda sp: max(sp.params.speed, 1e-6), lambda sp: sp.tuning.turn_rate_foot_share * sp.S,
            lambda sp: sp.tuning.drift_stride, lambda sp: sp.tuning.drift_min_share * sp.S,
            lambda sp: sp.tuning.drift_slack_share * sp.S)))
    _leg_constants_cache[:] = [consts]
    return consts


def advance_legs_many(world: World, spiders: list[Spider], states: list[SpiderState],
                      dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gait timing, stride targets and swing paths of N spiders for one step (the IK comes after, batched):
    the swing and reflex bookkeeping runs on (N, 8) arrays, the foothold search only for legs that lift.

    Returns the feet (N, 8, 3), origins (N, 3) and body frames (N, 3, 3) it worked on, stacked, for the IK.
    """
    c = _leg_constants(spiders)
    gaits = [st.gait for st in states]
    # Feet must keep up with turning as well as travel: a turn on the spot moves them too.
    foot_speed = np.array([st.velocity.length for st in states]) \
        + np.abs([st.yaw_rate for st in states]) * c.turn_lever
    speed_share = foot_speed / c.span
    moving = (foot_speed > 0.05 * c.cruise) & (foot_speed > 1e-6)
    table = c.gait
    duty = gait_mod.duty_factor(table, speed_share)
    freq = gait_mod.stride_frequency(table, np.maximum(speed_share, 1e-3))
    freq = np.minimum(freq, (1.0 - duty) / table.min_swing_s)  # a swing must fit in its window of the cycle
    # Feet land on frames: a swing lasts a whole number of steps, and the cycle is fitted to it so the
    # duty factor stays what the gait asks for.
    swing_s = np.clip((1.0 - duty) / freq, table.min_swing_s, table.max_swing_s)
    swing_steps = np.maximum(2, np.round(swing_s / dt)).astype(np.int64)
    freq = np.where(moving, (1.0 - duty) / (swing_steps * dt), freq)
    phase = np.array([gs.phase for gs in gaits]) + np.where(moving, freq * dt, 0.0)
    for gs, ph in zip(gaits, phase.tolist(), strict=True):
        gs.phase = ph
    offsets = gait_mod.phase_offsets_many(table.wave, duty)
    stride_len = np.where(moving, foot_speed / freq, 0.0)
    lag = (np.maximum(c.drift_stride * stride_len, c.drift_min) + c.drift_slack)[:, None]
    swinging = np.array([g.swinging for g in gaits])
    feet = np.array([st.feet for st in states])
    # Swinging feet move along their arcs; landed feet plant.
    if swinging.any():
        swing_t = np.array([g.swing_t for g in gaits])
        swing_time = np.array([g.swing_time for g in gaits])
        swing_end = np.array([st.swing_end for st in states])
        swing_t[swinging] += dt / swing_time[swinging]
        feet[swinging] = swing_point(np.array([st.swing_start for st in states])[swinging],
                                     np.array([st.swing_ctrl for st in states])[swinging], swing_end[swinging],
                                     swing_t[swinging])
        landed = swinging & (swing_t >= 1.0 - 1e-9)
        feet[landed] = swing_end[landed]
        swinging &= ~landed
        for k, (state, g) in enumerate(zip(states, gaits, strict=True)):
            g.swing_t[:] = swing_t[k]
            g.swinging[:] = swinging[k]
            state.feet[:] = feet[k]
            if landed[k].any():
                state.foot_normals[landed[k]] = state.swing_end_normal[landed[k]]
    # Reflex: planted feet near the end of their reach, or far behind where they should be.
    origins = np.array([st.origin for st in states])
    frames = np.array([st.frame for st in states])
    frames_t = frames.transpose(0, 2, 1)
    hips_world = origins[:, None, :] + np.matmul(c.hips, frames_t)
    to_hip = feet - hips_world
    dist = np.sqrt(np.einsum("nij,nij->ni", to_hip, to_hip))
    stretch = dist / c.reach
    to_neutral = feet - (origins[:, None, :] + np.matmul(c.neutral, frames_t))
    drift = np.sqrt(np.einsum("nij,nij->ni", to_neutral, to_neutral))
    blocked = np.array([st.leg_blocked for st in states])
    residual = np.array([st.residual for st in states])
    reflex = ~swinging & (blocked | (dist > c.reflex_reach) | (residual > c.miss_reflex) | (drift > lag))
    reflex &= moving[:, None] | (drift > c.drift_still)
    urgent = (blocked | (residual > c.miss_urgent)) & ~swinging
    done_cycle = np.array([g.done_cycle for g in gaits])
    lift = gait_mod.legs_to_lift_many(phase, done_cycle, swinging, offsets, duty, moving, reflex, urgent)
    for k, (spider, state) in enumerate(zip(spiders, states, strict=True)):
        state.stretch = stretch[k]
        state.gait.done_cycle[:] = done_cycle[k]
        if lift[k].any():
            _lift_legs(world, spider, state, np.flatnonzero(lift[k]), hips_world[k], dt, bool(moving[k]),
                       float(duty[k]), float(freq[k]), int(swing_steps[k]))
    return feet, origins, frames


def _lift_legs(world: World, spider: Spider, state: SpiderState, legs: np.ndarray, hips_world: np.ndarray,
               dt: float, moving: bool, duty: float, freq: float, swing_steps: int) -> None:
    """Start the swings of ``legs``: a foothold ahead for each, and the arc to it (hips_world (8, 3))."""
    t, g = spider.tuning, state.gait
    reach = spider.reach
    swing_time = swing_steps * dt
    stance_time = duty / freq if moving else 0.0
    lead = state.velocity * (swing_time + 0.5 * stance_time)
    future_origin = Vector(state.origin) + lead
    up, forward = Vector(state.frame[:, 2]), Vector(state.frame[:, 1])
    # Turning: aim where the neutral foot will be once the body has turned on.
    yaw = clamp(state.yaw_rate * (swing_time + 0.5 * stance_time), -0.6, 0.6)
    right_f, forward_f, up_f = frame_axes(up, Quaternion(up, yaw) @ forward, forward)
    surface, walker = world.surface, state.walker
    for leg in legs.tolist():
        nx, ny, nz = spider.neutral_rows[leg]
        hx, hy, hz = spider.hip_rows[leg]
        offset = right_f * nx + forward_f * ny + up_f * nz + lead
        hip_now = Vector(hips_world[leg])
        hip_future = future_origin + right_f * hx + forward_f * hy + up_f * hz
        # The prediction is a straight line: at a wall it can end inside the geometry. Then judge the
        # foothold from the hip as it is now (it is always on the spider's side).
        ahead = hip_future - hip_now
        ahead_len = ahead.length
        if ahead_len > 1e-9 and surface.ray(hip_now, ahead / ahead_len, ahead_len) is not None:
            hip_future = hip_now
        hit = find_foothold(surface, walker.ground, walker.normal, offset, hip_future, t.reach_land * reach[leg],
                            spider.probe_radius)
        if hit is None:
            continue
        foot = state.feet[leg]
        if (hit.point - Vector(foot)).length < 0.01 * spider.S:
            continue  # already there: no step needed
        g.swinging[leg] = True
        g.swing_t[leg] = 0.0
        g.swing_time[leg] = swing_time
        state.swing_start[leg] = foot
        state.swing_end[leg] = hit.point
        state.swing_end_normal[leg] = hit.normal
        height = spider.step_height * (1.0 if moving else 0.6)
        n_start = state.foot_normals[leg] if Vector(state.foot_normals[leg]).dot(up) > -0.5 else up
        state.swing_ctrl[leg] = swing_control(surface, foot, hit.point, n_start, hit.normal, height, hip_now,
                                              edge_height=0.5 * t.step_height_share * spider.S)


def _finish_poses(world: World, spiders: list[Spider], states: list[SpiderState], feet: np.ndarray,
                  frames: np.ndarray) -> None:
    """Body details after the IK: the abdomen bend from the front/back feet elevation difference, then
    bent up further where its underside would touch the surface (a low-slung abdomen at a concave corner).

    feet : (N, 8, 3) world, metres; frames : (N, 3, 3) body frames of the N ``states``.
    """
    # Mean of the front feet minus mean of the back feet, in the body frame (y forward, z up).
    rel = (feet[:, FRONT_LEGS].sum(axis=1) - feet[:, BACK_LEGS].sum(axis=1)) * 0.25
    dy = np.einsum("ni,ni->n", rel, frames[:, :, 1])
    dz = np.einsum("ni,ni->n", rel, frames[:, :, 2])
    # Pitch of the line from the back feet to the front feet, in the body's sagittal plane.
    elevation = np.arctan2(dz, np.maximum(dy, 1e-6))
    # Positive pitch bends the abdomen ventrally. Following the back feet over a crest bends it up (up to
    # about 30 degrees); in a concave corner it may only droop a little, or it would touch the floor.
    target = np.clip(0.8 * elevation, -0.5, 0.12).tolist()
    for spider, state, goal in zip(spiders, states, target, strict=True):
        state.abdomen_pitch = _abdomen_clear(world, spider, state,
                                             state.abdomen_pitch + (goal - state.abdomen_pitch) * 0.35)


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


def step_spiders(world: World, spiders: list[Spider], states: list[SpiderState], dt: float,
                 solver: IKSolver | None = None, iterations: int = 8) -> None:
    """Advance every spider by ``dt`` seconds in place; their legs are solved in one IK batch.

    ``solver`` may be a precomputed ``IKSolver.concat`` of the spiders' solvers (saves rebuilding it).
    """
    if len(spiders) > 1:
        _crowd_push(spiders, states)
    advance_bodies(world, spiders, states, dt)
    feet, origins, frames = advance_legs_many(world, spiders, states, dt)
    if solver is None:
        solver = spiders[0].solver if len(spiders) == 1 else IKSolver.concat([s.solver for s in spiders])
    angles = np.concatenate([s.angles for s in states])
    targets = np.matmul(feet - origins[:, None, :], frames).reshape(-1, 3)  # feet in each body frame
    wanted = targets.copy()
    # A foot left out of reach is drawn toward its hip (so the leg lifts clear instead of diving through
    # the surface) until the gait's reflex steps it.
    reach = 0.985 * solver.reach
    rel = targets - solver.hips
    dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    far = dist > reach
    if far.any():
        targets[far] = solver.hips[far] + rel[far] * (reach[far] / dist[far])[:, None]
    angles, residual = solver.solve(angles, targets, iterations=iterations)
    angles, residual = _keep_feet_outside(world, spiders, states, solver, angles, targets, residual)
    angles, residual = _lift_legs_out_of_edges(world, spiders, states, solver, angles, targets, residual)
    # The residual the gait and the strain see: how far each foot is from where it should be, not from
    # the eased target the solver was given (the two differ only where the target was moved).
    moved = np.flatnonzero((targets != wanted).any(axis=1))
    if moved.size:
        off = solver.joints(moved, angles[moved])[:, -1] - wanted[moved]
        residual[moved] = np.sqrt(np.einsum("ij,ij->i", off, off))
    for k, state in enumerate(states):
        state.angles = angles[k * N_LEGS:(k + 1) * N_LEGS]
        state.residual = residual[k * N_LEGS:(k + 1) * N_LEGS]
    _finish_poses(world, spiders, states, feet, frames)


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
    c = _leg_constants(spiders)
    scale = np.repeat(c.span, N_LEGS)
    candidates = np.flatnonzero(residual.reshape(len(states), N_LEGS) > c.edge_miss)
    for _round in range(2):
        if candidates.size == 0:
            break
        joints = solver.joints(candidates, angles[candidates])
        redo = []
        for row, leg in enumerate(candidates.tolist()):
            state = states[leg // N_LEGS]
            crossing = _first_crossing(world.surface, state.origin + joints[row] @ state.frame.T, 2, 5)
            if crossing is not None:
                # The distal leg passes through the surface: aim the foot just outside where it does.
                hit = crossing[1]
                outside = hit.point + hit.normal * (0.01 * scale[leg])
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


def _lift_legs_out_of_edges(world: World, spiders, states, solver: IKSolver, angles, targets, residual):
    """Planted legs whose bones pass through the surface (a knee dipping into an edge): lift the joint
    out, keeping the foot where it is, and mark the leg so the gait steps it next (a reflex).

    Only legs at risk are tested (a foot on a surface turned away from the body, or a missed target): on
    open ground this costs nothing; at an edge it is up to four rays per leg.
    """
    fix_rows, fix_joint, fix_target = [], [], []
    # Planted legs on a face turned away from the body, or that missed their target; swinging legs
    # bound for such a face (their knee can dip into the corner on the way). All spiders at once.
    ups = np.array([st.frame[:, 2] for st in states])[:, None, :]  # (N, 1, 3)
    swinging = np.array([st.gait.swinging for st in states])
    normals = np.where(swinging[:, :, None], np.array([st.swing_end_normal for st in states]),
                       np.array([st.foot_normals for st in states]))
    c = _leg_constants(spiders)
    for state in states:
        state.leg_blocked[:] = False
    risky = (np.einsum("nlk,nlk->nl", normals, ups) < c.edge_check_dot) \
        | (residual.reshape(len(states), N_LEGS) > c.edge_miss)
    for k in np.flatnonzero(risky.any(axis=1)).tolist():
        spider, state = spiders[k], states[k]
        t = spider.tuning
        legs = np.flatnonzero(risky[k])
        rows = k * N_LEGS + legs
        world_joints = state.origin + solver.joints(rows, angles[rows]) @ state.frame.T
        for row, leg in enumerate(legs.tolist()):
            crossing = _first_crossing(world.surface, world_joints[row], 1, 4)  # coxa tip to tibia tip
            if crossing is not None:
                joint, hit = crossing
                state.leg_blocked[leg] = not swinging[k, leg]
                lifted = hit.point + hit.normal * (t.knee_clearance_share * spider.S)
                fix_rows.append(k * N_LEGS + leg)
                fix_joint.append(joint)
                fix_target.append((lifted - state.origin) @ state.frame)
    if fix_rows:
        mask = np.zeros(len(angles), dtype=bool)
        mask[fix_rows] = True
        order = np.argsort(fix_rows)
        sub = solver.subset(mask)
        new, res = sub.clear_joint(angles[mask], targets[mask], np.asarray(fix_joint)[order],
                                   np.asarray(fix_target)[order])
        slack = np.repeat([sp.tuning.knee_fix_slack_share * sp.S for sp in spiders], N_LEGS)
        keep = res <= residual[mask] + slack[mask]
        idx = np.flatnonzero(mask)[keep]
        angles[idx], residual[idx] = new[keep], res[keep]
    return angles, residual


def _crowd_push(spiders: list[Spider], states: list[SpiderState]) -> None:
    """Reynolds' separation: each spider is pushed away from the others within its personal space.

    Computed from everyone's position before anybody moves, so the order of the spiders does not matter.
    ``crowd_push`` (3,) Vector is a direction scaled 0..1 per neighbour by closeness; steering adds it.
    """
    origins = np.array([st.origin for st in states])  # (N, 3)
    spans = np.array([sp.S for sp in spiders])
    share = np.array([sp.tuning.personal_space_share for sp in spiders])
    d = origins[:, None, :] - origins[None, :, :]  # (N, N, 3): from each other spider to this one
    dist = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
    space = share[:, None] * 0.5 * (spans[:, None] + spans[None, :])
    near = (dist < space) & (dist > 1e-9)
    np.fill_diagonal(near, False)
    weight = np.where(near, (1.0 - dist / space) / np.where(near, dist, 1.0), 0.0)
    push = np.einsum("ij,ijk->ik", weight, d)
    for state, p in zip(states, push.tolist(), strict=True):
        state.crowd_push = Vector(p)


def step(world: World, spider: Spider, state: SpiderState, dt: float) -> None:
    """Advance one spider by ``dt`` seconds in place."""
    step_spiders(world, [spider], [state], dt)


class FrameRecord:
    """What one frame of a spider looks like, world space: enough to pose a rig or measure a walk.

    origin (3,), frame (3, 3), angles (8, 7) radians, abdomen_pitch radians, palps (2, 2) radians and
    contact (8,) bool are stored; the world-space body centre, body points (P, 3) and leg joints
    (8, 6, 3) are computed on first use (the bake does not need them, the measurements do).
    """

    __slots__ = ("skeleton", "origin", "frame", "angles", "abdomen_pitch", "palps", "contact", "_joints",
                 "_points")

    def __init__(self, skeleton: Skeleton, origin, frame, angles, abdomen_pitch, palps, contact):
        self.skeleton = skeleton
        self.origin, self.frame, self.angles = origin, frame, angles
        self.abdomen_pitch, self.palps, self.contact = abdomen_pitch, palps, contact
        self._joints = self._points = None

    @property
    def body_center(self) -> np.ndarray:
        return self.origin + self.frame[:, 2] * self.skeleton.body_height

    @property
    def leg_joints(self) -> np.ndarray:
        if self._joints is None:
            skel = self.skeleton
            joints, _ = leg_fk(skel.hips, skel.mounts, skel.lengths, self.angles)
            self._joints = self.origin + joints @ self.frame.T
        return self._joints

    @property
    def body_points(self) -> np.ndarray:
        if self._points is None:
            skel = self.skeleton
            pts = skel.body_points()
            # abdomen points follow the abdomen bend about the pedicel
            ab = pts[:, 1] < skel.pedicel_y
            c, s = np.cos(self.abdomen_pitch), np.sin(self.abdomen_pitch)
            pivot = np.array([0.0, skel.pedicel_y, skel.body_height])
            rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
            pts[ab] = (pts[ab] - pivot) @ rot.T + pivot
            self._points = self.origin + pts @ self.frame.T
        return self._points


def record(spider: Spider, state: SpiderState) -> FrameRecord:
    """The pose of ``state`` (copied, so later steps do not change it)."""
    return FrameRecord(spider.skeleton, state.origin.copy(), state.frame.copy(), state.angles.copy(),
                       state.abdomen_pitch, state.pause.palps.copy(), state.contact.copy())


__all__ = [
    "LEG_NAMES", "Spider", "SpiderParams", "SpiderState", "World", "FrameRecord", "record", "start_state", "step",
    "step_spiders",
]
