"""A spider's model: its tuning numbers, settings, unchanging parts (skeleton, IK solver, sizes), the state
that changes from frame to frame, and its placement on the surface at the start.

``SpiderState`` holds everything that changes, and is copyable with ``copy.deepcopy`` (the preview keeps
copies at checkpoints so that frame N always looks the same).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from mathutils import Vector

from . import gait as gait_mod
from .abdomen import AbdomenSettings
from .behaviour import PauseSettings, PauseState
from .body_clearance import ShellTable
from .body_mesh import leg_tube_radii
from .direct import build_course
from .ik import IKSolver
from .orientation import UpInterpolator, body_frame
from .path_follow import PathFollower
from .rig_fit import CreatureBuild, adopted_skeleton, leg_radii
from .skeleton import Skeleton, build_skeleton, settle_rest_pose
from .steering import SteeringSettings
from .stepping import find_foothold
from .walker import Walker

if TYPE_CHECKING:
    from .world import World


@dataclass(frozen=True)
class SpiderTuning:
    """The numbers behind the walk's judgement calls. Lengths are shares of the leg span S.

    ball_share : radius of the ball the body rides on (its concave-corner look-ahead), S.
    step_height_share : swing lift at step height 1, S.  probe_share : foothold probe radius, S.
    route_reach_share : gap the route may bridge between separate objects, S.
    reach_land / reach_reflex : a foothold must lie within this share of the leg's reach; a planted foot
        beyond ``reach_reflex`` steps at once.
    miss_reflex_share / miss_urgent_share : a foot this far from where it should be steps at once /
        steps even beside a swinging neighbour, S; urgent_wait_s : unless that neighbour lands within this
        many seconds (then it waits for it; a neighbour with longer to go, or lifting in the same step, is not
        waited for).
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
    knee_fix_depth_share : but not deeper than this below the plane of the face its foot stands on (or lands
        on), S: in a concave corner the foot's way off target can be into the other face.
    knee_fix_wait_share : a planted leg so lifted steps as a reflex that waits for a neighbour landing within
        urgent_wait_s when the lift moved its foot at most this much further off its target, S; otherwise it
        steps at once.
    personal_space_share / crowd_push_gain : spiders keep this far apart (S, between their centres) and
        steer away from a neighbour inside it with up to this many cruising speeds.
    reroute_share / reroute_every : a moving target is followed by a new route once it is this far (S)
        from where the current route leads, checked every this many steps.
    abdomen_clearance_share / abdomen_clear_step_rad / abdomen_clear_steps : the abdomen's underside keeps
        this far (S) from the surface, bending dorsally in steps of this many radians, at most this many.
    ball_height_ratio : the body's ball is at least this many body heights in radius.
    start_reach / start_ik_iterations : at the start, feet are placed within this share of each leg's reach
        and the legs solved with this many IK iterations.
    reach_clamp : a foot target beyond this share of its leg's reach is drawn toward the hip.
    outside_margin_share : a foot pushed through the surface is re-aimed this far outside it, S.
    turn_lead_max_rad : a turning body's footholds lead its heading by at most this angle, radians.
    stride_carry_deg : where the body's up lags the surface normal under it by more than this (degrees: turning
        onto another face, up to about 60; on a sphere about 10), the strides, laid out in the body's plane, are
        carried onto the surface's plane by the turn between the two instead of being projected onto it.
    settled_share : a new foothold this close (S) to the planted foot needs no step.
    spread_keep : a new foothold keeps at least this share of the rest angle (seen from above, about the hips)
        between its leg and each same-side neighbour from where that neighbour's foot is: neighbouring legs
        do not converge until they touch. spread_turn_max_rad : it turns a foothold by at most this much.
    foot_gap_share / foot_gap_moves : a new foothold keeps at least this far (S) plus the two legs' distal
        radii (each leg's thicker of its last two bones) from every other foot of the spider, planted or where a
        swinging foot will land, and as far on its own side of the same-side legs' lines from hip to foot (seen
        from above); one too close is moved along the surface to gain it, at most this many times and
        foot_gap_move_share S in all. A line counts from foot_gap_line_from of its length from the hip on, and
        only for a foothold on ground facing within foot_gap_line_dot (cosine) of the body's up. A move leaves
        the foothold at least foot_gap_outside_share S outside its hip across the body (or no further in).
    standing_step_height : feet stepping while the body stands lift this share of the step height.
    walking_share : a body faster than this share of the cruising speed is walking (it may pause).
    heading_speed_share : faster than this share of the cruising speed, the body faces where it goes.
    look_turn_rate_rad : a standing spider turns toward its look-at object at most this fast, rad/s (its
        legs step round: about 0.7 S/s of foot travel).
    """

    ball_share: float = 0.28
    step_height_share: float = 0.09
    probe_share: float = 0.05
    route_reach_share: float = 0.3
    reach_land: float = 0.84
    reach_reflex: float = 0.88
    miss_reflex_share: float = 0.01
    miss_urgent_share: float = 0.07
    urgent_wait_s: float = 0.1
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
    knee_fix_depth_share: float = 0.002
    knee_fix_wait_share: float = 0.001
    personal_space_share: float = 1.0
    crowd_push_gain: float = 3.0
    reroute_share: float = 0.25
    reroute_every: int = 6
    abdomen_clearance_share: float = 0.008
    abdomen_clear_step_rad: float = 0.06
    abdomen_clear_steps: int = 10
    ball_height_ratio: float = 1.2
    start_reach: float = 0.97
    start_ik_iterations: int = 30
    reach_clamp: float = 0.985
    outside_margin_share: float = 0.01
    turn_lead_max_rad: float = 0.6
    stride_carry_deg: float = 5.0
    settled_share: float = 0.01
    spread_keep: float = 0.5
    spread_turn_max_rad: float = 0.5
    foot_gap_share: float = 0.005
    foot_gap_moves: int = 3
    foot_gap_move_share: float = 0.3
    foot_gap_line_from: float = 0.25
    foot_gap_line_dot: float = 0.9
    foot_gap_outside_share: float = 0.05
    standing_step_height: float = 0.6
    walking_share: float = 0.2
    heading_speed_share: float = 0.05
    look_turn_rate_rad: float = 1.5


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
    creature : a user's rig adopted as a walker (its legs and body; ``species`` is then not used), or None
        for a generated creature of ``species``.
    speed_keys : a keyframed Speed: the cruising speed (m/s) on each frame from the start (index 0; the last
        holds after the end); ``speed`` is then the fastest of them (it scales acceleration). None: ``speed``.
    bias_keys : a keyframed Wander Bias (rad/s) on each frame likewise, or None: ``wander_bias``.
    path : a curve to walk along as it lies over the surface: one chain of (3,) world points per spline, or
        None; ``path_cyclic`` says per chain whether it is closed (see ``direct``).
    waypoints : (3,) world points to visit in order, or None; ``waypoint_waits`` the seconds to stand at
        each (missing ones: 0). A path, then waypoints, then the target (see ``direct.build_course``).
    look_at : (3,) world point a standing spider turns to face (stepping round on the spot), or None.
    look_at_path : a moving look-at point: its (3,) world position on each frame from the start (index 0;
        the last holds), or None (it stays at ``look_at``).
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
    abdomen: AbdomenSettings = field(default_factory=AbdomenSettings)
    gait_settings: gait_mod.GaitSettings | None = None
    tuning: SpiderTuning = field(default_factory=SpiderTuning)
    creature: CreatureBuild | None = None
    speed_keys: tuple[float, ...] | None = None
    bias_keys: tuple[float, ...] | None = None
    path: tuple[tuple[tuple[float, float, float], ...], ...] | None = None
    path_cyclic: tuple[bool, ...] = ()
    waypoints: tuple[tuple[float, float, float], ...] | None = None
    waypoint_waits: tuple[float, ...] = ()

    @property
    def directed(self) -> bool:
        """Whether a path or waypoints direct the walk (a course: see ``direct``)."""
        return bool(self.path) or bool(self.waypoints)
    look_at: tuple[float, float, float] | None = None
    look_at_path: tuple[tuple[float, float, float], ...] | None = None

    @property
    def layout(self) -> tuple:
        """(leg pairs, bones a leg): creatures that agree in it can be simulated in one batch."""
        if self.creature is not None:
            return self.creature.layout
        from .skeleton import SPECIES

        species = SPECIES[self.species]
        return len(species.leg_lengths), len(species.segment_names)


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
    feet: np.ndarray  # (L, 3) foot targets (planted: where they landed); L legs (see skeleton.LegLayout)
    foot_normals: np.ndarray  # (L, 3)
    swing_start: np.ndarray
    swing_ctrl: np.ndarray
    swing_end: np.ndarray
    swing_end_normal: np.ndarray
    angles: np.ndarray  # (L, B + 2) joint angles, radians (B bones a leg)
    residual: np.ndarray  # (L,) IK residual, metres
    abdomen_pitch: float
    pause: PauseState
    rng: np.random.Generator
    steps: int = 0
    leg_blocked: np.ndarray | None = None  # (L,) bool, bones left through a surface (set by start_state)
    leg_lifted: np.ndarray | None = None  # (L,) bool, bones that were through it, lifted out (set by start_state)
    crowd_push: Vector = field(default_factory=lambda: Vector((0.0, 0.0, 0.0)))  # separation from others
    stretch: np.ndarray | None = None  # (L,) foot-hip distance / reach (set by start_state)
    abdomen_sway: float = 0.0  # radians about the body's up at the pedicel (abdomen.sway_abdomens)
    yaw_rate: float = 0.0  # rad/s about the body up, signed (counter-clockwise seen from above)
    leaving_edge: bool = False  # this step the wander turns off a convex edge (the turn is not strain-slowed)
    arrived: bool = False
    follower: object | None = None
    route_found: bool = False
    route_goal: np.ndarray | None = None  # (3,) where the current route leads (a moving target moves on)
    next_reroute: int = 0  # the step from which a moving target may be routed to again
    course: object | None = None  # a path or waypoints being walked (direct.Course), then None

    @property
    def contact(self) -> np.ndarray:
        """(L,) bool, True while a foot is planted."""
        return ~self.gait.swinging

    def copy(self) -> SpiderState:
        return copy.deepcopy(self)


class Spider:
    """A spider's unchanging parts: its parameters, skeleton, IK solver and derived sizes."""

    def __init__(self, params: SpiderParams):
        self.params = params
        if params.creature is not None:
            base = adopted_skeleton(params.creature, params.span / params.creature.span)
        else:
            base = build_skeleton(params.span, params.species)
        self.rig_skeleton = base  # the skeleton of the rig's rest pose
        self.skeleton = scaled_height(base, params.body_height)
        self.solver = IKSolver(self.skeleton)
        S = params.span
        self.S = S
        self.h = self.skeleton.body_height
        # The body rides on a ball of this radius rolling over the surface: concave corners are sensed
        # early enough for the whole body to turn without touching the wall.
        t = self.tuning = params.tuning
        self.ball = max(t.ball_share * S, t.ball_height_ratio * self.h)
        self.gait_settings = params.gait_settings or gait_mod.GaitSettings(
            pattern=params.gait, stride_share=self.skeleton.species.stride_share)
        self.step_height = t.step_height_share * S * params.step_height
        self.probe_radius = t.probe_share * S
        self.reach = self.skeleton.reach  # (L,) metres
        # (L, B) metres: each leg bone's radius, by which the leg IK keeps neighbouring legs apart; the render
        # mesh's tubes, or an adopted rig's skin where it is known.
        self.leg_radii = leg_tube_radii(self.skeleton) * S
        if params.creature is not None:
            self.leg_radii = leg_radii(params.creature, params.span / params.creature.span, self.leg_radii)
        # (L,) metres: each leg's radius at its foot, the thicker of its last two bones of non-zero length (the
        # bones that meet another leg's where two feet stand close; a leg of fewer bones is padded with
        # zero-length bones of radius 0): footholds keep the feet that far apart (stepping.keep_feet_apart).
        real = self.skeleton.lengths > 1e-12  # (L, B)
        rows = np.arange(len(real))
        last = real.shape[1] - 1 - np.argmax(real[:, ::-1], axis=1)
        self.foot_radii = np.maximum(self.leg_radii[rows, last], self.leg_radii[rows, np.maximum(last - 1, 0)])
        # Per-leg body-frame rows as Python floats, for the per-leg foothold search.
        self.neutral_rows = self.skeleton.neutral_feet.tolist()
        self.hip_rows = self.skeleton.hips.tolist()
        # Same-side neighbours (the leg in front, the leg behind; -1 for none) and the rest bearing of each
        # leg: the angle of its foot from forward, about its hip, seen from above (0 forward, pi backward).
        legs = self.skeleton.legs
        n = legs.n_pairs
        self.front_leg = [leg - 1 if legs.pair[leg] > 0 else -1 for leg in range(legs.n_legs)]
        self.back_leg = [leg + 1 if legs.pair[leg] < n - 1 else -1 for leg in range(legs.n_legs)]
        self.side_sign = [1.0 if s else -1.0 for s in legs.side]
        self.side_signs = np.array(self.side_sign)  # (L,) the same, as an array
        # (L, L) for each leg (a row): how far its new foothold keeps from each other foot, metres (both feet's
        # radii and foot_gap_share S), and the legs on its side; (L,) all False: none (stepping.keep_feet_apart,
        # per foothold; never written).
        self.foot_gaps = self.foot_radii[:, None] + self.foot_radii + t.foot_gap_share * S
        self.same_side = self.side_signs[:, None] == self.side_signs
        self.no_legs = np.zeros(legs.n_legs, dtype=bool)
        rel = self.skeleton.neutral_feet - self.skeleton.hips
        self.rest_bearing = np.arctan2(self.side_signs * rel[:, 0], rel[:, 1]).tolist()
        # The abdomen's two lowest body points (its underside, rear): the first to touch a floor.
        points = self.skeleton.body_points()
        abdomen = points[points[:, 1] < self.skeleton.pedicel_y]
        self.abdomen_underside = abdomen[np.argsort(abdomen[:, 2])[:2]].tolist()
        # The most the abdomen sways (abdomen.sway_abdomens): none for a body without a waist (fused).
        self.sway_max_rad = params.abdomen.sway_max_rad if self.skeleton.species.waist_share > 0.0 else 0.0
        # The body's shells the legs are kept out of (body_clearance), for one spider's own checks.
        self.shells = ShellTable.of([self.skeleton])
        # For the swing arcs' body check (stepping._arc_off_body), worked out once: whether the body has any shell,
        # and the band its shells cover seen from above (ShellTable.band: y_back, y_front, half, metres, floats).
        self.has_shells = bool(np.count_nonzero(self.shells.active))
        self.arc_band = tuple(self.shells.band[0].tolist())

    def cruise(self, frame: int) -> float:
        """The cruising speed (m/s) on ``frame`` (0: the start): the keyed Speed there, or the setting."""
        return _keyed(self.params.speed_keys, self.params.speed, frame)

    def look_point(self, frame: int) -> Vector | None:
        """Where the look-at object is on ``frame`` (world, (3,)), or None when there is none."""
        path = self.params.look_at_path
        if path is not None:
            return Vector(path[min(max(frame, 0), len(path) - 1)])
        return None if self.params.look_at is None else Vector(self.params.look_at)

    def bias(self, frame: int) -> float:
        """The manual wander turn (rad/s) on ``frame``: the keyed Wander Bias there, or the setting."""
        return _keyed(self.params.bias_keys, self.params.wander_bias, frame)


