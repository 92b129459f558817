"""Speed measurements in ray-cast equivalents: the BVH ray cost, core-simulation runs and a subsystem profile.

Every cost is divided by the time of one downward ``BVHTree.ray_cast`` on the same surface, measured in the
same process, so figures compare across machines and surfaces. Times are seconds unless named ``_ms``.
"""

from __future__ import annotations

import cProfile
import pstats
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mathutils import Vector

from arachnid_addon.sim.model import Spider, SpiderParams, start_state
from arachnid_addon.sim.simulate import Simulation
from arachnid_addon.sim.world import World

RAYS = 20_000


def ray_cost(bvh, vertices: np.ndarray, rays: int = RAYS, repeats: int = 5, seed: int = 0) -> dict[str, float]:
    """Seconds per downward ray cast on ``bvh``: ``rays`` casts from above the surface's bounding box at
    random points over its middle 80 %, timed ``repeats`` times; the fastest is kept (other work on the
    machine only ever adds time)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = float(np.ptp(vertices, axis=0).max())
    rng = np.random.default_rng(seed)
    xy = lo[:2] + (0.1 + 0.8 * rng.random((rays, 2))) * (hi[:2] - lo[:2])
    top = hi[2] + 0.1 * extent
    origins = [Vector((x, y, top)) for x, y in xy.tolist()]
    down = Vector((0.0, 0.0, -1.0))
    length = float(hi[2] - lo[2]) + 0.2 * extent
    cast = bvh.ray_cast
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for o in origins:
            cast(o, down, length)
        times.append(time.perf_counter() - t0)
    hits = sum(cast(o, down, length)[0] is not None for o in origins[:1000])
    return {"seconds": min(times) / rays, "hit_share": hits / min(rays, 1000)}


@dataclass
class CoreRun:
    """A core simulation: per-frame records and states' residuals, and what it cost."""

    spiders: list[Spider]
    records: list[list] = field(default_factory=list)
    residuals: list[np.ndarray] = field(default_factory=list)  # per spider (F, 8) metres
    step_s: float = 0.0
    frames_stepped: int = 0
    queries: int = 0
    setup_s: float = 0.0

    def per_spider_frame_s(self) -> float:
        return self.step_s / max(len(self.spiders) * self.frames_stepped, 1)


def run_core(world: World, spiders: list[Spider], starts: list, frames: int, fps: float = 24.0,
             stop=None) -> CoreRun:
    """Simulate ``frames`` frames (the start frame included) and time only the stepping.

    ``stop(sim, frame_index)`` may return True to end early (checked after every step, not timed).
    """
    t0 = time.perf_counter()
    sim = Simulation(world, spiders, starts, fps)
    run = CoreRun(spiders, setup_s=time.perf_counter() - t0)
    residuals = [[s.residual.copy()] for s in sim.states]
    q0 = world.surface.ray_count
    for f in range(1, frames):
        t = time.perf_counter()
        sim.advance()
        run.step_s += time.perf_counter() - t
        run.frames_stepped += 1
        for k, s in enumerate(sim.states):
            residuals[k].append(s.residual.copy())
        if stop is not None and stop(sim, f):
            break
    run.queries = world.surface.ray_count - q0
    run.records = sim.records
    run.residuals = [np.array(r) for r in residuals]
    return run


def wander_spiders(world: World, span: float, positions: np.ndarray, seed0: int = 1,
                   model=None) -> tuple[list, list]:
    """Wandering spiders dropped at ``positions`` (N, 3), each with its own seed and heading. ``model``: the
    core's ``model`` module to build them with (default this tree's; ``tools/ab_core.py`` passes another's)."""
    spider_of = Spider if model is None else model.Spider
    params_of = SpiderParams if model is None else model.SpiderParams
    start_of = start_state if model is None else model.start_state
    spiders, starts = [], []
    rng = np.random.default_rng(seed0)
    for k, p in enumerate(positions):
        spider = spider_of(params_of(span=span, speed=span, seed=seed0 + k))
        a = rng.uniform(0.0, 2.0 * np.pi)
        spiders.append(spider)
        starts.append(start_of(world, spider, p, forward=np.array([np.cos(a), np.sin(a), 0.0])))
    return spiders, starts


