"""Issue #12's check ("legs that never touch each other"), as the issue states it, on the pure simulation core.

Every bench scene (the eight walking scenes of ``tests/scenes.py``, the 1M-triangle terrain and the crowd of
16 on the 32 S terrain, as ``bench/cases.py`` builds them), at S = 0.25, 1 and 3 m, seeds 1-5, wandering and
with the scene's target (the crowd only wanders, as in the bench), for every generated species (huntsman, wolf,
harvestman, ant): 240 frames at 24 fps, 1 S/s, or the species' top speed where that is lower (the ant's 0.8 S/s:
the bake caps a spider's speed there, ``blender.scene_io.speed_limit``, so a faster walk is none a user can
bake) for as many more frames as walk the same distance (the ant 300). Each spider's walk is measured by
``evaluation.metrics.walk_figures`` on its frame records (``to_recording``) and checked against the walk
figures that hold today (``check_issue_targets``) and issue #12's marks (``check_clearance_targets``,
``ClearanceTargets``): no frame with legs touching, no leg bone through the body, no neighbour-swing frame,
slip ratio <= 0.02, feet no deeper than 0.005 S.

No Blender operator runs: the walks are the core's (``arachnid_addon.sim.simulate``), the same the bake keys.
Walks run in a process pool of :attr:`Config.workers` forked processes (one task: one scene at one size for
one species, every seed and mode; forked, since a spawned process would find the bpy wheel's script modules on
the inherited path before the wheel itself). :func:`summary` folds the walks into one row per scene x species.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import bpy  # noqa: F401  (mathutils needs bpy imported first)
import numpy as np

from arachnid_addon.sim.model import Spider, SpiderParams, start_state
from arachnid_addon.sim.simulate import simulate
from arachnid_addon.sim.skeleton import SPECIES
from arachnid_addon.sim.world import World
from evaluation.metrics import (
    ClearanceTargets,
    IssueTargets,
    check_clearance_targets,
    check_issue_targets,
    to_recording,
    walk_figures,
)
from tests import scenes as test_scenes

from . import timing

FPS = 24
SPEED_S = 1.0  # cruising speed, spans per second (capped at each species' top speed, as the bake caps it)
#: The crowd's wanderers start this many spans apart on a square grid round the terrain's middle (as the bench's).
CROWD_SPACING_S = 1.5
#: Walk figures kept per walk (the rest of ``walk_figures`` is not needed for the table).
KEPT = ("target_error_S", "frames_to_reach", "contact4_share", "contact3_share", "slip_ratio", "max_foot_depth_S",
        "body_inside_frames", "joint_inside_share", "tilt_share_30", "max_turn_deg", "max_jump_S",
        "neighbour_swing_frames", "leg_clearance_min_spans", "leg_clearance_min_bones", "leg_clearance_min_frame",
        "legs_touching_share", "legs_touching_beyond_hips_share", "leg_body_clearance_min_spans",
        "leg_body_min_bone", "leg_body_through_share")


@dataclass
class Config:
    """The matrix: sizes (metres per span), seeds, modes, species, frames; the 1M terrain and the crowd as the
    bench builds them (``bench/run.py`` Config); processes."""

    spans: tuple[float, ...] = (0.25, 1.0, 3.0)
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5)
    modes: tuple[str, ...] = ("target", "wander")
    species: tuple[str, ...] = ("huntsman", "wolf", "harvestman", "ant")
    frames: int = 240
    dense_triangles: int = 1_000_000
    crowd: int = 16
    crowd_triangles: int = 100_000
    workers: int = 2

    @classmethod
    def quick(cls) -> Config:
        """One size (1 m), one seed, the 100k terrain and a crowd of 4: a development slice."""
        return cls(spans=(1.0,), seeds=(1,), dense_triangles=100_000, crowd=4)


def scene_names(cfg: Config) -> list[str]:
    """Every bench scene, in the bench's order."""
    return [s.name for s in test_scenes.all_scenes(1.0)] + [f"dense_terrain_{cfg.dense_triangles}",
                                                          f"crowd_{cfg.crowd}"]


def build_scene(name: str, span: float, cfg: Config) -> test_scenes.Scene:
    """The bench scene ``name`` for spiders of ``span`` metres (``bench/cases.bench_cases``'s construction)."""
    if name.startswith("dense_terrain_"):
        return test_scenes.dense_terrain(cfg.dense_triangles, span)
    if name.startswith("crowd_"):
        resolution = round(math.sqrt(cfg.crowd_triangles / 2.0))
        return test_scenes.noise_terrain(span, resolution=resolution, extent_S=32.0, amplitude_S=2.0)
    return next(s for s in test_scenes.all_scenes(span) if s.name == name)


