# SPDX-License-Identifier: GPL-3.0-or-later
"""Shortest routes over the surface: a graph on the mesh, A* on it, and a follower that tracks progress.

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
    check_points,
    connected_components,
    csr_gather,
    union_find,
    weld_tolerances,
    weld_vertices,
)

__all__ = ["PathFollower", "RouteGraph", "RouteSettings"]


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



def _check_point(point, name: str) -> np.ndarray:
    point = np.asarray(point, dtype=np.float64)
    if point.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {point.shape}")
    if not np.all(np.isfinite(point)):
        raise ValueError(f"{name} has NaN or infinite coordinates")
    return point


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
        """Build the route graph of a mesh.

        Parameters
        ----------
        vertices : (V, 3) float array, world space, metres.
        tris : (T, 3) int array of vertex indices (unwelded: seams and separate objects are welded here).
        bvh : BVH of exactly these triangles, polygon ``i`` being ``tris[i]`` (as
            ``BVHTree.FromPolygons(vertices, tris)``); built here when None.
        reach : metres; a vertex of one connected piece of the mesh is bridged to the nearest point of
            another piece within this distance. 0 disables bridges.
        settings : tunables, :class:`RouteSettings` defaults when None.

        Returns
        -------
        The graph.
        """
        settings = settings or RouteSettings()
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
        if not np.all(np.isfinite(vertices)):
            raise ValueError("vertices contain NaN or infinite coordinates")
        tris = np.asarray(tris)
        if tris.ndim != 2 or tris.shape[1] != 3:
            raise ValueError(f"tris must have shape (T, 3), got {tris.shape}")
        if tris.size and not np.issubdtype(tris.dtype, np.integer):
            raise ValueError(f"tris must hold integer vertex indices, got dtype {tris.dtype}")
        tris = tris.astype(np.int64, copy=False)
        if tris.size and (tris.min() < 0 or tris.max() >= len(vertices)):
            raise ValueError(f"tris index vertices outside [0, {len(vertices)})")
        reach = float(reach)
        if not np.isfinite(reach) or reach < 0.0:
            raise ValueError(f"reach must be a finite distance >= 0, got {reach}")

        graph = cls()
        graph.settings = settings
        graph.reach = reach
        if bvh is None:
            bvh = BVHTree.FromPolygons(vertices.tolist(), tris.tolist(), all_triangles=True)
        graph.bvh = bvh
        graph._ties = TieBreaker(vertices, tris, bvh)  # the start and goal triangles, whichever tie the BVH picks

        remap, welded = weld_vertices(vertices, weld_tolerances(vertices, tris, settings.weld))
        wt = remap[tris] if len(tris) else np.zeros((0, 3), dtype=np.int64)
        n_w, n_t = len(welded), len(tris)
        graph.vertex_remap, graph.triangles = remap, wt
        graph.n_vertices, graph.n_triangles = n_w, n_t

        # Triangle edges, each once.
        corners = [vertices[tris[:, k]] for k in range(3)]
        double_area = np.linalg.norm(np.cross(corners[1] - corners[0], corners[2] - corners[0]), axis=1)
        longest = np.max([np.linalg.norm(corners[k] - corners[k - 1], axis=1) for k in range(3)], axis=0) \
            if len(tris) else np.zeros(0)
        ok = double_area > settings.area_epsilon_rel * longest**2
        ok &= (wt[:, 0] != wt[:, 1]) & (wt[:, 1] != wt[:, 2]) & (wt[:, 2] != wt[:, 0])
        graph._centroid_ok = ok
        pairs = np.concatenate([wt[:, [0, 1]], wt[:, [1, 2]], wt[:, [2, 0]]])
        lo, hi = pairs.min(axis=1), pairs.max(axis=1)
        keys = np.unique((lo * n_w + hi)[lo != hi])
        edge_u, edge_v = keys // max(n_w, 1), keys % max(n_w, 1)
        lengths = np.linalg.norm(welded[edge_u] - welded[edge_v], axis=1)
        median_edge = float(np.median(lengths)) if len(lengths) else 0.0
        graph._smooth_step = settings.smooth_step_rel * median_edge
        graph._edge_scale = median_edge
        labels, _ = connected_components(wt, n_w)

        # Steiner points along long edges, chained along them and linked across their triangles.
        tri_edge = _triangle_edges(wt, keys, n_w)
        s_count, s_offsets, s_pos = _steiner_points(welded, edge_u, edge_v, lengths, labels, settings)
        s_base = n_w + n_t
        su, sv = _steiner_links(wt, tri_edge, edge_u, edge_v, s_count, s_offsets, s_base, ok, n_w)
        graph._tri_edge, graph._steiner_offsets, graph._steiner_base = tri_edge, s_offsets, s_base
        graph.n_steiner = len(s_pos)

        # Centroids, linked to their corners.
        centroids = (corners[0] + corners[1] + corners[2]) / 3.0
        good = np.flatnonzero(ok)
        cu = np.repeat(n_w + good, 3)
        cv = wt[good].ravel()
        cw = np.linalg.norm(centroids[good].repeat(3, axis=0) - welded[cv], axis=1)

        # Bridges between separate pieces.
        b_src, b_pos, b_tri = _find_bridges(vertices, tris, wt, welded, labels, bvh, reach, settings)
        if len(s_pos):
            # Steiner points bridge too: a box's long bottom edge touches the floor all along, not only at
            # its corners, so a route can climb its side anywhere.
            s_labels = labels[edge_u[np.repeat(np.arange(len(s_count)), s_count)]]
            sb_src, sb_pos, sb_tri = _find_bridges(vertices, tris, wt, welded, labels, bvh, reach, settings,
                                                   points=s_pos, point_labels=s_labels)
            b_src = np.concatenate([b_src, s_base + sb_src])
            b_pos = np.concatenate([b_pos, sb_pos])
            b_tri = np.concatenate([b_tri, sb_tri])
        n_b = len(b_src)
        graph.n_bridges = n_b
        graph.bridge_source, graph.bridge_triangle = b_src, b_tri
        b_nodes = s_base + len(s_pos) + np.arange(n_b, dtype=np.int64)
        bu, bv = _bridge_links(b_nodes, b_src, b_pos, b_tri, welded, wt, ok, n_w, tri_edge, s_offsets, s_base,
                               settings)

        positions = np.concatenate([welded, centroids, s_pos, b_pos])
        u = np.concatenate([edge_u, cu, su, bu]).astype(np.int64)
        v = np.concatenate([edge_v, cv, sv, bv]).astype(np.int64)
        w = np.concatenate([lengths, cw, np.linalg.norm(positions[su] - positions[sv], axis=1),
                            np.linalg.norm(positions[bu] - positions[bv], axis=1)])
        graph.positions = positions
        graph.indptr, graph.indices, graph.weights = _csr(len(positions), u, v, w)
        graph.node_component = union_find(len(positions), u, v)

        order = np.argsort(b_tri, kind="stable")
        graph._bridge_nodes = b_nodes[order]
        graph._bridge_offsets = np.zeros(n_t + 1, dtype=np.int64)
        np.cumsum(np.bincount(b_tri, minlength=n_t), out=graph._bridge_offsets[1:])
        return graph

    # ------------------------------------------------------------------ queries

    def nearest(self, point: np.ndarray) -> tuple[np.ndarray, int] | None:
        """The surface point (3,) nearest ``point`` (3,) and its triangle index; None on an empty surface."""
        point = _check_point(point, "point")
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
        start = _check_point(start, "start")
        goal = _check_point(goal, "goal")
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


def _csr(n: int, u: np.ndarray, v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Symmetric CSR adjacency (indptr (n+1,), indices (2E,), weights (2E,)) of undirected edges u–v, w."""
    src = np.concatenate([u, v])
    dst = np.concatenate([v, u])
    order = np.argsort(src, kind="stable")
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    dtype = np.int32 if n < 2**31 else np.int64
    return indptr, dst[order].astype(dtype), np.concatenate([w, w])[order].astype(np.float64)


