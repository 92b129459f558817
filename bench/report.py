"""The benchmark's outputs: ``results.md`` (tables), ``results.json`` (everything) and PNG plots."""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any

import numpy as np

from evaluation.metrics import ClearanceTargets, IssueTargets, check_clearance_targets

from . import plot
from .gait import BIOLOGY, LEGS

#: The issue's speed targets, in ray-cast equivalents per spider-frame and milliseconds.
ONE_SPIDER_100K_RAYS = 800.0
SIXTEEN_SPIDERS_RAYS = 250.0
PREVIEW_MS = 5.0


def _num(v: Any, spec: str = ".3f") -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return format(v, spec)


def _pct(v: Any, digits: int = 1) -> str:
    return "–" if v is None else f"{100 * v:.{digits}f} %"


def _mark(text: str, ok: bool) -> str:
    return text if ok else f"**{text} ✗**"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _ok(value, limit, at_most=True) -> bool:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return False
    return value <= limit if at_most else value >= limit


def _clearance_failures(r: dict) -> list[str]:
    """Issue #12's misses of a scene (``bench/run.py`` stores them; older results are checked here)."""
    if "clearance_failures" in r:
        return r["clearance_failures"]
    return check_clearance_targets(r["figures"])


def walk_table(scenes: dict) -> list[str]:
    t = IssueTargets()
    c = ClearanceTargets()
    header = ["scene", "triangles", "spiders", "frames", "reached (frame)", "≥4 feet", "≥3 feet", "slip ratio",
              "foot depth S", "body inside fr", "joints inside", "tilt ≤30°", "turn °/fr", "jump S", "result",
              "core sim", "leg clearance S (bones, frame index)", "legs touching", "… beyond hips", "leg–body S (bone)",
              "leg through body", "neighbour fr", "#12 targets"]
    rows = []
    for name, r in scenes.items():
        f = r["figures"]
        if f.get("target_error_S") is None:
            reached = "wander"
        else:
            ok = _ok(f["target_error_S"], t.reach_spans)
            reached = _mark(f"yes ({f['frames_to_reach']})" if ok else f"no ({f['target_error_S']:.2f} S)", ok)
        rows.append([
            name, str(r["triangles"]), str(r["spiders"]), str(r["frames"]), reached,
            _mark(_pct(f["contact4_share"]), _ok(f["contact4_share"], t.contact4_share, False)),
            _mark(_pct(f["contact3_share"]), _ok(f["contact3_share"], t.contact3_share, False)),
            _mark(_num(f["slip_ratio"]), _ok(f["slip_ratio"], t.slip_ratio)),
            _mark(_num(f["max_foot_depth_S"], ".4f"), _ok(f["max_foot_depth_S"], t.foot_depth_spans)),
            _mark(str(f["body_inside_frames"]), _ok(f["body_inside_frames"], t.body_inside_frames)),
            _mark(_pct(f["joint_inside_share"]), f["joint_inside_share"] < t.joint_inside_share),
            _mark(_pct(f["tilt_share_30"]), _ok(f["tilt_share_30"], t.tilt_share_30, False)),
            _mark(_num(f["max_turn_deg"], ".1f"), _ok(f["max_turn_deg"], t.turn_deg)),
            _mark(_num(f["max_jump_S"], ".3f"), _ok(f["max_jump_S"], t.jump_spans)),
            "pass" if not r["failures"] else f"**FAIL ({len(r['failures'])})**",
            "pass" if not r["core_failures"] else f"FAIL ({len(r['core_failures'])})",
            *_clearance_cells(r, c),
        ])
    legend = (f"Targets (`check_issue_targets`): reach within {t.reach_spans:g} S, ≥4 feet within 0.03 S in "
              f"≥{t.contact4_share:.0%} of frames, ≥3 in ≥{t.contact3_share:.0%}, slip ratio ≤ {t.slip_ratio:g}, "
              f"foot depth ≤ {t.foot_depth_spans:g} S, no body point inside, joints inside in < "
              f"{t.joint_inside_share:.0%} of frames, tilt ≤ 30° in ≥ {t.tilt_share_30:.0%}, turn ≤ {t.turn_deg:g}°"
              f"/frame, jump ≤ {t.jump_spans:g} S/frame. Crowd rows show the worst spider. Core sim: the same "
              "check on the simulation's own frame records (`to_recording`), as the core tests measure.")
    legend12 = ("Issue #12 (`check_clearance_targets`, `ClearanceTargets`; not part of the result column): every leg "
                "bone a capsule round its centre line with the render mesh's largest tube radius "
                "(`evaluation.clearance.leg_bone_radii`). Leg clearance: smallest (distance between the centre-line "
                "segments of two bones of different legs) − (their radii) over all frames, in S, with the two bones "
                "and the 0-based frame index (scene frame = index + 1); negative: touching "
                "(the coxa-coxa pairs of neighbouring legs, which overlap inside the carapace at rest, are left out). "
                "Legs touching: frames with any pair below 0; … beyond hips: the same without contacts where both "
                "closest points are at the coxa-femur joints (on a coxa, or on a femur within its radius of the "
                "joint). Leg–body: smallest distance from a bone's centre line (femur to foot) to the cephalothorax "
                "and abdomen shells minus its radius; leg through body: frames with a centre line inside a shell. "
                f"Targets: legs touching in {c.legs_touching_share:.0%} of frames, leg through body in "
                f"{c.leg_body_through_share:.0%}, {c.neighbour_swing_frames} neighbour-swing frames, slip ratio ≤ "
                f"{c.slip_ratio:g}, foot depth ≤ {c.foot_depth_spans:g} S.")
    return _table(header, rows) + ["", legend, "", legend12]