def _keyed(keys: tuple[float, ...] | None, default: float, frame: int) -> float:
    return default if keys is None else keys[min(max(frame, 0), len(keys) - 1)]


def scaled_height(skel: Skeleton, factor: float) -> Skeleton:
    if abs(factor - 1.0) < 1e-9:
        return skel
    # A different body height is the same skeleton with hips raised or lowered and the rest pose re-solved.
    skel = copy.deepcopy(skel)
    dz = skel.body_height * (factor - 1.0)
    skel.body_height *= factor
    skel.hips = skel.hips + np.array([0.0, 0.0, dz])
    return settle_rest_pose(skel, skel.rest_angles, bones=bool(skel.bones))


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
    n_legs = skel.n_legs
    feet = np.empty((n_legs, 3))
    normals = np.empty((n_legs, 3))
    hips_world = origin + skel.hips @ frame.T
    for leg in range(n_legs):
        offset = frame @ skel.neutral_feet[leg]
        hit = find_foothold(surface, walker.ground, up, offset, hips_world[leg],
                            spider.tuning.start_reach * skel.reach[leg], spider.probe_radius)
        if hit is None:
            hit = surface.nearest(origin + offset)
        feet[leg] = hit.point
        normals[leg] = hit.normal
    rng = np.random.default_rng(spider.params.seed)
    state = SpiderState(
        time=0.0, walker=walker, velocity=Vector((0.0, 0.0, 0.0)),
        up=UpInterpolator.at(up, spider.params.orient_interp, spider.params.orient_time),
        frame=frame, origin=origin, tracker_tri=-1, tracker_normal=up.copy(), wander_heading=Vector(frame[:, 1]),
        wander_omega=0.0, gait=gait_mod.GaitState.for_legs(n_legs),
        feet=feet, foot_normals=normals, swing_start=feet.copy(), swing_ctrl=feet.copy(), swing_end=feet.copy(),
        swing_end_normal=normals.copy(), angles=skel.rest_angles.copy(), residual=np.zeros(n_legs),
        abdomen_pitch=0.0, pause=PauseState(), rng=rng, leg_blocked=np.zeros(n_legs, dtype=bool),
        leg_lifted=np.zeros(n_legs, dtype=bool),
        stretch=np.zeros(n_legs),
    )
    if spider.params.directed:  # a path or waypoints first (raises direct.CourseError if they cannot be walked)
        state.course, _end = build_course(world, spider, np.array(walker.ground))
        state.route_found = bool(state.course.target_found)
    elif spider.params.target is not None:
        path = world.route(np.array(walker.ground), np.asarray(spider.params.target, float),
                           spider.tuning.route_reach_share * spider.S)
        state.route_found = path is not None
        if path is not None:
            state.follower = PathFollower(path)
            state.route_goal = np.asarray(spider.params.target, float)
    local = _to_body(state, feet)
    state.angles, state.residual = spider.solver.solve(state.angles, local,
                                                       iterations=spider.tuning.start_ik_iterations)
    return state


_X, _Y = Vector((1.0, 0.0, 0.0)), Vector((0.0, 1.0, 0.0))


def _to_body(state: SpiderState, points: np.ndarray) -> np.ndarray:
    """World points (N, 3) into the body frame of ``state``."""
    return (points - state.origin) @ state.frame