def _find_bridges(vertices, tris, wt, welded, labels, bvh, reach, settings, points=None, point_labels=None):
    """Bridge points: for each welded vertex on a triangle (or each of ``points`` (P, 3), in the pieces
    ``point_labels`` (P,)), the nearest point on another piece within reach.

    Returns (source index into the vertices or points (B,), position (B, 3), triangle (B,)).
    """
    empty = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
    if reach <= 0.0 or len(tris) == 0:
        return empty
    tri_comp = labels[wt[:, 0]]
    comps = np.unique(tri_comp)
    if len(comps) < 2:
        return empty
    if points is None:
        points, point_labels = welded, labels
        on_tri = np.zeros(len(welded), dtype=bool)
        on_tri[wt.ravel()] = True
    else:
        on_tri = np.ones(len(points), dtype=bool)
    best_d = np.full(len(points), np.inf)
    best_pos = np.zeros((len(points), 3))
    best_tri = np.full(len(points), -1, dtype=np.int64)

    if len(comps) <= settings.per_component_trees_max:
        corners = vertices[tris]
        tri_low, tri_high = corners.min(axis=1), corners.max(axis=1)
        for comp in comps.tolist():
            tri_ids = np.flatnonzero(tri_comp == comp)
            low, high = tri_low[tri_ids].min(axis=0) - reach, tri_high[tri_ids].max(axis=0) + reach
            cand = np.flatnonzero(on_tri & (point_labels != comp) & np.all((points >= low) & (points <= high), axis=1))
            if cand.size == 0:
                continue
            # Only this piece's triangles near the candidates go into its tree (a small box on a large
            # terrain needs the terrain around the box, not all of it).
            near_low, near_high = points[cand].min(axis=0) - reach, points[cand].max(axis=0) + reach
            tri_ids = tri_ids[np.all((tri_high[tri_ids] >= near_low) & (tri_low[tri_ids] <= near_high), axis=1)]
            if tri_ids.size == 0:
                continue
            used, local = np.unique(tris[tri_ids], return_inverse=True)
            local = local.reshape(-1, 3)
            tree = BVHTree.FromPolygons(vertices[used].tolist(), local.tolist(), all_triangles=True)
            find = TieBreaker(vertices[used], local, tree).find_nearest  # the bridge's triangle, whichever tie
            hit_v, hit_pos, hit_tri, hit_d = [], [], [], []
            for vert, p in zip(cand.tolist(), points[cand].tolist(), strict=True):
                loc, _normal, index, dist = find(p, reach)
                if loc is not None:
                    hit_v.append(vert)
                    hit_pos.append(loc[:])
                    hit_tri.append(index)
                    hit_d.append(dist)
            if hit_v:
                hv, hd = np.asarray(hit_v, dtype=np.int64), np.asarray(hit_d)
                better = hd < best_d[hv]
                hv = hv[better]
                best_d[hv] = hd[better]
                best_pos[hv] = np.asarray(hit_pos)[better]
                best_tri[hv] = tri_ids[np.asarray(hit_tri, dtype=np.int64)[better]]
    else:
        comp_of_tri = tri_comp.tolist()
        ties = TieBreaker(vertices, tris, bvh)
        comp_of_vertex = point_labels.tolist()
        find_range = bvh.find_nearest_range
        cand = np.flatnonzero(on_tri)
        for vert, p in zip(cand.tolist(), points[cand].tolist(), strict=True):
            own = comp_of_vertex[vert]
            near = [entry for entry in find_range(p, reach) if comp_of_tri[entry[2]] != own]
            if near:
                # Ties (a vertex over another piece's shared edge or vertex) go to the lowest triangle index,
                # whichever order the BVH lists them in.
                first = min(near, key=lambda e: e[3])
                closest = first[3] + ties.tolerance(first[2])
                loc, _normal, index, dist = min((e for e in near if e[3] <= closest), key=lambda e: e[2])
                best_d[vert] = dist
                best_pos[vert] = loc[:]
                best_tri[vert] = index
    src = np.flatnonzero(best_tri >= 0)
    return src, best_pos[src], best_tri[src]


