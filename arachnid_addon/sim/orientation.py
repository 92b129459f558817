"""Keeping the body parallel to the surface: the paper's polygon sensor, a forward wall probe, the
interpolated re-orientation that restarts toward each new target, and each step's orientation control
(``orient_body``: the target up from the sensed polygon, a wall ahead or the rolling walker, then the frame).

Single vectors (up, headings, the sensor's rays) are mathutils Vectors; world space; angles radians;
times seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from mathutils import Quaternion, Vector
from mathutils.geometry import intersect_ray_tri

from .steering import tangent
from .surface import Hit, Surface, clamp

if TYPE_CHECKING:
    from .model import Spider, SpiderState
    from .world import World


class PolygonTracker:
    """The paper's orientation sensor: which polygon is under the body, found by a ray along −up.

    The ray is tested against the last known polygon, then against the polygons immediately around it
    taken from the connectivity map (triangles sharing a vertex, welded across seams and touching
    objects), widening ring by ring when the body outran them (the paper's section 3.2); then against the
    whole BVH; when it meets nothing (a convex edge), it scans back and forth about the body's right axis
    at increasing angles. Each polygon test is mathutils' C ray-triangle intersection (a fraction of a
    microsecond), so a test of the neighbourhood costs about what one BVH query does.
    """

    _CACHE = 200_000  # cached rings and triangle corners, beyond which the caches start again

    def __init__(self, surface: Surface, rings: int = 2):
        from .topology import vertex_triangles, weld_tolerances, weld_vertices

        # Welded at each vertex's own precision (its coordinates and edges), never the scene's size.
        remap, welded = weld_vertices(surface.vertices, weld_tolerances(surface.vertices, surface.triangles))
        self._tris = remap[surface.triangles]
        self.welded = (self._tris, welded)  # (T, 3) welded triangles and (W, 3) positions, for other users
        self._offsets, self._tri_ids = vertex_triangles(self._tris, len(welded))
        self._surface = surface
        self.rings = rings
        self._rings: dict[tuple[int, int], list[int]] = {}
        self._corners: dict[int, tuple] = {}

    def _shell(self, tri: int, ring: int) -> list[int]:
        """The triangles exactly ``ring`` vertex rings from ``tri`` (ring 1: those sharing a vertex with it),
        each once, ``tri`` itself not included (cached: the map is static)."""
        key = (tri, ring)
        found = self._rings.get(key)
        if found is None:
            # A handful of triangles: Python sets beat numpy's per-call cost here.
            off, ids, tris = self._offsets, self._tri_ids, self._tris
            inner, seen = [tri], {tri}
            for _ in range(ring):
                reached = set()
                for v in set(tris[inner].ravel().tolist()):
                    reached.update(ids[off[v]:off[v + 1]].tolist())
                inner = sorted(reached - seen)
                seen |= reached
            found = inner
            if len(self._rings) > self._CACHE:
                self._rings.clear()
            self._rings[key] = found
        return found

    def _test(self, tri: int, origin: Vector, down: Vector, max_dist: float):
        """The ray from ``origin`` along ``down`` against triangle ``tri``: (point, distance) or None."""
        corners = self._corners.get(tri)
        if corners is None:
            if len(self._corners) > self._CACHE:
                self._corners.clear()
            s = self._surface
            # Kept as Vectors (the single-precision values intersect_ray_tri would make of the rows each call).
            corners = self._corners[tri] = tuple(Vector(row) for row in s.vertices[s.triangles[tri]].tolist())
        a, b, c = corners
        point = intersect_ray_tri(a, b, c, down, origin, True)
        if point is None:
            return None
        dist = (point - origin).length
        return None if dist > max_dist else (point, dist)

    def sense(self, origin, up, right, tri: int, max_dist: float):
        """Find the polygon under ``origin`` (3,) along −``up`` (3,); ``right`` (3,) is the scanning axis.

        Returns (Hit, scanned) where ``scanned`` says the scanning ray was needed, or (None, True).
        """
        origin, down = Vector(origin), -Vector(up)
        if tri >= 0:
            found = self._test(tri, origin, down, max_dist)
            best = None if found is None else (found[1], tri, found[0])
            ring = 0
            while best is None and ring < self.rings:
                ring += 1
                for other in self._shell(tri, ring):  # the nearest polygon of the neighbourhood
                    found = self._test(other, origin, down, max_dist)
                    if found is not None and (best is None or found[1] < best[0]):
                        best = (found[1], other, found[0])
            if best is not None:
                dist, index, point = best
                n = self._surface.normals[index]
                if n[0] * down[0] + n[1] * down[1] + n[2] * down[2] > 0:
                    n = -n  # facing the body
                return Hit(np.array(point), n, index, dist), False
        return self._sense_bvh(origin, down, Vector(right), max_dist)

    def sense_many(self, origins, ups, rights, tris, max_dists) -> list:
        """:meth:`sense` for several bodies: N (Hit or None, scanned) pairs."""
        return [self.sense(*args) for args in zip(origins, ups, rights, tris, max_dists, strict=True)]

    def _sense_bvh(self, origin: Vector, down: Vector, right: Vector, max_dist: float):
        """The whole surface's BVH straight down, then the scanning rays about ``right``."""
        hit = self._surface.ray(origin, down, max_dist)
        if hit is not None:
            return hit, False
        for angle in _SCAN_ANGLES:
            for sign in (1.0, -1.0):
                hit = self._surface.ray(origin, Quaternion(right, sign * angle) @ down, max_dist * 1.5)
                if hit is not None:
                    return hit, True
        return None, True


