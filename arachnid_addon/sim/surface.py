"""The surface the spiders walk on: one world-space triangle set, its BVH and the queries on it.

All points, directions and distances are world-space numpy arrays in metres. Surfaces may be open,
one-sided, made of separate touching objects, and contain degenerate triangles (dropped on input).
Which side of a surface counts as "outside" is decided by where the spider is, never by face normals:
returned normals are always turned to face the query point.
"""

from __future__ import annotations

import gc
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree
from mathutils.geometry import intersect_point_tri, intersect_ray_tri


def clamp(x: float, lo: float, hi: float) -> float:
    """``x`` limited to [lo, hi], on Python floats (np.clip costs microseconds per scalar call)."""
    return lo if x < lo else hi if x > hi else float(x)


def _vector(v) -> Vector:
    """``v`` (3,) as a mathutils Vector; a numpy array goes through a list (several times quicker than
    numpy's sequence protocol, and the same single-precision values)."""
    return Vector(v.tolist()) if isinstance(v, np.ndarray) and v.ndim == 1 else Vector(v)


def norm3(v) -> float:
    """Length of a 3-vector (numpy's per-call overhead dominates on 3-vectors in the per-frame path)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return math.sqrt(x * x + y * y + z * z)


class Hit(NamedTuple):
    """A point on the surface: position (3,), unit normal (3,) facing the query, triangle index, distance.

    Numpy arrays from :meth:`Surface.ray` and :meth:`Surface.nearest`; mathutils Vectors from the
    Vector-native :meth:`Surface.cast` and :meth:`Surface.foothold`.
    """

    point: np.ndarray
    normal: np.ndarray
    index: int
    distance: float


def _bvh_from_arrays(vertices: np.ndarray, triangles: np.ndarray) -> BVHTree:
    """A BVH of (V, 3) vertices and (T, 3) triangles. FromPolygons takes Python lists; building a few
    hundred thousand of them triggers the cyclic garbage collector over and over (more than half the
    time of a 100k-triangle surface), and none of them can be part of a cycle, so it is paused meanwhile."""
    paused = gc.isenabled()
    gc.disable()
    try:
        return BVHTree.FromPolygons(vertices.tolist(), triangles.tolist(), all_triangles=True)
    finally:
        if paused:
            gc.enable()


@dataclass(frozen=True)
class SurfaceSettings:
    """Tunables of :class:`Surface`.

    degenerate_rel : a triangle whose doubled area is at most this times its longest edge squared (a height
        under this share of that edge) has no area and is dropped.
    tie_rel : BVH answers this close to a triangle's border, as a share of the triangle's longest edge plus
        its largest coordinate (the BVH's float32 precision there), may be tied with a neighbour's (see
        :class:`TieBreaker`).
    """

    degenerate_rel: float = 1e-12
    tie_rel: float = 1e-6


class TieBreaker:
    """BVH queries whose answers do not depend on which of several exactly tied triangles the BVH returns.

    Blender's BVH returns any one of the triangles tied for a query (all those sharing the vertex a
    nearest-point query lands on, both sides of an edge a ray hits), and which one differs from one
    process to the next. Wherever an answer lies within ``tie_rel`` of its triangle's border (one
    containment test against the triangle shrunk by that much, cached per triangle: interior answers cost
    nothing more), the triangles near the answer are gathered with a range query and the lowest-indexed of
    those tied for it is answered instead: its own point, face normal and distance, computed from that
    triangle alone. Ties between triangles that do not touch (a point exactly midway between a floor and
    a ceiling, coplanar overlapping faces) are not resolved.

    Parameters
    ----------
    vertices : (V, 3) float array, metres.  triangles : (T, 3) int array; BVH polygon ``i`` is ``triangles[i]``.
    bvh : the BVH of exactly those triangles (``find_nearest``, ``ray_cast``, ``find_nearest_range``).
    tie_rel : see :class:`SurfaceSettings`.
    """

    _CACHE = 200_000  # cached shrunk triangles, beyond which the cache starts again

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, bvh, tie_rel: float = 1e-6):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3:
            raise ValueError(f"triangles must have shape (T, 3), got {self.triangles.shape}")
        self.bvh = bvh
        self.tie_rel = float(tie_rel)
        self._inner: dict[int, tuple] = {}

    def _shrunk(self, index: int) -> tuple:
        """(a, b, c, tolerance): triangle ``index`` moved at least ``tolerance`` metres in from every edge."""
        found = self._inner.get(index)
        if found is None:
            # Plain floats: a handful of numbers, where numpy's per-call cost would dominate.
            (ax, ay, az), (bx, by, bz), (cx, cy, cz) = self.vertices[self.triangles[index]].tolist()
            ux, uy, uz, vx, vy, vz = bx - ax, by - ay, bz - az, cx - ax, cy - ay, cz - az
            longest = math.sqrt(max(ux * ux + uy * uy + uz * uz, vx * vx + vy * vy + vz * vz,
                                    (cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2))
            tol = self.tie_rel * (longest + max(abs(ax), abs(ay), abs(az), abs(bx), abs(by), abs(bz), abs(cx),
                                                abs(cy), abs(cz)))
            area2 = math.sqrt((uy * vz - uz * vy) ** 2 + (uz * vx - ux * vz) ** 2 + (ux * vy - uy * vx) ** 2)
            lowest = area2 / max(longest, 1e-300)  # the smallest height
            # Moving each corner a share f toward the centroid moves edge k in by f * h_k / 3.
            f = min(1.0, 3.0 * tol / max(lowest, 1e-300))
            mx, my, mz = (ax + bx + cx) / 3.0, (ay + by + cy) / 3.0, (az + bz + cz) / 3.0
            if len(self._inner) > self._CACHE:
                self._inner.clear()
            found = self._inner[index] = (
                Vector((ax + (mx - ax) * f, ay + (my - ay) * f, az + (mz - az) * f)),
                Vector((bx + (mx - bx) * f, by + (my - by) * f, bz + (mz - bz) * f)),
                Vector((cx + (mx - cx) * f, cy + (my - cy) * f, cz + (mz - cz) * f)), tol)
        return found

    def tolerance(self, index: int) -> float:
        """Metres: how close to triangle ``index``'s border (or to its distance) answers count as tied."""
        return self._shrunk(index)[3]

    def find_nearest(self, point: Vector, distance: float | None = None) -> tuple:
        """``BVHTree.find_nearest``'s (location, face normal, index, distance), or Nones; canonical among ties."""
        found = self.bvh.find_nearest(point) if distance is None else self.bvh.find_nearest(point, distance)
        loc = found[0]
        if loc is None:
            return found
        a, b, c, tol = self._inner.get(found[2]) or self._shrunk(found[2])
        if intersect_point_tri(loc, a, b, c) is not None:
            return found  # well inside its triangle: nothing else touches it there
        near = self.bvh.find_nearest_range(point, found[3] + tol)
        if not near:
            return found
        reach = min(entry[3] for entry in near) + tol
        return min((entry for entry in near if entry[3] <= reach), key=lambda entry: entry[2])

    def ray_cast(self, origin: Vector, direction: Vector, distance: float | None = None) -> tuple:
        """``BVHTree.ray_cast``'s (location, face normal, index, distance), or Nones; canonical among ties
        (the triangles touching the hit whose planes the ray meets at the same distance)."""
        found = self.bvh.ray_cast(origin, direction) if distance is None else \
            self.bvh.ray_cast(origin, direction, distance)
        loc = found[0]
        if loc is None:
            return found
        a, b, c, tol = self._inner.get(found[2]) or self._shrunk(found[2])
        if intersect_point_tri(loc, a, b, c) is not None:
            return found
        best = None
        for _co, normal, index, _dist in self.bvh.find_nearest_range(loc, tol):
            if best is not None and index > best[2]:
                continue
            corners = self.vertices[self.triangles[index]].tolist()
            hit = intersect_ray_tri(Vector(corners[0]), Vector(corners[1]), Vector(corners[2]), direction, origin,
                                    False)
            if hit is None:
                continue
            dist = (hit - origin).length
            if abs(dist - found[3]) <= tol:
                best = (hit, normal, index, dist)
        return found if best is None else best