def _triangle_edges(wt: np.ndarray, keys: np.ndarray, n_w: int) -> np.ndarray:
    """(T, 3) index into the sorted unique edge ``keys`` of each triangle side k→k+1; -1 for collapsed sides."""
    out = np.full(wt.shape, -1, dtype=np.int64)
    for k in range(3):
        a, b = wt[:, k], wt[:, (k + 1) % 3]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        side = lo != hi
        out[side, k] = np.searchsorted(keys, lo[side] * n_w + hi[side])
    return out


def _steiner_points(welded, edge_u, edge_v, lengths, labels, settings):
    """Evenly spaced points inside long edges: (count per edge (E,), CSR offsets (E+1,), positions (S, 3)).

    The spacing is a share of the bounding-box diagonal of each edge's connected piece (``labels`` (W,), the
    component of each welded vertex): a far-away object does not make a room's walls count as short.
    """
    n_edges = len(lengths)
    count = np.zeros(n_edges, dtype=np.int64)
    if settings.steiner_spacing_rel > 0.0 and settings.steiner_per_edge_max > 0 and n_edges:
        n_comp = int(labels.max()) + 1
        low, high = np.full((n_comp, 3), np.inf), np.full((n_comp, 3), -np.inf)
        np.minimum.at(low, labels, welded)
        np.maximum.at(high, labels, welded)
        spacing = settings.steiner_spacing_rel * np.linalg.norm(high - low, axis=1)[labels[edge_u]]
        long_edges = lengths > spacing
        for _ in range(64):
            count[long_edges] = np.clip(np.ceil(lengths[long_edges] / spacing[long_edges]) - 1, 0,
                                        settings.steiner_per_edge_max).astype(np.int64)
            total = int(count.sum())
            if total <= settings.steiner_budget:
                break
            spacing *= max(1.05, total / max(settings.steiner_budget, 1))
        else:
            count[:] = 0
    offsets = np.zeros(n_edges + 1, dtype=np.int64)
    np.cumsum(count, out=offsets[1:])
    edge_of = np.repeat(np.arange(n_edges), count)
    rank = np.arange(offsets[-1]) - offsets[edge_of]
    t = (rank + 1) / (count[edge_of] + 1)
    a = welded[edge_u[edge_of]]
    return count, offsets, a + (welded[edge_v[edge_of]] - a) * t[:, None]


