"""Issue #13's speed measurement, exactly as the issue states it (inside Blender, the add-on installed and
enabled by ``bench/run.py``).

The scene: a 24 S x 24 S grid of 120 x 120 quads (``bpy.ops.mesh.primitive_grid_add``) displaced by a Displace
modifier with a Clouds texture (noise scale 2.5 S, strength 1.2 S, mid level 0.5), spiders from
``bpy.ops.arachnid.spider_add`` wandering at 1 S/s, started 2.5 S apart on a square grid round the middle,
each with its own seed and heading, 240 frames at 24 fps. More than 16 spiders stand on a 64 S x 64 S grid of
320 x 320 quads (the same quads, the same Clouds), so the swarm has as much room round it.

Cost: the bake operator's whole time (``bpy.ops.arachnid.bake``: reading the surface, building its structures,
simulating, writing keys; the add-on's caches emptied first, so every bake reads and builds the surface again)
over spider-frames, in units of one downward ``BVHTree.ray_cast`` from 5 S above a random point of the same
surface (the fastest of nine passes of 2,000 casts, timed right after each bake in the same process). Every
row is the median of several runs with their spread (min-max). Besides:

* the live preview: ``scene.frame_set(f)`` one frame forward at a time with the rigs unbaked (1 and 16
  spiders), the frame-change handlers' own time apart from Blender's evaluation of the rigs and their skins;
* triangle scaling: one spider on the same 24 S Clouds grid at 10k .. 1M triangles, the bake's time without
  its surface read and World build (those are reported apart);
* where the time goes: a cProfile of one whole bake, split into surface read, World build, start states,
  simulation, pose mapping, key writing and the rest; the same for the preview's frames; and the simulation
  core function by function (per spider-frame, in ray-eq: shares of the profiled simulation times the
  unprofiled one).
"""

from __future__ import annotations

import cProfile
import gc
import hashlib
import math
import pstats
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from . import blender_scene as bs
from . import timing

SPAN = 0.25  # metres: S
FPS = 24
FRAMES = 240
GRID_S, QUADS = 24.0, 120  # the grid
SWARM_GRID_S, SWARM_QUADS = 64.0, 320  # more than SMALL_CROWD spiders: the same quads on a wider grid
SMALL_CROWD = 16
NOISE_S, STRENGTH_S, MID_LEVEL = 2.5, 1.2, 0.5
SPACING_S = 2.5
RAY_HEIGHT_S, RAY_CASTS, RAY_PASSES = 5.0, 2000, 9

#: Issue #13's limits: ray-eq per spider-frame of the whole bake, ms per preview frame, triangle ratio.
BAKE_LIMITS = {1: 450.0, 16: 120.0, 256: 60.0}
BAKE_AIM_1 = 250.0
PREVIEW_LIMITS_MS = {1: 1.0, 16: 10.0}
TRIANGLE_RATIO_LIMIT = 1.5


@dataclass
class Config:
    bake_spiders: tuple[int, ...] = (1, 4, 16, 64, 256)
    runs: dict = field(default_factory=lambda: {1: 7, 4: 5, 16: 5, 64: 3, 256: 3})
    preview_spiders: tuple[int, ...] = (1, 16)
    preview_frames: int = 96
    preview_runs: int = 3
    triangles: tuple[int, ...] = (10_000, 30_000, 100_000, 300_000, 1_000_000)
    triangle_runs: int = 3
    frames: int = FRAMES

    @classmethod
    def quick(cls) -> Config:
        return cls(bake_spiders=(1, 16), runs={1: 3, 16: 2}, preview_frames=24, preview_runs=1,
                   triangles=(10_000, 100_000), triangle_runs=1, frames=72)


def _addon(name: str):
    """A module of the installed add-on (``name`` relative to ``arachnid_addon``)."""
    return sys.modules[f"bl_ext.user_default.arachnid.arachnid_addon.{name}"]


# ----------------------------------------------------------------------------------------------------------
# The scene


def clouds_grid(size_S: float, quads: int, span: float = SPAN) -> bpy.types.Object:
    """The issue's terrain: a grid of ``quads`` x ``quads`` quads, ``size_S`` spans a side, with a Displace
    modifier and a Clouds texture, in a new collection :data:`bench.blender_scene.SURFACE_COLLECTION`."""
    coll = bpy.data.collections.new(bs.SURFACE_COLLECTION)
    bpy.context.scene.collection.children.link(coll)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=quads, y_subdivisions=quads, size=size_S * span)
    grid = bpy.context.active_object
    for c in list(grid.users_collection):
        c.objects.unlink(grid)
    coll.objects.link(grid)
    tex = bpy.data.textures.new("Clouds", type="CLOUDS")
    tex.noise_scale = NOISE_S * span
    mod = grid.modifiers.new("Displace", "DISPLACE")
    mod.texture = tex
    mod.strength = STRENGTH_S * span
    mod.mid_level = MID_LEVEL
    grid.data.materials.append(bs.surface_material(span))
    return grid


