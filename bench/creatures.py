"""The benchmark's creatures (inside Blender, the add-on installed and enabled by ``bench/run.py``): every
generated species (``bpy.ops.arachnid.spider_add(species=...)``) and every adopted user rig (the builders of
``tests/user_rigs.py``, adopted with ``bpy.ops.arachnid.rig_adopt()``), each walking the plane, the room (floor ->
wall -> ceiling, to a ceiling target), the floor with a box and the noise terrain, to a target and wandering.

All walks of one creature are built in one .blend, the scenes :data:`SPACING_S` spans apart along X, each with
its own surface collection; each rig is baked alone through the operator (timed, with a ray cast on the same
surface timed just before it), the file saved and measured by ``bench/measure_blend.py`` in a Blender without
the add-on, two files at a time once every creature is baked (so no measurement slows a timed bake).
:func:`summary` folds a creature's walks into its row: the worst walk of each figure.
"""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass
from typing import Any

import bpy
import numpy as np
from mathutils import Euler, Matrix
from mathutils.bvhtree import BVHTree

from evaluation.metrics import check_clearance_targets
from tests import scenes as test_scenes
from tests import user_rigs

from . import blender_scene as bs
from . import timing

ROOT = pathlib.Path(__file__).resolve().parent.parent
MEASURE_SCRIPT = ROOT / "bench" / "measure_blend.py"
#: Generated species and their leg span (metres).
SPECIES = {"huntsman": 0.25, "wolf": 0.25, "harvestman": 0.25, "ant": 0.25}
#: Adopted user rigs (``tests/user_rigs.BUILDERS``) and their leg span (metres), as ``tests/test_adopt.py`` walks them.
ADOPTED = {"spider8": 0.25, "insect6": 0.08, "spider8_fbx": 0.25, "crab10": 0.3}
#: Cruising speed of every walk, in leg spans per second (an adopted rig walks at most 1.0 S/s).
SPEED_S = 1.0
#: The walks of each creature, in the order they are laid out along X; ``*_wander`` walks have no target.
WALKS = ("plane_target", "plane_wander", "room_ceiling", "room_wander", "floor_box", "box_wander",
         "terrain_target", "terrain_wander")
#: Scenes sit this many spans apart along X, each with its own surface collection.
SPACING_S = 50.0
#: Each walk's creature stands turned this much more about the vertical than the one before (degrees).
YAW_DEG = 50.0
#: Measurement processes at once while the main process still bakes (none: the bake timings stay clean), and
#: once every creature is baked.
MEASURING_WHILE_BAKING, MEASURING_AFTER = 0, 2


@dataclass(frozen=True)
class Creature:
    name: str
    kind: str  # "species" (spider_add) or "adopted" (a tests/user_rigs builder + rig_adopt)
    span: float


def creatures(names: set[str] | None = None) -> list[Creature]:
    every = [Creature(n, "species", s) for n, s in SPECIES.items()]
    every += [Creature(n, "adopted", s) for n, s in ADOPTED.items()]
    unknown = sorted(set(names or ()) - {c.name for c in every})
    if unknown:
        raise ValueError(f"unknown creatures {unknown}: choose from {[c.name for c in every]}")
    return [c for c in every if not names or c.name in names]


def is_target_walk(walk: str) -> bool:
    return not walk.endswith("_wander")


def walk_frames(cfg, walk: str) -> int:
    return cfg.creature_target_frames if is_target_walk(walk) else cfg.creature_wander_frames


def scene_for(walk: str, span: float) -> test_scenes.Scene:
    """The scene of a walk (as ``tests/test_adopt.py`` walks adopted rigs): start and target moved so a target
    lies within reach of the frames."""
    kind = walk.split("_")[0]
    if kind == "plane":
        sc = test_scenes.plane(span)
    elif kind == "terrain":
        sc = test_scenes.noise_terrain(span)
    elif kind == "room":  # floor -> wall -> ceiling: start 1 S from the -X wall, target on the ceiling above
        sc = test_scenes.cube_inside(span)
        off = test_scenes.SIDE_OFFSET_S * span
        sc.start = np.array([-1.0 * span, 0.0, off])
        sc.target = np.array([-1.0 * span, 0.0, 4.0 * span - off])
    else:  # floor_box, box_wander: start 2.5 S from the box's -X face, target the middle of its top
        sc = test_scenes.floor_box(span)
        sc.start = np.array([-3.5 * span, 0.0, test_scenes.SIDE_OFFSET_S * span])
    if not is_target_walk(walk):
        sc.target = None
    return sc


