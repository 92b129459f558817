"""The benchmark's directed walks (issue #14; inside Blender, the add-on installed and enabled by ``bench/run.py``):
a path zig-zagging on the floor, a path from the floor up a wall and across the ceiling of a room, a cyclic path
round a box, and waypoints with waits.

Each scene is built as mesh objects (the arrays of ``tests/scenes.py``), its path as a poly curve object floating
0.05 S off the surface and its waypoints as empties in a collection (the same paths and waypoints as
``tests/test_direct.py``, in S), a spider added with ``spider_add`` and set to follow them, baked through the
operator, the .blend saved and measured by ``bench/measure_blend.py`` in a Blender without the add-on. On top of
the walk figures: the body centre's surface point against the path as projected onto the surface
(``sim.direct.surface_polyline``, what the spider is asked to follow) and the route that leads to it from the
start; the path's end reached (or laps round a cyclic one); each waypoint's closest approach,
the order they were reached in and how long the spider stood at each.

Lengths are metres unless suffixed ``_S`` (leg spans).
"""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import bpy
import numpy as np
from mathutils.bvhtree import BVHTree

from arachnid_addon.sim import direct
from arachnid_addon.sim.world import World
from evaluation.metrics import IssueTargets, nearest_surface
from tests import scenes as test_scenes
from tests import test_direct

from . import blender_scene as bs

ROOT = pathlib.Path(__file__).resolve().parent.parent
MEASURE_SCRIPT = ROOT / "bench" / "measure_blend.py"
#: The issue's marks: the body within this of the projected path, each waypoint reached within REACH_S, the
#: spider standing at a waypoint for its wait within WAIT_SLACK_FRAMES.
NEAR_PATH_S = test_direct.NEAR_PATH_S
REACH_S = test_direct.REACH_S
WAIT_SLACK_FRAMES = test_direct.WAIT_SLACK_FRAMES
#: Cruising speed, leg spans per second (unless a walk says otherwise).
SPEED_S = 1.0
#: A cyclic path is walked round at least this many times after joining it.
MIN_LAPS = 1.0
#: The body is on the path (it has joined it) within this many S of it.
ON_PATH_S = 0.05


@dataclass(frozen=True)
class DirectCase:
    """One directed walk. Points in S (scaled by the span when built); ``start`` None: the scene's."""

    name: str
    notes: str
    scene: Callable[[float], test_scenes.Scene]
    frames: int
    path: tuple[tuple[float, float, float], ...] | None = None
    cyclic: bool = False
    waypoints: tuple[tuple[float, float, float], ...] = ()
    waits: tuple[float, ...] = ()
    start: tuple[float, float, float] | None = None
    heading_deg: float = 0.0
    seed: int = 1
    speed: float = SPEED_S  # S/s


def direct_cases() -> list[DirectCase]:
    """The issue's path scenes and the waypoints (the walks of ``tests/test_direct.py``)."""
    return [
        DirectCase("path_zigzag", "a path zig-zagging on the floor (four 90° corners)", test_scenes.plane, 264,
                   path=tuple(test_direct.ZIGZAG), start=(-3.0, 0.5, test_scenes.SIDE_OFFSET_S), heading_deg=-45.0),
        DirectCase("path_zigzag_fast", "the zig-zag at 1.5 S/s (slowing before each corner)", test_scenes.plane, 200,
                   path=tuple(test_direct.ZIGZAG), start=(-3.0, 0.5, test_scenes.SIDE_OFFSET_S), heading_deg=-45.0,
                   speed=1.5),
        DirectCase("path_room", "a path floor → wall → ceiling inside a room (4 S cube)", test_scenes.cube_inside, 300,
                   path=tuple(test_direct.WALL), heading_deg=-90.0),
        DirectCase("path_loop_box", "a cyclic path round a box on a floor, walked until the bake ends",
                   test_scenes.floor_box, 480, path=tuple(map(tuple, test_direct.loop_round_box())), cyclic=True),
        DirectCase("waypoints", "three waypoints, waits 1 s / 0.5 s / none", test_scenes.plane, 300,
                   waypoints=test_direct.WAYPOINTS, waits=test_direct.WAITS),
    ]


def _curve(name: str, points: np.ndarray, cyclic: bool) -> bpy.types.Object:
    """A poly curve object through ``points`` (K, 3) metres, world space."""
    data = bpy.data.curves.new(name, "CURVE")
    data.dimensions = "3D"
    spline = data.splines.new("POLY")
    spline.points.add(len(points) - 1)
    spline.points.foreach_set("co", np.c_[points, np.ones(len(points))].astype(np.float32).ravel())
    spline.use_cyclic_u = cyclic
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _waypoints(case: DirectCase, span: float) -> bpy.types.Collection:
    coll = bpy.data.collections.new("Waypoints")
    bpy.context.scene.collection.children.link(coll)
    for k, (point, wait) in enumerate(zip(case.waypoints, case.waits, strict=True)):
        empty = bpy.data.objects.new(f"Stop {k + 1}", None)
        empty.location = tuple(float(c) * span for c in point)
        empty.empty_display_size = 0.1 * span
        empty.arachnid.waypoint_wait = wait
        coll.objects.link(empty)
    return coll


