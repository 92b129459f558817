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
from mathutils.geometry import intersect_point_line, intersect_point_tri, intersect_ray_tri
from mathutils.kdtree import KDTree


def clamp(x: float, lo: float, hi: float) -> float:
    """``x`` limited to [lo, hi], on Python floats (np.clip costs microseconds per scalar call)."""
    return lo if x < lo else hi if x > hi else float(x)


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
        a, b, c, tol = self._shrunk(found[2])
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
        a, b, c, tol = self._shrunk(found[2])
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
    start = np.argmin(triangles, axis=1)
    turned = triangles[np.arange(len(triangles))[:, None], (start[:, None] + np.arange(3)) % 3]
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
        a, b, c = (vertices[triangles[:, k]] for k in range(3))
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
        origin = Vector(origin)
        return self._hit(self.ties.ray_cast(origin, Vector(direction), distance), origin)

    def nearest(self, point, distance: float | None = None) -> Hit | None:
        """Nearest surface point to ``point`` (3,), within ``distance`` metres if given."""
        self.ray_count += 1
        point = Vector(point)
        return self._hit(self.ties.find_nearest(point, distance), point)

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
        point, up = Vector(point), Vector(up)
        down = self.cast(point + up * reach, -up, 2.0 * reach)
        if down is not None:
            return down
        return self.cast(point, up, reach)


@dataclass(frozen=True)
class BorderSettings:
    """Tunables of :class:`Borders`.

    pieces_per_edge_max : a border edge is cut into at most this many pieces, however long it is, so the
        index holds at most this many pieces per edge whatever the spider's size.
    """

    pieces_per_edge_max: int = 16


class Borders:
    """Nearest-point queries on a set of segments (a surface's open borders) within a search radius.

    Each segment is cut into pieces of about ``piece_length`` metres, at most
    ``settings.pieces_per_edge_max`` of them (so the index grows with the number of segments, never with
    their length measured in pieces). Pieces are grouped by length, within a factor of two; each group is a
    KD-tree of piece midpoints searched at the query radius plus the group's longest half piece, and the
    candidates' exact point-to-segment distances decide. Answers do not depend on the piece length.

    Parameters
    ----------
    starts, ends : (E, 3) float arrays, the segments' end points, metres.
    piece_length : metres, > 0: the length pieces are cut to where the per-edge limit allows (best
        about the query radius: fewer candidates per query).
    settings : :class:`BorderSettings`, defaults when None.
    """

    def __init__(self, starts: np.ndarray, ends: np.ndarray, piece_length: float,
                 settings: BorderSettings | None = None):
        settings = settings or BorderSettings()
        starts = np.asarray(starts, dtype=np.float64)
        ends = np.asarray(ends, dtype=np.float64)
        if starts.ndim != 2 or starts.shape[1] != 3 or ends.shape != starts.shape:
            raise ValueError(f"starts and ends must both have shape (E, 3), got {starts.shape} and {ends.shape}")
        piece_length = float(piece_length)
        if not piece_length > 0.0 or not math.isfinite(piece_length):
            raise ValueError(f"piece_length must be a finite length > 0 metres, got {piece_length}")
        lengths = np.linalg.norm(ends - starts, axis=1)
        count = np.clip(np.ceil(lengths / piece_length), 1, settings.pieces_per_edge_max).astype(np.int64)
        edge = np.repeat(np.arange(len(lengths)), count)
        rank = np.arange(len(edge)) - np.repeat(np.cumsum(count) - count, count)
        step = (ends - starts)[edge] / count[edge, None]
        a = starts[edge] + step * rank[:, None]
        b = np.where((rank == count[edge] - 1)[:, None], ends[edge], a + step)
        half = 0.5 * lengths[edge] / count[edge]
        group = np.maximum(0, np.ceil(np.log2(np.maximum(2.0 * half, 1e-300) / piece_length))).astype(np.int64)
        self.n_pieces = len(edge)
        # Per length group: KD-tree of midpoints, longest half piece, piece starts, ends and piece numbers.
        self._groups = []
        for g in np.unique(group).tolist():
            ids = np.flatnonzero(group == g)
            tree = KDTree(len(ids))
            for i, p in enumerate(((a[ids] + b[ids]) / 2.0).tolist()):
                tree.insert(p, i)
            tree.balance()
            self._groups.append((tree, float(half[ids].max()), [Vector(p) for p in a[ids].tolist()],
                                 [Vector(p) for p in b[ids].tolist()], ids.tolist()))

    def nearest(self, point, radius: float) -> tuple[Vector, float] | None:
        """The point (3,) of the segments nearest ``point`` (3,) and its distance, if within ``radius`` metres.

        Among points at exactly the same distance, the one on the first piece (in segment order) wins.
        """
        point = Vector(point)
        best, best_d, best_id = None, float(radius), -1
        for tree, half, starts, ends, ids in self._groups:
            for _co, i, _dist in tree.find_range(point, radius + half):
                a, b = starts[i], ends[i]
                closest, t = intersect_point_line(point, a, b)
                if t <= 0.0:
                    closest = a
                elif t >= 1.0:
                    closest = b
                d = (point - closest).length
                if d < best_d or (d == best_d and (best is None or ids[i] < best_id)):
                    best, best_d, best_id = closest, d, ids[i]
        return None if best is None else (best.copy(), best_d)