def _surface(name: str, vertices: np.ndarray, triangles: np.ndarray) -> bpy.types.Collection:
    """A surface collection of its own, one mesh object per touching part (the box apart from its floor)."""
    coll = bpy.data.collections.new(name)
    bpy.context.scene.collection.children.link(coll)
    parts = bs.touching_parts(vertices, triangles)
    for k, tri_ids in enumerate(parts):
        used, local = np.unique(triangles[tri_ids], return_inverse=True)
        bs.add_mesh_object(name if len(parts) == 1 else f"{name}.{k}", vertices[used], local.reshape(-1, 3), coll)
    return coll


def _add_creature(creature: Creature, walk: str, location: np.ndarray, yaw: float) -> bpy.types.Object:
    """The creature's rig standing at ``location`` turned ``yaw`` radians: added, or built and adopted."""
    if creature.kind == "species":
        bpy.context.scene.cursor.location = tuple(float(v) for v in location)
        if bpy.ops.arachnid.spider_add(span=creature.span, species=creature.name) != {"FINISHED"}:
            raise RuntimeError("arachnid.spider_add did not finish")
        rig = bpy.context.active_object
        rig.rotation_mode = "QUATERNION"
        rig.rotation_quaternion = Euler((0.0, 0.0, yaw)).to_quaternion()
        return rig
    rig, _skin = user_rigs.BUILDERS[creature.name](f"{creature.name}.{walk}", creature.span, (0.0, 0.0, 0.0))
    rig.matrix_world = Matrix.LocRotScale(location, Euler((0.0, 0.0, yaw)), (1.0, 1.0, 1.0)) @ rig.matrix_world
    bpy.context.view_layer.update()
    bs.select_only([rig])
    result = bpy.ops.arachnid.rig_adopt()
    if result != {"FINISHED"}:
        raise RuntimeError(f"arachnid.rig_adopt returned {result}")
    return rig


def build_and_bake(creature: Creature, cfg, out: pathlib.Path, fps: int) -> dict[str, Any]:
    """Every walk of ``creature`` in one new .blend, each rig baked alone and timed; the file saved.

    Returns ``walks`` (per walk: rig, frames, triangles, bake seconds, ray cost, ray equivalents), ``errors``
    (per walk that could not be added, adopted or baked), the measurement ``job`` and the ``blend`` path.
    """
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, 1.0
    scene.frame_start = 1
    span = creature.span
    walks: dict[str, dict] = {}
    errors: dict[str, str] = {}
    rigs: dict[str, tuple] = {}
    for i, walk in enumerate(WALKS):
        sc = scene_for(walk, span)
        offset = np.array([i * SPACING_S * span, 0.0, 0.0])
        vertices = sc.vertices + offset
        coll = _surface(f"{creature.name}.{walk}.surface", vertices, sc.triangles)
        try:
            rig = _add_creature(creature, walk, sc.start + offset, math.radians(YAW_DEG * i))
        except Exception:  # one walk that cannot be set up must not hide the others
            errors[walk] = traceback.format_exc()
            continue
        settings = rig.arachnid
        settings.surface = coll
        settings.speed = SPEED_S * span
        settings.seed = i
        target = None
        if sc.target is not None:
            target = bs.add_target(sc.target + offset)
            target.name = f"{creature.name}.{walk}.target"
            settings.target = target
            settings.pause = False
        rigs[walk] = (rig, coll, vertices, sc.triangles, target)
    bpy.context.view_layer.update()
    session = sys.modules["bl_ext.user_default.arachnid.arachnid_addon.blender.session"]
    for walk, (rig, _coll, vertices, triangles, _target) in rigs.items():
        frames = walk_frames(cfg, walk)
        # Like the crowd's bake in bench/cases.py: the fastest of cfg.creature_bake_repeats bakes, each from
        # scratch (the add-on's surface cache emptied) and each after a ray cast timed on this walk's own surface
        # (the fastest ray counts: other work on the machine only ever adds time).
        bvh = BVHTree.FromPolygons(vertices.tolist(), triangles.tolist(), all_triangles=True)
        bs.select_only([rig])
        bake_times, rays, baked = [], [], None
        try:
            for _ in range(cfg.creature_bake_repeats):
                session.clear_worlds()
                rays.append(timing.ray_cost(bvh, vertices, repeats=3)["seconds"])
                t0 = time.perf_counter()
                baked = bpy.ops.arachnid.bake(frame_start=1, frame_end=frames)
                bake_times.append(time.perf_counter() - t0)
                if baked != {"FINISHED"}:
                    break
        except Exception:
            errors[walk] = traceback.format_exc()
            continue
        if baked != {"FINISHED"}:
            errors[walk] = f"bake returned {baked}"
            continue
        bake_s, ray_s = min(bake_times), min(rays)
        walks[walk] = {"rig": rig.name, "frames": frames, "triangles": int(len(triangles)),
                       "bake_s": bake_s, "bake_all_s": bake_times, "ray_us": 1e6 * ray_s,
                       "bake_ms_per_spider_frame": 1e3 * bake_s / frames,
                       "bake_ray_equivalents": bake_s / frames / ray_s}
    scene.frame_end = max((w["frames"] for w in walks.values()), default=1)
    folder = out / "creatures"
    folder.mkdir(parents=True, exist_ok=True)
    blend = folder / f"{creature.name}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False, compress=True)
    names = list(walks)
    job = {"blend": str(blend), "rigs": [walks[w]["rig"] for w in names],
           "surfaces": [rigs[w][1].name for w in names],
           "targets": [None if rigs[w][4] is None else [float(v) for v in rigs[w][4].location] for w in names],
           "frame_start": 1, "frame_ends": [walks[w]["frames"] for w in names],
           "frame_end": scene.frame_end, "series": False, "render": None,
           "out_json": str(folder / f"{creature.name}.measured.json")}
    return {"kind": creature.kind, "span": span, "walks": walks, "errors": errors, "job": job,
            "blend": str(blend.relative_to(out))}


