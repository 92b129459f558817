"""Directing the walk (issue #14): a path to follow and waypoints to visit, built into one course over the
surface, then walked by a :class:`~.path_follow.PathFollower` with stops and waits.

A **path** is a curve given as world-space points (one chain per spline). It is resampled finely, each
sample is projected onto the nearest surface point (the curve floats near the surface: over edges, up walls,
across ceilings), and consecutive projected samples that are not joined by a straight segment on the
surface are joined straight over the edge between their two faces (a concave corner between floor and wall, a
convex one over a box's rim) where that lies on the surface, else (a gap between objects) by the surface route
(:meth:`.world.World.route`), so the whole polyline lies on the surface.

**Waypoints** are world points visited in order, each with a wait (seconds): the route to each is today's
target route; the spider stops within the arrive tolerance of each and stands there for its wait.

The course: the route from where the spider stands to the start of the path, the path, the routes to each
waypoint, and the route to a target that does not move. A closed path (a cyclic curve, alone: no waypoints
and no target after it) is walked round and round until the bake ends, starting from its point nearest the
spider; followed by anything, it is walked once round. A moving target is routed to (as without a course)
once the course is done.

Before the sharp corners of the course (turns in the surface's tangent plane, not folds over its edges) the body
slows, so that turning at its top turn rate it keeps to the course (:class:`CornerSettings`,
:meth:`Course.speed_limit`). At a waypoint it stands for the wait with every foot planted.

Pure numpy + mathutils. Lengths in metres; ``S`` is the spider's leg span.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from mathutils import Vector

from .path_follow import PathFollower

if TYPE_CHECKING:
    from .model import Spider
    from .world import World

SAMPLE_STEP_SHARE = 0.05
"""A path is resampled every this many S before it is projected onto the surface."""
ON_SURFACE_SHARE = 0.002
"""A straight segment between two projected samples is on the surface when every test point of it is within
this many S of the surface; otherwise the two are joined by a surface route."""
PATH_NEAR_SHARE = 2.0
"""A path (and a waypoint) must lie within this many S of the surface."""
WINDOW_SHARE = 1.5
"""How far ahead (S of arclength) the course's follower searches for the body's place on it: a course that
comes back near itself (a zig-zag, an out-and-back to a waypoint) is never cut short."""


@dataclass(frozen=True)
class CornerSettings:
    """How the body slows before the sharp corners of a course, so that it turns round them (at its top turn
    rate, ``SteeringSettings.turn_rate_rad``) without straying from the course.

    step_share : S of arclength between the points the course's turns are read at.
    window_share : S of arclength either side of a point over which the turns of the course add up into a corner
        there.
    cut_share : S by which the body may cut a corner: its turning circle at the corner's speed cuts a corner
        of turn ``a`` by ``r (1 / cos(a / 2) - 1)``, ``r`` the speed over the turn rate.
    min_turn_rad : corners turning less than this (radians) never slow the body.
    min_speed_share : the slowest a corner makes the body, in S per second.
    look_share : S ahead of the body that corners are looked for.
    brake_share : the deceleration the limit allows toward a corner, as a share of the steering's
        (``SteeringSettings.accel_share`` cruising speeds per second).
    fold_cos : segments whose surface normals differ by more than this (cosine) cross an edge of the surface:
        the course folds there rather than turns.
    """

    step_share: float = 0.05
    window_share: float = 0.5
    cut_share: float = 0.2
    min_turn_rad: float = math.radians(20.0)
    min_speed_share: float = 0.2
    look_share: float = 1.5
    brake_share: float = 0.5
    fold_cos: float = math.cos(math.radians(10.0))


CORNERS = CornerSettings()
"""The corner slowing of every course."""


class CourseError(ValueError):
    """A path or waypoint that cannot be walked; ``waypoint`` is the index of the waypoint at fault (in
    visiting order), None when the path is."""

    def __init__(self, message: str, waypoint: int | None = None):
        super().__init__(message)
        self.waypoint = waypoint


@dataclass
class Course:
    """A course being walked: its follower, the stops on it (waypoints) and the waiting at them.

    Attributes
    ----------
    follower : the PathFollower of the whole course polyline (looping for a closed path alone).
    stops : (M,) arclengths (metres) of the waypoints along the course, ascending.
    waits : (M,) seconds to stand at each.
    path_span : (start, end) arclengths of the path on the course, or None without a path.
    target_found : a target was routed to from the course's end (a target that does not move is then the
        course's last leg); None without a target.
    corners : (C,) arclengths (metres) of the course's sharp corners, ascending; corner_speeds : (C,) the
        fastest (m/s) the body may take each (see :class:`CornerSettings`); brake : the deceleration (m/s^2)
        allowed toward them; look : how far ahead (metres) they are looked for.
    next_stop : index of the next stop not yet reached.  wait_left : seconds still to stand at the last.
    done : the end of the course was reached (never, round a loop).
    """

    follower: PathFollower
    stops: np.ndarray = field(default_factory=lambda: np.zeros(0))
    waits: np.ndarray = field(default_factory=lambda: np.zeros(0))
    path_span: tuple[float, float] | None = None
    target_found: bool | None = None
    corners: np.ndarray = field(default_factory=lambda: np.zeros(0))
    corner_speeds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    brake: float = math.inf
    look: float = 0.0
    next_stop: int = 0
    wait_left: float = 0.0
    done: bool = False

    @property
    def points(self) -> np.ndarray:
        """(K, 3) the course polyline."""
        return self.follower.points

    def speed_limit(self) -> float:
        """The fastest (m/s) the body may go at its progress on the course so that it can still slow to each
        sharp corner ahead within ``look`` (inf with none)."""
        if len(self.corners) == 0:
            return math.inf
        f = self.follower
        s = f.wrap(f.progress)
        ahead = [(s, s + self.look, s)]  # (from, to, where the distance is counted from) in arclength
        if f.loop_from is not None and s + self.look > f.total:  # past the loop's end: its start again
            origin = f.loop_from - (f.total - s)
            ahead.append((f.loop_from, origin + self.look, origin))
        limit = math.inf
        for lo, hi, origin in ahead:
            i, j = np.searchsorted(self.corners, [lo, hi])
            if j > i:
                gap = np.maximum(self.corners[i:j] - origin, 0.0)
                limit = min(limit, float(np.sqrt(self.corner_speeds[i:j] ** 2 + 2.0 * self.brake * gap).min()))
        return limit

    def steer(self, here: np.ndarray, dt: float, tolerance: float, lookahead: float, planted: bool = True
              ) -> tuple[np.ndarray | None, float]:
        """One step along the course from ``here`` (3,), the body's surface point: the point to steer toward
        and the arclength left to the next stop or the end (for arrive steering); (None, 0) while standing
        at a stop or on reaching the end (then ``done``).

        Within ``tolerance`` metres of a stop the wait there begins; the wait counts down ``dt`` a step while
        every foot is ``planted`` (a foot still finishing its step on arrival: the wait starts once it is down).
        """
        if self.wait_left > 0.0:
            if planted:
                self.wait_left = max(0.0, self.wait_left - dt)
            if self.wait_left > 0.0:
                return None, 0.0
        f = self.follower
        stop = float(self.stops[self.next_stop]) if self.next_stop < len(self.stops) else None
        s = f.advance(here, math.inf if stop is None else stop)
        end = stop if stop is not None else (math.inf if f.loop_from is not None else f.total)
        remaining = end - s
        if remaining <= tolerance:
            if stop is not None:
                self.wait_left = float(self.waits[self.next_stop])
                self.next_stop += 1
                f.progress = max(f.progress, stop)
                return None, 0.0
            self.done = True
            return None, 0.0
        return f.point_at(min(s + lookahead, end)), remaining


def resample(points: np.ndarray, step: float, closed: bool = False) -> np.ndarray:
    """``points`` (K, 3) as a polyline resampled at most ``step`` metres apart (every input point kept);
    ``closed`` adds the segment back to the first point (and ends on it)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if closed and len(points) > 1:
        points = np.concatenate([points, points[:1]])
    if len(points) < 2:
        return points.copy()
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / step))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


