# SPDX-License-Identifier: GPL-3.0-or-later
"""Mesh connectivity over numpy arrays: welding coincident vertices, vertex→triangle maps, rings, components.

Everything here is vectorised numpy (no Python loop over vertices or triangles), so it stays fast on
meshes of a million triangles. Positions are world-space metres; indices are int64 unless stated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["connected_components", "csr_gather", "union_find", "vertex_triangles", "weld_tolerances",
           "weld_vertices", "WeldSettings"]

# The eight grids offset by half a cell along each combination of axes used by ``weld_vertices``.
_HALF_CELL_SHIFTS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.int64)
_PACKABLE_CELLS = 2**62  # grid keys are packed into one int64 while the grid has fewer cells than this


def check_point(point, name: str) -> np.ndarray:
    """``point`` as a finite (3,) float array; raises ValueError naming ``name`` otherwise."""
    point = np.asarray(point, dtype=np.float64)
    if point.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {point.shape}")
    if not np.all(np.isfinite(point)):
        raise ValueError(f"{name} has NaN or infinite coordinates")
    return point


def check_points(points, name: str = "vertices", rows: str = "V") -> np.ndarray:
    """``points`` as a (``rows``, 3) float64 array of finite coordinates, or a ValueError naming ``name``."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must have shape ({rows}, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{name} contain NaN or infinite coordinates")
    return points


def check_tris(tris, n_vertices: int, name: str = "tris") -> np.ndarray:
    tris = np.asarray(tris)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise ValueError(f"{name} must have shape (T, 3), got {tris.shape}")
    if tris.size and not np.issubdtype(tris.dtype, np.integer):
        raise ValueError(f"{name} must hold integer vertex indices, got dtype {tris.dtype}")
    tris = tris.astype(np.int64, copy=False)
    if tris.size and (tris.min() < 0 or tris.max() >= n_vertices):
        raise ValueError(f"{name} index vertices outside [0, {n_vertices})")
    return tris