def _clearance_cells(r: dict, c: ClearanceTargets) -> list[str]:
    """The #12 columns of a walk-table row."""
    f = r["figures"]
    gap = f.get("leg_clearance_min_spans")
    where = ""
    if gap is not None and f.get("leg_clearance_min_bones"):
        spider = f"spider {f['leg_clearance_min_spider']}, " if f.get("leg_clearance_min_spider") else ""
        where = f" ({spider}{f['leg_clearance_min_bones']}, {f['leg_clearance_min_frame']})"
    body = f.get("leg_body_clearance_min_spans")
    body_cell = "–" if body is None else f"{body:+.4f} ({f.get('leg_body_min_bone')})"
    through = f.get("leg_body_through_share")
    fails = _clearance_failures(r)
    return [
        _mark(("–" if gap is None else f"{gap:+.4f}") + where, gap is not None and gap >= 0.0),
        _mark(_pct(f.get("legs_touching_share")), _ok(f.get("legs_touching_share"), c.legs_touching_share)),
        _pct(f.get("legs_touching_beyond_hips_share")),
        body_cell,
        "–" if through is None else _mark(_pct(through), _ok(through, c.leg_body_through_share)),
        _mark(str(f["neighbour_swing_frames"]), _ok(f["neighbour_swing_frames"], c.neighbour_swing_frames)),
        "pass" if not fails else f"**FAIL ({len(fails)})**",
    ]


def failure_list(scenes: dict) -> list[str]:
    lines = []
    for name, r in scenes.items():
        for failure in r["failures"]:
            lines.append(f"- **{name}**: {failure}")
        for failure in r.get("core_failures", []):
            lines.append(f"- **{name}** (core sim records): {failure}")
        edges = [(k + 1, n) for k, n in enumerate(r.get("edge_frames") or []) if n]
        if edges:
            who = ", ".join(f"spider {k}: {n}" if len(r["edge_frames"]) > 1 else f"{n}" for k, n in edges)
            lines.append(f"- **{name}**: frames within 1 S of the terrain's open border, where the walk wraps onto "
                         f"its underside ({who})")
    return lines or ["- none: every scene meets every target"]


def clearance_failure_list(scenes: dict, per_scene: int = 6) -> list[str]:
    lines = []
    for name, r in scenes.items():
        failures = _clearance_failures(r)
        lines += [f"- **{name}**: {failure}" for failure in failures[:per_scene]]
        if len(failures) > per_scene:
            lines.append(f"- **{name}**: … and {len(failures) - per_scene} more (`clearance_failures` in results.json)")
    return lines or ["- none: every scene meets every #12 target"]


def _worst_cell(summary: dict, key: str, fmt, ok) -> str:
    """A creature row's cell: the worst walk's value, marked (with the walk) when it misses its target."""
    w = summary["worst"].get(key)
    if w is None:
        return "–"
    good = ok(w["value"])
    return _mark(fmt(w["value"]) + ("" if good else f" ({w['walk']})"), good)