def on_surface(world: World, a: np.ndarray, b: np.ndarray, step: float, tolerance: float) -> bool:
    """Whether the straight segment ``a``-``b`` (both (3,), on the surface) lies on the surface: test
    points at most ``step`` apart all within ``tolerance`` metres of it."""
    n = max(2, math.ceil(float(np.linalg.norm(b - a)) / step))
    find = world.surface.ties.find_nearest
    return all(find(Vector(p), tolerance)[0] is not None
               for p in (a + (b - a) * (np.arange(1, n) / n)[:, None]).tolist())


def fold_point(a: np.ndarray, na: np.ndarray, b: np.ndarray, nb: np.ndarray) -> np.ndarray | None:
    """Where a line over the surface from ``a`` (3,) on a face of unit normal ``na`` (3,) to ``b`` on a face of
    normal ``nb`` crosses the edge between the two faces: the point of their planes' common line nearest the
    middle of ``a`` and ``b`` (3,); None for faces (nearly) parallel."""
    axis = np.cross(na, nb)
    size2 = float(axis @ axis)
    if size2 < 1e-6:
        return None
    on_both = np.linalg.lstsq(np.stack([na, nb]), np.array([na @ a, nb @ b]), rcond=None)[0]
    return on_both + axis * (float((0.5 * (a + b) - on_both) @ axis) / size2)


