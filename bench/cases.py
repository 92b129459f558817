"""The benchmark's runs inside Blender (the add-on installed and enabled by ``bench/run.py``).

* :func:`run_case`: one scene built as mesh objects, spiders added and baked through the operators, the
  .blend saved and measured by ``bench/measure_blend.py`` in a Blender without the add-on; next to it the
  core simulation of exactly the same spiders, for the IK residual, joint limits and timing.
* :func:`run_preview`: the live preview's cost per frame.
* :func:`run_profile`, :func:`scale_triangles`, :func:`scale_spiders`: the core simulation's cost.

Lengths are metres unless suffixed ``_S`` (leg spans); costs are also given in ray-cast equivalents.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any

import bpy
import numpy as np
from mathutils import Vector

from arachnid_addon.blender import scene_io
from arachnid_addon.sim.model import Spider, start_state
from arachnid_addon.sim.record import FrameRecord
from arachnid_addon.sim.world import World
from evaluation.metrics import check_issue_targets, to_recording, walk_figures
from tests import scenes as test_scenes

from . import blender_scene as bs
from . import timing

ROOT = pathlib.Path(__file__).resolve().parent.parent
MEASURE_SCRIPT = ROOT / "bench" / "measure_blend.py"
JOINT_TOLERANCE_RAD = 1e-6


@dataclass
class Case:
    """One baked scene: ``kind`` is walk (to the scene's target), wander, or crowd (several wandering)."""

    name: str
    scene: test_scenes.Scene
    kind: str
    frames: int
    spiders: int = 1

    @property
    def wander(self) -> bool:
        return self.kind != "walk"


def bench_cases(cfg, span: float) -> list[Case]:
    """The issue's walking scenes, the dense terrain and the crowd."""
    cases = [Case(s.name, s, "walk", cfg.walk_frames) for s in test_scenes.all_scenes(span)]
    dense = test_scenes.dense_terrain(cfg.dense_triangles, span)
    cases.append(Case(dense.name, dense, "wander", cfg.wander_frames))
    # The crowd gets twice the ground (32 S a side, hills twice as high and long, so the same slopes): wandering
    # 10 s from the middle, no spider reaches the open border, where a walk wraps onto the terrain's underside.
    resolution = round(np.sqrt(cfg.crowd_triangles / 2.0))
    crowd = test_scenes.noise_terrain(span, resolution=resolution, extent_S=32.0, amplitude_S=2.0)
    crowd = dataclasses.replace(crowd, notes=f"{cfg.crowd} spiders wandering together on a 32 S noise terrain of "
                                             f"{len(crowd.triangles)} triangles")
    cases.append(Case(f"crowd_{cfg.crowd}", crowd, "crowd", cfg.wander_frames, spiders=cfg.crowd))
    return cases


class ReachStop:
    """Ends a core run ``extra_frames`` after the body centre's surface point first came within one span of
    ``target`` (the issue's "reached")."""

    def __init__(self, bvh, target: np.ndarray, span: float, extra_frames: int):
        self.bvh, self.target, self.span, self.extra = bvh, np.asarray(target, float), span, extra_frames
        self.first: int | None = None

    def __call__(self, sim, frame: int) -> bool:
        if self.first is None:
            loc = self.bvh.find_nearest(Vector(sim.records[0][-1].body_center.tolist()))[0]
            if loc is not None and np.linalg.norm(np.array(loc) - self.target) <= self.span:
                self.first = frame
        return self.first is not None and frame >= self.first + self.extra


def _placements(case: Case, world: World) -> list[tuple]:
    """(location, up, heading, seed) per spider."""
    sc = case.scene
    if case.kind == "walk":
        return [(sc.start, sc.start_up, 0.0, 1)]
    # Wanderers start round the middle of the terrain, as far from its open edges as they can.
    xy = timing.grid_positions(case.spiders, 1.5 * sc.span)[:, :2]
    points, normals = timing.drop_points(world, xy, sc.span)
    headings = np.random.default_rng(7).uniform(0.0, 2.0 * np.pi, case.spiders) if case.spiders > 1 else [0.0]
    return [(p, n, float(h), k + 1) for k, (p, n, h) in enumerate(zip(points, normals, headings, strict=True))]


def _worst(figs: list[dict]) -> dict:
    """The worst value of each walk figure over several spiders (the crowd's row)."""
    low = {"contact4_share", "contact3_share", "tilt_share_30"}
    out = dict(figs[0])
    for key, value in figs[0].items():
        values = [f[key] for f in figs]
        if isinstance(value, bool) or key == "any_nan":
            out[key] = any(values) if key == "any_nan" else all(values)
        elif isinstance(value, int | float) and all(isinstance(v, int | float) for v in values):
            out[key] = min(values) if key in low else max(values)
    return out


def _pooled_gait(gaits: list[dict]) -> dict:
    """Mean of the spiders' gait figures (ranges: the extremes), for the crowd's row."""
    out = dict(gaits[0])
    for key in gaits[0]:
        values = [g[key] for g in gaits if isinstance(g.get(key), int | float)]
        if not values:
            continue
        out[key] = min(values) if key == "duty_min" else max(values) if key in ("duty_max",) else float(np.mean(values))
    orders = [g["set_order"] for g in gaits if g.get("set_order")]
    out["set_order"] = {k: float(np.mean([o[k] for o in orders])) for k in orders[0]} if orders else None
    return out


def _core_figures(core: timing.CoreRun, spiders: list[Spider], span: float, ray_s: float) -> dict:
    """IK residual, joint-limit violations and stepping cost of the core run."""
    residual = np.concatenate(core.residuals) / span
    planted = np.concatenate([[r.contact for r in recs] for recs in core.records])
    angles = np.array([[r.angles for r in recs] for recs in core.records])  # (spiders, F, 8, 7)
    skel = spiders[0].skeleton
    excess = np.maximum(skel.joint_min - angles, angles - skel.joint_max)
    per_frame = core.per_spider_frame_s()
    return {
        "residual_mean_S": float(residual.mean()), "residual_max_S": float(residual.max()),
        "residual_planted_mean_S": float(residual[planted].mean()) if planted.any() else 0.0,
        "joint_limit_violations": int((excess > JOINT_TOLERANCE_RAD).sum()), "joint_values": int(angles.size),
        "joint_limit_max_excess_deg": float(np.degrees(max(excess.max(), 0.0))),
        "per_spider_frame_ms": 1e3 * per_frame, "ray_equivalents": per_frame / ray_s,
        "queries_per_spider_frame": core.queries / max(core.frames_stepped * len(spiders), 1),
        "setup_s": core.setup_s,
    }


def _measure(job: dict, job_path: pathlib.Path) -> dict:
    job_path.write_text(json.dumps(job))
    done = subprocess.run([sys.executable, str(MEASURE_SCRIPT), str(job_path)], capture_output=True, text=True,
                          timeout=1200)
    if done.returncode != 0:
        raise RuntimeError(f"measuring {job['blend']} failed:\n{done.stderr[-4000:]}")
    return json.loads(pathlib.Path(job["out_json"]).read_text())


def _addon_module(name: str):
    """A module of the installed add-on (``name`` relative to ``arachnid_addon``)."""
    return sys.modules[f"bl_ext.user_default.arachnid.arachnid_addon.{name}"]


def run_case(case: Case, cfg, out: pathlib.Path, render: bool, fps: int, after_reach_s: float) -> dict[str, Any]:
    """Build, bake, save and measure one scene; see the module docstring."""
    sc, span = case.scene, case.scene.span
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, 1.0
    scene.frame_start = 1
    t0 = time.perf_counter()
    objects = bs.build_surface(case.name, sc.vertices, sc.triangles, span)
    mesh_s = time.perf_counter() - t0
    surface = bpy.data.collections[bs.SURFACE_COLLECTION]
    # The core simulation sees exactly what the bake will: the same evaluated meshes and rig settings.
    verts, tris = scene_io.read_surface(bpy.context.evaluated_depsgraph_get(), sorted(objects, key=lambda o: o.name))
    t0 = time.perf_counter()
    world = World.build(verts, tris)
    build_s = time.perf_counter() - t0
    ray = timing.ray_cost(world.surface.bvh, verts)
    target = None if case.wander else bs.add_target(sc.target)
    rigs = [bs.add_spider(p, up, span, surface, target, seed, heading)
            for p, up, heading, seed in _placements(case, world)]
    bpy.context.view_layer.update()
    spiders, starts = [], []
    for rig in rigs:
        spider = Spider(scene_io.spider_params(rig, scene))
        origin, forward, up = scene_io.rig_start(rig)
        spiders.append(spider)
        starts.append(start_state(world, spider, origin, forward, up_hint=up))
    stop = None if case.wander else ReachStop(world.surface.bvh, sc.target, span, round(after_reach_s * fps))
    core = timing.run_core(world, spiders, starts, case.frames, fps, stop)
    n_frames = len(core.records[0])

    bs.select_only(rigs)
    # The crowd's bake is a speed target: like the ray cost and the core runs, the fastest of three bakes
    # counts (other work on the machine only ever adds time), each from scratch (the add-on's surface
    # cache emptied, so every bake reads and builds the surface again) and each against a ray cost
    # measured just before it.
    bake_times, rays = [], [ray["seconds"]]
    for repeat in range(3 if case.kind == "crowd" else 1):
        if repeat:
            _addon_module("blender.session").clear_worlds()
            rays.append(timing.ray_cost(world.surface.bvh, verts, repeats=2)["seconds"])
        t0 = time.perf_counter()
        baked = bpy.ops.arachnid.bake(frame_start=1, frame_end=n_frames)
        bake_times.append(time.perf_counter() - t0)
        if baked != {"FINISHED"}:
            raise RuntimeError(f"{case.name}: bake returned {baked}")
    bake_s = min(bake_times)
    ray["seconds"] = min(rays)
    scene.frame_end = n_frames

    walk_end = stop.first if stop is not None and stop.first is not None else n_frames - 1
    mid = walk_end // 2
    at_mid = [recs[mid] for recs in core.records]
    up = np.mean([r.frame[:, 2] for r in at_mid], axis=0)
    cam, distance = bs.frame_camera(world.surface.bvh, np.array([r.body_center for r in at_mid]), up,
                                    at_mid[0].frame[:, 1], span)
    bs.add_lights(cam, distance, up)
    bs.render_settings(cfg.samples)
    blend_dir = out / "blend"
    blend_dir.mkdir(exist_ok=True)
    blend = blend_dir / f"{case.name}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False, compress=True)
    still = out / "renders" / f"{case.name}.png"
    still.parent.mkdir(exist_ok=True)
    job = {"blend": str(blend), "surface_collection": bs.SURFACE_COLLECTION, "rigs": [r.name for r in rigs],
           "targets": [None if case.wander else [float(v) for v in sc.target]] * len(rigs),
           "frame_start": 1, "frame_end": n_frames,
           "render": {"path": str(still), "frame": 1 + mid} if render else None,
           "out_json": str(blend_dir / f"{case.name}.measured.json"),
           "out_npz": str(blend_dir / f"{case.name}.readback.npz")}
    t0 = time.perf_counter()
    measured = _measure(job, blend_dir / f"{case.name}.job.json")
    measure_s = time.perf_counter() - t0
    readback = np.load(job["out_npz"])

    deviation = {"centre_S": 0.0, "joints_S": 0.0, "body_points_S": 0.0, "body_points_mirrored_S": 0.0,
                 "contact_agreement": 1.0}
    for k, recs in enumerate(core.records):
        centre = np.array([r.body_center for r in recs])
        body = np.array([r.body_points for r in recs])
        mirrored = np.array([_body_points(spiders[k].skeleton, r, -r.abdomen_pitch) for r in recs])
        deviation["body_points_S"] = max(deviation["body_points_S"],
                                         float(np.abs(readback[f"body_{k}"] - body).max()) / span)
        deviation["body_points_mirrored_S"] = max(deviation["body_points_mirrored_S"],
                                                  float(np.abs(readback[f"body_{k}"] - mirrored).max()) / span)
        joints = np.array([r.leg_joints for r in recs])
        contact = np.array([r.contact for r in recs])
        deviation["centre_S"] = max(deviation["centre_S"],
                                    float(np.abs(readback[f"centre_{k}"] - centre).max()) / span)
        deviation["joints_S"] = max(deviation["joints_S"], float(np.abs(readback[f"joints_{k}"] - joints).max()) / span)
        deviation["contact_agreement"] = min(deviation["contact_agreement"],
                                             float(np.mean(readback[f"contact_{k}"] == contact)))
    edge_frames = [_edge_frames(readback[f"centre_{k}"], verts, span) if case.wander else 0 for k in range(len(rigs))]
    per_rig = list(measured["rigs"].values())
    # The same figures from the simulation's own frame records (what the core tests measure), for comparison.
    core_failures = []
    for k, recs in enumerate(core.records):
        rec = to_recording(recs, span, fps, None if case.wander else sc.target)
        prefix = f"spider {k + 1}: " if len(rigs) > 1 else ""
        core_failures += [prefix + f for f in check_issue_targets(walk_figures(rec, world.surface.bvh))]
    failures = []
    for k, rig in enumerate(per_rig):
        prefix = f"spider {k + 1}: " if len(per_rig) > 1 else ""
        failures += [prefix + f for f in rig["failures"]]
    addon = measured["addon"]
    per_spider_frame = bake_s / (len(rigs) * n_frames)
    return {
        "kind": case.kind, "notes": sc.notes, "triangles": int(len(world.surface.triangles)),
        "spiders": len(rigs), "frames": n_frames, "mesh_build_s": mesh_s, "surface_build_s": build_s,
        "ray_us": 1e6 * ray["seconds"], "ray_hit_share": ray["hit_share"],
        "bake": {"seconds": bake_s, "all_seconds": bake_times, "per_spider_frame_ms": 1e3 * per_spider_frame,
                 "ray_equivalents": per_spider_frame / ray["seconds"]},
        "core": _core_figures(core, spiders, span, ray["seconds"]),
        "figures": _worst([r["figures"] for r in per_rig]) if len(per_rig) > 1 else per_rig[0]["figures"],
        "failures": failures, "core_failures": core_failures,
        "gait": _pooled_gait([r["gait"] for r in per_rig]) if len(per_rig) > 1 else per_rig[0]["gait"],
        "series": per_rig[0]["series"] if len(per_rig) == 1 else _crowd_series(per_rig),
        "per_spider": [{"figures": r["figures"], "gait": r["gait"], "failures": r["failures"]} for r in per_rig]
        if len(per_rig) > 1 else None,
        "bake_vs_core": deviation, "edge_frames": edge_frames,
        "addon_absent": not addon["addons"] and not addon["settings_registered"] and not addon["handlers"],
        "keyed": all(measured["keyed"]),
        "measure_s": measure_s, "measure_timing_s": measured["timing_s"],
        "render": str(still.relative_to(out)) if render else None, "render_frame": 1 + mid if render else None,
        "blend": str(blend.relative_to(out)),
    }


def _body_points(skel, rec, pitch: float) -> np.ndarray:
    """World body points of frame ``rec`` with the abdomen bent by ``pitch`` radians about the body's +X at the
    pedicel and swayed as the frame sways it (``sim.record``'s convention), to tell which way the baked rig
    bends it."""
    return FrameRecord(skel, rec.origin, rec.frame, rec.angles, pitch, rec.palps, rec.contact,
                       rec.abdomen_sway).body_points


def _edge_frames(centres: np.ndarray, vertices: np.ndarray, span: float) -> int:
    """Frames in which a body centre is within one span of the open border of a terrain (its x/y bounds)."""
    lo, hi = vertices[:, :2].min(axis=0) + span, vertices[:, :2].max(axis=0) - span
    xy = centres[:, :2]
    return int(((xy < lo) | (xy > hi)).any(axis=1).sum())


def _crowd_series(per_rig: list[dict]) -> dict:
    """Feet on the surface: the fewest of any spider; speeds: the mean over spiders."""
    s = [r["series"] for r in per_rig]
    return {"feet_on_surface": np.min([x["feet_on_surface"] for x in s], axis=0).tolist(),
            "slip_S_per_s": np.mean([x["slip_S_per_s"] for x in s], axis=0).tolist(),
            "body_speed_S_per_s": np.mean([x["body_speed_S_per_s"] for x in s], axis=0).tolist()}


def run_preview(cfg, span: float, fps: int) -> dict[str, Any]:
    """Time ``scene.frame_set`` one frame at a time with an unbaked, previewed spider on the noise terrain.

    The first frame (which builds the surface and the start state) is reported apart.
    """
    from mathutils.bvhtree import BVHTree

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, 1.0
    scene.frame_start, scene.frame_end = 1, cfg.preview_frames + 1
    sc = test_scenes.noise_terrain(span)
    bs.build_surface("preview_terrain", sc.vertices, sc.triangles, span)
    rig = bs.add_spider(sc.start, sc.start_up, span, bpy.data.collections[bs.SURFACE_COLLECTION], None, seed=1)
    bpy.context.view_layer.update()
    t0 = time.perf_counter()
    scene.frame_set(1)
    first = time.perf_counter() - t0
    root0 = np.array(rig.pose.bones["root"].location)
    times = []
    for frame in range(2, cfg.preview_frames + 2):
        t0 = time.perf_counter()
        scene.frame_set(frame)
        times.append(time.perf_counter() - t0)
    moved = float(np.linalg.norm(np.array(rig.pose.bones["root"].location) - root0))
    bvh = BVHTree.FromPolygons(sc.vertices.tolist(), sc.triangles.tolist(), all_triangles=True)
    ray = timing.ray_cost(bvh, sc.vertices)["seconds"]
    t = np.array(times)
    return {"scene": sc.name, "triangles": len(sc.triangles), "frames": len(times), "first_frame_ms": 1e3 * first,
            "mean_ms": 1e3 * float(t.mean()), "median_ms": 1e3 * float(np.median(t)),
            "p95_ms": 1e3 * float(np.percentile(t, 95)), "max_ms": 1e3 * float(t.max()), "ray_us": 1e6 * ray,
            "ray_equivalents": float(t.mean()) / ray, "rig_moved_S": moved / span,
            "frame_ms": (1e3 * t).tolist()}


def run_profile(cfg, span: float, fps: int) -> dict[str, Any]:
    """Where a core run's time goes: one spider wandering on the 100k-triangle terrain."""
    sc = test_scenes.dense_terrain(100_000, span)
    world = World.build(sc.vertices, sc.triangles)
    ray = timing.ray_cost(world.surface.bvh, sc.vertices)["seconds"]
    spiders, starts = timing.wander_spiders(world, span, sc.start[None])
    prof = timing.profile_run(world, spiders, starts, cfg.profile_frames, fps)
    prof.update({"scene": sc.name, "triangles": len(sc.triangles), "ray_us": 1e6 * ray})
    per = prof["total_s"] / prof["spider_frames"]
    prof["per_spider_frame_ms_profiled"] = 1e3 * per
    for entry in prof["modules"].values():
        entry["ray_equivalents"] = entry["seconds"] / prof["spider_frames"] / ray
    return prof


def _core_cost(world: World, positions: np.ndarray, span: float, frames: int, fps: int, repeats: int = 3) -> dict:
    """Stepping cost of wandering spiders dropped at ``positions``: the fastest of ``repeats`` identical runs,
    over the fastest ray cast measured between them."""
    runs, rays = [], []
    for _ in range(repeats):  # rays and runs interleaved, so both see the same machine load
        rays.append(timing.ray_cost(world.surface.bvh, world.surface.vertices, repeats=2)["seconds"])
        spiders, starts = timing.wander_spiders(world, span, positions)
        runs.append(timing.run_core(world, spiders, starts, frames, fps))
    run = min(runs, key=lambda r: r.step_s)
    ray_s = min(rays)
    per = run.per_spider_frame_s()
    queries = run.queries / (run.frames_stepped * len(spiders))
    return {"spiders": len(spiders), "frames": run.frames_stepped + 1, "per_spider_frame_ms": 1e3 * per,
            "ray_us": 1e6 * ray_s, "ray_equivalents": per / ray_s, "queries_per_spider_frame": queries,
            "setup_s": run.setup_s}


def scale_triangles(cfg, span: float, fps: int) -> list[dict]:
    """One wandering spider on noise terrains of growing triangle count: surface build and stepping cost."""
    rows = []
    for n in cfg.scaling_triangles:
        sc = test_scenes.dense_terrain(n, span)
        t0 = time.perf_counter()
        world = World.build(sc.vertices, sc.triangles)
        build_s = time.perf_counter() - t0
        row = _core_cost(world, sc.start[None], span, cfg.scaling_frames, fps)
        row.update({"triangles": len(sc.triangles), "surface_build_s": build_s})
        rows.append(row)
        del world
    return rows


def scale_spiders(cfg, span: float, fps: int) -> list[dict]:
    """More and more wandering spiders together on the 100k-triangle terrain (one IK batch for all)."""
    sc = test_scenes.dense_terrain(100_000, span)
    world = World.build(sc.vertices, sc.triangles)
    rows = []
    for n in cfg.scaling_spiders:
        xy = timing.grid_positions(n, 1.5 * span)[:, :2]
        points, _ = timing.drop_points(world, xy, span)
        row = _core_cost(world, points, span, cfg.scaling_spider_frames, fps)
        row["triangles"] = len(sc.triangles)
        rows.append(row)
    return rows