def creature_table(creatures: dict) -> list[str]:
    """One row per creature: the worst of its walks for every figure (``bench/creatures.py``)."""
    t, c = IssueTargets(), ClearanceTargets()
    header = ["creature", "rig", "legs", "span m", "walks passing", "≥½ feet", "≥½−1 feet", "slip ratio",
              "foot depth S", "body inside fr", "joints inside", "tilt ≤30°", "target error S (reached)",
              "leg clearance S", "legs touching", "neighbour fr", "#12 targets", "bake ray-eq / spider-frame",
              "bake ms / spider-frame"]
    rows = []
    for name, r in creatures.items():
        s = r.get("summary")
        if s is None:
            rows.append([name, r["kind"], "–", f"{r['span']:g}", "**not measured**"] + ["–"] * (len(header) - 5))
            continue
        te = s.get("target_error")
        if te is None:
            target = "–"
        else:
            good = _ok(te["value"], t.reach_spans)
            where = "" if good else f"{te['walk']}; "
            target = _mark(f"{te['value']:.2f} ({where}{te['reached']}/{te['walks']} reached)",
                           good and te["reached"] == te["walks"])
        ray = s.get("bake_ray_equivalents")
        passed, total = s["passed"], s["walks"]
        rows.append([
            name, "generated" if r["kind"] == "species" else "adopted", str(s.get("legs", "–")), f"{r['span']:g}",
            _mark(f"{passed} of {total}", passed == total),
            _worst_cell(s, "contact4_share", _pct, lambda v: _ok(v, t.contact4_share, False)),
            _worst_cell(s, "contact3_share", _pct, lambda v: _ok(v, t.contact3_share, False)),
            _worst_cell(s, "slip_ratio", _num, lambda v: _ok(v, t.slip_ratio)),
            _worst_cell(s, "max_foot_depth_S", lambda v: _num(v, ".4f"), lambda v: _ok(v, t.foot_depth_spans)),
            _worst_cell(s, "body_inside_frames", str, lambda v: _ok(v, t.body_inside_frames)),
            _worst_cell(s, "joint_inside_share", _pct, lambda v: v is not None and v < t.joint_inside_share),
            _worst_cell(s, "tilt_share_30", _pct, lambda v: _ok(v, t.tilt_share_30, False)),
            target,
            _worst_cell(s, "leg_clearance_min_spans", lambda v: f"{v:+.4f}", lambda v: v is not None and v >= 0.0),
            _worst_cell(s, "legs_touching_share", _pct, lambda v: _ok(v, c.legs_touching_share)),
            _worst_cell(s, "neighbour_swing_frames", str, lambda v: _ok(v, c.neighbour_swing_frames)),
            _mark(f"{s['passed_12']} of {total}", s["passed_12"] == total),
            "–" if ray is None else f"{ray['value']:.0f} ({ray['walk']}); median {ray['median']:.0f}",
            _num(s.get("bake_ms_per_spider_frame_mean"), ".2f"),
        ])
    legend = ("Each creature walks the plane, the room (floor → wall → ceiling, to a ceiling target), the floor with "
              "a box (onto its top) and the noise terrain, each to a target and wandering (8 walks at 1 S/s, 24 fps, "
              "240 frames to a target and 192 wandering, or 72 and 48 in a quick run; "
              "the scenes of `tests/scenes.py` far apart in one .blend, one per creature), baked through the "
              "installed extension and measured in a Blender without the add-on. Generated: "
              "`bpy.ops.arachnid.spider_add(species=...)`; adopted: a rig of `tests/user_rigs.py` (made as users make "
              "them) through `bpy.ops.arachnid.rig_adopt()`. Every figure is the worst walk's (a missed target "
              "names it). Walks passing: `check_issue_targets` (targets as in the walk table); ≥½ feet: half the "
              "legs or more within 0.03 S of the surface (4 of 8, 3 of 6, 5 of 10), ≥½−1 one fewer. Target error: "
              "the largest final distance of the target walks, with how many reached it. Leg clearance, legs "
              "touching, neighbour fr and #12 targets: issue #12 (`check_clearance_targets`; adopted rigs are "
              "measured with their own skin's leg radii, `evaluation.readback.skin_leg_radii`). Bake: "
              "the whole `bpy.ops.arachnid.bake` call of one rig alone over its frames, the fastest of the repeats, "
              "each from scratch, over one downward `BVHTree.ray_cast` on that walk's own surface timed just "
              "before it (the plane, room and box have 8-14 triangles, on which a ray cast takes a few tenths of a "
              "µs, so the bake's fixed costs weigh more there than on the terrain's 28 800); the worst walk and the "
              "median; ms: the mean over the walks.")
    return _table(header, rows) + ["", legend]