def _edge_frames(centres: np.ndarray, vertices: np.ndarray, span: float) -> int:
    """Frames (of F body centres (F, 3), metres) within one span of a terrain's open x/y border."""
    lo, hi = vertices[:, :2].min(axis=0) + span, vertices[:, :2].max(axis=0) - span
    return int(((centres[:, :2] < lo) | (centres[:, :2] > hi)).any(axis=1).sum())


def _walk_row(records, span: float, target, world: World, terrain: bool) -> dict:
    fig = walk_figures(to_recording(records, span, FPS, target), world.surface.bvh)
    centres = np.array([r.body_center for r in records])
    return {"figures": {k: fig.get(k) for k in KEPT}, "failures": check_issue_targets(fig),
            "clearance_failures": check_clearance_targets(fig),
            "edge_frames": _edge_frames(centres, world.surface.vertices, span) if terrain else 0}


def walk_speed_S(species: str) -> float:
    """The matrix's cruising speed for ``species``, spans per second: :data:`SPEED_S`, or the species' top speed
    where that is lower (the bake walks a faster setting at the top speed)."""
    return min(SPEED_S, SPECIES[species].top_speed_spans)


def walk_frames(frames: int, species: str) -> int:
    """Frames of ``species``' walks: ``frames`` at :data:`SPEED_S`, more at a lower top speed, so that every
    species walks the same distance (and reaches the same targets)."""
    return round(frames * SPEED_S / walk_speed_S(species))


def run_task(name: str, span: float, species: str, cfg: Config) -> list[dict]:
    """Every seed and mode of ``species`` on scene ``name`` at ``span`` metres: one row per spider's walk."""
    sc = build_scene(name, span, cfg)
    world = World.build(sc.vertices, sc.triangles)
    terrain = "terrain" in name or name.startswith("crowd_")
    rows = []
    for seed in cfg.seeds:
        for mode in cfg.modes:
            crowd = name.startswith("crowd_")
            if crowd and mode != "wander":
                continue  # the bench's crowd wanders
            t0 = time.perf_counter()
            target = tuple(sc.target) if mode == "target" else None
            speed = walk_speed_S(species) * span
            if crowd:
                xy = timing.grid_positions(cfg.crowd, CROWD_SPACING_S * span)[:, :2]
                points, _normals = timing.drop_points(world, xy, span)
                headings = np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, cfg.crowd)
                spiders = [Spider(SpiderParams(span=span, speed=speed, seed=100 * seed + k, species=species))
                           for k in range(cfg.crowd)]
                starts = [start_state(world, sp, p, forward=np.array([math.cos(h), math.sin(h), 0.0]))
                          for sp, p, h in zip(spiders, points, headings, strict=True)]
            else:
                spiders = [Spider(SpiderParams(span=span, speed=speed, seed=seed, species=species,
                                               target=target))]
                starts = [sc.start]
            records = simulate(world, spiders, starts, walk_frames(cfg.frames, species), FPS)
            seconds = time.perf_counter() - t0
            for k, recs in enumerate(records):
                row = _walk_row(recs, span, target, world, terrain)
                row.update({"scene": name, "species": species, "span_m": span, "seed": seed, "mode": mode,
                            "spider": k + 1, "seconds": seconds / len(records)})
                rows.append(row)
    return rows


def run_all(cfg: Config, log=print) -> dict:
    """The whole matrix; tasks in a process pool of ``cfg.workers`` (sequential in this process with 1)."""
    tasks = [(name, span, species) for name in scene_names(cfg) for span in cfg.spans for species in cfg.species]
    # The heaviest first (the crowd, then the 1M terrain), so the pool does not end on one long task.
    tasks.sort(key=lambda t: (not t[0].startswith("crowd_"), not t[0].startswith("dense_")))
    t_start = time.perf_counter()
    walks: list[dict] = []
    errors: dict[str, str] = {}

    def done(task, rows):
        walks.extend(rows)
        touching = sum(r["figures"]["legs_touching_share"] > 0 for r in rows)
        log(f"  [{time.perf_counter() - t_start:6.1f} s] {task[0]} S={task[1]:g} m {task[2]}: {len(rows)} walks, "
            f"{touching} with legs touching, {sum(bool(r['clearance_failures']) for r in rows)} missing a #12 mark")

    if cfg.workers <= 1:
        for task in tasks:
            try:
                done(task, run_task(*task, cfg))
            except Exception as exc:  # one broken task must not hide the others
                errors[f"issue12 {task}"] = repr(exc)
    else:
        with ProcessPoolExecutor(cfg.workers, mp_context=multiprocessing.get_context("fork")) as pool:
            futures = {pool.submit(run_task, *task, cfg): task for task in tasks}
            for future in as_completed(futures):
                task = futures[future]
                try:
                    done(task, future.result())
                except Exception as exc:
                    errors[f"issue12 {task}"] = repr(exc)
    order = {n: k for k, n in enumerate(scene_names(cfg))}
    walks.sort(key=lambda r: (order[r["scene"]], cfg.species.index(r["species"]), r["span_m"], r["seed"],
                              r["mode"], r["spider"]))
    return {"config": dataclasses.asdict(cfg), "walks": walks, "summary": summary(walks, cfg),
            "errors": errors, "seconds": time.perf_counter() - t_start}


