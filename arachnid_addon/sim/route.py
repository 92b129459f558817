# SPDX-License-Identifier: GPL-3.0-or-later
"""Shortest routes over the surface: a graph on the mesh (built by ``route_build``) and A* on it (a route is
followed with ``path_follow``).

The route graph's nodes are the welded mesh vertices, the centroids of triangles with area, Steiner
points spaced along long edges (so routes over coarse meshes cross edges where they should, not only at
corners), and bridge points where one separate object comes within ``reach`` of another (a box standing
on a floor shares no vertex with it). Edges run along triangle edges, from each centroid to its
triangle's corners, across each triangle between the Steiner points of its sides, and from each bridge
point to the vertex it serves and to the nodes of the triangle it lies on; weights are Euclidean lengths
in metres. Every edge but a bridge's jump lies on the surface. All points are world-space numpy arrays in
metres.

The graph knows surfaces, not solids: a surface hidden inside another object (terrain running through a
box) is as walkable as any other.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from .surface import TieBreaker
from .topology import (
    WeldSettings,
    check_point,
    csr_gather,
)

__all__ = ["RouteGraph", "RouteSettings"]


@dataclass(frozen=True)
class RouteSettings:
    """Tunable numbers of the route graph; lengths relative to the scene are fractions of its size.

    Attributes
    ----------
    weld : how close vertices are welded, judged at each vertex from its own coordinates and edges
        (:class:`topology.WeldSettings`).
    area_epsilon_rel : triangles whose doubled area is below this times their longest edge squared are
        degenerate: they get no centroid node.
    per_component_trees_max : up to this many separate objects, bridges are found with one BVH per
        object; with more, with range queries on the whole-surface BVH filtered by object.
    bridge_band : each bridge point is linked to this many neighbours among the bridge points on its
        triangle (all of them when there are fewer).
    surface_tolerance_rel : a point is on the surface within this fraction of its own largest coordinate
        plus the median edge length (the BVH stores float32: its precision goes with the coordinates).
    smooth_step_rel : shortcut segments are sampled this fraction of the median edge length apart.
    smooth_samples_max : shortcuts needing more samples than this are not tried.
    steiner_spacing_rel : edges longer than this fraction of the bounding-box diagonal of their connected
        piece of the mesh get evenly spaced extra nodes (Steiner points), linked across each triangle, so
        that routes over coarse meshes (a room of 12 triangles) cross edges where they should and not only
        at corners.
    steiner_per_edge_max : at most this many Steiner points on one edge.
    steiner_budget : at most this many Steiner points in all; the spacing widens to fit.
    """

    weld: WeldSettings = field(default_factory=WeldSettings)
    area_epsilon_rel: float = 1e-12
    per_component_trees_max: int = 64
    bridge_band: int = 8
    surface_tolerance_rel: float = 1e-6
    smooth_step_rel: float = 0.5
    smooth_samples_max: int = 64
    steiner_spacing_rel: float = 0.02
    steiner_per_edge_max: int = 8
    steiner_budget: int = 50_000



class RouteGraph:
    """The route graph of a triangle mesh, stored as CSR numpy arrays, and A* queries on it.

    Build it with :meth:`build`. Node ``i`` is at ``positions[i]``: welded vertices come first
    (``0 .. n_vertices - 1``), then one centroid per triangle (``n_vertices + t``; isolated for degenerate
    triangles), then the Steiner points, then the bridge points. The neighbours of node ``i`` are
    ``indices[indptr[i]:indptr[i + 1]]`` at distances ``weights[...]`` (metres).

    Attributes
    ----------
    positions : (N, 3) float array, metres.
    indptr : (N + 1,) int64 array; indices : (E,) int32 or int64 array; weights : (E,) float array, metres.
    n_vertices, n_triangles, n_steiner, n_bridges : node counts of each kind.
    vertex_remap : (V,) int64 array, the welded vertex (node) of each input vertex.
    triangles : (T, 3) int64 array of the welded vertex of each triangle corner.
    node_component : (N,) int64 array; two nodes are joined by some route iff their entries are equal.
    bridge_triangle : (B,) int64 array, the triangle each bridge point lies on.
    bridge_source : (B,) int64 array, the welded vertex (of another object) each bridge point serves.
    bvh : the whole-surface BVH the graph was built with.
    reach : metres, the widest gap between separate pieces that the graph's bridges jump.
    """

    def __init__(self) -> None:  # filled in by build()
        self.positions = np.zeros((0, 3))
        self.indptr = np.zeros(1, dtype=np.int64)
        self.indices = np.zeros(0, dtype=np.int32)
        self.weights = np.zeros(0)
        self.n_vertices = self.n_triangles = self.n_steiner = self.n_bridges = 0
        self.vertex_remap = np.zeros(0, dtype=np.int64)
        self.triangles = np.zeros((0, 3), dtype=np.int64)
        self.node_component = np.zeros(0, dtype=np.int64)
        self.bridge_triangle = np.zeros(0, dtype=np.int64)
        self.bridge_source = np.zeros(0, dtype=np.int64)
        self.bvh: BVHTree | None = None
        self._ties: TieBreaker | None = None
        self.reach = 0.0
        self.settings = RouteSettings()
        self._centroid_ok = np.zeros(0, dtype=bool)
        self._bridge_offsets = np.zeros(1, dtype=np.int64)
        self._tri_edge = np.zeros((0, 3), dtype=np.int64)
        self._steiner_offsets = np.zeros(1, dtype=np.int64)
        self._steiner_base = 0
        self._bridge_nodes = np.zeros(0, dtype=np.int64)
        self._edge_scale = 0.0
        self._smooth_step = 0.0

    # ------------------------------------------------------------------ building

    @classmethod
    def build(cls, vertices: np.ndarray, tris: np.ndarray, bvh: BVHTree | None = None, reach: float = 0.0,
              *, settings: RouteSettings | None = None) -> RouteGraph:
        """Build the route graph of a mesh (see :func:`.route_build.build_route_graph`)."""
        from .route_build import build_route_graph  # local import: route_build builds this class

        return build_route_graph(vertices, tris, bvh, reach, settings=settings)

    # ------------------------------------------------------------------ queries

    def nearest(self, point: np.ndarray) -> tuple[np.ndarray, int] | None:
        """The surface point (3,) nearest ``point`` (3,) and its triangle index; None on an empty surface."""
        point = check_point(point, "point")
        if self.n_triangles == 0:
            return None
        loc, _normal, index, _dist = self._ties.find_nearest(Vector(point))
        if loc is None:
            return None
        if not 0 <= index < self.n_triangles:
            raise ValueError(f"the BVH returned triangle {index}, but the graph has {self.n_triangles}: "
                             "build it from the same triangles")
        return np.array(loc, dtype=np.float64), int(index)

    def triangle_nodes(self, tri: int) -> np.ndarray:
        """The nodes lying on triangle ``tri``: corners, centroid, Steiner points on its edges, bridge points."""
        corners = np.unique(self.triangles[tri])
        centroid = [self.n_vertices + tri] if self._centroid_ok[tri] else []
        bridges = self._bridge_nodes[self._bridge_offsets[tri]:self._bridge_offsets[tri + 1]]
        edges = self._tri_edge[tri]
        steiner = self._steiner_base + csr_gather(self._steiner_offsets, np.arange(self._steiner_offsets[-1]),
                                                  edges[edges >= 0])
        return np.concatenate([corners, np.asarray(centroid, dtype=np.int64), steiner, bridges])

    def path(self, start: np.ndarray, goal: np.ndarray, smooth: bool = True) -> np.ndarray | None:
        """The shortest route over the surface from near ``start`` (3,) to near ``goal`` (3,).

        The route runs from the surface point nearest ``start`` to the surface point nearest ``goal`` (both
        included exactly) through graph nodes, found by A* with the straight-line distance to the goal
        as heuristic. With ``smooth``, points are then dropped wherever the straight segment that replaces
        them stays on the surface (sampled at ``smooth_step_rel`` of the median edge length), which
        straightens the zig-zag of the graph across flat regions; the remaining points are all points of
        the unsmoothed route.

        Returns
        -------
        (K, 3) float polyline, metres, ``K >= 2``; None when the goal cannot be reached (separate objects
        farther apart than ``reach``) or the surface is empty.
        """
        start = check_point(start, "start")
        goal = check_point(goal, "goal")
        found_start, found_goal = self.nearest(start), self.nearest(goal)
        if found_start is None or found_goal is None:
            return None
        (s_point, s_tri), (g_point, g_tri) = found_start, found_goal
        if s_tri == g_tri:  # a triangle is flat: the straight segment is the route
            return np.stack([s_point, g_point])
        s_nodes, g_nodes = self.triangle_nodes(s_tri), self.triangle_nodes(g_tri)
        if not np.intersect1d(self.node_component[s_nodes], self.node_component[g_nodes]).size:
            return None
        nodes = self._astar(s_point, s_nodes, g_point, g_nodes)
        if nodes is None:
            return None
        polyline = np.concatenate([s_point[None], self.positions[nodes], g_point[None]])
        polyline = _drop_repeats(polyline, 1e-3 * self._tolerance(polyline))
        if smooth and len(polyline) > 2:
            polyline = self._smooth(polyline)
        return polyline

    # ------------------------------------------------------------------ internals

    def _astar(self, s_point: np.ndarray, s_nodes: np.ndarray, g_point: np.ndarray,
               g_nodes: np.ndarray) -> list[int] | None:
        """Node sequence of the shortest route from ``s_point`` via ``s_nodes`` to ``g_point`` via ``g_nodes``."""
        positions = self.positions
        heuristic = memoryview(np.sqrt(((positions - g_point) ** 2).sum(axis=1)))
        indptr = memoryview(self.indptr)
        indices = memoryview(np.ascontiguousarray(self.indices))
        weights = memoryview(np.ascontiguousarray(self.weights))
        goal_links = dict(zip(g_nodes.tolist(), np.linalg.norm(positions[g_nodes] - g_point, axis=1).tolist(),
                              strict=True))
        start_cost = np.linalg.norm(positions[s_nodes] - s_point, axis=1).tolist()
        goal, origin, inf = len(positions), -2, math.inf  # the goal point is one extra node
        best = [inf] * (goal + 1)
        came = [origin] * (goal + 1)
        heap: list[tuple[float, float, int]] = []
        push, pop = heapq.heappush, heapq.heappop
        for node, cost in zip(s_nodes.tolist(), start_cost, strict=True):
            if cost < best[node]:
                best[node] = cost
                push(heap, (cost + heuristic[node], cost, node))
        while heap:
            _, cost, node = pop(heap)
            if node == goal:
                break
            if cost > best[node]:
                continue  # a stale entry: the node was reached more cheaply since
            last = goal_links.get(node)
            if last is not None and cost + last < best[goal]:
                best[goal], came[goal] = cost + last, node
                push(heap, (cost + last, cost + last, goal))
            lo, hi = indptr[node], indptr[node + 1]
            for nxt, length in zip(indices[lo:hi], weights[lo:hi], strict=False):
                new = cost + length
                if new < best[nxt]:
                    best[nxt] = new
                    came[nxt] = node
                    push(heap, (new + heuristic[nxt], new, nxt))
        else:
            return None
        nodes = []
        node = came[goal]
        while node != origin:
            nodes.append(node)
            node = came[node]
        nodes.reverse()
        return nodes

    def _tolerances(self, points: np.ndarray) -> np.ndarray:
        """(K,) metres: how far from the surface each of ``points`` (K, 3) may be and still count as on it,
        from its own coordinates (the BVH's float32 precision there) and the mesh's median edge length."""
        return self.settings.surface_tolerance_rel * (np.abs(points).max(axis=1) + self._edge_scale)

    def _tolerance(self, points: np.ndarray) -> float:
        """The largest of :meth:`_tolerances` for ``points`` (K, 3), metres."""
        return float(self._tolerances(points).max())

    def _segment_on_surface(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the straight segment ``a``–``b`` stays on the surface, tested at sample points."""
        length = float(np.linalg.norm(b - a))
        if self._smooth_step <= 0.0:
            return False
        n = max(2, math.ceil(length / self._smooth_step))
        if n > self.settings.smooth_samples_max:
            return False
        find, tol = self.bvh.find_nearest, self._tolerance(np.stack([a, b]))
        samples = (a + (b - a) * (np.arange(1, n) / n)[:, None]).tolist()
        return all(find(p, tol)[0] is not None for p in samples)

    def _smooth(self, polyline: np.ndarray) -> np.ndarray:
        """Drop the points of ``polyline`` (K, 3) that a straight on-surface segment can replace (greedy).

        Segments of the route that leave the surface (bridges over gaps) are kept as they are: no
        shortcut spans them, however coarse the sampling.
        """
        find = self.bvh.find_nearest
        midpoints = (polyline[1:] + polyline[:-1]) / 2.0
        grounded = [find(p, tol)[0] is not None
                    for p, tol in zip(midpoints.tolist(), self._tolerances(midpoints).tolist(), strict=True)]
        keep = [0]
        i, last = 0, len(polyline) - 1
        while i < last:
            j = i + 1
            if grounded[i]:
                while j < last and grounded[j] and self._segment_on_surface(polyline[i], polyline[j + 1]):
                    j += 1
            keep.append(j)
            i = j
        return polyline[keep]


def _drop_repeats(polyline: np.ndarray, eps: float) -> np.ndarray:
    """``polyline`` (K, 3) without interior points within ``eps`` of their predecessor or of the end."""
    step = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    keep = np.concatenate([[True], step > eps])
    keep[-1] = True
    polyline = polyline[keep]
    if len(polyline) > 2 and np.linalg.norm(polyline[-1] - polyline[-2]) <= eps:
        polyline = np.delete(polyline, -2, axis=0)
    return polyline