def canonical_triangles(triangles: np.ndarray) -> np.ndarray:
    """(T, 3) the triangles ``triangles`` (T, 3) in an order that depends only on which triangles they are.

    Each triangle is turned to start at its smallest vertex index (its winding kept), and the triangles are
    sorted. Blender lists a mesh's loop triangles in an order that differs from one process to the next
    (the same triangles, differently ordered and started): the BVH, the normals' rounding and every tie
    broken by triangle index would differ with it.
    """
    triangles = np.asarray(triangles, dtype=np.int64)
    if len(triangles) == 0:
        return triangles.reshape(0, 3)
    start = np.argmin(triangles, axis=1)[:, None]
    turned = np.where(start == 1, triangles[:, [1, 2, 0]], np.where(start == 2, triangles[:, [2, 0, 1]], triangles))
    n = int(turned.max()) + 1
    if n < 2**21 and turned[:, 0].min() >= 0:  # the three indices packed into one key: one sort
        key = (turned[:, 0] * n + turned[:, 1]) * n + turned[:, 2]
        # Stable (a merge sort: quick on a mesh's nearly sorted triangles); rows with equal keys are equal.
        return turned.take(np.argsort(key, kind="stable"), axis=0)
    return turned[np.lexsort((turned[:, 2], turned[:, 1], turned[:, 0]))]