def surface_polyline(world: World, points: np.ndarray, span: float, closed: bool = False,
                     reach: float | None = None) -> np.ndarray:
    """A curve's points (K, 3) as they lie over the surface: resampled every ``SAMPLE_STEP_SHARE`` S,
    projected onto the nearest surface point, consecutive samples not joined on the surface joined straight
    over the edge between their faces where that lies on the surface (a fold: a concave or convex edge), else
    by the surface route (``reach``: the widest gap it may jump, metres; default the spider's, 0.3 S).

    Raises CourseError when a sample lies farther than ``PATH_NEAR_SHARE`` S from the surface, or two
    samples are joined by no route.
    """
    reach = 0.3 * span if reach is None else reach
    samples = resample(points, SAMPLE_STEP_SHARE * span, closed)
    if len(samples) == 0:
        raise CourseError("the path has no points")
    projected = np.empty_like(samples)
    normals = np.zeros_like(samples)
    distance = np.empty(len(samples))
    for k, p in enumerate(samples):
        hit = world.surface.nearest(p)
        if hit is None:
            projected[k], distance[k] = p, math.inf
        else:
            projected[k], normals[k], distance[k] = hit.point, hit.normal, hit.distance
    limit = PATH_NEAR_SHARE * span
    if distance.max() > limit:
        k = int(np.argmax(distance))
        raise CourseError(f"the path runs up to {distance[k]:.3g} m from the nearest surface (at "
                          f"{_fmt(samples[k])}); keep all of it within {limit:.3g} m ({PATH_NEAR_SHARE:g} leg spans) "
                          "of the surface")
    eps = 1e-6 * span
    keep = np.concatenate([[True], np.linalg.norm(np.diff(projected, axis=0), axis=1) > eps])
    projected, normals = projected[keep], normals[keep]
    if len(projected) == 1:
        return projected
    step, tolerance = 0.25 * SAMPLE_STEP_SHARE * span, ON_SURFACE_SHARE * span
    out = [projected[:1]]
    for a, b, na, nb in zip(projected[:-1], projected[1:], normals[:-1], normals[1:], strict=True):
        if not on_surface(world, a, b, step, tolerance):
            fold = fold_point(a, na, b, nb)
            if fold is not None and on_surface(world, a, fold, step, tolerance) \
                    and on_surface(world, fold, b, step, tolerance):
                out += [fold[None], b[None]]  # straight over the edge between their two faces
                continue
            route = world.route(a, b, reach)
            if route is None:
                raise CourseError(f"no route over the surface joins the path from {_fmt(a)} to {_fmt(b)} "
                                  "(it crosses a gap between objects, or passes through one)")
            out.append(route[1:-1])
        out.append(b[None])
    line = np.concatenate(out)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(line, axis=0), axis=1) > eps])
    return line[keep]


def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(c):.3g}" for c in p) + ")"


def _length(line: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()) if len(line) > 1 else 0.0


def _rotate_loop(loop: np.ndarray, point: np.ndarray) -> np.ndarray:
    """A closed polyline (its last point its first) started at its point nearest ``point``."""
    ring = loop[:-1]
    k = int(np.argmin(np.linalg.norm(ring - point, axis=1)))
    ring = np.concatenate([ring[k:], ring[:k]])
    return np.concatenate([ring, ring[:1]])