def creature_walk_table(creatures: dict) -> list[str]:
    t, c = IssueTargets(), ClearanceTargets()
    header = ["creature", "walk", "frames", "result", "target error S", "≥½ feet", "≥½−1 feet", "slip ratio",
              "foot depth S", "body inside fr", "joints inside", "tilt ≤30°", "leg clearance S", "legs touching",
              "neighbour fr", "#12", "ray µs", "bake ms / spider-frame", "ray-eq"]
    rows = []
    for name, r in creatures.items():
        for walk, w in r["walks"].items():
            f = w.get("figures")
            cost = [f"{w['ray_us']:.2f}", f"{w['bake_ms_per_spider_frame']:.2f}", f"{w['bake_ray_equivalents']:.0f}"]
            if f is None:
                rows.append([name, walk, str(w["frames"]), "**not measured**"] + ["–"] * 12 + cost)
                continue
            gap = f.get("leg_clearance_min_spans")
            rows.append([
                name, walk, str(w["frames"]), "pass" if not w["failures"] else f"**FAIL ({len(w['failures'])})**",
                "–" if f.get("target_error_S") is None else _mark(f"{f['target_error_S']:.2f}",
                                                                    _ok(f["target_error_S"], t.reach_spans)),
                _mark(_pct(f["contact4_share"]), _ok(f["contact4_share"], t.contact4_share, False)),
                _mark(_pct(f["contact3_share"]), _ok(f["contact3_share"], t.contact3_share, False)),
                _mark(_num(f["slip_ratio"]), _ok(f["slip_ratio"], t.slip_ratio)),
                _mark(_num(f["max_foot_depth_S"], ".4f"), _ok(f["max_foot_depth_S"], t.foot_depth_spans)),
                _mark(str(f["body_inside_frames"]), _ok(f["body_inside_frames"], t.body_inside_frames)),
                _mark(_pct(f["joint_inside_share"]), f["joint_inside_share"] < t.joint_inside_share),
                _mark(_pct(f["tilt_share_30"]), _ok(f["tilt_share_30"], t.tilt_share_30, False)),
                _mark("–" if gap is None else f"{gap:+.4f}", gap is not None and gap >= 0.0),
                _mark(_pct(f.get("legs_touching_share")), _ok(f.get("legs_touching_share"), c.legs_touching_share)),
                _mark(str(f["neighbour_swing_frames"]), _ok(f["neighbour_swing_frames"], c.neighbour_swing_frames)),
                "pass" if not w["clearance_failures"] else f"**FAIL ({len(w['clearance_failures'])})**",
                *cost,
            ])
    return _table(header, rows)


def creature_failure_list(creatures: dict, key: str = "failures") -> list[str]:
    lines = []
    for name, r in creatures.items():
        if r.get("summary") is None:
            lines.append(f"- **{name}**: not measured (see the errors above)")
            continue
        if key == "failures" and not r.get("addon_absent", True):
            lines.append(f"- **{name}**: the add-on was loaded in the measuring Blender")
        for walk, w in r["walks"].items():
            lines += [f"- **{name}** {walk}: {failure}" for failure in w.get(key, [])]
    return lines or ["- none: every walk of every creature meets every target"]


def gait_table(scenes: dict) -> list[str]:
    header = ["scene", "steps", "stride s", "duty mean", "duty range", "set purity", "tetrapod phase err",
              "set order hind/together/fore", "wave order", "max swing", "mean swing", "neighbour fr",
              "IK residual mean / max S", "joint-limit violations"]
    rows = [["biology", "", "", f"≈{BIOLOGY['duty']:.2f}", "", "100 %", "0 cycles", "mostly hind first",
             "0.25 (tetrapod) / 1 (wave)", "4", f"{BIOLOGY['mean_swinging']:.2f}", "0", "", "0"]]
    for name, r in scenes.items():
        g, f, c = r["gait"], r["figures"], r["core"]
        order = g.get("set_order")
        order_s = "–" if not order else "/".join(f"{100 * order[k]:.0f}" for k in ("hind_first", "together",
                                                                                      "fore_first")) + " %"
        duty_range = "–" if g["duty_min"] is None else f"{g['duty_min']:.2f}–{g['duty_max']:.2f}"
        rows.append([
            name, str(int(g["steps"])), _num(g["stride_period_s"], ".2f"), _num(g["duty_mean"], ".2f"), duty_range,
            _pct(g["set_purity"], 0), _num(g["tetrapod_phase_error"], ".3f"), order_s,
            _num(g["wave_order_share"], ".2f"),
            str(f["max_swinging"]), _num(f["mean_swinging"], ".2f"), str(f["neighbour_swing_frames"]),
            f"{c['residual_mean_S']:.4f} / {c['residual_max_S']:.4f}",
            _mark(f"{c['joint_limit_violations']} of {c['joint_values']}", c["joint_limit_violations"] == 0),
        ])
    notes = [
        "",
        "Duty factor: share of each stride (lift-off to lift-off, pauses left out) the foot is planted; range over "
        "the 8 legs. Set purity: frames with a leg in the air in which all swinging legs are of one Barth tetrapod "
        "set (L1 R2 L3 R4 / R1 L2 R3 L4). Tetrapod phase error: mean circular distance (cycles) of each leg's "
        "lift-off phase within L1's stride from the ideal 0 / 0.5. Set order: of the two legs of a set on one side "
        "(L3+L1, L4+L2), which lifts first (biology: the hind one, a back-to-front wave). Wave order: share of "
        "consecutive lift-offs on a side that go L4→L3→L2→L1 (→L4); a wave gait scores 1, an ideal hind-first "
        "tetrapod 0.25, random about 0.33. Neighbour fr: frames where two neighbouring legs swing together. IK "
        "residual and joint limits come from the core simulation of the same spiders (`SpiderState.residual`, "
        "angles against `skeleton.joint_min/max`).",
    ]
    return _table(header, rows) + notes