class Surface:
    """Triangles merged from all surface meshes, with a BVH and per-triangle normals.

    Parameters
    ----------
    vertices : (V, 3) float array, world space, metres.
    triangles : (T, 3) int array of vertex indices.
    settings : :class:`SurfaceSettings`, defaults when None.
    bvh : a BVH of ``canonical_triangles(triangles)`` with area, in that order (as ``BVHTree.FromPolygons``);
        built here when None.

    Queries go through :class:`TieBreaker` (``ties``): no answer depends on which of several exactly tied
    triangles the BVH happens to return.

    Attributes
    ----------
    vertices : (V, 3) float64 array.  triangles : (T', 3) int64 array, the triangles with area, in
        :func:`canonical_triangles` order (triangle indices refer to this array, not to the input).
    normals : (T', 3) unit face normals (winding order).  dropped : how many triangles had no area.
    extent : metres, the largest side of the bounding box (informative: no tolerance depends on it).
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, settings: SurfaceSettings | None = None,
                 bvh=None):
        self.settings = settings = settings or SurfaceSettings()
        vertices = np.asarray(vertices, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
        if triangles.ndim != 2 or triangles.shape[1] != 3:
            raise ValueError(f"triangles must have shape (T, 3), got {triangles.shape}")
        if not np.all(np.isfinite(vertices)):
            raise ValueError("vertices contain NaN or infinite coordinates")
        if triangles.size and (triangles.min() < 0 or triangles.max() >= len(vertices)):
            raise ValueError("triangles index vertices that do not exist")
        triangles = canonical_triangles(triangles)
        a, b, c = (vertices.take(triangles[:, k], axis=0) for k in range(3))
        u, v = b - a, c - a
        cross = np.empty_like(u)  # u x v, component by component (np.cross is several times slower)
        cross[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
        cross[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
        cross[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        area2 = np.sqrt(np.einsum("ij,ij->i", cross, cross))
        extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
        w = c - b
        longest2 = np.maximum(np.maximum(np.einsum("ij,ij->i", u, u), np.einsum("ij,ij->i", v, v)),
                              np.einsum("ij,ij->i", w, w))
        # Degenerate relative to the triangle's own size (its height under 1e-12 of its longest edge), never
        # the scene's: a far-away object must not make a finely modelled floor count as dust.
        keep = area2 > self.settings.degenerate_rel * longest2
        self.dropped = int((~keep).sum())
        self.vertices = vertices
        self.triangles = triangles[keep]
        if len(self.triangles) == 0:
            raise ValueError("the surface has no triangles with area")
        self.normals = cross[keep] / area2[keep, None]
        self.extent = extent
        self.bvh = _bvh_from_arrays(vertices, self.triangles) if bvh is None else bvh
        self.ties = TieBreaker(vertices, self.triangles, self.bvh, settings.tie_rel)
        self.ray_count = 0

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def _hit(self, found, origin: Vector) -> Hit | None:
        loc, face, index, dist = found
        if loc is None:
            return None
        n = self.normals[index]
        if (origin - loc).dot(face) < 0.0:  # the BVH's face normal: the same plane as ``n``
            n = -n
        return Hit(np.array(loc), n, index, dist)

    def ray(self, origin, direction, distance: float) -> Hit | None:
        """First hit of the ray from ``origin`` (3,) along unit ``direction`` (3,) within ``distance`` metres.

        ``origin`` and ``direction`` may be numpy arrays or mathutils Vectors.
        """
        self.ray_count += 1
        origin = _vector(origin)
        loc, face, index, dist = self.ties.ray_cast(origin, _vector(direction), distance)
        if loc is None:
            return None
        n = self.normals[index]
        return Hit(np.array(loc), -n if (origin - loc).dot(face) < 0.0 else n, index, dist)

    def nearest(self, point, distance: float | None = None) -> Hit | None:
        """Nearest surface point to ``point`` (3,), within ``distance`` metres if given."""
        self.ray_count += 1
        point = _vector(point)
        loc, face, index, dist = self.ties.find_nearest(point, distance)
        if loc is None:
            return None
        n = self.normals[index]
        return Hit(np.array(loc), -n if (point - loc).dot(face) < 0.0 else n, index, dist)

    def cast(self, origin: Vector, direction: Vector, distance: float) -> Hit | None:
        """:meth:`ray` on mathutils Vectors, for the per-leg hot paths: the Hit's point and normal are
        Vectors too (the normal is the BVH's single-precision face normal, turned to face ``origin``)."""
        self.ray_count += 1
        loc, face, index, dist = self.ties.ray_cast(origin, direction, distance)
        if loc is None:
            return None
        return Hit(loc, face if (origin - loc).dot(face) >= 0.0 else -face, index, dist)

    def foothold(self, point, up, reach: float) -> Hit | None:
        """The surface point under or over ``point`` along the unit ``up`` (3,), as the paper's ±up ray casts.

        Casts from ``point + up * reach`` downward, and from ``point`` upward (for a point that ended up
        under the terrain), and keeps the hit nearest to ``point``; None when both miss. Vectors in, and a
        Hit of Vectors out (see :meth:`cast`).
        """
        point, up = _vector(point), _vector(up)
        down = self.cast(point + up * reach, -up, 2.0 * reach)
        if down is not None:
            return down
        return self.cast(point, up, reach)
