"""Keeping the body parallel to the surface: the paper's polygon sensor, a forward wall probe, and the
interpolated re-orientation that restarts toward each new target.

The polygon sensor works on numpy arrays (many triangles at once); the per-body vectors (up, headings)
are mathutils Vectors. World space; angles radians; times seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mathutils import Quaternion, Vector

from .ik import _cross
from .surface import Hit, Surface, _rotate_axis, clamp
from .topology import csr_gather


class PolygonTracker:
    """The paper's orientation sensor: which polygon is under the body, found by a ray along −up.

    The ray is tested against the triangles around the last known one (the connectivity map), widening
    ring by ring when the body outran them, then against the whole BVH; when it meets nothing (a convex
    edge), it scans back and forth about the body's right axis at increasing angles.
    """

    def __init__(self, surface: Surface, rings: int = 2):
        from .topology import vertex_triangles, weld_vertices

        remap, welded = weld_vertices(surface.vertices, 1e-6 * max(surface.extent, 1e-6))
        self._tris = remap[surface.triangles]
        self.welded = (self._tris, welded)  # (T, 3) welded triangles and (W, 3) positions, for other users
        self._offsets, self._tri_ids = vertex_triangles(self._tris, len(welded))
        self._surface = surface
        self.rings = rings
        self._rings: dict[tuple[int, int], np.ndarray] = {}
        a = surface.vertices[surface.triangles[:, 0]]
        # Per triangle: corner a and edges e1, e2 side by side, so the ray test gathers them at once.
        self._corner_edges = np.concatenate([a, surface.vertices[surface.triangles[:, 1]] - a,
                                             surface.vertices[surface.triangles[:, 2]] - a], axis=1)

    def _shell(self, tri: int, ring: int) -> np.ndarray:
        """Triangles sharing a vertex with ring ``ring - 1`` of ``tri`` (ring 0 is ``tri`` itself), cached:
        the map is static. Duplicates are left in (a repeated candidate only repeats the same ray test),
        and ring 2 repeats ring 1 (a ray that missed ring 1 misses those again): cheaper than removing them.
        """
        key = (tri, ring)
        found = self._rings.get(key)
        if found is None:
            off, ids = self._offsets, self._tri_ids
            found = np.array([tri])
            for _ in range(ring):
                found = csr_gather(off, ids, np.unique(self._tris[found]))
            if len(self._rings) > 200_000:
                self._rings.clear()
            self._rings[key] = found
        return found

    def _rays_local(self, cand: np.ndarray, owner: np.ndarray, origins: np.ndarray, directions: np.ndarray,
                    max_dist: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Möller–Trumbore of many rays against their own candidate triangles, in one pass.

        cand : (K,) triangle indices; owner : (K,) which ray (0..count-1) each candidate belongs to, in
        ascending order; origins, directions : (count, 3); max_dist : (count,) metres.
        Returns (index (count,) int, -1 for a miss; distance (count,) metres).
        """
        tri = self._corner_edges[cand]
        a, e1, e2 = tri[:, 0:3], tri[:, 3:6], tri[:, 6:9]
        d = directions[owner]
        p = _cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-15
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        t_vec = origins[owner] - a
        u = np.einsum("ij,ij->i", t_vec, p) * inv
        q = _cross(t_vec, e1)
        v = np.einsum("ij,ij->i", q, d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        good = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9) & (t > 0) & (t <= max_dist[owner])
        index = np.full(count, -1, dtype=np.int64)
        dist = np.full(count, np.inf)
        if not good.any():
            return index, dist
        t = np.where(good, t, np.inf)
        starts = np.searchsorted(owner, np.arange(count))
        present = starts < len(owner)
        present[present] = owner[starts[present]] == np.arange(count)[present]
        best = np.full(count, np.inf)
        best[present] = np.minimum.reduceat(t, starts[present])
        # The first candidate reaching its ray's nearest distance (ties: the ring's order).
        at_best = np.flatnonzero(good & (t == best[owner]))
        rays, first = np.unique(owner[at_best], return_index=True)
        index[rays] = cand[at_best[first]]
        dist[rays] = t[at_best[first]]
        return index, dist

    def sense(self, origin: np.ndarray, up: np.ndarray, right: np.ndarray, tri: int, max_dist: float):
        """Find the polygon under ``origin`` (3,) along −``up`` (3,).

        Returns (Hit, scanned) where ``scanned`` says the scanning ray was needed, or (None, True).
        """
        return self.sense_many(origin[None, :], up[None, :], right[None, :], [tri], [max_dist])[0]

    def sense_many(self, origins: np.ndarray, ups: np.ndarray, rights: np.ndarray, tris, max_dists) -> list:
        """:meth:`sense` for several bodies at once (the ring tests of all of them in one numpy pass).

        origins, ups, rights : (N, 3); tris : N last-known triangle indices (-1: unknown); max_dists : N
        metres. Returns N (Hit or None, scanned) pairs.
        """
        origins = np.asarray(origins, float)
        downs = -np.asarray(ups, float)
        max_dists = np.asarray(max_dists, float)
        count = len(origins)
        out: list = [None] * count
        todo = [k for k in range(count) if tris[k] >= 0]
        for ring in range(1, self.rings + 1):
            if not todo:
                break
            if ring == 1:
                # The triangles around each body's last triangle: one gather from the vertex->triangle map
                # for all bodies (they move onto new triangles all the time: a cache would mostly miss).
                verts = self._tris[np.asarray(tris)[todo]]  # (K, 3)
                counts = (self._offsets[verts + 1] - self._offsets[verts]).sum(axis=1)
                cand = csr_gather(self._offsets, self._tri_ids, verts.ravel())
                owner = np.repeat(np.arange(len(todo)), counts)
            else:
                shells = [self._shell(int(tris[k]), ring) for k in todo]
                cand = np.concatenate(shells)
                owner = np.repeat(np.arange(len(todo)), [len(s) for s in shells])
            index, dist = self._rays_local(cand, owner, origins[todo], downs[todo], max_dists[todo], len(todo))
            found = index >= 0
            rows = np.flatnonzero(found)
            at = np.asarray(todo)[rows]
            normals = self._surface.normals[index[rows]]
            normals *= np.where(np.einsum("ij,ij->i", normals, downs[at]) > 0, -1.0, 1.0)[:, None]  # face up
            points = origins[at] + downs[at] * dist[rows, None]
            for j, (k, i, d) in enumerate(zip(at.tolist(), index[rows].tolist(), dist[rows].tolist(), strict=True)):
                out[k] = (Hit(points[j], normals[j], i, d), False)
            todo = [k for k, f in zip(todo, found.tolist(), strict=True) if not f]
        for k in range(count):
            if out[k] is None:
                out[k] = self._sense_bvh(origins[k], downs[k], rights[k], float(max_dists[k]))
        return out

    def _sense_bvh(self, origin: np.ndarray, down: np.ndarray, right: np.ndarray, max_dist: float):
        """The whole surface's BVH straight down, then the scanning rays about ``right``."""
        hit = self._surface.ray(origin, down, max_dist)
        if hit is not None:
            return hit, False
        for angle in _SCAN_ANGLES:
            for sign in (1.0, -1.0):
                d = _rotate_axis(down, right, sign * angle)
                hit = self._surface.ray(origin, d, max_dist * 1.5)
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
    the current up, as in the paper. The duration grows with the angle to turn, so big turns stay slow.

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
        self.duration = self.base_time * max(1.0, angle / math.radians(45.0))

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