def phase_table(scenes: dict) -> list[str]:
    header = ["scene", *LEGS]
    rows = [["ideal tetrapod", *("0.00" if s == 0 else "0.50" for s in (0, 1, 0, 1, 1, 0, 1, 0))]]
    for name, r in scenes.items():
        g = r["gait"]
        cells = []
        for p, s in zip(g["phase_re_L1"], g["phase_strength"], strict=True):
            cells.append("–" if p is None else f"{p:.2f} ({s:.2f})")
        rows.append([name, *cells])
    return _table(header, rows) + ["", "Mean lift-off phase within L1's stride (cycles), with its consistency R "
                                       "(1: same phase every stride)."]


def consistency_table(scenes: dict) -> list[str]:
    header = ["scene", "add-on absent when measured", "keyed action", "bake vs core: body centre S", "leg joints S",
              "body points S", "… abdomen bend mirrored S", "contact flags equal"]
    rows = []
    for name, r in scenes.items():
        d = r["bake_vs_core"]
        rows.append([name, _mark(_num(r["addon_absent"]), r["addon_absent"]), _mark(_num(r["keyed"]), r["keyed"]),
                     f"{d['centre_S']:.1e}", f"{d['joints_S']:.1e}",
                     _mark(f"{d['body_points_S']:.1e}", d["body_points_S"] < 1e-3),
                     f"{d['body_points_mirrored_S']:.1e}", _pct(d["contact_agreement"], 2)])
    notes = ["", "The baked .blend is measured by `bench/measure_blend.py` in a separate Blender with no add-on "
                 "installed; the deviations compare the animation as it plays there with the core simulation of the "
                 "same spiders (largest over all frames). The mirrored column compares the baked body points with "
                 "the simulation's record bent the other way about the pedicel."]
    if any(r["bake_vs_core"]["body_points_S"] >= 1e-3 > r["bake_vs_core"]["body_points_mirrored_S"]
           for r in scenes.values()):
        notes.append("**The baked rig bends the abdomen the opposite way to `spider.record`** (the walk figures "
                     "measure the baked rig, so body-inside counts can differ from the core tests).")
    return _table(header, rows) + notes


def bake_table(scenes: dict) -> list[str]:
    header = ["scene", "spiders", "triangles", "frames", "ray µs", "surface build s", "bake s", "ms / spider-frame",
              "ray-eq / spider-frame (bake)", "ray-eq (core step)", "BVH queries / spider-frame"]
    rows = []
    for name, r in scenes.items():
        b, c = r["bake"], r["core"]
        rows.append([name, str(r["spiders"]), str(r["triangles"]), str(r["frames"]), f"{r['ray_us']:.2f}",
                     f"{r['surface_build_s']:.2f}", f"{b['seconds']:.2f}", f"{b['per_spider_frame_ms']:.2f}",
                     f"{b['ray_equivalents']:.0f}", f"{c['ray_equivalents']:.0f}",
                     f"{c['queries_per_spider_frame']:.1f}"])
    return _table(header, rows) + ["", "Bake: the whole `bpy.ops.arachnid.bake` call (reading the surface, BVH and "
                                       "route graph, simulating, writing keys) over spiders × frames; for the crowd (a "
                                       "speed target) the fastest of three bakes, each from scratch (the add-on's "
                                       "surface cache emptied first) and each against a ray cost measured just "
                                       "before it, as the core runs and the ray cost themselves are taken. Core step: "
                                       "the same spiders stepped by `Simulation.advance` alone. Ray µs: one downward "
                                       "`BVHTree.ray_cast` on the same surface, this process (the fastest measured)."]