def _steiner_links(wt, tri_edge, edge_u, edge_v, count, offsets, base, ok, n_w):
    """Edges (u, v) of the Steiner points: along their edge, and across each triangle to its other sides."""
    n_s = int(offsets[-1])
    if n_s == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    edge_of = np.repeat(np.arange(len(count)), count)
    rank = np.arange(n_s) - offsets[edge_of]
    node = base + np.arange(n_s)
    us = [np.where(rank == 0, edge_u[edge_of], node - 1)]
    vs = [node]
    last = rank == count[edge_of] - 1
    us.append(node[last])
    vs.append(edge_v[edge_of[last]])
    # Across triangles: from each side's start corner and Steiner points to the next side's Steiner points
    # and end corner (pairs of corners are triangle edges already).
    side_count = np.where(tri_edge >= 0, count[np.maximum(tri_edge, 0)], 0)
    widest = np.where(ok, side_count.max(axis=1), 0)
    for m in np.unique(widest[widest > 0]).tolist():
        tris = np.flatnonzero(widest == m)
        slots = np.full((len(tris), 3, m + 2), -1, dtype=np.int64)
        rows = np.arange(len(tris))
        r = np.arange(m)[None, :]
        for k in range(3):
            a, b, e = wt[tris, k], wt[tris, (k + 1) % 3], np.maximum(tri_edge[tris, k], 0)
            n = side_count[tris, k][:, None]
            forward = (edge_u[e] == a)[:, None]
            ids = base + offsets[e][:, None] + np.where(forward, r, n - 1 - r)
            slots[:, k, 0] = a
            slots[:, k, 1:m + 1] = np.where(r < n, ids, -1)
            slots[rows, k, n[:, 0] + 1] = b
        for k in range(3):
            head = slots[:, k].copy()  # start corner and Steiner points of side k
            head[rows, side_count[tris, k] + 1] = -1
            tail = slots[:, (k + 1) % 3].copy()  # Steiner points and end corner of side k + 1
            tail[:, 0] = -1
            pu = np.broadcast_to(head[:, :, None], (len(tris), m + 2, m + 2))
            pv = np.broadcast_to(tail[:, None, :], (len(tris), m + 2, m + 2))
            keep = (pu >= 0) & (pv >= 0) & ((pu >= n_w) | (pv >= n_w))
            us.append(pu[keep])
            vs.append(pv[keep])
    return np.concatenate(us), np.concatenate(vs)