def union_find(n: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Roots of the graph on ``n`` nodes with undirected edges ``u[i]``–``v[i]``, by vectorised union-find.

    Each round hooks the larger of the two roots of every edge that still joins two trees onto the smaller
    one, then compresses all paths by pointer jumping; edges inside one tree are dropped for good. The
    rounds are O(log n) in practice and each is a few whole-array numpy operations.

    Parameters
    ----------
    n : number of nodes.
    u, v : (E,) int arrays of edge end points in ``[0, n)``.

    Returns
    -------
    (n,) int64 array: the root of each node's component, which is the smallest node index in it.
    """
    parent = np.arange(n, dtype=np.int64)
    u = np.asarray(u, dtype=np.int64).ravel()
    v = np.asarray(v, dtype=np.int64).ravel()
    if u.shape != v.shape:
        raise ValueError(f"edge end point arrays differ in shape: {u.shape} and {v.shape}")
    keep = u != v
    u, v = u[keep], v[keep]
    while u.size:
        pu, pv = parent[u], parent[v]
        keep = pu != pv
        if not keep.any():
            break
        u, v, pu, pv = u[keep], v[keep], pu[keep], pv[keep]
        # Both are roots (paths are fully compressed); any smaller root will do, so plain assignment
        # (one arbitrary writer per repeated index) is enough and pointers only ever go down: no cycles.
        parent[np.maximum(pu, pv)] = np.minimum(pu, pv)
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
    return parent


def _compact(roots: np.ndarray) -> tuple[np.ndarray, int]:
    """Labels 0..n-1 for ``roots`` (N,), numbered in order of each root value (the smallest member)."""
    uniq, labels = np.unique(roots, return_inverse=True)
    return labels.astype(np.int64, copy=False).ravel(), len(uniq)


def _grid_keys(cells: np.ndarray) -> np.ndarray:
    """One int64 key per row of integer grid coordinates ``cells`` (N, 3), equal iff the rows are equal."""
    low = cells.min(axis=0)
    span = cells.max(axis=0) - low + 1
    shifted = cells - low
    if float(span[0]) * float(span[1]) * float(span[2]) < _PACKABLE_CELLS:
        return (shifted[:, 0] * span[1] + shifted[:, 1]) * span[2] + shifted[:, 2]
    _, inverse = np.unique(shifted, axis=0, return_inverse=True)
    return inverse.ravel().astype(np.int64)


@dataclass(frozen=True)
class WeldSettings:
    """How far apart vertices may be and still be welded, judged at each vertex (see :func:`weld_tolerances`).

    precision_rel : a vertex's position is trusted to this fraction of its largest coordinate (float32, as
        Blender stores meshes, keeps about 6e-8; this allows some rounding by transforms on top).
    edge_share : the tolerance never exceeds this share of the vertex's shortest edge, so distinct
        vertices of a fine mesh are never merged.
    """

    precision_rel: float = 4e-6
    edge_share: float = 0.01


def weld_tolerances(vertices: np.ndarray, tris: np.ndarray, settings: WeldSettings | None = None) -> np.ndarray:
    """(V,) weld tolerance of each vertex in metres, from its own coordinates and edges, never the scene's size.

    ``precision_rel`` times the vertex's largest coordinate (or its shortest edge, near the origin), capped
    at ``edge_share`` of its shortest edge with a length; a vertex on no such edge gets the first term.

    Parameters
    ----------
    vertices : (V, 3) float array, metres.  tris : (T, 3) int array of vertex indices.
    """
    settings = settings or WeldSettings()
    vertices = check_points(vertices)
    tris = check_tris(tris, len(vertices))
    shortest = np.full(len(vertices), np.inf)
    for k in range(3):
        a, b = tris[:, k], tris[:, (k + 1) % 3]
        # take: a gather of whole rows, several times faster than fancy indexing with a column view
        length = np.linalg.norm(vertices.take(a, axis=0) - vertices.take(b, axis=0), axis=1)
        has = length > 0.0
        np.minimum.at(shortest, a[has], length[has])
        np.minimum.at(shortest, b[has], length[has])
    magnitude = np.abs(vertices).max(axis=1) if len(vertices) else np.zeros(0)
    scale = np.maximum(magnitude, np.where(np.isfinite(shortest), shortest, 0.0))
    return np.minimum(settings.precision_rel * scale, settings.edge_share * shortest)


def _groups(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Equal ``keys`` (N,) grouped: the group of each element (groups numbered in key order) and the first
    element of each group (its smallest index), as ``np.unique(keys, return_index=True,
    return_inverse=True)`` gives them, from one stable sort (fast on the nearly sorted keys of a mesh)."""
    order = np.argsort(keys, kind="stable")
    ordered = keys[order]
    start = np.empty(len(keys), dtype=bool)
    start[:1] = True
    np.not_equal(ordered[1:], ordered[:-1], out=start[1:])
    group = np.empty(len(keys), dtype=np.int64)
    group[order] = np.cumsum(start) - 1
    return group, order[start]