def speed_section(speed: dict) -> list[str]:
    lines: list[str] = []
    prev = speed.get("preview")
    if prev:
        lines += ["### Live preview", ""]
        lines += _table(["scene", "frames", "first frame ms", "mean ms", "median ms", "p95 ms", "max ms",
                         "ray-eq (mean)", f"target < {PREVIEW_MS:g} ms"],
                        [[prev["scene"], str(prev["frames"]), f"{prev['first_frame_ms']:.0f}", f"{prev['mean_ms']:.2f}",
                          f"{prev['median_ms']:.2f}", f"{prev['p95_ms']:.2f}", f"{prev['max_ms']:.2f}",
                          f"{prev['ray_equivalents']:.0f}",
                          "pass" if prev["mean_ms"] < PREVIEW_MS else "**FAIL**"]])
        lines += ["", "`scene.frame_set(f)` one frame forward at a time with an unbaked rig (the add-on's "
                      "frame-change handler simulates and poses it, then Blender evaluates rig and skinned body); "
                      "the first frame, which builds the caches, is shown apart. The rig moved "
                      f"{prev['rig_moved_S']:.2f} S.",
                  ""]
    prof = speed.get("profile")
    if prof:
        lines += ["### Where the time goes (cProfile of a core run)", ""]
        rows = [[m, _pct(e["share"]), f"{1e3 * e['seconds'] / prof['spider_frames']:.3f}",
                 f"{e['ray_equivalents']:.0f}"] for m, e in prof["modules"].items()]
        lines += _table(["sim module", "share", "ms / spider-frame (profiled)", "ray-eq"], rows)
        bvh = prof["bvh_calls"]
        lines += ["", f"One spider wandering {prof['spider_frames']} frames on {prof['triangles']} triangles. Each "
                      "module's own time plus the library calls it makes (numpy, BVH, builtins), so shares add to "
                      f"100 %. The BVH calls themselves take {_pct(bvh['share'])} ({bvh['per_spider_frame']:.1f} calls "
                      "per spider-frame). cProfile adds overhead, so compare shares rather than times.", ""]
        lines += _table(["hottest functions (own time)", "share", "calls"],
                        [[h["function"], _pct(h["share"]), str(h["calls"])] for h in prof["hot_functions"][:10]])
        lines += [""] + _table(["sim functions by cumulative time (nested: does not add up)", "share", "calls"],
                               [[h["function"], _pct(h["share"]), str(h["calls"])] for h in prof["cumulative"]])
        lines.append("")
    tri = speed.get("triangles")
    if tri:
        lines += ["Core step costs: the fastest of 3 identical runs, over the fastest ray cast measured between "
                  "them (other work on the machine only adds time).", ""]
        lines += ["### Cost against triangle count (core, one wandering spider)", ""]
        rows = [[str(r["triangles"]), f"{r['surface_build_s']:.2f}", f"{r['ray_us']:.2f}",
                 f"{r['per_spider_frame_ms']:.2f}", f"{r['ray_equivalents']:.0f}",
                 f"{r['queries_per_spider_frame']:.1f}"] for r in tri]
        lines += _table(["triangles", "surface build s (`World.build`)", "ray µs", "ms / spider-frame", "ray-eq",
                         "BVH queries / spider-frame"], rows)
        lines.append("")
    spi = speed.get("spiders")
    if spi:
        lines += ["### Cost against spider count (core, 100k-triangle terrain)", ""]
        rows = [[str(r["spiders"]), f"{r['per_spider_frame_ms']:.2f}", f"{r['ray_us']:.2f}",
                 f"{r['ray_equivalents']:.0f}", f"{r['queries_per_spider_frame']:.1f}"] for r in spi]
        lines += _table(["spiders", "ms / spider-frame", "ray µs", "ray-eq / spider-frame",
                         "BVH queries / spider-frame"], rows)
        lines.append("")
    return lines


def targets_table(results: dict) -> list[str]:
    speed, scenes = results["speed"], results["scenes"]
    rows = []
    one = next((r for r in speed.get("spiders", []) if r["spiders"] == 1), None)
    if one:
        rows.append(["1 spider, 100k triangles (core step)", f"≤ {ONE_SPIDER_100K_RAYS:g} ray-eq",
                     f"{one['ray_equivalents']:.0f}", _pass(one["ray_equivalents"] <= ONE_SPIDER_100K_RAYS)])
    sixteen = next((r for r in speed.get("spiders", []) if r["spiders"] == 16), None)
    if sixteen:
        rows.append(["16 spiders together (core step)", f"≤ {SIXTEEN_SPIDERS_RAYS:g} ray-eq each",
                     f"{sixteen['ray_equivalents']:.0f}", _pass(sixteen["ray_equivalents"] <= SIXTEEN_SPIDERS_RAYS)])
    crowd = next(((n, r) for n, r in scenes.items() if r["kind"] == "crowd" and r["spiders"] == 16), None)
    if crowd:
        b = crowd[1]["bake"]["ray_equivalents"]
        rows.append([f"16 spiders, whole bake ({crowd[0]})", f"≤ {SIXTEEN_SPIDERS_RAYS:g} ray-eq each", f"{b:.0f}",
                     _pass(b <= SIXTEEN_SPIDERS_RAYS)])
    prev = speed.get("preview")
    if prev:
        rows.append(["preview frame (mean)", f"< {PREVIEW_MS:g} ms", f"{prev['mean_ms']:.2f} ms",
                     _pass(prev["mean_ms"] < PREVIEW_MS)])
    walks = [n for n, r in scenes.items()]
    ok = [n for n in walks if not scenes[n]["failures"]]
    if walks:
        rows.append(["walk figures (`check_issue_targets`)", "every scene", f"{len(ok)} of {len(walks)} scenes",
                     _pass(len(ok) == len(walks))])
        ok12 = [n for n in walks if not _clearance_failures(scenes[n])]
        rows.append(["#12 targets: legs apart (`check_clearance_targets`, not in the walk figures' result)",
                     "every scene", f"{len(ok12)} of {len(walks)} scenes", _pass(len(ok12) == len(walks))])
    directed = results.get("direct") or {}
    if directed:
        ok = [n for n, r in directed.items() if not r["failures"]]
        rows.append(["directed walks (#14): walk figures, body within 0.25 S of the path, waypoints in order",
                     "every walk", f"{len(ok)} of {len(directed)} walks", _pass(len(ok) == len(directed))])
    creatures = {n: r for n, r in results.get("creatures", {}).items()}
    if creatures:
        walks = [w for r in creatures.values() for w in r["walks"].values() if "figures" in w]
        total = sum(len(r["walks"]) + len(r.get("errors", {})) for r in creatures.values())
        ok = [w for w in walks if not w["failures"]]
        whole = [n for n, r in creatures.items() if r.get("summary") and r["summary"]["passed"] == len(r["walks"])
                 == r["summary"]["walks"]]
        rows.append(["creatures: walk figures (`check_issue_targets`)", "every walk of every creature",
                     f"{len(ok)} of {total} walks ({len(whole)} of {len(creatures)} creatures)",
                     _pass(len(ok) == total)])
        ok12 = [w for w in walks if not w["clearance_failures"]]
        rows.append(["creatures: #12 targets (`check_clearance_targets`)", "every walk of every creature",
                     f"{len(ok12)} of {total} walks", _pass(len(ok12) == total)])
    matrix = (results.get("issue12") or {}).get("summary", {}).get("all")
    if matrix:
        c = results["issue12"]["config"]
        text = (f"#12 matrix (`bench/issue12.py`: every bench scene, {len(c['spans'])} sizes, {len(c['seeds'])} seeds, "
                f"{' and '.join(c['modes'])}, {len(c['species'])} species): legs never touch, none through the body, "
                "no neighbour swing, slip ≤ 0.02, feet ≥ −0.005 S, walk figures of today")
        every, walks = matrix["marks"]["every"], matrix["walks"]
        rows.append([text, "every walk", f"{every} of {walks} walks", _pass(every == walks)])
    return _table(["issue target", "limit", "measured", "result"], rows)