def _bridge_links(nodes, src, pos, tri, welded, wt, centroid_ok, n_w, tri_edge, s_offsets, s_base, settings):
    """Edges (u, v) of the bridge points: to their source vertex, their triangle's nodes, each other."""
    if len(nodes) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    us = [nodes, np.repeat(nodes, 3)]
    vs = [src, wt[tri].ravel()]
    ok = centroid_ok[tri]
    us.append(nodes[ok])
    vs.append(n_w + tri[ok])
    steiner_ids = np.arange(s_offsets[-1])
    for k in range(3):
        e = tri_edge[tri, k]
        has = e >= 0
        per = np.where(has, s_offsets[np.maximum(e, 0) + 1] - s_offsets[np.maximum(e, 0)], 0)
        us.append(np.repeat(nodes, per))
        vs.append(s_base + csr_gather(s_offsets, steiner_ids, e[has]))
    # Bridge points on one triangle see each other in a straight line: link each to its next few along
    # the triangle's first edge.
    first_edge = welded[wt[tri, 1]] - welded[wt[tri, 0]]
    order = np.lexsort((np.einsum("ij,ij->i", pos, first_edge), tri))
    tri_sorted = tri[order]
    for k in range(1, min(settings.bridge_band, len(nodes) - 1) + 1):
        same = tri_sorted[k:] == tri_sorted[:-k]
        us.append(nodes[order[:-k][same]])
        vs.append(nodes[order[k:][same]])
    return np.concatenate(us), np.concatenate(vs)


@dataclass
class PathFollower:
    """Progress along a route polyline, advancing monotonically.

    Each query projects the given point onto the polyline, searching only from the current progress to
    ``window`` metres of arclength further, so a route that loops back near itself is never cut short and
    never walked backward. Plain numpy state: safe to ``copy.deepcopy``.

    Attributes
    ----------
    points : (K, 3) float array, the route, metres; ``K >= 1``.
    window : metres of arclength ahead of the progress searched by each query (inf: all the rest).
    progress : metres of arclength already covered.
    """

    points: np.ndarray
    window: float = math.inf
    progress: float = 0.0
    _cumulative: np.ndarray = field(init=False, repr=False)
    _segments: np.ndarray = field(init=False, repr=False)
    _lengths: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.points = check_points(self.points, "points", rows="K").copy()
        if len(self.points) == 0:
            raise ValueError("points must hold at least one point, got shape (0, 3)")
        if not self.window > 0.0:
            raise ValueError(f"window must be > 0 metres, got {self.window}")
        self._segments = np.diff(self.points, axis=0)
        self._lengths = np.linalg.norm(self._segments, axis=1)
        self._cumulative = np.concatenate([[0.0], np.cumsum(self._lengths)])
        self.progress = float(np.clip(self.progress, 0.0, self.total))

    @property
    def total(self) -> float:
        """Arclength of the whole route, metres."""
        return float(self._cumulative[-1])

    def point_at(self, s: float) -> np.ndarray:
        """The polyline point (3,) at arclength ``s`` metres, clamped to the route."""
        s = max(float(s), 0.0)
        if len(self._lengths) == 0 or s >= self.total:
            return self.points[-1].copy()
        i = int(np.clip(np.searchsorted(self._cumulative, s, side="right") - 1, 0, len(self._lengths) - 1))
        length = self._lengths[i]
        t = (s - self._cumulative[i]) / length if length > 0.0 else 0.0
        return self.points[i] + self._segments[i] * min(max(t, 0.0), 1.0)

    def advance(self, point: np.ndarray) -> float:
        """Move the progress to the route point nearest ``point`` (3,) ahead of it; returns the progress."""
        point = _check_point(point, "point")
        if len(self._lengths) == 0:
            return self.progress
        s0, s1 = self.progress, self.progress + self.window
        cum = self._cumulative
        seg = np.flatnonzero((cum[1:] >= s0) & (cum[:-1] <= s1))
        if seg.size == 0:
            return self.progress
        lengths = self._lengths[seg]
        safe = np.where(lengths > 0.0, lengths, 1.0)
        t_min = np.where(lengths > 0.0, (s0 - cum[seg]) / safe, 0.0).clip(0.0, 1.0)
        t_max = np.where(lengths > 0.0, (s1 - cum[seg]) / safe, 0.0).clip(0.0, 1.0)
        d = self._segments[seg]
        t = np.einsum("ij,ij->i", point - self.points[seg], d) / (safe * safe)
        t = np.clip(t, t_min, t_max)
        gap = np.linalg.norm(self.points[seg] + d * t[:, None] - point, axis=1)
        k = int(np.argmin(gap))
        self.progress = max(self.progress, float(cum[seg[k]] + t[k] * lengths[k]))
        return self.progress

    def lookahead(self, point: np.ndarray, distance: float) -> np.ndarray:
        """The route point (3,) ``distance`` metres further along than the route point nearest ``point``."""
        return self.point_at(self.advance(point) + float(distance))

    def remaining(self, point: np.ndarray) -> float:
        """Arclength in metres from the route point nearest ``point`` (3,) to the end of the route."""
        return self.total - self.advance(point)