# ----------------------------------------------------------------------------------------------------------
# Folding the walks


def _fold(rows: list[dict]) -> dict:
    """One row of the table from the walks ``rows`` (any subset of the matrix)."""
    figs = [r["figures"] for r in rows]
    touch = np.array([f["legs_touching_share"] for f in figs], float)
    swing = np.array([f["neighbour_swing_frames"] for f in figs], int)
    through = [f["leg_body_through_share"] for f in figs if f["leg_body_through_share"] is not None]
    gaps = [(f["leg_clearance_min_spans"], k) for k, f in enumerate(figs) if f["leg_clearance_min_spans"] is not None]
    worst = rows[min(gaps)[1]] if gaps else None
    return {
        "walks": len(rows),
        "walk_figures_met": sum(not r["failures"] for r in rows),
        "touching_mean": float(touch.mean()), "touching_max": float(touch.max()),
        "zero_touching": int((touch == 0).sum()),
        "clearance_min_S": min(gaps)[0] if gaps else None,
        "clearance_min_where": None if worst is None else
        f"S={worst['span_m']:g} seed {worst['seed']} {worst['mode']}"
        + (f" spider {worst['spider']}" if worst["scene"].startswith("crowd_") else "")
        + f": {worst['figures']['leg_clearance_min_bones']}",
        "swing_sum": int(swing.sum()), "swing_max": int(swing.max()),
        "slip_max": float(max(f["slip_ratio"] for f in figs)),
        "depth_max_S": float(max(f["max_foot_depth_S"] for f in figs)),
        "through_mean": float(np.mean(through)) if through else None,
        "through_max": float(max(through)) if through else None,
        "edge_frames": int(sum(r["edge_frames"] for r in rows)),
        "marks": marks(rows),
    }


def meets(row: dict) -> dict[str, bool]:
    """Whether one walk meets each of issue #12's marks (the walk figures of today included)."""
    c, f = ClearanceTargets(), row["figures"]
    return {
        "touching": f["legs_touching_share"] <= c.legs_touching_share,
        "through": f["leg_body_through_share"] is None or f["leg_body_through_share"] <= c.leg_body_through_share,
        "swing": f["neighbour_swing_frames"] <= c.neighbour_swing_frames,
        "slip": f["slip_ratio"] <= c.slip_ratio,
        "depth": f["max_foot_depth_S"] <= c.foot_depth_spans,
        "walk_figures": not row["failures"],
    }


def marks(rows: list[dict]) -> dict[str, int]:
    """Walks of ``rows`` meeting each mark of :func:`meets`, and ``every``: walks meeting all of them."""
    met = [meets(r) for r in rows]
    out = {k: sum(m[k] for m in met) for k, _ in MARKS}
    out["every"] = sum(all(m.values()) for m in met)
    return out


def summary(walks: list[dict], cfg: Config) -> dict:
    """Rows per scene x species, per size x species, and the whole matrix."""
    out: dict = {"by_scene": {}, "by_size": {}, "all": _fold(walks) if walks else None}
    for name in scene_names(cfg):
        for species in cfg.species:
            rows = [w for w in walks if w["scene"] == name and w["species"] == species]
            if rows:
                out["by_scene"][f"{name}/{species}"] = _fold(rows)
    for span in cfg.spans:
        for species in cfg.species:
            rows = [w for w in walks if w["span_m"] == span and w["species"] == species]
            if rows:
                out["by_size"][f"{span:g}/{species}"] = _fold(rows)
    return out


# ----------------------------------------------------------------------------------------------------------
# Report

#: (key of :func:`marks`, what the issue asks)
MARKS = (("touching", "no frame with legs touching"), ("through", "no leg bone through the body"),
         ("swing", "no neighbour-swing frame"), ("slip", "slip ratio ≤ 0.02"),
         ("depth", "feet ≥ −0.005 S (foot depth ≤ 0.005 S)"),
         ("walk_figures", "every walk figure of today (`check_issue_targets`)"))


def _pct(v) -> str:
    return "–" if v is None else f"{100 * v:.1f} %"


def _result(met: int, total: int) -> str:
    return "pass" if met == total else f"**FAIL** ({total - met})"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|",
            *("| " + " | ".join(row) + " |" for row in rows)]