_SCAN_ANGLES = np.deg2rad([15, 30, 45, 60, 75, 90, 110, 130, 150]).tolist()


def slerp_unit(a: Vector, b: Vector, t: float) -> Vector:
    """Spherical interpolation between unit vectors ``a`` and ``b`` (3,), ``t`` in [0, 1]."""
    angle = math.acos(clamp(a.dot(b), -1.0, 1.0))
    if angle < 1e-6:
        return b.copy()
    if angle > math.pi - 1e-4:
        # Opposite vectors: turn about any perpendicular axis.
        axis = a.cross(_X)
        if axis.length < 1e-6:
            axis = a.cross(_Y)
        return Quaternion(axis.normalized(), angle * t) @ a
    s = math.sin(angle)
    return (math.sin((1 - t) * angle) * a + math.sin(t * angle) * b) / s


_X, _Y = Vector((1.0, 0.0, 0.0)), Vector((0.0, 1.0, 0.0))

EASINGS = {
    "LINEAR": lambda t: t,
    "COSINE": lambda t: 0.5 - 0.5 * math.cos(math.pi * t),
    "SMOOTH": lambda t: t * t * (3.0 - 2.0 * t),
}


@dataclass
class UpInterpolator:
    """The body's up vector easing from where it was toward the latest target orientation.

    A new target (more than ``retarget_rad`` away from the current one) restarts the interpolation from
    the current up, as in the paper. The duration is base_time per 45 degrees of turn (at least half
    of it), so big turns stay slow and a small facet-to-facet change is followed quickly.

    Attributes
    ----------
    current, start, target : unit mathutils Vectors (3,).  elapsed, duration : seconds.
    """

    current: Vector
    start: Vector
    target: Vector
    elapsed: float = 0.0
    duration: float = 0.0
    mode: str = "SMOOTH"
    base_time: float = 0.2
    retarget_rad: float = math.radians(1.0)
    drift_rad: float = math.radians(8.0)

    @classmethod
    def at(cls, up, mode: str = "SMOOTH", base_time: float = 0.2) -> UpInterpolator:
        """Resting at ``up`` (3,), any sequence."""
        up = Vector(up)
        return cls(up.copy(), up.copy(), up.copy(), 0.0, 0.0, mode, base_time)

    def set_target(self, target) -> None:
        """Aim at ``target`` (3,) unit; restarts the interpolation when it differs from the current target.

        A target that only drifts (less than ``drift_rad`` from the last, as when rolling over a rounded
        edge) is followed without restarting, so the ease-in does not make a moving target lag.
        """
        target = Vector(target)
        moved = math.acos(clamp(target.dot(self.target), -1.0, 1.0))
        if moved < self.retarget_rad:
            return
        if moved < self.drift_rad:
            self.target = target
            return
        angle = math.acos(clamp(target.dot(self.current), -1.0, 1.0))
        self.start = self.current.copy()
        self.target = target
        self.elapsed = 0.0
        self.duration = self.base_time * max(0.5, angle / math.radians(45.0))  # base_time per 45 degrees

    def track(self, target, max_turn: float) -> Vector:
        """Turn straight toward ``target`` (3,) unit, at most ``max_turn`` radians, without easing (for a
        target that moves continuously, as the normal of an edge being rolled over); returns the new up.
        The interpolation ends there: a later :meth:`set_target` starts from the new up."""
        target = Vector(target)
        angle = math.acos(clamp(target.dot(self.current), -1.0, 1.0))
        want = target if angle <= max_turn else slerp_unit(self.current, target, max_turn / angle)
        self.current = want.normalized()
        self.start, self.target = self.current.copy(), target
        self.elapsed = self.duration = 0.0
        return self.current

    def step(self, dt: float, max_turn: float) -> Vector:
        """Advance ``dt`` seconds, turning at most ``max_turn`` radians; returns the new current up."""
        self.elapsed += dt
        t = 1.0 if self.duration <= 0 else min(1.0, self.elapsed / self.duration)
        want = slerp_unit(self.start, self.target, float(EASINGS[self.mode](t)))
        angle = math.acos(clamp(want.dot(self.current), -1.0, 1.0))
        if angle > max_turn:
            want = slerp_unit(self.current, want, max_turn / angle)
        self.current = want.normalized()
        return self.current