def course_turns(world: World, points: np.ndarray, step: float, fold_cos: float) -> tuple[np.ndarray, np.ndarray]:
    """The turns of the polyline ``points`` (K, 3) in the surface's tangent plane, read every ``step`` metres of
    arclength (so that a run of a sample or two along an edge, where the projection of a curve bends round a
    convex corner, is no turn): the arclengths (M,) metres and the turn (M,) radians, unsigned, at each, the
    angle between the chords in and out projected onto the plane of the surface under the chord out; none at
    the ends, nor where the two chords lie on faces whose normals differ by more than ``fold_cos`` (cosine: an
    edge of the surface, which the course folds over)."""
    cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    total = float(cumulative[-1])
    at = np.linspace(0.0, total, max(2, math.ceil(total / step) + 1))
    turns = np.zeros(len(at))
    if len(at) < 3 or total <= 0.0:
        return at, turns
    grid = np.stack([np.interp(at, cumulative, points[:, i]) for i in range(3)], axis=1)
    chord = np.diff(grid, axis=0)
    normals = np.zeros_like(chord)
    for k, mid in enumerate((grid[:-1] + 0.5 * chord).tolist()):
        hit = world.surface.nearest(np.array(mid))
        if hit is not None:
            normals[k] = hit.normal
    n_in, n_out = normals[:-1], normals[1:]
    same = np.abs(np.einsum("ij,ij->i", n_in, n_out)) >= fold_cos
    d_in = chord[:-1] - np.einsum("ij,ij->i", chord[:-1], n_out)[:, None] * n_out
    d_out = chord[1:] - np.einsum("ij,ij->i", chord[1:], n_out)[:, None] * n_out
    size = np.linalg.norm(d_in, axis=1) * np.linalg.norm(d_out, axis=1)
    cos = np.einsum("ij,ij->i", d_in, d_out) / np.where(size > 0.0, size, 1.0)
    turns[1:-1] = np.where(same & (size > 0.0), np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)
    return at, turns