def _weld_roots(vertices: np.ndarray, tolerance: float) -> np.ndarray:
    """(V,) a representative vertex of each vertex's weld group at one ``tolerance`` (see weld_vertices)."""
    if tolerance == 0.0:
        _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
        return first[inverse.ravel()]
    scaled = vertices / tolerance
    if np.abs(scaled).max() >= 2.0**60:
        raise ValueError(f"tolerance {tolerance} is too small for coordinates of {np.abs(vertices).max()}")
    fine = np.floor(scaled).astype(np.int64)  # cells of `tolerance`; each coarse grid is a union of them
    fine_of, rep = _groups(_grid_keys(fine))
    fine_cells = fine[rep]
    n_fine = len(rep)
    us, vs = [], []
    # (fine + shift) // 2 is the grid of 2*tolerance offset by shift / 2: each axis halved once per
    # shift (0 or 1), then the eight grids' keys packed from those halves.
    halves = [[(fine_cells[:, a] + s) // 2 for s in (0, 1)] for a in range(3)]
    low = [h[0].min() for h in halves]
    span = [int(h[1].max() - lo) + 1 for h, lo in zip(halves, low, strict=True)]
    packable = float(span[0]) * float(span[1]) * float(span[2]) < _PACKABLE_CELLS
    every = np.arange(n_fine)
    for shift in _HALF_CELL_SHIFTS:
        hx, hy, hz = (halves[a][int(shift[a])] for a in range(3))
        if packable:
            coarse = ((hx - low[0]) * span[1] + (hy - low[1])) * span[2] + (hz - low[2])
        else:
            coarse = _grid_keys(np.stack([hx, hy, hz], axis=1))
        coarse_of, first = _groups(coarse)
        linked = first[coarse_of]  # one fine cell per coarse cell; which one does not matter
        keep = linked != every
        us.append(every[keep])
        vs.append(linked[keep])
    fine_root = union_find(n_fine, np.concatenate(us), np.concatenate(vs))
    return rep[fine_root][fine_of]


def _weld_levels(vertices: np.ndarray, tolerance: np.ndarray) -> np.ndarray:
    """(V,) weld group representatives for per-vertex ``tolerance`` (V,) (see weld_vertices).

    Every finer level's grid cells lie inside a cell of the coarsest level's grids, so groups only ever
    split going finer: the coarsest grid runs over all vertices, the finer levels only over the vertices
    it did not leave alone (on a welded mesh, just the seams).
    """
    n = len(vertices)
    positive = tolerance > 0.0
    level = np.full(n, np.iinfo(np.int64).min, dtype=np.int64)
    level[positive] = np.floor(np.log2(tolerance[positive]) / 2.0).astype(np.int64)
    # No finer than float64 resolves at the largest coordinate (a grid finer than that cannot be built):
    # 2**-48 of it, far below any float32 mesh's precision.
    finest = int(np.floor((math.log2(max(float(np.abs(vertices).max()), 1e-300)) - 48.0) / 2.0))
    level[positive] = np.maximum(level[positive], finest)
    roots = np.arange(n, dtype=np.int64)
    if not positive.any():
        return _weld_roots(vertices, 0.0)
    top = _weld_roots(vertices, 4.0 ** int(level.max()))
    crowded = np.flatnonzero(np.bincount(top, minlength=n)[top] > 1)
    if crowded.size == 0:
        return roots
    sub, sub_level = vertices[crowded], level[crowded]
    # Exact duplicates always merge; then one grid per level over the vertices reaching it.
    us, vs = [np.arange(len(sub))], [_weld_roots(sub, 0.0)]
    for lv in np.unique(sub_level[sub_level > np.iinfo(np.int64).min]).tolist():
        members = np.flatnonzero(sub_level >= lv)
        if len(members) > 1:
            us.append(members)
            vs.append(members[_weld_roots(sub[members], 4.0**lv)])
    roots[crowded] = crowded[union_find(len(sub), np.concatenate(us), np.concatenate(vs))]
    return roots


def weld_vertices(vertices: np.ndarray, tolerance) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices (UV seams of primitives, objects that share positions).

    Positions are snapped to a grid of ``tolerance`` cells; vertices are merged when they share a cell of
    any of eight grids of ``2 * tolerance`` cells offset by half a cell along each combination of axes,
    so vertices closer than ``tolerance`` along every axis are always merged, whichever cell boundaries
    lie between them, and vertices in no common cell (more than ``2 * sqrt(3) * tolerance`` apart) only
    merge through a chain of close vertices. ``tolerance == 0`` merges exactly equal positions only.

    A per-vertex ``tolerance`` (V,) (as from :func:`weld_tolerances`) is rounded down to a power of 4 and
    each pair of vertices is judged at the smaller of their two: every level's grid runs over the vertices
    whose tolerance reaches it, so a fine mesh is welded at its own precision beside a coarse one.

    Parameters
    ----------
    vertices : (V, 3) float array, metres.
    tolerance : merge distance in metres, ``>= 0``: one for all vertices, or (V,) one per vertex.

    Returns
    -------
    remap : (V,) int64 array, the welded index of each input vertex; welded vertices are numbered in
        order of their first input vertex, so ``welded[remap]`` reproduces ``vertices`` within tolerance.
    welded : (W, 3) float array, the position of the first input vertex of each welded vertex (an exact
        input position, so welded vertices stay on the surface).
    """
    vertices = check_points(vertices)
    tolerance = np.asarray(tolerance, dtype=np.float64)
    n = len(vertices)
    if tolerance.ndim == 1 and tolerance.shape != (n,):
        raise ValueError(f"tolerance must be a scalar or have shape ({n},), got {tolerance.shape}")
    if tolerance.ndim > 1 or not np.all(np.isfinite(tolerance)) or np.any(tolerance < 0.0):
        raise ValueError(f"tolerance must be finite distances >= 0, got {tolerance if tolerance.size < 8 else '...'}")
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    roots = _weld_roots(vertices, float(tolerance)) if tolerance.ndim == 0 else _weld_levels(vertices, tolerance)
    # Number the groups by their first input vertex.
    labels, n_groups = _compact(roots)
    first = np.full(n_groups, n, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n, dtype=np.int64))
    order = np.argsort(first)
    rank = np.empty(n_groups, dtype=np.int64)
    rank[order] = np.arange(n_groups)
    return rank[labels], vertices[first[order]].copy()


def vertex_triangles(tris: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Compressed (CSR) map from each vertex to the triangles that use it.

    Parameters
    ----------
    tris : (T, 3) int array of vertex indices in ``[0, n_vertices)``.
    n_vertices : number of vertices W.

    Returns
    -------
    offsets : (W + 1,) int64 array; the triangles of vertex ``v`` are ``tri_ids[offsets[v]:offsets[v + 1]]``.
    tri_ids : (3T,) int64 array of triangle indices, ascending within each vertex (a triangle that uses a
        vertex twice, a degenerate one, is listed twice).
    """
    n_vertices = int(n_vertices)
    if n_vertices < 0:
        raise ValueError(f"n_vertices must be >= 0, got {n_vertices}")
    tris = check_tris(tris, n_vertices)
    flat = tris.ravel()
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=n_vertices)
    offsets = np.zeros(n_vertices + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets, (order // 3).astype(np.int64)


def csr_gather(offsets: np.ndarray, values: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The concatenated CSR rows ``values[offsets[r]:offsets[r + 1]]`` for every ``r`` in ``rows`` (R,)."""
    rows = np.asarray(rows, dtype=np.int64).ravel()
    starts = offsets[rows]
    lengths = offsets[rows + 1] - starts
    total = int(lengths.sum())
    if total == 0:
        return values[:0]
    ends = np.cumsum(lengths)
    index = np.arange(total, dtype=np.int64) + np.repeat(starts - (ends - lengths), lengths)
    return values[index]




def connected_components(tris: np.ndarray, n_vertices: int) -> tuple[np.ndarray, int]:
    """Connected components of the vertices of a welded triangle mesh (vertices joined by triangle edges).

    Parameters
    ----------
    tris : (T, 3) int array of welded vertex indices in ``[0, n_vertices)``.
    n_vertices : number of vertices W. Vertices used by no triangle are components of their own.

    Returns
    -------
    labels : (W,) int64 array of component labels ``0..n_components - 1``, numbered in order of each
        component's smallest vertex index.
    n_components : number of components.
    """
    n_vertices = int(n_vertices)
    if n_vertices < 0:
        raise ValueError(f"n_vertices must be >= 0, got {n_vertices}")
    tris = check_tris(tris, n_vertices)
    u = np.concatenate([tris[:, 0], tris[:, 1]])
    v = np.concatenate([tris[:, 1], tris[:, 2]])
    return _compact(union_find(n_vertices, u, v))


def boundary_edges(tris: np.ndarray) -> np.ndarray:
    """(B, 2) vertex pairs of the open borders: edges used by exactly one triangle of welded ``tris`` (T, 3).

    A closed mesh has none; a terrain or a plane has its rim; two objects that merely touch keep theirs.
    """
    tris = np.asarray(tris, dtype=np.int64)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise ValueError(f"tris must have shape (T, 3), got {tris.shape}")
    a = np.concatenate([tris[:, 0], tris[:, 1], tris[:, 2]])
    b = np.concatenate([tris[:, 1], tris[:, 2], tris[:, 0]])
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keep = lo != hi
    if not keep.any():
        return np.zeros((0, 2), dtype=np.int64)
    base = int(hi.max()) + 1
    # 1-D keys, sorted stably (a merge of the three nearly sorted runs a mesh's triangles give); the keys
    # that occur once, in order (as np.unique with counts would give them).
    keys = np.sort(lo[keep] * base + hi[keep], kind="stable")
    edge = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1], True])
    single = keys[edge[:-1][np.diff(edge) == 1]]
    return np.stack([single // base, single % base], axis=1)