_COS_WALL = math.cos(math.radians(25.0))


def wall_ahead(surface: Surface, origin: Vector, forward: Vector, up: Vector, distance: float) -> Hit | None:
    """The forward probe: a surface ahead within ``distance`` metres that is steeper than 25° to ``up``.

    Senses walls before the body reaches them, so it turns up concave corners (the inside of a cube).
    """
    hit = surface.ray(origin, forward, distance)
    if hit is None:
        return None
    n = hit.normal
    if float(n[0]) * up[0] + float(n[1]) * up[1] + float(n[2]) * up[2] > _COS_WALL:
        return None
    return hit


def frame_axes(up: Vector, forward_hint: Vector, previous_forward: Vector) -> tuple[Vector, Vector, Vector]:
    """The body frame's right, forward and up axes (unit Vectors) for a unit ``up``.

    ``forward_hint`` is projected onto the plane of ``up``; when it is too short (standing still, or
    heading along ``up``), the previous forward is projected instead.
    """
    f = forward_hint - forward_hint.dot(up) * up
    if f.length < 1e-6:
        f = previous_forward - previous_forward.dot(up) * up
    if f.length < 1e-6:
        f = up.cross(_X)
        if f.length < 1e-6:
            f = up.cross(_Y)
    f = f.normalized()
    return f.cross(up), f, up


def body_frame(up, forward_hint, previous_forward) -> np.ndarray:
    """(3, 3) rotation with columns right, forward, up: the body frame in world space (see :func:`frame_axes`).

    Takes (3,) numpy arrays or Vectors.
    """
    return np.array(frame_axes(Vector(up), Vector(forward_hint), Vector(previous_forward))).T


def orient_body(world: World, spider: Spider, state: SpiderState, dt: float, strain: float,
                 speed: float) -> None:
    """Orientation after the body moved: the sensed polygon, a wall ahead, interpolation, the body frame."""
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
    previous_forward = Vector(state.frame[:, 1].tolist())  # (a list reaches a Vector quicker than a numpy row)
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
    limit = math.radians(t.heading_turn_deg)
    hint = heading if speed > t.heading_speed_share * spider.cruise(state.steps) else previous_forward
    look = spider.look_point(state.steps) if hint is previous_forward else None
    if look is not None:
        # Standing: turn to face the look-at object, stepping round on the spot (the gait follows the turn).
        toward = tangent(look - center, new_up)
        if toward.length > 1e-6 * spider.S:
            hint = toward
            limit = min(limit, t.look_turn_rate_rad * dt)
    right, forward, _ = frame_axes(new_up, hint, previous_forward)
    # bound the heading change per step (believable turning, no flips)
    f_old = tangent(previous_forward, new_up)
    if f_old.length > 1e-6:
        f_old.normalize()
        ang = math.acos(clamp(f_old.dot(forward), -1.0, 1.0))
        if ang > limit:
            right, forward, _ = frame_axes(new_up, slerp_unit(f_old, forward, limit / ang), previous_forward)
    turn = previous_forward.cross(forward)
    state.yaw_rate = math.asin(clamp(turn.dot(new_up), -1.0, 1.0)) / dt if dt > 0 else 0.0
    state.frame = np.array((right, forward, new_up)).T
    # The body centre sits h above the ground under the walker's ball, along the body's up.
    state.origin = np.array(center - spider.ball * new_up)
    state.time += dt
