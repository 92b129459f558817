"""Building the route graph of a surface (see :class:`.route.RouteGraph`): welded vertices, triangle
centroids, Steiner points along long edges and bridges between separate pieces, linked into CSR arrays."""

from __future__ import annotations

import numpy as np
from mathutils.bvhtree import BVHTree

from .route import RouteGraph, RouteSettings
from .surface import TieBreaker
from .topology import (
    check_points,
    check_tris,
    connected_components,
    csr_gather,
    union_find,
    weld_tolerances,
    weld_vertices,
)


def build_route_graph(vertices: np.ndarray, tris: np.ndarray, bvh: BVHTree | None = None, reach: float = 0.0,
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
    vertices, tris, reach = _checked(vertices, tris, reach)
    graph = RouteGraph()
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
    ok = _with_area(corners, wt, settings)
    graph._centroid_ok = ok
    keys, edge_u, edge_v = _edges(wt, n_w)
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
    cu, cv, cw = _centroid_links(centroids, ok, wt, welded, n_w)

    # Bridges between separate pieces: from vertices, and from Steiner points (a box's long bottom edge
    # touches the floor all along, not only at its corners, so a route can climb its side anywhere).
    s_labels = labels[edge_u[np.repeat(np.arange(len(s_count)), s_count)]]
    b_src, b_pos, b_tri = _all_bridges(vertices, tris, wt, welded, labels, bvh, reach, settings, s_pos, s_labels,
                                       s_base)
    n_b = len(b_src)
    graph.n_bridges = n_b
    graph.bridge_source, graph.bridge_triangle = b_src, b_tri
    b_nodes = s_base + len(s_pos) + np.arange(n_b, dtype=np.int64)
    bu, bv = _bridge_links(b_nodes, b_src, b_pos, b_tri, welded, wt, ok, n_w, tri_edge, s_offsets, s_base,
                           settings)

    positions = np.concatenate([welded, centroids, s_pos, b_pos])
    _link(graph, positions, (edge_u, edge_v, lengths), (cu, cv, cw), (su, sv), (bu, bv))
    order = np.argsort(b_tri, kind="stable")
    graph._bridge_nodes = b_nodes[order]
    graph._bridge_offsets = np.zeros(n_t + 1, dtype=np.int64)
    np.cumsum(np.bincount(b_tri, minlength=n_t), out=graph._bridge_offsets[1:])
    return graph


def _centroid_links(centroids: np.ndarray, ok: np.ndarray, wt: np.ndarray, welded: np.ndarray, n_w: int):
    """Edges (u, v, length) from each centroid node ``n_w + t`` of a triangle with area to its corners."""
    good = np.flatnonzero(ok)
    cu = np.repeat(n_w + good, 3)
    cv = wt[good].ravel()
    return cu, cv, np.linalg.norm(centroids[good].repeat(3, axis=0) - welded[cv], axis=1)


def _link(graph: RouteGraph, positions: np.ndarray, mesh_edges, centroid_edges, steiner_edges, bridge_edges):
    """The graph's nodes at ``positions`` (N, 3) and its CSR adjacency from the four kinds of edges (the mesh's
    and the centroids' with their lengths, the Steiner points' and bridges' measured here)."""
    (eu, ev, ew), (cu, cv, cw), (su, sv), (bu, bv) = mesh_edges, centroid_edges, steiner_edges, bridge_edges
    u = np.concatenate([eu, cu, su, bu]).astype(np.int64)
    v = np.concatenate([ev, cv, sv, bv]).astype(np.int64)
    w = np.concatenate([ew, cw, np.linalg.norm(positions[su] - positions[sv], axis=1),
                        np.linalg.norm(positions[bu] - positions[bv], axis=1)])
    graph.positions = positions
    graph.indptr, graph.indices, graph.weights = _csr(len(positions), u, v, w)
    graph.node_component = union_find(len(positions), u, v)


def _checked(vertices, tris, reach) -> tuple[np.ndarray, np.ndarray, float]:
    """The mesh as (V, 3) float64 vertices and (T, 3) int64 triangles, and ``reach`` as a float; raises
    ValueError naming the bad input."""
    vertices = check_points(vertices)
    tris = check_tris(tris, len(vertices))
    reach = float(reach)
    if not np.isfinite(reach) or reach < 0.0:
        raise ValueError(f"reach must be a finite distance >= 0, got {reach}")
    return vertices, tris, reach


def _with_area(corners, wt: np.ndarray, settings: RouteSettings) -> np.ndarray:
    """(T,) bool: triangles with area (judged against their own longest edge) and three welded corners."""
    double_area = np.linalg.norm(np.cross(corners[1] - corners[0], corners[2] - corners[0]), axis=1)
    longest = np.max([np.linalg.norm(corners[k] - corners[k - 1], axis=1) for k in range(3)], axis=0) \
        if len(wt) else np.zeros(0)
    ok = double_area > settings.area_epsilon_rel * longest**2
    return ok & (wt[:, 0] != wt[:, 1]) & (wt[:, 1] != wt[:, 2]) & (wt[:, 2] != wt[:, 0])


def _edges(wt: np.ndarray, n_w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The welded triangles' edges, each once: sorted keys ``lo * n_w + hi`` (E,), and their ends (E,)."""
    pairs = np.concatenate([wt[:, [0, 1]], wt[:, [1, 2]], wt[:, [2, 0]]])
    lo, hi = pairs.min(axis=1), pairs.max(axis=1)
    keys = np.unique((lo * n_w + hi)[lo != hi])
    return keys, keys // max(n_w, 1), keys % max(n_w, 1)


def _all_bridges(vertices, tris, wt, welded, labels, bvh, reach, settings, s_pos, s_labels, s_base):
    """The bridge points from vertices and from Steiner points (node ``s_base + k``): sources (B,), positions
    (B, 3), triangles (B,)."""
    b_src, b_pos, b_tri = _find_bridges(vertices, tris, wt, welded, labels, bvh, reach, settings)
    if len(s_pos):
        sb_src, sb_pos, sb_tri = _find_bridges(vertices, tris, wt, welded, labels, bvh, reach, settings,
                                               points=s_pos, point_labels=s_labels)
        b_src = np.concatenate([b_src, s_base + sb_src])
        b_pos = np.concatenate([b_pos, sb_pos])
        b_tri = np.concatenate([b_tri, sb_tri])
    return b_src, b_pos, b_tri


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

    best = (best_d, best_pos, best_tri)
    if len(comps) <= settings.per_component_trees_max:
        _bridges_per_piece(vertices, tris, tri_comp, comps, points, point_labels, on_tri, reach, best)
    else:
        _bridges_whole(vertices, tris, bvh, tri_comp, points, point_labels, on_tri, reach, best)
    src = np.flatnonzero(best_tri >= 0)
    return src, best_pos[src], best_tri[src]


def _bridges_per_piece(vertices, tris, tri_comp, comps, points, point_labels, on_tri, reach, best) -> None:
    """Bridges found with one small BVH per piece, of its triangles near the candidate points (few pieces).
    ``best`` (distances (P,), positions (P, 3), triangles (P,)) is updated in place."""
    best_d, best_pos, best_tri = best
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


def _bridges_whole(vertices, tris, bvh, tri_comp, points, point_labels, on_tri, reach, best) -> None:
    """Bridges found with range queries on the whole surface's BVH (many pieces); ``best`` as in
    :func:`_bridges_per_piece`."""
    best_d, best_pos, best_tri = best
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
