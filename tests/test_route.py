# SPDX-License-Identifier: GPL-3.0-or-later
"""Mesh connectivity and surface routes: welding, components, rings, A* over edges and walls, bridges."""

import copy
import heapq
import importlib
import importlib.util
import math
import pathlib
import sys

import bpy  # noqa: F401  (mathutils only imports after bpy)
import numpy as np
import pytest
from mathutils import Vector
from mathutils.bvhtree import BVHTree
from numpy.testing import assert_allclose, assert_array_equal

ROOT = pathlib.Path(__file__).resolve().parent.parent
SIM_DIR = ROOT / "arachnid_addon" / "sim"


def _load_sim():
    """``arachnid_addon.sim``'s ``topology``, ``route`` and ``path_follow``; loaded from their files if the
    package cannot be."""
    try:
        return (importlib.import_module("arachnid_addon.sim.topology"),
                importlib.import_module("arachnid_addon.sim.route"),
                importlib.import_module("arachnid_addon.sim.path_follow"))
    except ImportError:
        name = "arachnid_sim_under_test"
        spec = importlib.util.spec_from_file_location(name, SIM_DIR / "__init__.py",
                                                      submodule_search_locations=[str(SIM_DIR)])
        package = importlib.util.module_from_spec(spec)
        sys.modules[name] = package
        spec.loader.exec_module(package)
        return (importlib.import_module(f"{name}.topology"), importlib.import_module(f"{name}.route"),
                importlib.import_module(f"{name}.path_follow"))


topology, route, path_follow = _load_sim()
RouteGraph, RouteSettings, PathFollower = route.RouteGraph, route.RouteSettings, path_follow.PathFollower

ON_SURFACE = 1e-6  # metres; the BVH stores float32


# ---------------------------------------------------------------------------------------------- meshes

def path_length(polyline) -> float:
    """Arclength in metres of a polyline (K, 3)."""
    polyline = np.asarray(polyline, dtype=float)
    return float(np.linalg.norm(np.diff(polyline, axis=0), axis=1).sum()) if len(polyline) > 1 else 0.0


def box(lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0), inward=False):
    """An axis-aligned box as Blender's cube primitive: 4 vertices per face (24), 2 triangles per face (12)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    quad = np.array([(0, 0), (1, 0), (1, 1), (0, 1)], dtype=float)
    verts, tris = [], []
    for axis in range(3):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        for side in (0, 1):
            bits = np.zeros((4, 3))
            bits[:, axis] = side
            bits[:, b], bits[:, c] = quad[:, 0], quad[:, 1]
            base = len(verts) * 4
            verts.append(lo + (hi - lo) * bits)
            outward = [(0, 1, 2), (0, 2, 3)] if side == 1 else [(0, 2, 1), (0, 3, 2)]
            if inward:
                outward = [(i, k, j) for i, j, k in outward]
            tris.extend([(base + i, base + j, base + k) for i, j, k in outward])
    return np.concatenate(verts), np.array(tris, dtype=np.int64)


def uv_sphere(radius=1.0, rings=16, segments=32):
    """A latitude-longitude sphere with a duplicated seam and one pole vertex per segment (degenerate caps)."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    verts = radius * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    return verts, grid_tris(rings + 1, segments + 1)