def _pass(ok: bool) -> str:
    return "pass" if ok else "**FAIL**"


def gallery(results: dict) -> list[str]:
    lines = []
    for name, r in results["scenes"].items():
        cells = []
        if r.get("render"):
            cells.append(f"![{name} at frame {r['render_frame']}]({r['render']})")
        cells.append(f"![{name} contact and slip](plots/{name}.png)")
        lines += [f"**{name}** — {r['notes']}", "", " ".join(cells), ""]
    speed = results["speed"]
    for key, plot_name in (("triangles", "cost_vs_triangles"), ("spiders", "cost_vs_spiders"), ("preview", "preview")):
        if speed.get(key):
            lines.append(f"![{plot_name}](plots/{plot_name}.png)")
    return lines


def markdown(results: dict) -> str:
    meta = results["meta"]
    scenes = results["scenes"]
    lines = ["# Arachnid benchmark", "",
             f"{meta['date']} · Blender {meta['blender']} · Python {meta['python']} · {meta['cpus']} CPUs · "
             f"commit {meta['commit']} · {'quick run' if meta['quick'] else 'full run'} · total "
             f"{meta['total_s']:.0f} s wall time", ""]
    lines += [f"> WARNING: {w}" for w in meta.get("warnings", [])]
    for name, error in results.get("errors", {}).items():
        lines += [f"> ERROR in {name}: `{error.strip().splitlines()[-1]}` (traceback in results.json)", ""]
    lines += ["## Issue targets", ""] + targets_table(results) + [""]
    if scenes:
        lines += ["## Walk figures (baked animation, measured without the add-on)", ""] + walk_table(scenes) + [""]
        lines += ["### Misses", ""] + failure_list(scenes) + [""]
        lines += ["### #12 targets: misses", ""] + clearance_failure_list(scenes) + [""]
        lines += ["## Gait realism", ""] + gait_table(scenes) + [""]
        lines += ["### Leg phases", ""] + phase_table(scenes) + [""]
        lines += ["## Bake survives without the add-on", ""] + consistency_table(scenes) + [""]
    if results.get("direct"):
        from . import direct

        lines += ["## Directed walks: paths and waypoints (issue #14)", ""] + direct.markdown(results["direct"]) + [""]
    creatures = results.get("creatures")
    if creatures:
        lines += ["## Creatures: every species and adopted rig", ""]
        if meta.get("creatures_s") is not None:
            bake = sum(r.get("build_and_bake_s", 0.0) for r in creatures.values())
            lines += [f"{len(creatures)} creatures × 8 walks in {meta['creatures_s']:.0f} s ({bake:.0f} s building, "
                      "adopting and baking, then the measurements two at a time).", ""]
        lines += creature_table(creatures) + [""]
        lines += ["### Misses", ""] + creature_failure_list(creatures) + [""]
        lines += ["### #12 targets: misses", ""] + creature_failure_list(creatures, "clearance_failures") + [""]
        lines += ["### Walk by walk", ""] + creature_walk_table(creatures) + [""]
    if results.get("issue13"):
        from . import issue13

        lines += issue13.markdown(results["issue13"])
    if results.get("moving"):
        from . import moving

        lines += moving.markdown(results["moving"])
    if results.get("issue12"):
        from . import issue12

        lines += issue12.markdown(results["issue12"])
    lines += ["## Speed", ""]
    if scenes:
        lines += ["### Bake", ""] + bake_table(scenes) + [""]
    lines += speed_section(results["speed"])
    lines += ["## Pictures", ""] + gallery(results)
    return "\n".join(lines) + "\n"