def _row_cells(key: str, s: dict) -> list[str]:
    m, n = s["marks"], s["walks"]
    return [*key.split("/"), str(n), f"{s['walk_figures_met']}",
            f"{_pct(s['touching_mean'])} / {_pct(s['touching_max'])}",
            str(s["zero_touching"]), "–" if s["clearance_min_S"] is None else f"{s['clearance_min_S']:+.4f}",
            f"{s['swing_sum']} / {s['swing_max']}", f"{s['slip_max']:.4f}", f"{s['depth_max_S']:.4f}",
            f"{_pct(s['through_mean'])} / {_pct(s['through_max'])}",
            " ".join("✓" if m[k] == n else "✗" for k, _ in MARKS)]


HEADER = ["walks", "walk figures met", "legs touching mean / max", "walks touching nowhere", "leg clearance min S",
          "neighbour-swing fr sum / max", "slip max", "foot depth max S", "leg through body mean / max",
          "#12 marks (touch, body, swing, slip, depth, today)"]


def _capped(species, frames: int) -> str:
    """The species the matrix walks below :data:`SPEED_S`, with their speeds, or 'none'."""
    slow = [f"the {n} {walk_speed_S(n):g} S/s for {walk_frames(frames, n)} frames" for n in species
            if walk_speed_S(n) < SPEED_S]
    return ", ".join(slow) or "none"


def markdown(r: dict) -> list[str]:
    c, s = r["config"], r["summary"]
    lines = ["## Issue #12: legs that never touch", ""]
    lines += [f"Every bench scene at S = {', '.join(f'{v:g}' for v in c['spans'])} m, seeds "
              f"{', '.join(str(v) for v in c['seeds'])}, {' and '.join(c['modes'])} (the crowd of {c['crowd']} only "
              f"wanders), for {', '.join(c['species'])}: {c['frames']} frames at {FPS} fps, {SPEED_S:g} S/s (each "
              f"species' top speed where lower: {_capped(c['species'], c['frames'])}), on the "
              f"simulation core; each spider's walk is one walk. {len(r['walks'])} walks in {r['seconds']:.0f} s "
              f"({c['workers']} processes).", ""]
    if s["all"]:
        a = s["all"]
        rows = [[text, f"{a['marks'][k]} of {a['walks']} walks", _result(a["marks"][k], a["walks"])]
                for k, text in MARKS]
        lines += _table(["issue #12 mark", "walks meeting it", "result"], rows) + [""]
    rows = [_row_cells(k, v) for k, v in s["by_scene"].items()]
    lines += ["### By scene and species (over sizes, seeds and modes)", ""]
    lines += _table(["scene", "species", *HEADER], rows) + [""]
    rows = [_row_cells(k, v) for k, v in s["by_size"].items()]
    lines += ["### By size and species (over scenes, seeds and modes)", ""]
    lines += _table(["S m", "species", *HEADER], rows) + [""]
    t, cl = IssueTargets(), ClearanceTargets()
    lines += [f"Legs touching: share of a walk's frames with two bones of different legs closer than the sum of their "
              f"radii (`walk_figures`' `legs_touching_share`); leg clearance min: the smallest such gap over the "
              f"walks (S; where: size, seed, mode, bones). Leg through body: `leg_body_through_share`. Marks: ✓ when "
              f"every walk of the row meets it (touching ≤ {cl.legs_touching_share:g}, through ≤ "
              f"{cl.leg_body_through_share:g}, neighbour-swing frames ≤ {cl.neighbour_swing_frames}, slip ≤ "
              f"{cl.slip_ratio:g}, depth ≤ {cl.foot_depth_spans:g} S, `check_issue_targets` empty: reach within "
              f"{t.reach_spans:g} S, feet down, slip ≤ {t.slip_ratio:g}, foot depth ≤ {t.foot_depth_spans:g} S, "
              "nothing inside, tilt, turn, jump).", ""]
    edges = {k: v["edge_frames"] for k, v in s["by_scene"].items() if v["edge_frames"]}
    if edges:
        lines += ["Frames within 1 S of a terrain's open border (where a walk can wrap onto its underside): "
                  + ", ".join(f"{k} {v}" for k, v in edges.items()) + ".", ""]
    worst = {}
    for w in r["walks"]:
        for text in w["failures"]:
            key = f"{w['scene']}/{w['species']}"
            worst.setdefault(key, []).append(f"S={w['span_m']:g} seed {w['seed']} {w['mode']}"
                                             + (f" spider {w['spider']}" if w["scene"].startswith("crowd_") else "")
                                             + f": {text}")
    lines += ["### Walk figures of today missed", ""]
    if worst:
        for key, texts in worst.items():
            shown = "; ".join(texts[:4]) + (f"; … {len(texts) - 4} more" if len(texts) > 4 else "")
            lines.append(f"- **{key}** ({len(texts)}): {shown}")
    else:
        lines.append("- none")
    lines.append("")
    if r["errors"]:
        lines += ["### Errors", ""] + [f"- {k}: {v}" for k, v in r["errors"].items()] + [""]
    return lines