def grid_tris(rows, cols):
    """Two triangles per cell of a ``rows`` x ``cols`` vertex grid (row-major vertex numbering)."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (r * cols + c).ravel()
    return np.concatenate([np.stack([a, a + 1, a + cols + 1], 1), np.stack([a, a + cols + 1, a + cols], 1)])


def floor(size=10.0, z=0.0):
    """A square floor of two triangles centred on the origin."""
    h = size / 2.0
    verts = np.array([(-h, -h, z), (h, -h, z), (h, h, z), (-h, h, z)])
    return verts, np.array([(0, 1, 2), (0, 2, 3)], dtype=np.int64)


def merge(*meshes):
    """Concatenate meshes into one vertex and triangle array (sharing no vertices)."""
    verts, tris, offset = [], [], 0
    for v, t in meshes:
        verts.append(v)
        tris.append(t + offset)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(tris)


def bvh_of(verts, tris):
    return BVHTree.FromPolygons(verts.tolist(), tris.tolist(), all_triangles=True)


def graph_of(verts, tris, reach=0.0, **settings):
    bvh = bvh_of(verts, tris)
    kwargs = {"settings": RouteSettings(**settings)} if settings else {}
    return RouteGraph.build(verts, tris, bvh, reach, **kwargs), bvh


def surface_distance(bvh, points):
    return np.array([bvh.find_nearest(Vector(p))[3] for p in np.atleast_2d(points)])


def along(polyline, per_segment=9):
    """Points spread along every segment of ``polyline`` (K, 3), end points excluded."""
    t = (np.arange(1, per_segment + 1) / (per_segment + 1))[None, :, None]
    return (polyline[:-1, None] + (polyline[1:] - polyline[:-1])[:, None] * t).reshape(-1, 3)


def strictly_inside(points, lo, hi, margin=1e-6):
    return np.all((points > np.asarray(lo) + margin) & (points < np.asarray(hi) - margin), axis=1)


# ---------------------------------------------------------------------------------------------- topology

def test_weld_cube_has_eight_vertices():
    verts, tris = box()
    remap, welded = topology.weld_vertices(verts, 1e-6)
    assert len(welded) == 8
    assert remap.shape == (24,)
    assert_allclose(welded[remap], verts)
    assert remap[0] == 0 and np.all(np.diff(np.unique(remap, return_index=True)[1]) > 0)  # first-use order


def test_weld_merges_across_cell_boundaries_and_keeps_distinct_points():
    rng = np.random.default_rng(1)
    tol = 1e-3
    base = rng.uniform(-1.0, 1.0, (500, 3)).round(2)  # on multiples of 10 tol: every copy straddles a boundary
    base = np.unique(base, axis=0)
    jitter = rng.uniform(-0.45 * tol, 0.45 * tol, (len(base), 4, 3))
    points = (base[:, None] + jitter).reshape(-1, 3)
    remap, welded = topology.weld_vertices(points, tol)
    assert len(welded) == len(base)
    assert_array_equal(remap.reshape(-1, 4), np.repeat(np.arange(len(base))[:, None], 4, axis=1))
    far = np.array([[0.0, 0.0, 0.0], [5 * tol, 0.0, 0.0], [0.0, 5 * tol, 0.0]])
    assert len(topology.weld_vertices(far, tol)[1]) == 3
    assert len(topology.weld_vertices(np.array([[0.0, 0, 0], [0.0, 0, 0], [1e-9, 0, 0]]), 0.0)[1]) == 2


def test_vertex_triangles_matches_brute_force():
    tris = grid_tris(6, 7)
    n = 42
    offsets, tri_ids = topology.vertex_triangles(tris, n)
    assert offsets.shape == (n + 1,) and tri_ids.shape == (3 * len(tris),)
    for v in range(n):
        expected = sorted(np.flatnonzero((tris == v).any(axis=1)).tolist())
        assert tri_ids[offsets[v]:offsets[v + 1]].tolist() == expected




def test_connected_components_floor_and_box():
    verts, tris = merge(floor(), box((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)))
    remap, welded = topology.weld_vertices(verts, 1e-6)
    labels, n = topology.connected_components(remap[tris], len(welded))
    assert n == 2
    assert labels.shape == (len(welded),)
    assert len(set(labels[remap[:4]].tolist())) == 1 and labels[remap[4]] != labels[remap[0]]


def test_connected_components_matches_reference_on_shuffled_pieces():
    rng = np.random.default_rng(7)
    pieces, offset = [], 0
    for rows, cols in [(5, 5), (2, 9), (12, 3), (2, 2), (7, 7)]:
        pieces.append(grid_tris(rows, cols) + offset)
        offset += rows * cols
    n = offset + 5  # five vertices on no triangle
    perm = rng.permutation(n)
    tris = perm[np.concatenate(pieces)]
    labels, count = topology.connected_components(tris, n)
    assert count == 5 + 5
    parent = list(range(n))

    def root(x):
        while parent[x] != x:
            x = parent[x]
        return x

    for a, b, c in tris.tolist():
        for p, q in ((a, b), (b, c)):
            parent[root(p)] = root(q)
    reference = [root(v) for v in range(n)]
    same = labels[:, None] == labels[None, :]
    assert_array_equal(same, np.equal.outer(reference, reference))
    first = [int(np.flatnonzero(labels == k)[0]) for k in range(count)]
    assert first == sorted(first)


def test_topology_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        topology.weld_vertices(np.zeros((4, 2)), 1e-6)
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        topology.vertex_triangles(np.zeros((4, 4), dtype=int), 10)
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        topology.connected_components(np.zeros(3, dtype=int), 10)
    with pytest.raises(ValueError, match="outside"):
        topology.connected_components(np.array([[0, 1, 12]]), 10)


# ---------------------------------------------------------------------------------------------- routes

def test_cube_top_to_bottom_follows_the_surface():
    verts, tris = box()
    graph, bvh = graph_of(verts, tris)
    assert graph.n_vertices == 8
    line = graph.path(np.array([0.5, 0.5, 1.3]), np.array([0.5, 0.5, -0.2]))
    assert line is not None and line.ndim == 2 and line.shape[1] == 3
    assert_allclose(line[0], [0.5, 0.5, 1.0], atol=1e-6)
    assert_allclose(line[-1], [0.5, 0.5, 0.0], atol=1e-6)
    length = path_length(line)
    assert 2.0 - 1e-6 <= length <= 2.0 * 1.25
    assert np.all(surface_distance(bvh, line) < ON_SURFACE)
    assert np.all(surface_distance(bvh, along(line)) < ON_SURFACE)  # segments run on the faces, not inside


def test_unsmoothed_route_is_the_graph_shortest_path():
    verts, tris = uv_sphere(rings=8, segments=12)
    graph, _ = graph_of(verts, tris)
    start, goal = np.array([0.3, -0.9, 0.6]), np.array([-0.2, 0.8, -0.7])
    line = graph.path(start, goal, smooth=False)
    (s_point, s_tri), (g_point, g_tri) = graph.nearest(start), graph.nearest(goal)
    # Plain Dijkstra over the public CSR arrays.
    best = {}
    heap = [(float(np.linalg.norm(graph.positions[n] - s_point)), int(n)) for n in graph.triangle_nodes(s_tri)]
    heapq.heapify(heap)
    while heap:
        d, n = heapq.heappop(heap)
        if n in best:
            continue
        best[n] = d
        for k in range(graph.indptr[n], graph.indptr[n + 1]):
            heapq.heappush(heap, (d + graph.weights[k], int(graph.indices[k])))
    expected = min(best[int(n)] + np.linalg.norm(graph.positions[n] - g_point) for n in graph.triangle_nodes(g_tri))
    assert path_length(line) == pytest.approx(expected, rel=1e-9)
    smoothed = graph.path(start, goal)
    assert path_length(smoothed) <= path_length(line) + 1e-12


def test_sphere_pole_to_pole_close_to_half_circumference():
    verts, tris = uv_sphere(radius=2.0)
    graph, bvh = graph_of(verts, tris)
    assert graph.n_vertices == 16 * 32 - 32 + 2  # seam and poles welded
    line = graph.path(np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, -3.0]))
    assert line is not None
    length = path_length(line)
    assert math.pi * 2.0 * 0.97 <= length <= math.pi * 2.0 * 1.25
    assert np.all(surface_distance(bvh, line) < ON_SURFACE)
    assert np.all(surface_distance(bvh, along(line)) < ON_SURFACE)


def test_floor_to_box_top_climbs_the_side():
    lo, hi = (-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)
    verts, tris = merge(floor(), box(lo, hi))
    graph, bvh = graph_of(verts, tris, reach=0.05)
    assert graph.n_bridges > 0
    start, goal = np.array([4.0, 3.0, 0.5]), np.array([0.1, 0.0, 1.5])
    line = graph.path(start, goal)
    assert line is not None
    assert_allclose(line[0], [4.0, 3.0, 0.0], atol=1e-6)
    assert_allclose(line[-1], [0.1, 0.0, 1.0], atol=1e-6)
    assert np.all(surface_distance(bvh, line) < ON_SURFACE)
    samples = along(line)
    assert not strictly_inside((line[1:] + line[:-1]) / 2.0, lo, hi).any()
    assert not strictly_inside(samples, lo, hi).any()
    assert np.all(surface_distance(bvh, samples) < ON_SURFACE)  # the corners touch the floor: no air gap
    flat = math.dist((4.0, 3.0), (0.5, 0.5))  # to the nearest box corner, then up and across the top
    assert flat <= path_length(line) <= 1.25 * (flat + 1.0 + math.dist((0.5, 0.5), (0.1, 0.0)))
    # The floor is two triangles: the smoothed route goes straight to the box, not via a far floor corner.
    assert np.all(np.abs(line[:, :2]) <= 4.0 + 1e-9)


def test_bridges_cross_small_gaps_only():
    lifted = box((-0.5, -0.5, 0.04), (0.5, 0.5, 1.04))
    verts, tris = merge(floor(), lifted)
    start, goal = np.array([3.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.1])
    graph, bvh = graph_of(verts, tris, reach=0.1)
    line = graph.path(start, goal)
    assert line is not None
    gaps = surface_distance(bvh, along(line, 1))
    assert gaps.max() == pytest.approx(0.02, abs=1e-4)  # one jump of 0.04, sampled at its midpoint
    assert RouteGraph.build(verts, tris, bvh, 0.01).path(start, goal) is None


def test_far_apart_objects_are_unreachable():
    verts, tris = merge(box(), box((10.0, 0.0, 0.0), (11.0, 1.0, 1.0)))
    graph, _ = graph_of(verts, tris, reach=0.5)
    assert graph.n_bridges == 0
    assert graph.path(np.array([0.5, 0.5, 1.0]), np.array([10.5, 0.5, 1.0])) is None
    assert graph.path(np.array([0.5, 0.5, 1.0]), np.array([0.0, 0.5, 0.5])) is not None


def test_many_objects_use_the_global_tree_and_agree_with_per_object_trees():
    cubes = [box((0.12 * i, 0.0, 0.0), (0.12 * i + 0.1, 0.1, 0.1)) for i in range(70)]  # gaps of 0.02
    verts, tris = merge(*cubes)
    start, goal = np.array([0.05, 0.05, 0.2]), np.array([0.12 * 69 + 0.05, 0.05, 0.2])
    graph, bvh = graph_of(verts, tris, reach=0.03)  # 70 pieces: range queries on the whole BVH
    line = graph.path(start, goal)
    assert line is not None
    assert path_length(line) >= 0.12 * 69
    assert path_length(line) <= 1.25 * (0.12 * 69 + 0.1)
    per_object, _ = graph_of(verts, tris, reach=0.03, per_component_trees_max=100)
    assert per_object.n_bridges == graph.n_bridges
    assert_array_equal(np.sort(per_object.bridge_source), np.sort(graph.bridge_source))
    assert path_length(per_object.path(start, goal)) == pytest.approx(path_length(line), rel=1e-6)
    assert RouteGraph.build(verts, tris, bvh, 0.01).path(start, goal) is None


def test_room_floor_to_ceiling_goes_up_a_wall():
    lo, hi = (0.0, 0.0, 0.0), (4.0, 3.0, 2.5)
    verts, tris = box(lo, hi, inward=True)
    graph, bvh = graph_of(verts, tris)
    start, goal = np.array([1.0, 1.5, 0.2]), np.array([3.0, 1.5, 2.3])
    line = graph.path(start, goal)
    assert line is not None
    geodesic = math.hypot(2.0, 1.5 + 2.5 + 1.5)  # over the y = 0 wall, unfolded
    assert geodesic - 1e-6 <= path_length(line) <= 1.25 * geodesic
    samples = along(line)
    assert np.all(surface_distance(bvh, np.concatenate([line, samples])) < ON_SURFACE)
    assert np.all(np.all((samples >= -1e-9) & (samples <= np.asarray(hi) + 1e-9), axis=1))


def test_degenerate_triangles_do_not_break_routes():
    verts, tris = box()
    extra = np.array([[0, 0, 1], [0, 1, 1], [4, 4, 4]])  # repeated corners (zero area)
    collinear = np.concatenate([verts, [[0.5, 0.0, 0.0]]])  # a vertex on an edge: a zero-area sliver
    tris = np.concatenate([tris, extra, [[0, 1, 24]]])
    graph, bvh = graph_of(collinear, tris)
    line = graph.path(np.array([0.5, 0.5, 1.2]), np.array([0.5, 0.5, -0.2]))
    assert line is not None and np.all(np.isfinite(line))
    assert path_length(line) <= 2.5
    assert np.all(surface_distance(bvh, line) < ON_SURFACE)


def test_same_triangle_and_bad_input():
    verts, tris = floor()
    graph, _ = graph_of(verts, tris)
    line = graph.path(np.array([1.0, -3.0, 1.0]), np.array([3.0, -4.0, -1.0]))
    assert_allclose(line, [[1.0, -3.0, 0.0], [3.0, -4.0, 0.0]], atol=1e-6)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        graph.path(np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        RouteGraph.build(np.zeros((3, 2)), tris, None, 0.1)
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        RouteGraph.build(verts, np.zeros((2, 4), dtype=int), None, 0.1)
    with pytest.raises(ValueError, match="reach"):
        RouteGraph.build(verts, tris, None, -1.0)


# ---------------------------------------------------------------------------------------------- follower

def hairpin():
    """Out along y = 0 to x = 2, then back along y = 0.1: a route that passes close to itself."""
    out = np.stack([np.linspace(0.0, 2.0, 21), np.zeros(21), np.zeros(21)], axis=1)
    back = np.stack([np.linspace(2.0, 0.0, 21), np.full(21, 0.1), np.zeros(21)], axis=1)
    return np.concatenate([out, back])


def test_follower_advances_monotonically_and_never_skips_the_loop():
    line = hairpin()
    follower = PathFollower(line, window=0.5)
    assert follower.total == pytest.approx(4.1)
    previous = -1.0
    # The walker drifts to the middle between both legs: it must stay on the first leg.
    for x in np.linspace(0.0, 2.0, 41):
        target = follower.lookahead(np.array([x, 0.06, 0.0]), 0.3)
        assert follower.progress >= previous
        previous = follower.progress
        if x < 1.6:
            assert follower.progress == pytest.approx(x, abs=1e-9)
            assert_allclose(target, [x + 0.3, 0.0, 0.0], atol=1e-9)
    # Past the bend the walker is nearer the way back; the window reaches it (2.1 + 0.15 = 2.25).
    assert follower.progress == pytest.approx(2.25, abs=1e-9)
    assert follower.remaining(np.array([1.6, 0.1, 0.0])) == pytest.approx(1.6, abs=1e-9)
    # A point farther ahead than the window only moves the progress by the window.
    assert follower.remaining(np.array([0.2, 0.1, 0.0])) == pytest.approx(4.1 - 2.5 - 0.5, abs=1e-9)
    # Walking backward never winds the progress back.
    before = follower.progress
    follower.advance(np.array([1.5, 0.1, 0.0]))
    assert follower.progress == before
    assert_allclose(follower.lookahead(np.array([0.0, 0.1, 0.0]), 10.0), line[-1])
    # Each query moves at most a window ahead, so reaching the far end takes a few.
    remaining = [follower.remaining(np.array([0.0, 0.1, 0.0])) for _ in range(3)]
    assert remaining == pytest.approx([0.1, 0.0, 0.0], abs=1e-9)
    assert follower.progress >= follower.total


def test_follower_without_window_and_deepcopy():
    follower = PathFollower(hairpin())
    follower.advance(np.array([0.5, 0.0, 0.0]))
    clone = copy.deepcopy(follower)
    clone.advance(np.array([0.5, 0.1, 0.0]))  # no window: jumps to the nearest point ahead, on the way back
    assert clone.progress == pytest.approx(2.0 + 0.1 + 1.5)
    assert follower.progress == pytest.approx(0.5)
    assert not np.shares_memory(clone.points, follower.points)
    single = PathFollower(np.array([[1.0, 2.0, 3.0]]))
    assert_allclose(single.lookahead(np.zeros(3), 1.0), [1.0, 2.0, 3.0])
    assert single.remaining(np.zeros(3)) == 0.0
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        PathFollower(np.zeros((3, 2)))