def corner_limits(at: np.ndarray, turns: np.ndarray, span: float, turn_rate: float, settings: CornerSettings,
                  stops: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The sharp corners of a course with ``turns`` (M,) radians at arclengths ``at`` (M,) metres, ascending: their
    arclengths (C,) metres and the fastest (C,) m/s the body may take each, turning at most ``turn_rate``
    rad/s: the turns within ``window_share`` S of a point (behind and ahead: the body slows before the corner and
    stays slow until it has turned) add up to its corner, of turn ``a``, taken at
    ``turn_rate * cut / (1 / cos(a / 2) - 1)`` (``cut``: ``cut_share`` S), at least ``min_speed_share`` S/s.
    Turns within ``window_share`` S of ``stops`` (arclengths, metres) are left out: the body stops there and sets
    off again from standing."""
    reach = settings.window_share * span
    if stops is not None and len(stops):
        turns = np.where(np.abs(at[:, None] - np.asarray(stops)[None]).min(axis=1) <= reach, 0.0, turns)
    turned = np.concatenate([[0.0], np.cumsum(turns)])  # turned[k]: the turns before point k
    begin = np.searchsorted(at, at - reach, side="left")
    end = np.searchsorted(at, at + reach, side="right")
    corner = turned[end] - turned[begin]
    sharp = np.flatnonzero(corner > settings.min_turn_rad)
    half = np.minimum(corner[sharp], math.pi * 0.999) / 2.0
    speed = turn_rate * settings.cut_share * span / (1.0 / np.cos(half) - 1.0)
    return at[sharp], np.maximum(speed, settings.min_speed_share * span)


def build_course(world: World, spider: Spider, start: np.ndarray) -> tuple[Course | None, np.ndarray]:
    """The course of ``spider`` from ``start`` (3,), the surface point it stands on: its path, then its
    waypoints, then its target if that does not move (see the module). Returns (the course, or None
    without a path or waypoints; the point where the course leaves for a target, before the target's leg).

    Raises CourseError for a path or waypoint that cannot be walked.
    """
    p = spider.params
    S = spider.S
    reach = spider.tuning.route_reach_share * S
    pieces: list[np.ndarray] = [np.asarray(start, dtype=np.float64)[None]]
    cursor = pieces[0][0]
    chains = p.path or ()
    cyclic = tuple(p.path_cyclic) + (False,) * (len(chains) - len(p.path_cyclic))
    waypoints = p.waypoints or ()
    loops = len(chains) == 1 and cyclic[0] and not waypoints and p.target is None
    if not chains and not waypoints:
        return None, cursor
    length = 0.0
    loop_from = None
    path_span = None

    def add(line: np.ndarray) -> None:
        nonlocal length, cursor
        pieces.append(line[1:])
        length += _length(np.concatenate([cursor[None], line[1:]]))
        cursor = line[-1]

    def route_to(goal: np.ndarray, what: str, waypoint: int | None = None) -> np.ndarray:
        route = world.route(cursor, goal, reach)
        if route is None:
            raise CourseError(f"no route over the surface reaches {what} (is it near a surface the spider can "
                              "walk to from where it is?)", waypoint)
        return route

    for chain, closed in zip(chains, cyclic, strict=True):
        if len(chain) == 0:
            raise CourseError("the path has no points")
        line = surface_polyline(world, np.asarray(chain, dtype=np.float64), S, closed, reach)
        if loops and len(line) > 2:
            line = _rotate_loop(line, cursor)
        add(route_to(line[0], "the start of the path"))
        begin = length
        if loops:
            loop_from = length
        add(np.concatenate([cursor[None], line[1:]]) if len(line) > 1 else cursor[None])
        path_span = (path_span[0] if path_span else begin, length)
    stops, waits = [], []
    for k, (point, wait) in enumerate(zip(waypoints, _waits(p, len(waypoints)), strict=True)):
        point = np.asarray(point, dtype=np.float64)
        hit = world.surface.nearest(point)
        if hit is None or hit.distance > PATH_NEAR_SHARE * S:
            dist = math.inf if hit is None else hit.distance
            raise CourseError(f"waypoint {k + 1} is {dist:.3g} m from the nearest surface; move it within "
                              f"{PATH_NEAR_SHARE * S:.3g} m ({PATH_NEAR_SHARE:g} leg spans) of it", k)
        add(route_to(point, f"waypoint {k + 1}", k))
        stops.append(length)
        waits.append(float(wait))
    end, target_found = cursor, None
    if p.target is not None:  # no route: reported by the caller as for a target alone
        route = world.route(cursor, np.asarray(p.target, dtype=np.float64), reach)
        target_found = route is not None
        if route is not None and p.target_path is None:
            add(route)
    points = np.concatenate(pieces)
    if len(points) == 1:
        points = np.concatenate([points, points])
    if loop_from is not None and (length - loop_from) <= 1e-9 * max(S, 1e-12):
        loop_from = None  # a loop of no length: it ends there
    follower = PathFollower(points, window=WINDOW_SHARE * S, loop_from=loop_from)
    corners, speeds = _corners(world, follower, S, p.steering.turn_rate_rad, np.array(stops))
    c = CORNERS
    return Course(follower, np.array(stops), np.array(waits), path_span, target_found, corners, speeds,
                  c.brake_share * p.steering.accel_share * p.speed, c.look_share * S), end


def _corners(world: World, follower: PathFollower, span: float, turn_rate: float, stops: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`corner_limits` of a course's polyline (a loop read on past its end into its start, so that a corner
    where it closes counts; those beyond the end are put back at the loop's start)."""
    c = CORNERS
    points, total = follower.points, follower.total
    if follower.loop_from is not None:
        cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        ring = points[np.searchsorted(cumulative, follower.loop_from - 1e-9 * max(total, 1.0)):]
        ahead = np.searchsorted(cumulative[-len(ring):] - cumulative[-len(ring)],
                                (c.window_share + 2.0 * c.step_share) * span) + 1
        points = np.concatenate([points, ring[1:ahead + 1]])
    at, speeds = corner_limits(*course_turns(world, points, c.step_share * span, c.fold_cos), span, turn_rate, c,
                               stops)
    if follower.loop_from is not None:
        at = np.where(at > total, at - (total - follower.loop_from), at)
        order = np.argsort(at, kind="stable")
        at, speeds = at[order], speeds[order]
    return at, speeds


def _waits(p, n: int) -> tuple[float, ...]:
    waits = tuple(p.waypoint_waits or ())
    return waits + (0.0,) * (n - len(waits))