def grid_positions(count: int, spacing: float, z: float = 0.0) -> np.ndarray:
    """``count`` points on a square grid centred on the origin, ``spacing`` apart, at height ``z``."""
    side = int(np.ceil(np.sqrt(count)))
    idx = np.arange(count)
    x = (idx % side - (side - 1) / 2) * spacing
    y = (idx // side - (side - 1) / 2) * spacing
    return np.stack([x, y, np.full(count, z)], axis=1)


# ----------------------------------------------------------------------------------------------------------
# Profile: where the time of a core run goes, by sim module


def _sim_module(func: tuple) -> str | None:
    """The sim module a profiled function belongs to (``record`` counted on its own), else None."""
    path = Path(func[0])
    if path.parent.name != "sim" or path.parent.parent.name != "arachnid_addon":
        return None
    if path.stem == "spider" and func[2] == "record":
        return "record"
    return path.stem


def charged_to(stats: dict, owner_of, other: str):
    """For ``pstats`` ``stats``: a function giving, for any profiled function, the shares of its time to charge
    to each owner (a dict owner -> share, summing to 1). ``owner_of(func)`` names a function's owner (a sim
    module or function), or None for a library call (BVH, numpy, builtins), whose time goes to its owning
    callers in proportion to the time each call took (recursively); time no owner calls goes to ``other``."""
    memo: dict[tuple, dict[str, float]] = {}

    def owners(func, seen=()) -> dict[str, float]:
        name = owner_of(func)
        if name is not None:
            return {name: 1.0}
        if func in memo:
            return memo[func]
        callers = stats[func][4]
        total = sum(edge[3] for edge in callers.values())
        out: dict[str, float] = {}
        for caller, edge in callers.items():
            weight = edge[3] / total if total > 0 else 1.0 / len(callers)
            parts = {other: 1.0} if caller in seen or caller not in stats else owners(caller, (*seen, func))
            for m, share in parts.items():
                out[m] = out.get(m, 0.0) + weight * share
        out = out or {other: 1.0}
        memo[func] = out
        return out

    return owners


def profile_run(world: World, spiders: list[Spider], starts: list, frames: int, fps: float = 24.0) -> dict:
    """cProfile a core run; time per sim module, each function's own time plus the time of the library calls
    (BVH, numpy, builtins) it makes, so the shares add up to 100 %. Also the BVH calls' own share and the
    functions with most own time."""
    sim = Simulation(world, spiders, starts, fps)
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(1, frames):
        sim.advance()
    prof.disable()
    stats = pstats.Stats(prof).stats
    owners = charged_to(stats, _sim_module, "other")

    by_module: dict[str, float] = {}
    bvh = {"seconds": 0.0, "calls": 0}
    for func, (_cc, nc, tt, _ct, _callers) in stats.items():
        for m, share in owners(func).items():
            by_module[m] = by_module.get(m, 0.0) + tt * share
        if "BVHTree" in func[2] or func[2] in ("ray_cast", "find_nearest"):
            bvh["seconds"] += tt
            bvh["calls"] += nc
    total = sum(by_module.values())
    hot = sorted(stats.items(), key=lambda kv: -kv[1][2])[:12]
    # Inclusive view: sim functions by cumulative time, leaving out the frame loop itself (about 100 %).
    inclusive = sorted(((f, v) for f, v in stats.items() if _sim_module(f) and v[3] < 0.95 * total),
                       key=lambda kv: -kv[1][3])[:12]
    steps = max(frames - 1, 1) * len(spiders)
    return {
        "total_s": total,
        "spider_frames": steps,
        "modules": {m: {"seconds": s, "share": s / total}
                    for m, s in sorted(by_module.items(), key=lambda kv: -kv[1])},
        "bvh_calls": {"seconds": bvh["seconds"], "share": bvh["seconds"] / total,
                      "per_spider_frame": bvh["calls"] / steps},
        "hot_functions": [{"function": f"{Path(f[0]).name}:{f[1]}({f[2]})", "own_s": v[2], "calls": v[1],
                           "share": v[2] / total} for f, v in hot],
        "cumulative": [{"function": f"{Path(f[0]).name}:{f[1]}({f[2]})", "cumulative_s": v[3], "calls": v[1],
                        "share": v[3] / total} for f, v in inclusive],
    }


def drop_points(world: World, xy: np.ndarray, span: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) just above the surface under each of ``xy`` (N, 2), and the upward surface normals."""
    verts = world.surface.vertices
    top = float(verts[:, 2].max()) + span
    depth = top - float(verts[:, 2].min()) + span
    points, normals = [], []
    for x, y in np.asarray(xy, float).tolist():
        loc, normal, _index, _dist = world.surface.bvh.ray_cast(Vector((x, y, top)), Vector((0.0, 0.0, -1.0)), depth)
        if loc is None:
            raise ValueError(f"no surface under ({x:.3f}, {y:.3f})")
        n = np.array(normal)
        n = n if n[2] >= 0 else -n
        points.append(np.array(loc) + 0.005 * span * n)
        normals.append(n)
    return np.array(points), np.array(normals)
