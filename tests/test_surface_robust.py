"""The simulation core on awkward surfaces: sizes far from the spider's, far-away objects, and the same
scene in different processes. Pure core (numpy + mathutils), no Blender scene."""

import contextlib
import signal
import tracemalloc

import bpy  # noqa: F401  (mathutils needs bpy imported first)
import numpy as np
import pytest

from arachnid_addon.sim.model import Spider, SpiderParams, start_state
from arachnid_addon.sim.simulate import simulate
from arachnid_addon.sim.world import World
from tests import scenes

FPS = 24.0


def _square(size: float, z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A ``size`` x ``size`` metre square of two triangles centred on the origin at height ``z``, normal +Z."""
    h = size / 2.0
    vertices = np.array([[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]], dtype=np.float64)
    return vertices, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)


@contextlib.contextmanager
def _time_limit(seconds: int):
    """Raise TimeoutError in the block after ``seconds`` (a guard against hangs, not a timing)."""
    def expire(_signum, _frame):
        raise TimeoutError(f"took more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize(("size", "span"), [(20.0, 0.0025), (4.0, 1e-5), (500.0, 0.0025)])
def test_preparing_a_walk_does_not_grow_with_the_surface_size_in_spans(size, span):
    """A tiny spider on a large plane of two triangles (8,000 to 400,000 spans across): building the world,
    a wandering walk near the rim (its border index) and a walk to a target (its route graph) stay small
    in memory. Sampling the borders every fifth of a span took 32 MB on the smallest of these and never
    finished on the others."""
    vertices, triangles = _square(size)
    near_rim = np.array([size / 2.0 - 0.5 * span, 0.0, 0.001 * span])
    start, target = np.array([0.0, -span, 0.001 * span]), (0.0, 2.0 * span, 0.0)  # across the diagonal
    tracemalloc.start()
    try:
        with _time_limit(60):
            world = World.build(vertices, triangles)
            wanderer = Spider(SpiderParams(span=span, speed=span, seed=1))
            walker = Spider(SpiderParams(span=span, speed=span, seed=1, target=target))
            wander, walk = simulate(world, [wanderer, walker], [near_rim, start], 6, FPS)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8e6, f"preparing the walk peaked at {peak / 1e6:.1f} MB"
    for records in (wander, walk):
        origins = np.array([r.origin for r in records])
        assert np.abs(origins[:, 2]).max() < 0.01 * span, "the spider left the plane"
        assert np.linalg.norm(origins[-1] - origins[0]) > 0.01 * span, "the spider did not walk"
    assert world.route_graphs, "the walk to the target was routed"


def test_a_larger_spider_routed_after_a_smaller_one_gets_its_own_bridges():
    """A 1 m platform floats 0.15 m above a floor: a spider of span 0.25 m (bridging 0.075 m) cannot get
    onto it, one of span 1 m (0.3 m) can, whichever of them was routed first on the shared world."""
    floor_v, floor_t = _square(10.0)
    box_v, box_t = scenes._box(np.array([0.5, 0.5, 0.25]))
    box_v = box_v + (0.0, 0.0, 0.4)  # bottom at z = 0.15
    world = World.build(np.concatenate([floor_v, box_v]), np.concatenate([floor_t, box_t + len(floor_v)]))
    start, goal = np.array([3.0, 0.0, 0.001]), (0.0, 0.0, 0.651)

    def can_reach(span):
        state = start_state(world, Spider(SpiderParams(span=span, speed=span, seed=1, target=goal)), start,
                            up_hint=np.array([0.0, 0.0, 1.0]))
        return state.route_found

    assert [can_reach(0.25), can_reach(1.0), can_reach(0.25)] == [False, True, False]


def _fine_floor_and_far_cube() -> tuple[np.ndarray, np.ndarray, int, int]:
    """A 0.2 m floor of 5 mm cells (3,200 triangles) at the origin and a 2 m cube 10 km away: vertices,
    triangles, and how many of each belong to the floor (it comes first)."""
    cells = 40
    coords = np.linspace(-0.1, 0.1, cells + 1)
    gx, gy = np.meshgrid(coords, coords, indexing="ij")
    floor_v = np.stack([gx, gy, np.zeros_like(gx)], axis=-1).reshape(-1, 3)
    floor_t = scenes._grid_triangles(cells, cells)
    cube_v, cube_t = scenes._box(np.array([1.0, 1.0, 1.0]))
    cube_v = cube_v + (1.0e4, 0.0, 0.0)
    return (np.concatenate([floor_v, cube_v]), np.concatenate([floor_t, cube_t + len(floor_v)]),
            len(floor_v), len(floor_t))


def test_a_far_away_object_does_not_change_how_a_fine_floor_is_judged():
    """Degenerate triangles, welding and the route graph judge each piece at its own scale: a cube 10 km
    away leaves a floor of 5 mm cells with all its triangles, the same welded connectivity as alone, and
    a route and a walk across it (the scene's extent once made 5 mm cells count as dust, and welded them
    together 10 mm at a time)."""
    vertices, triangles, n_floor_v, n_floor_t = _fine_floor_and_far_cube()
    alone = World.build(vertices[:n_floor_v], triangles[:n_floor_t])
    world = World.build(vertices, triangles)
    assert world.surface.dropped == 0 and world.surface.n_triangles == len(triangles)
    floor_tris, floor_welded = alone.tracker.welded
    tris, welded = world.tracker.welded
    np.testing.assert_array_equal(tris[:n_floor_t], floor_tris)
    np.testing.assert_array_equal(welded[:len(floor_welded)], floor_welded)
    assert len(welded) == len(floor_welded) + 8, "the cube's 24 corners weld to 8"

    span = 0.02
    start, goal = np.array([-0.03, 0.001, 0.0001]), (0.03, 0.001, 0.0)
    route = world.route(start, np.array(goal), 0.3 * span)
    assert route is not None and len(route) == 2, "straight across a flat floor"
    spider = Spider(SpiderParams(span=span, speed=span, seed=1, target=goal))
    records = simulate(world, [spider], [start], 120, FPS)[0]
    origins = np.array([r.origin for r in records])
    ups = np.array([r.frame[:, 2] for r in records])
    assert np.abs(origins[:, 2]).max() < 0.01 * span and ups[:, 2].min() > 0.99, "the spider left the floor"
    assert np.linalg.norm(origins[-1] - goal) < 0.2 * span, f"ended {origins[-1]}, not at {goal}"


# ---------------------------------------------------------------------------------------------- exact ties

def _tie_starts() -> dict:
    """Surfaces with a start exactly on a vertex many triangles share: (vertices, triangles, start) by name."""
    sphere_v, sphere_t = scenes._uv_sphere(2.0)
    cube_v, cube_t = scenes._box(np.array([1.5, 1.5, 1.5]))
    terrain = scenes.noise_terrain(1.0, resolution=24)
    centre = terrain.vertices[np.argmin(np.linalg.norm(terrain.vertices[:, :2], axis=1))]
    return {"sphere_pole": (sphere_v, sphere_t, np.array([0.0, 0.0, 2.0])),
            "cube_corner": (cube_v, cube_t, np.array([1.5, 1.5, 1.5])),
            "grid_vertex": (terrain.vertices, terrain.triangles, centre)}


def _wander_digest(world: World, start: np.ndarray) -> str:
    """SHA-256 of every recorded number of a 2 s wander (span 1 m, speed 1 m/s, seed 1, 24 fps) from ``start``."""
    import hashlib

    spider = Spider(SpiderParams(span=1.0, speed=1.0, seed=1))
    digest = hashlib.sha256()
    for r in simulate(world, [spider], [start], 48, FPS)[0]:
        for value in (r.origin, r.frame, r.angles, r.abdomen_pitch, r.abdomen_sway, r.palps, r.contact):
            digest.update(np.ascontiguousarray(value).tobytes())
    return digest.hexdigest()


class _OtherTie:
    """A BVH that answers every query with the highest-indexed of the triangles tied for it, as Blender's
    BVH may do in another process (it returns any one of them)."""

    def __init__(self, surface):
        self.bvh, self.surface = surface.bvh, surface
        self.find_nearest_range = self.bvh.find_nearest_range

    def find_nearest(self, point, distance=None):
        found = self.bvh.find_nearest(point) if distance is None else self.bvh.find_nearest(point, distance)
        if found[0] is None:
            return found
        tied = [e for e in self.bvh.find_nearest_range(point, found[3] + 1e-6) if e[3] <= found[3] + 1e-7]
        return max(tied, key=lambda e: e[2]) if tied else found

    def ray_cast(self, origin, direction, distance=None):
        from mathutils import Vector
        from mathutils.geometry import intersect_ray_tri

        found = self.bvh.ray_cast(origin, direction) if distance is None else \
            self.bvh.ray_cast(origin, direction, distance)
        if found[0] is None:
            return found
        best = found
        for _co, normal, index, _d in self.bvh.find_nearest_range(found[0], 1e-6):
            corners = [Vector(p) for p in self.surface.vertices[self.surface.triangles[index]].tolist()]
            hit = intersect_ray_tri(*corners, direction, origin, False)
            if hit is not None and abs((hit - origin).length - found[3]) <= 1e-7 and index > best[2]:
                best = (hit, normal, index, (hit - origin).length)
        return best


@pytest.mark.parametrize("name", ["sphere_pole", "cube_corner", "grid_vertex"])
def test_a_walk_does_not_depend_on_which_tied_triangle_the_bvh_returns(name):
    """Started exactly on a vertex (the pole of a UV sphere, shared by 32 triangles; a cube's corner; a
    grid vertex) and wandering on, the spider walks bit for bit the same whether the BVH answers each tied
    query with the lowest- or the highest-indexed triangle (which one it returns differs between processes)."""
    from arachnid_addon.sim.orientation import PolygonTracker
    from arachnid_addon.sim.surface import Surface

    vertices, triangles, start = _tie_starts()[name]
    plain = World.build(vertices, triangles)
    other = Surface(vertices, triangles, bvh=_OtherTie(plain.surface))
    assert _wander_digest(World(other, PolygonTracker(other)), start) == _wander_digest(plain, start)


@pytest.mark.parametrize("name", ["sphere_pole", "cube_corner", "grid_vertex"])
def test_a_walk_does_not_depend_on_the_order_the_triangles_are_listed_in(name):
    """The same triangles in another order, each starting from another corner (Blender lists a mesh's loop
    triangles so, differently in every process), walk bit for bit the same."""
    vertices, triangles, start = _tie_starts()[name]
    rng = np.random.default_rng(7)
    shuffled = np.roll(triangles[rng.permutation(len(triangles))], 1, axis=1)
    assert _wander_digest(World.build(vertices, shuffled), start) == \
        _wander_digest(World.build(vertices, triangles), start)


_BLENDER_SPHERE = """
import bpy
import numpy as np
from arachnid_addon.sim.world import World
from tests.test_surface_robust import _wander_digest

bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=2.0)
mesh = bpy.context.active_object.data
mesh.calc_loop_triangles()
co = np.empty(3 * len(mesh.vertices))
mesh.vertices.foreach_get("co", co)
tri = np.empty(3 * len(mesh.loop_triangles), dtype=np.int64)
mesh.loop_triangles.foreach_get("vertices", tri)
co, tri = co.reshape(-1, 3), tri.reshape(-1, 3)
print(_wander_digest(World.build(co, tri), co[np.argmax(co[:, 2])]))
"""


def _fresh_runs(script: str, runs: int) -> list[list[str]]:
    """What ``script`` prints, split in words, in each of ``runs`` new Python processes (run from the repo)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    return [subprocess.run([sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=300,
                           check=True).stdout.split() for _ in range(runs)]


def test_a_blender_uv_sphere_walks_the_same_from_its_pole_in_every_fresh_process():
    """Blender's UV sphere primitive, read as the bake reads a mesh (its loop triangles come out in another
    order in each process), wandered on from the pole shared by 48 triangles: the same walk in three new
    processes (before, the three nearly always all differed)."""
    runs = _fresh_runs(_BLENDER_SPHERE, 3)
    assert len(runs[0]) == 1 and runs[0] == runs[1] == runs[2]


def test_the_same_scene_walks_the_same_in_two_fresh_processes():
    """Every recorded number of the three tied starts' wanders agrees between two new Python processes."""
    script = ("import bpy\nfrom tests.test_surface_robust import _tie_starts, _wander_digest\n"
              "from arachnid_addon.sim.world import World\n"
              "for v, t, s in _tie_starts().values():\n    print(_wander_digest(World.build(v, t), s))\n")
    runs = _fresh_runs(script, 2)
    assert len(runs[0]) == 3 and runs[0] == runs[1]


# ---------------------------------------------------------------------------------------------- the parts

def test_border_index_finds_the_exact_nearest_border_point_with_a_bounded_number_of_pieces():
    """Against brute force over seeded random segments from 1 mm to 100 m long: the same nearest point and
    distance within the radius (None beyond it), from at most 16 pieces per segment."""
    from arachnid_addon.sim.borders import Borders

    rng = np.random.default_rng(3)
    starts = rng.uniform(-5.0, 5.0, (60, 3))
    ends = starts + rng.normal(size=(60, 3)) * 10.0 ** rng.uniform(-3.0, 2.0, (60, 1))
    borders = Borders(starts, ends, 0.05)
    assert borders.n_pieces <= 16 * len(starts)
    d = ends - starts
    for point in rng.uniform(-6.0, 6.0, (300, 3)):
        t = np.clip(np.einsum("ij,ij->i", point - starts, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
        closest = starts + d * t[:, None]
        gaps = np.linalg.norm(closest - point, axis=1)
        radius = float(np.sort(gaps)[2])  # the third nearest segment is exactly at the radius
        found = borders.nearest(point, radius)
        assert found is not None
        np.testing.assert_allclose(found[1], gaps.min(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.array(found[0]), closest[np.argmin(gaps)], atol=1e-5)
        assert borders.nearest(point, 0.999 * gaps.min()) is None


def test_per_vertex_weld_tolerances_weld_a_fine_mesh_and_a_coarse_one_each_at_its_own_precision():
    """Two vertices 1 um apart on a 5 mm grid stay apart; two 1 mm apart on a 10 km-away 100 m grid merge:
    a single scene-wide tolerance cannot do both."""
    from arachnid_addon.sim.topology import weld_tolerances, weld_vertices

    def two_triangles(origin, size, gap):
        """Two triangles side by side whose facing corners are ``gap`` apart (vertices 2 and 3)."""
        corners = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 0], [2, 0, 0], [2, 1, 0]]) * size
        corners[3, 0] += gap
        return corners + origin

    vertices = np.concatenate([two_triangles((0.0, 0.0, 0.0), 0.005, 1e-6),
                               two_triangles((1e4, 0.0, 0.0), 100.0, 1e-3)])
    tris = np.array([[0, 1, 2], [3, 4, 5]])
    tris = np.concatenate([tris, tris + 6])
    remap, welded = weld_vertices(vertices, weld_tolerances(vertices, tris))
    assert remap[2] != remap[3], "1 um on a 5 mm mesh is a real gap"
    assert remap[8] == remap[9], "1 mm at 10 km is float32 rounding"
    assert len(welded) == 11