def quads_for(triangles: int) -> int:
    """Quads a side of a grid with about ``triangles`` triangles (two per quad)."""
    return round(math.sqrt(triangles / 2.0))


def evaluated_surface(objects) -> tuple[np.ndarray, np.ndarray]:
    """World vertices and triangles of the evaluated ``objects``, as the add-on reads them."""
    from arachnid_addon.blender import scene_io

    return scene_io.read_surface(bpy.context.evaluated_depsgraph_get(), objects)


def start_points(count: int, bvh, span: float = SPAN) -> tuple[np.ndarray, np.ndarray]:
    """Surface points (N, 3) and upward normals (N, 3) of ``count`` starts 2.5 S apart round the middle."""
    side = int(math.ceil(math.sqrt(count)))
    idx = np.arange(count)
    xy = np.stack([(idx % side - (side - 1) / 2), (idx // side - (side - 1) / 2)], 1) * SPACING_S * span
    points, normals = [], []
    for x, y in xy.tolist():
        loc, normal, _i, _d = bvh.ray_cast(Vector((x, y, 100.0 * span)), Vector((0.0, 0.0, -1.0)))
        n = np.array(normal)
        points.append(np.array(loc))
        normals.append(n if n[2] >= 0 else -n)
    return np.array(points), np.array(normals)


@dataclass
class Scene:
    """A built scene: the terrain, its BVH (as the add-on builds it), the ray origins, the rigs."""

    grid: bpy.types.Object
    vertices: np.ndarray
    triangles: np.ndarray
    bvh: BVHTree
    ray_origins: list
    rigs: list
    build_s: float


def build_scene(spiders: int, size_S: float, quads: int, preview: bool, frames: int) -> Scene:
    """An empty file with the Clouds grid and ``spiders`` wandering rigs on it (their Live Preview as given)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, frames
    scene.frame_set(1)
    t0 = time.perf_counter()
    grid = clouds_grid(size_S, quads)
    bpy.context.view_layer.update()
    verts, tris = evaluated_surface([grid])
    bvh = BVHTree.FromPolygons(verts.tolist(), tris.tolist(), all_triangles=True)
    build_s = time.perf_counter() - t0
    points, normals = start_points(spiders, bvh)
    headings = np.random.default_rng(13).uniform(0.0, 2.0 * np.pi, spiders)
    rigs = []
    for k in range(spiders):
        rig = bs.add_spider(points[k], normals[k], SPAN, bpy.data.collections[bs.SURFACE_COLLECTION], None,
                            seed=k + 1, heading=float(headings[k]))
        rig.arachnid.speed = SPAN  # 1 S/s
        rig.arachnid.preview = preview
        rigs.append(rig)
    bpy.context.view_layer.update()
    return Scene(grid, verts, tris, bvh, ray_origins(verts, tris), rigs, build_s)


# ----------------------------------------------------------------------------------------------------------
# The unit: one downward ray cast


def ray_origins(vertices: np.ndarray, triangles: np.ndarray, count: int = RAY_CASTS, span: float = SPAN,
                seed: int = 0) -> list:
    """``count`` points 5 S above random points of the surface (triangles picked by area, then a uniform point
    in each)."""
    rng = np.random.default_rng(seed)
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    pick = rng.choice(len(triangles), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    points = a[pick] + u[:, None] * (b - a)[pick] + v[:, None] * (c - a)[pick]
    points[:, 2] += RAY_HEIGHT_S * span
    return [Vector(p) for p in points.tolist()]


def ray_unit(bvh: BVHTree, origins: list, passes: int = RAY_PASSES) -> float:
    """Seconds per downward ``ray_cast`` from ``origins``: the fastest of ``passes`` passes."""
    down = Vector((0.0, 0.0, -1.0))
    cast = bvh.ray_cast
    best = math.inf
    for _ in range(passes):
        t0 = time.perf_counter()
        for o in origins:
            cast(o, down)
        best = min(best, time.perf_counter() - t0)
    return best / len(origins)


# ----------------------------------------------------------------------------------------------------------
# Timed bakes


def _clear_addon_caches() -> None:
    """Empty the add-on's caches (surface worlds, preview groups), so the next bake reads and builds again."""
    _addon("blender.preview").clear_caches()
    gc.collect()


def _stats(values: list[float]) -> dict:
    return {"median": float(statistics.median(values)), "min": float(min(values)), "max": float(max(values)),
            "all": [float(v) for v in values]}


def key_digest(rigs) -> str:
    """A hash of every key the bake wrote on ``rigs`` (channels, frames, values, interpolation)."""
    keys = _addon("blender.keys")
    h = hashlib.sha256()
    for rig in rigs:
        anim = rig.animation_data
        fcurves = keys.fcurves_of(rig, anim.action) if anim is not None and anim.action is not None else ()
        for fc in sorted(fcurves, key=lambda f: (f.data_path, f.array_index)):
            points = fc.keyframe_points
            co = np.empty(2 * len(points), dtype=np.float32)
            points.foreach_get("co", co)
            interp = np.empty(len(points), dtype=np.int32)
            points.foreach_get("interpolation", interp)
            h.update(f"{fc.data_path}[{fc.array_index}]".encode() + co.tobytes() + interp.tobytes())
    return h.hexdigest()[:16]


def _bake_split() -> dict | None:
    """The bake operator's own timing of its last run (``operators.bake.LAST_TIMING``), if it keeps one."""
    found = getattr(_addon("operators.bake"), "LAST_TIMING", None)
    return dict(found) if found else None


def timed_bakes(sc: Scene, runs: int, frames: int) -> dict:
    """``runs`` whole bakes of every rig of ``sc`` from scratch, each followed by the ray unit; the keys of the
    last are hashed, then every bake is cleared again."""
    bs.select_only(sc.rigs)
    spider_frames = len(sc.rigs) * frames
    seconds, rays, costs, splits = [], [], [], []
    digest = None
    for run in range(runs):
        _clear_addon_caches()
        t0 = time.perf_counter()
        done = bpy.ops.arachnid.bake(frame_start=1, frame_end=frames)
        t = time.perf_counter() - t0
        ray = ray_unit(sc.bvh, sc.ray_origins)
        if done != {"FINISHED"}:
            raise RuntimeError(f"bake returned {done}")
        split = _bake_split()
        if run == runs - 1:
            digest = key_digest(sc.rigs)
        if bpy.ops.arachnid.bake_clear() != {"FINISHED"}:
            raise RuntimeError("bake_clear did not finish")
        seconds.append(t)
        rays.append(ray)
        costs.append(t / spider_frames / ray)
        if split:
            splits.append(split)
    out = {"spiders": len(sc.rigs), "frames": frames, "triangles": int(len(sc.triangles)), "runs": runs,
           "seconds": _stats(seconds), "ray_us": _stats([1e6 * r for r in rays]),
           "ms_per_spider_frame": _stats([1e3 * t / spider_frames for t in seconds]),
           "ray_equivalents": _stats(costs), "key_digest": digest}
    if splits:
        out["split_s"] = {k: float(statistics.median(s[k] for s in splits)) for k in splits[0]}
    return out


def bake_row(spiders: int, cfg: Config) -> dict:
    size, quads = (GRID_S, QUADS) if spiders <= SMALL_CROWD else (SWARM_GRID_S, SWARM_QUADS)
    sc = build_scene(spiders, size, quads, preview=False, frames=cfg.frames)
    row = timed_bakes(sc, cfg.runs.get(spiders, 3), cfg.frames)
    row.update({"grid_S": size, "quads": quads, "limit": BAKE_LIMITS.get(spiders)})
    return row


def triangle_row(triangles: int, cfg: Config) -> dict:
    """One spider on the 24 S Clouds grid of about ``triangles`` triangles: the bake without its surface read
    and World build (reported apart, from the bake's own timing or else a cProfile of one more bake)."""
    quads = quads_for(triangles)
    sc = build_scene(1, GRID_S, quads, preview=False, frames=cfg.frames)
    row = timed_bakes(sc, cfg.triangle_runs, cfg.frames)
    split = row.get("split_s")
    if split is None:  # an add-on without its own bake timing: profile one more bake for the surface's share
        split = bake_profile(sc, cfg.frames)["split_s"]
        surface = (split["surface read"] + split["World build"]) * row["seconds"]["median"] / split["total"]
    else:
        surface = split["surface_s"]
    sim_s = row["seconds"]["median"] - surface
    ray_s = row["ray_us"]["median"] * 1e-6
    row.update({"quads": quads, "surface_s": surface, "walk_ms_per_spider_frame": 1e3 * sim_s / cfg.frames,
                "walk_ray_equivalents": sim_s / cfg.frames / ray_s})
    return row


# ----------------------------------------------------------------------------------------------------------
# Where a bake's time goes

#: (label, file name, function name): the bake's phases, by the functions that run them (cumulative time).
BAKE_PHASES = (
    ("surface read", "scene_io.py", "read_surface"),
    ("World build", "world.py", "build"),
    ("start states", "model.py", "start_state"),
    ("simulation", "simulate.py", "advance"),
    ("pose mapping", "posing.py", "bake_channels"),
    ("key checks", "keys.py", "check_bake"),
    ("key writing", "keys.py", "write_bake"),
)


def _cumulative(stats: dict, filename: str, function: str) -> float:
    return sum(v[3] for f, v in stats.items() if f[0].endswith("/" + filename) and f[2] == function)


def bake_profile(sc: Scene, frames: int) -> dict:
    """cProfile one whole bake of ``sc``'s rigs (caches emptied): profiled seconds by phase."""
    bs.select_only(sc.rigs)
    _clear_addon_caches()
    prof = cProfile.Profile()
    prof.enable()
    done = bpy.ops.arachnid.bake(frame_start=1, frame_end=frames)
    prof.disable()
    if done != {"FINISHED"}:
        raise RuntimeError(f"bake returned {done}")
    bpy.ops.arachnid.bake_clear()
    stats = pstats.Stats(prof).stats
    total = _cumulative(stats, "bake.py", "execute")
    split = {label: _cumulative(stats, fname, func) for label, fname, func in BAKE_PHASES}
    split["other"] = total - sum(split.values())
    split["total"] = total
    return {"split_s": split, "spider_frames": len(sc.rigs) * frames}


def core_profile(sc: Scene, frames: int) -> dict:
    """cProfile only the simulation of one more bake of ``sc``'s rigs (the profiler runs inside each
    ``Simulation.advance`` call alone): see :func:`core_breakdown`."""
    simulate = _addon("sim.simulate")
    original = simulate.Simulation.advance
    prof = cProfile.Profile()

    def advance(self):
        prof.enable()
        try:
            return original(self)
        finally:
            prof.disable()

    bs.select_only(sc.rigs)
    _clear_addon_caches()
    simulate.Simulation.advance = advance
    try:
        done = bpy.ops.arachnid.bake(frame_start=1, frame_end=frames)
    finally:
        simulate.Simulation.advance = original
    if done != {"FINISHED"}:
        raise RuntimeError(f"bake returned {done}")
    bpy.ops.arachnid.bake_clear()
    return core_breakdown(pstats.Stats(prof).stats, len(sc.rigs) * (frames - 1))


def _sim_function(func: tuple) -> str | None:
    """'module.function' for a function of the add-on's ``sim`` package, else None."""
    path = Path(func[0])
    if path.parent.name != "sim" or path.parent.parent.name != "arachnid_addon":
        return None
    return f"{path.stem}.{func[2]}"


def core_breakdown(stats: dict, steps: int) -> dict:
    """Profiled time of the simulation by sim function: each function's own time plus the library calls
    (BVH, numpy, mathutils, builtins) it makes, charged to its sim callers by call time, so the functions add
    up to the whole; by module too; the BVH queries per spider-step. ``steps``: spider-steps simulated."""
    owners = timing.charged_to(stats, _sim_function, "(other)")

    by_function: dict[str, float] = {}
    bvh = {"seconds": 0.0, "calls": 0}
    for func, (_cc, nc, tt, _ct, _callers) in stats.items():
        for m, share in owners(func).items():
            by_function[m] = by_function.get(m, 0.0) + tt * share
        if func[0] == "~" and any(q in func[2] for q in ("'ray_cast'", "'find_nearest'", "'find_nearest_range'")):
            bvh["seconds"] += tt
            bvh["calls"] += nc
    total = sum(by_function.values())
    functions = dict(sorted(by_function.items(), key=lambda kv: -kv[1]))
    modules: dict[str, float] = {}
    for k, v in functions.items():
        modules[k.split(".")[0]] = modules.get(k.split(".")[0], 0.0) + v
    hot = sorted(stats.items(), key=lambda kv: -kv[1][2])[:15]
    inclusive = sorted(((f, v) for f, v in stats.items() if _sim_function(f) and v[3] < 0.97 * total),
                       key=lambda kv: -kv[1][3])[:25]
    return {"total_s": total, "steps": steps, "functions": dict(list(functions.items())[:40]),
            "modules": dict(sorted(modules.items(), key=lambda kv: -kv[1])),
            "bvh": {"seconds": bvh["seconds"], "share": bvh["seconds"] / total if total else 0.0,
                    "calls_per_step": bvh["calls"] / max(steps, 1)},
            "hot_own": [{"function": f"{Path(f[0]).name}:{f[1]}({f[2]})", "own_s": v[2], "calls": v[1]}
                        for f, v in hot],
            "inclusive": [{"function": f"{Path(f[0]).name}:{f[1]}({f[2]})", "cumulative_s": v[3], "calls": v[1],
                           "share": v[3] / total if total else 0.0} for f, v in inclusive]}


def profile_row(spiders: int, cfg: Config, bake: dict | None) -> dict:
    """Profiles of a bake of ``spiders`` spiders on their terrain: its phases (also per spider-frame in ray-eq
    of the unprofiled bake: each phase's share of the profiled bake times the median bake), and the simulation
    core by function (shares of the profiled simulation times the unprofiled simulation)."""
    size, quads = (GRID_S, QUADS) if spiders <= SMALL_CROWD else (SWARM_GRID_S, SWARM_QUADS)
    sc = build_scene(spiders, size, quads, preview=False, frames=cfg.frames)
    prof = bake_profile(sc, cfg.frames)
    core = prof["core"] = core_profile(sc, cfg.frames)
    ray = ray_unit(sc.bvh, sc.ray_origins)
    spider_frames = spiders * cfg.frames
    unprofiled = bake["seconds"]["median"] if bake else None
    total = prof["split_s"]["total"]
    prof["ray_us"] = 1e6 * ray
    prof["phases"] = {k: {"profiled_s": v, "share": v / total,
                          "ray_eq": (v / total * unprofiled / spider_frames / ray) if unprofiled else None}
                      for k, v in prof["split_s"].items() if k != "total"}
    split = bake.get("split_s") if bake else None
    if split and "simulate_s" in split:
        sim_unprofiled = split["simulate_s"]
    else:
        sim_unprofiled = unprofiled * prof["split_s"]["simulation"] / total if unprofiled else None
    core["unprofiled_simulation_s"] = sim_unprofiled
    for entry in ("functions", "modules"):
        core[entry] = {k: {"profiled_s": v, "share": v / core["total_s"],
                           "ray_eq": (v / core["total_s"] * sim_unprofiled / spider_frames / ray)
                           if sim_unprofiled else None} for k, v in core[entry].items()}
    return prof


# ----------------------------------------------------------------------------------------------------------
# The live preview


class _HandlerClock:
    """Wraps the add-on's frame-change handlers (same names, so unregistering still finds them) and adds up
    the time spent in each."""

    NAMES = ("arachnid_frame_change", "arachnid_frame_change_post")

    def __init__(self):
        self.seconds = dict.fromkeys(self.NAMES, 0.0)
        self.swapped = []

    def __enter__(self):
        for handlers in (bpy.app.handlers.frame_change_pre, bpy.app.handlers.frame_change_post):
            for i, fn in enumerate(list(handlers)):
                name = getattr(fn, "__name__", "")
                if name in self.NAMES:
                    handlers[i] = self._wrap(fn, name)
                    self.swapped.append((handlers, i, fn))
        return self

    def _wrap(self, fn, name):
        seconds = self.seconds

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                seconds[name] += time.perf_counter() - t0

        timed.__name__ = name
        return timed

    def __exit__(self, *exc):
        for handlers, i, fn in self.swapped:
            handlers[i] = fn
        return False


#: (label, file name, function name): the preview's parts, by cumulative time.
PREVIEW_PARTS = (
    ("previewed rigs", "preview.py", "previewed_rigs"),
    ("time dependence", "session.py", "time_dependent"),
    ("keys (settings, surface fingerprint)", "preview.py", "live_groups"),
    ("cache lookup / rebuild", "preview.py", "_group"),
    ("simulation", "simulate.py", "advance"),
    ("posing", "posing.py", "apply_pose"),
    ("post handler", "handler.py", "arachnid_frame_change_post"),
)


def preview_row(spiders: int, cfg: Config) -> dict:
    """The live preview of ``spiders`` unbaked rigs on the issue's grid: ms per ``frame_set`` one frame
    forward (the first frame, which builds the caches, apart), the handlers' share, and a profiled split."""
    sc = build_scene(spiders, GRID_S, QUADS, preview=True, frames=cfg.preview_frames + 1)
    scene = bpy.context.scene
    frame_ms, handler_ms, first_ms, rays = [], [], [], []
    for _run in range(cfg.preview_runs):
        _clear_addon_caches()
        times = []
        with _HandlerClock() as clock:
            t0 = time.perf_counter()
            scene.frame_set(1)  # the caches are empty: this frame reads the surface and builds them
            first_ms.append(1e3 * (time.perf_counter() - t0))
            before = sum(clock.seconds.values())
            for frame in range(2, cfg.preview_frames + 2):
                t0 = time.perf_counter()
                scene.frame_set(frame)
                times.append(time.perf_counter() - t0)
            handler_s = sum(clock.seconds.values()) - before
        rays.append(ray_unit(sc.bvh, sc.ray_origins))
        frame_ms.append(1e3 * float(np.mean(times)))
        handler_ms.append(1e3 * handler_s / len(times))
    root = np.array(sc.rigs[0].pose.bones["root"].location)
    # One more pass, profiled.
    _clear_addon_caches()
    scene.frame_set(1)
    prof = cProfile.Profile()
    prof.enable()
    for frame in range(2, cfg.preview_frames + 2):
        scene.frame_set(frame)
    prof.disable()
    stats = pstats.Stats(prof).stats
    n = cfg.preview_frames
    parts = {label: 1e3 * _cumulative(stats, fname, func) / n for label, fname, func in PREVIEW_PARTS}
    pre = 1e3 * _cumulative(stats, "handler.py", "arachnid_frame_change") / n
    parts["pre handler, rest"] = pre - sum(parts[k] for k in ("previewed rigs", "time dependence",
                                                              "keys (settings, surface fingerprint)",
                                                              "cache lookup / rebuild", "simulation", "posing"))
    ray = min(rays)
    return {"spiders": spiders, "frames": n, "runs": cfg.preview_runs, "limit_ms": PREVIEW_LIMITS_MS.get(spiders),
            "frame_ms": _stats(frame_ms), "handler_ms": _stats(handler_ms),
            "blender_ms": _stats([f - h for f, h in zip(frame_ms, handler_ms, strict=True)]),
            "first_frame_ms": _stats(first_ms), "ray_us": 1e6 * ray,
            "rig_moved_S": float(np.linalg.norm(root)) / SPAN,
            "profiled_ms_per_frame": {"pre handler": pre, **parts}}


# ----------------------------------------------------------------------------------------------------------
# All of it


def run_all(cfg: Config, log=print) -> dict:
    out: dict = {"config": {"span_m": SPAN, "fps": FPS, "frames": cfg.frames, "grid_S": GRID_S, "quads": QUADS,
                            "swarm_grid_S": SWARM_GRID_S, "swarm_quads": SWARM_QUADS, "noise_scale_S": NOISE_S,
                            "strength_S": STRENGTH_S, "mid_level": MID_LEVEL, "spacing_S": SPACING_S},
                 "bake": {}, "preview": {}, "triangles": [], "profile": {}}
    for n in cfg.bake_spiders:
        t0 = time.perf_counter()
        out["bake"][str(n)] = row = bake_row(n, cfg)
        log(f"  bake {n:4d} spiders: {row['ray_equivalents']['median']:.0f} ray-eq "
            f"({row['ray_equivalents']['min']:.0f}-{row['ray_equivalents']['max']:.0f}), "
            f"{row['ms_per_spider_frame']['median']:.3f} ms/spider-frame [{time.perf_counter() - t0:.0f} s]")
    for n in cfg.preview_spiders:
        out["preview"][str(n)] = row = preview_row(n, cfg)
        log(f"  preview {n:2d} spiders: {row['frame_ms']['median']:.2f} ms/frame "
            f"(handlers {row['handler_ms']['median']:.2f} ms)")
    for tri in cfg.triangles:
        t0 = time.perf_counter()
        row = triangle_row(tri, cfg)
        out["triangles"].append(row)
        log(f"  triangles {row['triangles']:8d}: walk {row['walk_ray_equivalents']:.0f} ray-eq, "
            f"{row['walk_ms_per_spider_frame']:.3f} ms/spider-frame, surface {row['surface_s']:.2f} s "
            f"[{time.perf_counter() - t0:.0f} s]")
    for n in (1, 16):
        if str(n) in out["bake"]:
            out["profile"][str(n)] = profile_row(n, cfg, out["bake"][str(n)])
            log(f"  profiled the bake of {n} spider(s)")
    return out


# ----------------------------------------------------------------------------------------------------------
# Report


def triangle_ratio(rows: list[dict]) -> dict | None:
    """Per spider-frame cost (surface build apart) at the most triangles over the fewest: ray-eq and ms."""
    if len(rows) < 2:
        return None
    lo, hi = min(rows, key=lambda r: r["triangles"]), max(rows, key=lambda r: r["triangles"])
    return {"from": lo["triangles"], "to": hi["triangles"],
            "ray_eq": hi["walk_ray_equivalents"] / lo["walk_ray_equivalents"],
            "ms": hi["walk_ms_per_spider_frame"] / lo["walk_ms_per_spider_frame"]}


def _spread(s: dict, fmt: str = ".0f") -> str:
    return f"{s['median']:{fmt}} ({s['min']:{fmt}}–{s['max']:{fmt}})"


def _pass(ok: bool) -> str:
    return "pass" if ok else "**FAIL**"


def targets_rows(r: dict) -> list[list[str]]:
    rows = []
    for n, limit in BAKE_LIMITS.items():
        row = r["bake"].get(str(n))
        if row:
            aim = f" (aim {BAKE_AIM_1:g})" if n == 1 else ""
            rows.append([f"{n} spider{'s' * (n > 1)}, whole bake", f"≤ {limit:g} ray-eq{' each' * (n > 1)}{aim}",
                         _spread(row["ray_equivalents"]), _pass(row["ray_equivalents"]["median"] <= limit)])
    for n, limit in PREVIEW_LIMITS_MS.items():
        row = r["preview"].get(str(n))
        if row:
            rows.append([f"live preview, {n} spider{'s' * (n > 1)}", f"≤ {limit:g} ms a frame",
                         _spread(row["frame_ms"], ".2f") + " ms", _pass(row["frame_ms"]["median"] <= limit)])
    ratio = triangle_ratio(r["triangles"])
    if ratio:
        rows.append([f"{ratio['from'] // 1000}k → {ratio['to'] // 1000}k triangles, per spider-frame "
                     "(surface build apart)", f"≤ {TRIANGLE_RATIO_LIMIT:g}×",
                     f"{ratio['ray_eq']:.2f}× in ray-eq ({ratio['ms']:.2f}× in ms)",
                     _pass(ratio["ray_eq"] <= TRIANGLE_RATIO_LIMIT)])
    return rows


PHASE_HEADERS = ("surface", "start", "simulate", "write", "finish", "outside")


def _phase_cells(b: dict) -> list[str]:
    """The bake's phases in ray-eq per spider-frame (empty cells for an add-on without its own timing)."""
    split = b.get("split_s")
    if not split or "total_s" not in split:
        return [""] * len(PHASE_HEADERS)
    unit = b["spiders"] * b["frames"] * b["ray_us"]["median"] * 1e-6
    seconds = (split["surface_s"], split["prepare_s"] - split["surface_s"], split["simulate_s"],
               split["write_s"], split["finish_s"], b["seconds"]["median"] - split["total_s"])
    return [f"{v / unit:.0f}" for v in seconds]


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |",
            *("| " + " | ".join(row) + " |" for row in rows)]


def markdown(r: dict) -> list[str]:
    lines = ["## Issue #13: speed on the Clouds grid", ""]
    c = r["config"]
    lines += [f"A {c['grid_S']:g} S × {c['grid_S']:g} S grid of {c['quads']} × {c['quads']} quads displaced by a "
              f"Clouds texture (noise scale {c['noise_scale_S']} S, strength {c['strength_S']} S, mid level "
              f"{c['mid_level']}; more than {SMALL_CROWD} spiders: {c['swarm_grid_S']:g} S, {c['swarm_quads']} × "
              f"{c['swarm_quads']} quads), S = {c['span_m']} m, spiders wandering at 1 S/s started {c['spacing_S']} S "
              f"apart, {c['frames']} frames at {c['fps']} fps. Whole bake operator over spider-frames in "
              "ray-eq (one downward `BVHTree.ray_cast` from 5 S above a random surface point, fastest of 9 passes of "
              "2,000, timed right after each bake); median (min–max) of the runs.", ""]
    lines += _table(["issue #13 target", "limit", "measured", "result"], targets_rows(r)) + [""]
    rows = []
    for n, b in r["bake"].items():
        rows.append([n, str(b["triangles"]), str(b["runs"]), _spread(b["seconds"], ".2f"),
                     _spread(b["ms_per_spider_frame"], ".3f"), _spread(b["ray_us"], ".2f"),
                     _spread(b["ray_equivalents"]), *_phase_cells(b), b["key_digest"] or ""])
    lines += ["### Whole bake", ""]
    lines += _table(["spiders", "triangles", "runs", "bake s", "ms / spider-frame", "ray µs",
                     "ray-eq / spider-frame", *PHASE_HEADERS, "key digest"], rows) + [""]
    lines += ["Phases (the operator's own clock, `operators.bake.LAST_TIMING`, medians, in ray-eq per spider-frame): "
              "surface = reading the meshes and building the World; start = the rest of preparing (settings, "
              "checks, start states, pose mappers); write = pose channels and keys; finish = the scene updated "
              "to show the bake and the report; outside = the operator call around `execute`.", ""]
    if r["preview"]:
        lines += ["### Live preview", ""]
        rows = [[n, str(p["frames"]), str(p["runs"]), _spread(p["frame_ms"], ".2f"), _spread(p["handler_ms"], ".2f"),
                 _spread(p["blender_ms"], ".2f"), _spread(p["first_frame_ms"], ".0f"), f"{p['rig_moved_S']:.1f}"]
                for n, p in r["preview"].items()]
        lines += _table(["spiders", "frames", "runs", "ms / frame (`frame_set`)", "add-on handlers ms",
                         "Blender ms (the rest)", "first frame ms", "rig moved S"], rows) + [""]
        for n, p in r["preview"].items():
            parts = p["profiled_ms_per_frame"]
            lines += [f"Profiled preview frame, {n} spider(s) (ms a frame under cProfile): "
                      + ", ".join(f"{k} {v:.3f}" for k, v in parts.items()), ""]
    if r["triangles"]:
        lines += ["### Triangles (one spider, surface build apart)", ""]
        rows = [[str(t["triangles"]), f"{t['quads']}²", f"{t['surface_s']:.2f}", _spread(t["ray_us"], ".2f"),
                 f"{t['walk_ms_per_spider_frame']:.3f}", f"{t['walk_ray_equivalents']:.0f}",
                 _spread(t["ray_equivalents"])] for t in r["triangles"]]
        lines += _table(["triangles", "quads", "surface read + World build s", "ray µs",
                         "walk ms / spider-frame", "walk ray-eq", "whole bake ray-eq"], rows) + [""]
    for n, p in r["profile"].items():
        lines += [f"### Where a bake's time goes: {n} spider(s) (cProfile)", ""]
        rows = [[k, f"{100 * v['share']:.1f} %", f"{v['ray_eq']:.1f}" if v["ray_eq"] is not None else ""]
                for k, v in p["phases"].items()]
        lines += _table(["phase", "share", "ray-eq / spider-frame"], rows) + [""]
        core = p["core"]
        rows = [[k, f"{100 * v['share']:.1f} %", f"{v['ray_eq']:.1f}" if v["ray_eq"] is not None else ""]
                for k, v in list(core["functions"].items())[:25]]
        lines += _table(["simulation: sim function (own + library calls)", "share of simulation",
                         "ray-eq / spider-frame"], rows) + [""]
        rows = [[k, f"{100 * v['share']:.1f} %", f"{v['ray_eq']:.1f}" if v["ray_eq"] is not None else ""]
                for k, v in core["modules"].items()]
        lines += _table(["simulation: sim module", "share", "ray-eq / spider-frame"], rows) + [""]
        lines += [f"BVH calls: {core['bvh']['calls_per_step']:.1f} per spider-frame.", ""]
    return lines


def plots(r: dict, folder: Path) -> None:
    from . import plot

    folder.mkdir(parents=True, exist_ok=True)
    if r["bake"]:
        rows = list(r["bake"].values())
        x = np.array([b["spiders"] for b in rows], float)
        med = np.array([b["ray_equivalents"]["median"] for b in rows])
        lo = np.array([b["ray_equivalents"]["min"] for b in rows])
        hi = np.array([b["ray_equivalents"]["max"] for b in rows])
        limits = [plot.Series(f"limit {n}: {lim:g}", x, np.full(len(x), lim), plot.PALETTE[3 + k], dash=6)
                  for k, (n, lim) in enumerate(BAKE_LIMITS.items())]
        plot.save_figure(folder / "issue13_cost_vs_spiders.png", [
            plot.Panel("issue 13: whole bake per spider-frame against spiders (clouds grid)", "spiders",
                       "ray-cast equivalents",
                       [plot.Series("median", x, med, markers=True), plot.Series("min", x, lo, plot.PALETTE[1]),
                        plot.Series("max", x, hi, plot.PALETTE[2]), *limits], log_x=True, log_y=True)])
    if r["triangles"]:
        rows = r["triangles"]
        x = np.array([t["triangles"] for t in rows], float)
        walk = np.array([t["walk_ray_equivalents"] for t in rows])
        plot.save_figure(folder / "issue13_cost_vs_triangles.png", [
            plot.Panel("issue 13: one spider per spider-frame against triangles (surface build apart)", "triangles",
                       "ray-cast equivalents",
                       [plot.Series("walk", x, walk, markers=True),
                        plot.Series("whole bake", x, np.array([t["ray_equivalents"]["median"] for t in rows]),
                                    plot.PALETTE[1], markers=True),
                        plot.Series("1.5 x the fewest", x, np.full(len(x), TRIANGLE_RATIO_LIMIT * walk[0]),
                                    plot.PALETTE[3], dash=6)], log_x=True),
            plot.Panel("milliseconds per spider-frame, and seconds to read and build the surface", "triangles",
                       "ms  /  s",
                       [plot.Series("walk ms", x, np.array([t["walk_ms_per_spider_frame"] for t in rows]),
                                    markers=True),
                        plot.Series("surface s", x, np.array([t["surface_s"] for t in rows]), plot.PALETTE[2],
                                    markers=True)], log_x=True, log_y=True)])