class Measurements:
    """``bench/measure_blend.py`` processes, started in order, at most ``limit`` at once."""

    def __init__(self, folder: pathlib.Path):
        self.folder = folder
        self.pending: list[tuple[str, dict]] = []
        self.jobs: dict[str, dict] = {}
        self.running: dict[str, tuple[subprocess.Popen, Any, float]] = {}
        self.done: dict[str, tuple[dict | None, str | None, float]] = {}  # name: (measured, error, seconds)

    def add(self, name: str, job: dict) -> None:
        self.pending.append((name, job))

    def pump(self, limit: int) -> None:
        """Collect finished processes and start pending ones up to ``limit`` running."""
        for name, (proc, log, t0) in list(self.running.items()):
            if proc.poll() is None:
                continue
            log.close()
            del self.running[name]
            job_log = self.folder / f"{name}.log"
            path = pathlib.Path(self.jobs[name]["out_json"])
            if proc.returncode == 0 and path.exists():
                self.done[name] = (json.loads(path.read_text()), None, time.perf_counter() - t0)
            else:
                self.done[name] = (None, f"measuring {name} failed (exit {proc.returncode}):\n"
                                         f"{job_log.read_text()[-4000:]}", time.perf_counter() - t0)
        while self.pending and len(self.running) < limit:
            name, job = self.pending.pop(0)
            job_path = self.folder / f"{name}.job.json"
            job_path.write_text(json.dumps(job))
            log = open(self.folder / f"{name}.log", "w")  # noqa: SIM115 (closed when the process ends)
            proc = subprocess.Popen([sys.executable, str(MEASURE_SCRIPT), str(job_path)], stdout=log, stderr=log)
            self.running[name] = (proc, log, time.perf_counter())
            self.jobs[name] = job

    def wait_all(self, limit: int, timeout_s: float = 1800.0) -> None:
        t0 = time.perf_counter()
        while self.pending or self.running:
            self.pump(limit)
            if time.perf_counter() - t0 > timeout_s:
                for name, (proc, log, _t) in self.running.items():
                    proc.kill()
                    log.close()
                    self.done[name] = (None, f"measuring {name} took over {timeout_s:.0f} s", timeout_s)
                self.running.clear()
                for name, _job in self.pending:
                    self.done[name] = (None, "not measured (timeout)", 0.0)
                self.pending.clear()
                break
            time.sleep(0.1)