def _clean(value: Any) -> Any:
    """JSON-safe copy: NaN becomes null and infinities the strings "inf" / "-inf"."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, float | np.floating):
        v = float(value)
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else v
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def plots(results: dict, out: pathlib.Path) -> None:
    folder = out / "plots"
    folder.mkdir(exist_ok=True)
    for name, r in results["scenes"].items():
        s = r["series"]
        frames = np.arange(1, len(s["feet_on_surface"]) + 1)
        crowd = r["spiders"] > 1
        lines = [plot.Series("feet", frames, np.array(s["feet_on_surface"], float)),
                 plot.Series("4", frames, np.full(len(frames), 4.0), plot.PALETTE[1], dash=6),
                 plot.Series("3", frames, np.full(len(frames), 3.0), plot.PALETTE[3], dash=6)]
        feet = plot.Panel(f"{name}: feet within 0.03 S of the surface" + (" (fewest of any spider)" if crowd else ""),
                          "frame", "feet", lines, y_range=(0.0, 8.5))
        speeds = plot.Panel(f"{name}: planted-foot slip and body speed" + (" (mean of spiders)" if crowd else ""),
                            "frame", "S per second",
                            [plot.Series("body", frames, np.array(s["body_speed_S_per_s"])),
                             plot.Series("planted feet", frames, np.array(s["slip_S_per_s"]), plot.PALETTE[1])])
        plot.save_figure(folder / f"{name}.png", [feet, speeds])
    speed = results["speed"]
    if speed.get("triangles"):
        rows = speed["triangles"]
        x = np.array([r["triangles"] for r in rows], float)
        plot.save_figure(folder / "cost_vs_triangles.png", [
            plot.Panel("cost per spider-frame against triangles (one spider)", "triangles", "ray-cast equivalents",
                       [plot.Series("core step", x, np.array([r["ray_equivalents"] for r in rows]), markers=True),
                        plot.Series("target 800", x, np.full(len(x), ONE_SPIDER_100K_RAYS), plot.PALETTE[1], dash=6)],
                       log_x=True),
            plot.Panel("the same in milliseconds, and one ray cast in microseconds", "triangles", "ms  /  us",
                       [plot.Series("ms per spider-frame", x, np.array([r["per_spider_frame_ms"] for r in rows]),
                                    markers=True),
                        plot.Series("us per ray cast", x, np.array([r["ray_us"] for r in rows]), plot.PALETTE[2],
                                    markers=True)], log_x=True),
            plot.Panel("surface build time", "triangles", "seconds",
                       [plot.Series("world.build", x, np.array([r["surface_build_s"] for r in rows]), markers=True)],
                       log_x=True, log_y=True)])
    if speed.get("spiders"):
        rows = speed["spiders"]
        x = np.array([r["spiders"] for r in rows], float)
        plot.save_figure(folder / "cost_vs_spiders.png", [
            plot.Panel("cost per spider-frame against spiders (100k triangles)", "spiders", "ray-cast equivalents",
                       [plot.Series("core step", x, np.array([r["ray_equivalents"] for r in rows]), markers=True),
                        plot.Series("target 1 spider", x, np.full(len(x), ONE_SPIDER_100K_RAYS), plot.PALETTE[1],
                                    dash=6),
                        plot.Series("target 16 spiders", x, np.full(len(x), SIXTEEN_SPIDERS_RAYS), plot.PALETTE[3],
                                    dash=6)], log_x=True)])
    prev = speed.get("preview")
    if prev:
        x = np.arange(2, len(prev["frame_ms"]) + 2, dtype=float)
        plot.save_figure(folder / "preview.png", [
            plot.Panel(f"live preview: frame_set cost per frame ({prev['scene']})", "frame", "milliseconds",
                       [plot.Series("frame_set", x, np.array(prev["frame_ms"])),
                        plot.Series("target 5 ms", x, np.full(len(x), PREVIEW_MS), plot.PALETTE[1], dash=6)],
                       y_range=(0.0, 1.15 * max(PREVIEW_MS, max(prev["frame_ms"]))))])


def write(results: dict, out: pathlib.Path) -> str:
    """Write results.json, results.md and the plots; returns the Markdown."""
    (out / "results.json").write_text(json.dumps(_clean(results), indent=1))
    plots(results, out)
    if results.get("issue13"):
        from . import issue13

        issue13.plots(results["issue13"], out / "plots")
    text = markdown(results)
    (out / "results.md").write_text(text)
    return text