def _measure(job: dict, job_path: pathlib.Path) -> dict:
    job_path.write_text(json.dumps(job))
    done = subprocess.run([sys.executable, str(MEASURE_SCRIPT), str(job_path)], capture_output=True, text=True,
                          timeout=1200)
    if done.returncode != 0:
        raise RuntimeError(f"measuring {job['blend']} failed:\n{done.stderr[-4000:]}")
    return json.loads(pathlib.Path(job["out_json"]).read_text())


def run_case(case: DirectCase, out: pathlib.Path, span: float, fps: int) -> dict[str, Any]:
    """Build, bake, save and measure one directed walk; see the module docstring."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, 1.0
    scene.frame_start, scene.frame_end = 1, case.frames
    sc = case.scene(span)
    bs.build_surface(case.name, sc.vertices, sc.triangles, span)
    surface = bpy.data.collections[bs.SURFACE_COLLECTION]
    start = sc.start if case.start is None else np.array(case.start) * span
    rig = bs.add_spider(start, sc.start_up, span, surface, None, case.seed, math.radians(case.heading_deg))
    rig.arachnid.speed = case.speed * span
    path_m = None if case.path is None else np.array(case.path, float) * span
    if path_m is not None:
        rig.arachnid.path = _curve("Path", path_m, case.cyclic)
    if case.waypoints:
        rig.arachnid.waypoints = _waypoints(case, span)
    bpy.context.view_layer.update()
    world = World.build(sc.vertices, sc.triangles)
    approach = _approach(world, rig, scene) if path_m is not None else None
    bs.select_only([rig])
    t0 = time.perf_counter()
    baked = bpy.ops.arachnid.bake(frame_start=1, frame_end=case.frames)
    bake_s = time.perf_counter() - t0
    if baked != {"FINISHED"}:
        raise RuntimeError(f"{case.name}: bake returned {baked}")
    folder = out / "direct"
    folder.mkdir(parents=True, exist_ok=True)
    blend = folder / f"{case.name}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False, compress=True)
    job = {"blend": str(blend), "surface_collection": bs.SURFACE_COLLECTION, "rigs": [rig.name], "targets": [None],
           "frame_start": 1, "frame_end": case.frames, "render": None, "series": False,
           "out_json": str(folder / f"{case.name}.measured.json"), "out_npz": str(folder / f"{case.name}.readback.npz")}
    measured = _measure(job, folder / f"{case.name}.job.json")
    rig_result = next(iter(measured["rigs"].values()))
    centres = np.load(job["out_npz"])["centre_0"]
    bvh = BVHTree.FromPolygons(sc.vertices.tolist(), sc.triangles.tolist(), all_triangles=True)
    ground = nearest_surface(bvh, centres)[0]
    result: dict[str, Any] = {
        "notes": case.notes, "speed_S": case.speed, "frames": case.frames, "triangles": int(len(sc.triangles)),
        "span": span,
        "figures": rig_result["figures"], "failures": list(rig_result["failures"]),
        "addon_absent": not measured["addon"]["addons"] and not measured["addon"]["settings_registered"]
        and not measured["addon"]["handlers"],
        "bake_s": bake_s, "bake_ms_per_frame": 1e3 * bake_s / case.frames, "blend": str(blend.relative_to(out)),
    }
    if path_m is not None:
        result["path"] = path_figures(world, path_m, case.cyclic, approach, ground, span)
        result["failures"] += result["path"]["failures"]
    if case.waypoints:
        result["waypoints"] = waypoint_figures(case, ground, centres, np.load(job["out_npz"])["contact_0"], span,
                                               fps)
        result["failures"] += result["waypoints"]["failures"]
    if not result["addon_absent"]:
        result["failures"].append("the add-on was loaded in the measuring Blender")
    return result


def _approach(world: World, rig, scene) -> np.ndarray:
    """(A, 3) the surface route the spider of ``rig`` walks from where it stands to the start of its path (the
    first leg of its course, as the bake builds it from the same settings), metres."""
    from arachnid_addon.blender import scene_io
    from arachnid_addon.sim.model import Spider, start_state

    spider = Spider(scene_io.spider_params(rig, scene))
    origin, forward, up = scene_io.rig_start(rig)
    course = start_state(world, spider, origin, forward, up_hint=up).course
    follower, begin = course.follower, course.path_span[0]
    cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(follower.points, axis=0), axis=1))])
    return np.concatenate([follower.points[cumulative < begin], follower.point_at(begin)[None]])


def path_figures(world: World, path_m: np.ndarray, cyclic: bool, approach: np.ndarray, ground: np.ndarray,
                 span: float) -> dict:
    """The body's surface points ``ground`` (F, 3) against ``path_m`` (K, 3) as projected onto the surface, led
    into by ``approach`` (A, 3; the route from the start to the path): the body's distance to them (max, mean;
    S), the frame it joins the path (first within ON_PATH_S of it), the distance of its last point to the path's
    end (S), or the laps walked round a cyclic path after joining it."""
    line = direct.surface_polyline(world, path_m, span, closed=cyclic)
    gap = test_direct.gaps_to_polyline(ground, np.concatenate([approach, line])) / span
    on_path = np.flatnonzero(test_direct.gaps_to_polyline(ground, line) / span <= ON_PATH_S)
    joined = int(on_path[0]) if on_path.size else None
    approach_m = float(np.linalg.norm(np.diff(approach, axis=0), axis=1).sum())
    out: dict[str, Any] = {"joined_frame": None if joined is None else joined + 1, "gap_max_S": float(gap.max()),
                           "gap_mean_S": float(gap.mean()), "approach_S": approach_m / span, "failures": []}
    if gap.max() > NEAR_PATH_S:
        out["failures"].append(f"the body strays {gap.max():.3f} S from the projected path (limit {NEAR_PATH_S:g})")
    if joined is None:
        out.update(end_S=None, laps=None)
        out["failures"].append("never on the path")
        return out
    if cyclic:
        centre = line[:-1].mean(axis=0)
        rel = ground[joined:] - centre
        angle = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
        out.update(end_S=None, laps=float(abs(angle[-1] - angle[0]) / (2.0 * np.pi)))
        if out["laps"] < MIN_LAPS:
            out["failures"].append(f"only {out['laps']:.2f} laps round the cyclic path")
    else:
        out.update(end_S=float(np.linalg.norm(ground[-1] - line[-1]) / span), laps=None)
        if out["end_S"] > REACH_S:
            out["failures"].append(f"ends {out['end_S']:.2f} S from the path's end (limit {REACH_S:g})")
    return out


def waypoint_figures(case: DirectCase, ground: np.ndarray, centres: np.ndarray, contact: np.ndarray, span: float,
                     fps: int) -> dict:
    """Each waypoint's closest approach (S) and first frame within REACH_S, whether they were reached in order,
    and the longest stand there (body still) against its wait: its frames and those with every foot planted
    (``contact`` (F, legs) as read back), within WAIT_SLACK_FRAMES of the wait after at most SETTLE_FRAMES of a
    foot finishing its step (as ``tests/test_direct.py`` checks it)."""
    rows, failures = [], []
    for k, (point, wait) in enumerate(zip(case.waypoints, case.waits, strict=True)):
        point_m = np.array(point) * span
        dist = np.linalg.norm(ground - point_m, axis=1) / span
        reached = np.flatnonzero(dist <= REACH_S)
        _start, stood, planted = test_direct.stand_at(point_m, ground, centres, contact, span)
        rows.append({"closest_S": float(dist.min()), "frame": int(reached[0]) + 1 if reached.size else None,
                     "wait_frames": wait * fps, "stood_frames": stood, "planted_frames": planted})
        if not reached.size:
            failures.append(f"waypoint {k + 1} never reached within {REACH_S:g} S (closest {dist.min():.2f} S)")
        if wait > 0.0 and (abs(planted - wait * fps) > WAIT_SLACK_FRAMES
                           or stood - planted > test_direct.SETTLE_FRAMES):
            failures.append(f"waypoint {k + 1}: stood {stood} frames, {planted} with every foot planted, for a "
                            f"{wait * fps:.0f}-frame wait")
    frames = [r["frame"] for r in rows]
    in_order = None not in frames and frames == sorted(frames)
    if None not in frames and not in_order:
        failures.append(f"waypoints reached out of order (frames {frames})")
    return {"stops": rows, "in_order": in_order, "failures": failures}


def run_all(out: pathlib.Path, span: float, fps: int, log=print) -> tuple[dict, dict]:
    """Bake and measure every directed walk. Returns (results per walk, errors by key)."""
    import traceback

    results, errors = {}, {}
    for case in direct_cases():
        t0 = time.perf_counter()
        try:
            results[case.name] = run_case(case, out, span, fps)
        except Exception:  # one broken walk must not hide the others' results
            errors[f"direct {case.name}"] = traceback.format_exc()
            log(errors[f"direct {case.name}"])
            continue
        log(f"           direct {case.name}: {time.perf_counter() - t0:.1f} s, "
            f"{'pass' if not results[case.name]['failures'] else 'FAIL: ' + '; '.join(results[case.name]['failures'])}")
    return results, errors


# ---------------------------------------------------------------------------------------------- the report

def _course_cell(r: dict) -> str:
    p, w = r.get("path"), r.get("waypoints")
    cells = []
    if p is not None and p.get("laps") is not None:
        cells.append(f"joins it at frame {p['joined_frame']} ({p['approach_S']:.1f} S from the start), then "
                     f"{p['laps']:.2f} laps, still going")
    elif p is not None and p.get("end_S") is not None:
        cells.append(f"ends {p['end_S']:.2f} S from the path's end")
    if w is not None:
        stops = w["stops"]
        closest = " / ".join(f"{s['closest_S']:.2f}" for s in stops)
        frames = " / ".join("–" if s["frame"] is None else str(s["frame"]) for s in stops)
        waits = [s for s in stops if s["wait_frames"] > 0]
        stood = "; stood " + ", ".join(f"{s['stood_frames']} fr ({s['planted_frames']} with every foot planted) "
                                       f"for {s['wait_frames']:.0f}" for s in waits) if waits else ""
        cells.append(f"{sum(s['frame'] is not None for s in stops)} of {len(stops)} reached"
                     f"{', in order' if w['in_order'] else ', **out of order**'} (frames {frames}), closest "
                     f"{closest} S{stood}")
    return "; ".join(cells) or "–"


def markdown(results: dict) -> list[str]:
    """The section of ``results.md``: a row per directed walk."""
    from .report import _mark, _num, _ok, _pct, _table

    t = IssueTargets()
    header = ["walk", "S/s", "frames", "≥4 feet", "≥3 feet", "slip ratio", "foot depth S", "body inside fr",
              "joints inside", "tilt ≤30°", "turn °/fr", "body to projected path max / mean S", "course", "result",
              "bake ms / frame"]
    rows = []
    for name, r in results.items():
        f, p = r["figures"], r.get("path")
        gap = "–" if p is None else _mark(f"{p['gap_max_S']:.3f} / {p['gap_mean_S']:.3f}",
                                          _ok(p["gap_max_S"], NEAR_PATH_S))
        rows.append([
            name, f"{r['speed_S']:g}", str(r["frames"]),
            _mark(_pct(f["contact4_share"]), _ok(f["contact4_share"], t.contact4_share, False)),
            _mark(_pct(f["contact3_share"]), _ok(f["contact3_share"], t.contact3_share, False)),
            _mark(_num(f["slip_ratio"]), _ok(f["slip_ratio"], t.slip_ratio)),
            _mark(_num(f["max_foot_depth_S"], ".4f"), _ok(f["max_foot_depth_S"], t.foot_depth_spans)),
            _mark(str(f["body_inside_frames"]), _ok(f["body_inside_frames"], t.body_inside_frames)),
            _mark(_pct(f["joint_inside_share"]), f["joint_inside_share"] < t.joint_inside_share),
            _mark(_pct(f["tilt_share_30"]), _ok(f["tilt_share_30"], t.tilt_share_30, False)),
            _mark(_num(f["max_turn_deg"], ".1f"), _ok(f["max_turn_deg"], t.turn_deg)),
            gap, _course_cell(r), "pass" if not r["failures"] else f"**FAIL ({len(r['failures'])})**",
            f"{r['bake_ms_per_frame']:.1f}",
        ])
    misses = [f"- **{name}**: {failure}" for name, r in results.items() for failure in r["failures"]]
    legend = (f"Issue #14 (`bench/direct.py`; `--no-direct` skips it): each walk baked through the installed "
              f"extension (leg span 0.25 m, {SPEED_S:g} S/s unless stated, 24 fps) and measured in a Blender "
              "without the add-on; the path is a poly curve floating 0.05 S off the surface, the waypoints empties "
              "in a collection (the walks of `tests/test_direct.py`). Walk figures and their marks as in the walk "
              "table (`check_issue_targets`). Body to projected path: the body centre's nearest surface point on "
              "every frame against the curve as projected onto the surface (`sim.direct.surface_polyline`) and the "
              f"surface route that leads to it from the start (limit {NEAR_PATH_S:g} S). Course: the path's end "
              f"reached within {REACH_S:g} S, laps round a cyclic path (at least {MIN_LAPS:g}), each waypoint "
              f"reached within {REACH_S:g} S in order (the first frame within it, the closest approach) and the "
              "longest stand there (body still): its frames with every foot planted within "
              f"{WAIT_SLACK_FRAMES} frames of the wait, after at most {test_direct.SETTLE_FRAMES} of a foot "
              "finishing its step. Bake: the whole operator call over its frames (one run).")
    return _table(header, rows) + ["", legend, "", "Misses:", ""] + (misses or ["- none: every directed walk meets "
                                                                             "every target"])