def run_all(cfg, out: pathlib.Path, fps: int, names: set[str] | None = None, log=print) -> tuple[dict, dict]:
    """Build, bake and measure every creature. Returns (results per creature, errors by key)."""
    results: dict[str, dict] = {}
    errors: dict[str, str] = {}
    folder = out / "creatures"
    folder.mkdir(parents=True, exist_ok=True)
    meas = Measurements(folder)
    t_start = time.perf_counter()
    for creature in creatures(names):
        t0 = time.perf_counter()
        try:
            res = build_and_bake(creature, cfg, out, fps)
        except Exception:
            errors[f"creature {creature.name}"] = traceback.format_exc()
            log(errors[f"creature {creature.name}"])
            continue
        res["build_and_bake_s"] = time.perf_counter() - t0
        for walk, error in res["errors"].items():
            errors[f"creature {creature.name} {walk}"] = error
        results[creature.name] = res
        if res["job"]["rigs"]:
            meas.add(creature.name, res["job"])
        meas.pump(MEASURING_WHILE_BAKING)
        bake = sum(w["bake_s"] for w in res["walks"].values())
        log(f"           creature {creature.name}: {len(res['walks'])} walks baked in {bake:.1f} s "
            f"({res['build_and_bake_s']:.1f} s with the scene)")
    meas.wait_all(MEASURING_AFTER)
    for name, res in results.items():
        measured, error, seconds = meas.done.get(name, (None, "not measured", 0.0))
        res["measure_s"] = seconds
        if error:
            errors[f"creature {name} (measuring)"] = error
            continue
        res["addon_absent"] = not measured["addon"]["addons"] and not measured["addon"]["settings_registered"]
        for w in res["walks"].values():
            m = measured["rigs"].get(w["rig"])
            if m is None:
                continue
            w["figures"] = m["figures"]
            w["failures"] = m["failures"]
            w["clearance_failures"] = check_clearance_targets(m["figures"])
        res["summary"] = summary(res)
    log(f"           creatures: {time.perf_counter() - t_start:.1f} s")
    return results, errors


#: Figures where the smallest value over walks is the worst.
LOW_IS_WORST = ("contact4_share", "contact3_share", "tilt_share_30", "leg_clearance_min_spans")
#: Figures where the largest is the worst.
HIGH_IS_WORST = ("slip_ratio", "max_foot_depth_S", "body_inside_frames", "joint_inside_share", "max_turn_deg",
                 "max_jump_S", "legs_touching_share", "neighbour_swing_frames")


def summary(res: dict) -> dict:
    """A creature's row: per figure the worst value over its measured walks and the walk it came from; walks
    passing ``check_issue_targets`` and ``check_clearance_targets``; the target error over target walks; the
    bake's ray equivalents per spider-frame (worst and median over walks)."""
    measured = {w: v for w, v in res["walks"].items() if "figures" in v}
    out: dict[str, Any] = {"walks": len(WALKS), "measured": len(measured),
                           "passed": sum(not v["failures"] for v in measured.values()),
                           "passed_12": sum(not v["clearance_failures"] for v in measured.values()), "worst": {}}
    for key in LOW_IS_WORST + HIGH_IS_WORST:
        values = [(v["figures"][key], w) for w, v in measured.items() if v["figures"].get(key) is not None]
        if not values:
            continue
        value, walk = (min if key in LOW_IS_WORST else max)(values, key=lambda x: x[0])
        out["worst"][key] = {"value": value, "walk": walk}
    if measured:
        out["feet_half"] = next(iter(measured.values()))["figures"].get("feet_half")
        out["legs"] = len(next(iter(measured.values()))["figures"]["duty_factor"])
    targets = [(v["figures"]["target_error_S"], w) for w, v in measured.items()
               if v["figures"].get("target_error_S") is not None]
    if targets:
        value, walk = max(targets, key=lambda x: (math.isnan(x[0]), x[0]))
        out["target_error"] = {"value": value, "walk": walk, "walks": len(targets),
                               "reached": sum(bool(v["figures"].get("reached")) for v in measured.values())}
    rays = [(v["bake_ray_equivalents"], w) for w, v in res["walks"].items()]
    if rays:
        value, walk = max(rays)
        out["bake_ray_equivalents"] = {"value": value, "walk": walk,
                                       "median": float(np.median([r for r, _ in rays]))}
        out["bake_ms_per_spider_frame_mean"] = float(np.mean([v["bake_ms_per_spider_frame"]
                                                              for v in res["walks"].values()]))
    return out