@dataclass
class Walker:
    """A point kept at ``radius`` from the surface while it travels over it (the surface-following probe).

    It clips at walls ahead (the walker turns up a concave corner) and wraps over convex edges (it rolls
    around them), carrying its direction of travel with it; the paper's proposed fix (section 5.1).

    Attributes
    ----------
    center : mathutils.Vector (3,), position at ``radius`` from the surface, metres.
    normal : mathutils.Vector (3,), unit direction from the nearest surface point to ``center``.
    radius : metres.

    Vectors are mathutils', the BVH's own type (single precision): much cheaper than numpy for single
    3-vectors, and this runs for the body every step and for every foothold probe.
    """

    center: Vector
    normal: Vector
    radius: float

    @classmethod
    def drop(cls, surface: Surface, point, radius: float, up_hint=None) -> Walker:
        """Place a walker on the surface point nearest ``point`` (3,), on the side ``point`` is on."""
        point = Vector(point)
        hit = surface.nearest(point)
        n = Vector(hit.normal)
        offset = point - Vector(hit.point)
        dist = offset.length
        if dist > 0.05 * radius:  # clearly off the surface (the BVH works in single precision)
            n = offset / dist
        elif up_hint is not None and n.dot(Vector(up_hint)) < 0:
            n = -n
        w = cls(Vector(hit.point) + n * radius, n, radius)
        w.settle(surface)
        return w

    @property
    def ground(self) -> Vector:
        """(3,) the surface point under the walker."""
        return self.center - self.normal * self.radius

    def settle(self, surface: Surface, iterations: int = 4) -> None:
        """Re-project to exactly ``radius`` from the surface (a concave corner may need a few rounds)."""
        radius = self.radius
        for _ in range(iterations):
            surface.ray_count += 1
            loc, face, index, dist = surface.ties.find_nearest(self.center, 2.0 * radius)
            if loc is None:
                return
            offset = self.center - loc
            face = Vector(surface.normals[index])
            if offset.dot(face) < 0.0:
                face = -face  # facing the walker
            n = offset / dist if dist > 1e-12 else face
            if n.dot(self.normal) < -0.5 and dist < 0.5 * radius:
                n = face if face.dot(self.normal) > 0 else -face
            self.normal = n
            self.center = loc + n * radius
            if abs(dist - radius) < 1e-6 * radius:
                return

    def glide(self, surface: Surface, direction, distance: float, flat_cos: float) -> bool:
        """Travel ``distance`` metres along ``direction`` (3,) in one straight step when the way is open
        and flat: no surface in the way, and the surface at the end at the walker's radius and within
        ``acos(flat_cos)`` of the walker's normal. Returns whether it did (otherwise nothing changes).

        On open ground this is what :meth:`advance` would do, for two BVH queries instead of two a step.
        """
        n = self.normal
        d = Vector(direction)
        d -= d.dot(n) * n
        norm = d.length
        if norm < 1e-12 or distance <= 0:
            return False
        d /= norm
        radius = self.radius
        surface.ray_count += 2
        if surface.bvh.ray_cast(self.center, d, distance + 1e-3 * radius)[0] is not None:
            return False  # (only whether it hits: which triangle does not matter)
        target = self.center + d * distance
        loc, _normal, _index, dist = surface.ties.find_nearest(target, 2.0 * radius + distance)
        if loc is None or abs(dist - radius) > 0.2 * radius:
            return False
        new_n = (target - loc) / dist
        if new_n.dot(n) < flat_cos:
            return False
        self.center = loc + new_n * radius
        self.normal = new_n
        return True

    def advance(self, surface: Surface, direction, distance: float,
                max_step: float | None = None, max_roll: float | None = None) -> Vector:
        """Travel ``distance`` metres along the surface, starting along ``direction`` (3,).

        ``max_roll`` (radians), if given, stops the walker where it has rolled that far forward over a
        convex edge (its normal tipped toward the travel direction): a foot should not be placed around
        a corner the leg cannot reach around.
        Returns the direction of travel at the end (unit Vector, in the tangent plane), carried over edges.
        """
        n = self.normal
        d = Vector(direction)
        d -= d.dot(n) * n
        norm = d.length
        if norm < 1e-12 or distance <= 0:
            return d / norm if norm > 1e-12 else d
        d /= norm
        radius = self.radius
        step_len = max_step or 0.5 * radius
        remaining = float(distance)
        n0, d0 = n, d.copy()
        sin_roll = math.sin(max_roll) if max_roll is not None else 2.0
        cos_roll = math.cos(max_roll) if max_roll is not None else -2.0
        center = self.center
        ray_cast, find_nearest = surface.ties.ray_cast, surface.ties.find_nearest
        normals = surface.normals
        while remaining > 1e-12:
            step = min(step_len, remaining)
            remaining -= step
            surface.ray_count += 2
            wall = ray_cast(center, d, step + 1e-3 * radius)[0]
            if wall is not None:
                # Something is in the way: stop just short of it; the re-projection turns us onto it.
                target = center + d * max((wall - center).length - 0.02 * radius, 0.0)
            else:
                target = center + d * step
            loc, _normal, index, dist = find_nearest(target, 2.0 * radius + step)
            if loc is None:
                loc, _normal, index, dist = find_nearest(target)
            offset = target - loc
            new_n = offset / dist if dist > 1e-9 * radius else Vector(normals[index])
            if new_n.dot(n) < -0.2:
                face = Vector(normals[index])
                new_n = face if face.dot(n) > 0 else -face
            if new_n.dot(d0) > sin_roll and new_n.dot(n0) < cos_roll:
                break
            center = loc + new_n * radius
            if new_n.dot(n) < 1.0 - 1e-12:
                d = n.rotation_difference(new_n) @ d
            n = new_n
            d -= d.dot(n) * n
            dn = d.length
            if dn < 1e-9:
                break
            d /= dn
        self.center = center
        self.normal = n
        return d
