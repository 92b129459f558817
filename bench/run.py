"""Arachnid's benchmark: bake spiders through the installed extension on every test scene, measure the baked
animation in a Blender without the add-on, and time the bake, the live preview and the simulation core; then
every generated species and adopted user rig on four scenes (``bench/creatures.py``, ``--no-creatures`` skips it),
the directed walks of issue #14 (paths and waypoints, ``bench/direct.py``, ``--no-direct`` skips them), and issue
#12's matrix of walks on the simulation core (``bench/issue12.py``, ``--no-issue12`` skips it).

Usage: ``python bench/run.py --out out/bench`` (after ``tools/build_zip.py``; ``make bench`` does both).
``--quick`` is a short development run. Writes ``results.md``, ``results.json``, plots and one Cycles still
per scene into the out folder and prints the Markdown at the end.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass

ROOT = pathlib.Path(__file__).resolve().parent.parent
ADDON_MODULE = "bl_ext.user_default.arachnid"
SPAN = 0.25  # metres; the speed is one span per second
FPS = 24
AFTER_REACH_S = 2.0


@dataclass
class Config:
    """How long each part runs (the full run, or ``--quick`` for development)."""

    walk_frames: int = 300
    wander_frames: int = 240
    dense_triangles: int = 1_000_000
    crowd: int = 16
    crowd_triangles: int = 100_000  # on a terrain twice as wide as dense_terrain's
    scaling_frames: int = 240
    scaling_triangles: tuple[int, ...] = (10_000, 100_000, 1_000_000)
    scaling_spiders: tuple[int, ...] = (1, 4, 16, 64)
    scaling_spider_frames: int = 120
    profile_frames: int = 240
    preview_frames: int = 96
    samples: int = 16
    creature_target_frames: int = 240  # the creatures section (bench/creatures.py): walks to a target
    creature_wander_frames: int = 192  # ... and wanders
    creature_bake_repeats: int = 2  # the fastest bake of each creature's walk counts

    @classmethod
    def quick(cls) -> Config:
        return cls(walk_frames=72, wander_frames=48, dense_triangles=100_000, crowd=4, scaling_frames=24,
                   scaling_triangles=(10_000, 100_000), scaling_spiders=(1, 4, 16), scaling_spider_frames=24,
                   profile_frames=24, preview_frames=24, samples=4, creature_target_frames=72,
                   creature_wander_frames=48, creature_bake_repeats=1)


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="out/bench", help="output folder (created if missing)")
    parser.add_argument("--zip", default=None, help="the extension zip (default: <out>/../arachnid.zip)")
    parser.add_argument("--quick", action="store_true", help="short development run (fewer frames and scenes)")
    parser.add_argument("--scenes", default="", help="comma-separated scene names to run (default: all; "
                        "'none': no scenes)")
    parser.add_argument("--no-creatures", action="store_true",
                        help="skip the creatures section (every species and adopted rig on four scenes)")
    parser.add_argument("--creatures", default="", help="comma-separated creatures to run (default: all: "
                        "huntsman, wolf, harvestman, ant, spider8, insect6, spider8_fbx, crab10)")
    parser.add_argument("--no-direct", action="store_true",
                        help="skip the directed walks of issue #14 (paths and waypoints; bench/direct.py)")
    parser.add_argument("--no-render", action="store_true", help="skip the Cycles stills")
    parser.add_argument("--no-speed", action="store_true", help="skip preview, profile and scaling runs")
    parser.add_argument("--no-issue13", action="store_true",
                        help="skip issue #13's speed section (whole bakes, preview and triangle scaling on the "
                        "Clouds grid; bench/issue13.py)")
    parser.add_argument("--no-moving", action="store_true",
                        help="skip issue #15's moving and deforming surfaces (bench/moving.py)")
    parser.add_argument("--no-issue12", action="store_true",
                        help="skip issue #12's matrix (every bench scene x 3 sizes x 5 seeds x wander/target x 4 "
                        "species on the simulation core; bench/issue12.py)")
    return parser.parse_args()


def install_addon(zip_path: pathlib.Path):
    """Import bpy with an isolated user folder and install + enable the zip as a user would."""
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-bench-user-")
    import bpy

    result = bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default",
                                                      enable_on_install=True)
    if result != {"FINISHED"} or ADDON_MODULE not in bpy.context.preferences.addons:
        sys.exit(f"could not install and enable {zip_path}: {result}")
    return bpy


def stale_zip_warning(zip_path: pathlib.Path) -> str | None:
    newest = max(p.stat().st_mtime for p in (ROOT / "arachnid_addon").rglob("*.py"))
    if zip_path.stat().st_mtime < newest:
        return f"{zip_path.name} is older than the add-on sources: rebuild it (make zip) to bench the current code"
    return None


def main() -> int:
    args = parse_args()
    t_start = time.perf_counter()
    out = pathlib.Path(args.out)
    out = out if out.is_absolute() else (pathlib.Path.cwd() / out)
    out.mkdir(parents=True, exist_ok=True)
    zip_path = pathlib.Path(args.zip) if args.zip else out.parent / "arachnid.zip"
    if not zip_path.exists():
        sys.exit(f"{zip_path} is missing: build it first (python tools/build_zip.py --out {out.parent})")
    warning = stale_zip_warning(zip_path)
    if warning:
        print("WARNING:", warning)
    bpy = install_addon(zip_path)
    sys.path.insert(0, str(ROOT))
    from bench import cases, report  # imports that need bpy (mathutils) loaded first

    cfg = Config.quick() if args.quick else Config()
    wanted = {s for s in args.scenes.split(",") if s}
    meta = {"quick": args.quick, "blender": bpy.app.version_string, "python": platform.python_version(),
            "machine": platform.machine(), "cpus": os.cpu_count(), "zip": str(zip_path), "commit": _git_commit(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "warnings": [warning] if warning else []}
    results: dict = {"meta": meta, "scenes": {}, "creatures": {}, "direct": {}, "speed": {}, "issue13": None,
                     "issue12": None, "errors": {}}
    for case in cases.bench_cases(cfg, SPAN):
        if wanted and case.name not in wanted:
            continue
        t0 = time.perf_counter()
        print(f"[{time.perf_counter() - t_start:6.1f} s] {case.name}: {case.spiders} spider(s), "
              f"{len(case.scene.triangles)} triangles", flush=True)
        try:
            results["scenes"][case.name] = clearance_results(
                cases.run_case(case, cfg, out, render=not args.no_render, fps=FPS, after_reach_s=AFTER_REACH_S))
        except Exception:  # one broken scene must not hide the others' results
            results["errors"][case.name] = traceback.format_exc()
            print(results["errors"][case.name], file=sys.stderr)
        print(f"           done in {time.perf_counter() - t0:.1f} s", flush=True)
    if not args.no_direct:
        from bench import direct

        print(f"[{time.perf_counter() - t_start:6.1f} s] directed walks (issue #14)", flush=True)
        t0 = time.perf_counter()
        try:
            results["direct"], errors = direct.run_all(out, SPAN, FPS, log=lambda text: print(text, flush=True))
            results["errors"].update(errors)
        except Exception:
            results["errors"]["direct"] = traceback.format_exc()
            print(results["errors"]["direct"], file=sys.stderr)
        results["meta"]["direct_s"] = time.perf_counter() - t0
    if not args.no_creatures:
        from bench import creatures

        print(f"[{time.perf_counter() - t_start:6.1f} s] creatures", flush=True)
        t0 = time.perf_counter()
        try:
            results["creatures"], errors = creatures.run_all(cfg, out, FPS, {c for c in args.creatures.split(",") if c},
                                                             log=lambda text: print(text, flush=True))
            results["errors"].update(errors)
        except Exception:
            results["errors"]["creatures"] = traceback.format_exc()
            print(results["errors"]["creatures"], file=sys.stderr)
        results["meta"]["creatures_s"] = time.perf_counter() - t0
    speed_runs = (("preview", cases.run_preview), ("profile", cases.run_profile),
                  ("triangles", cases.scale_triangles), ("spiders", cases.scale_spiders))
    for key, run in () if args.no_speed else speed_runs:
        print(f"[{time.perf_counter() - t_start:6.1f} s] speed: {key}", flush=True)
        try:
            results["speed"][key] = run(cfg, SPAN, FPS)
        except Exception:
            results["errors"][f"speed {key}"] = traceback.format_exc()
            print(results["errors"][f"speed {key}"], file=sys.stderr)
    if not args.no_issue13:
        from bench import issue13

        print(f"[{time.perf_counter() - t_start:6.1f} s] issue #13 speed", flush=True)
        t0 = time.perf_counter()
        try:
            results["issue13"] = issue13.run_all(issue13.Config.quick() if args.quick else issue13.Config(),
                                                 log=lambda text: print(text, flush=True))
        except Exception:
            results["errors"]["issue13"] = traceback.format_exc()
            print(results["errors"]["issue13"], file=sys.stderr)
        results["meta"]["issue13_s"] = time.perf_counter() - t0
    if not args.no_moving:
        from bench import moving

        print(f"[{time.perf_counter() - t_start:6.1f} s] issue #15 moving surfaces", flush=True)
        try:
            results["moving"] = moving.run_all(72 if args.quick else 96, 1 if args.quick else 3,
                                               log=lambda text: print(text, flush=True), crowd=4 if args.quick else 16)
        except Exception:
            results["errors"]["moving"] = traceback.format_exc()
            print(results["errors"]["moving"], file=sys.stderr)
    if not args.no_issue12:
        from bench import issue12

        print(f"[{time.perf_counter() - t_start:6.1f} s] issue #12 matrix (simulation core)", flush=True)
        t0 = time.perf_counter()
        i12 = issue12.Config.quick() if args.quick else issue12.Config()
        i12 = dataclasses.replace(i12, dense_triangles=cfg.dense_triangles, crowd=cfg.crowd,
                                  crowd_triangles=cfg.crowd_triangles)  # the bench's own 1M terrain and crowd
        try:
            results["issue12"] = issue12.run_all(i12, log=lambda text: print(text, flush=True))
            results["errors"].update(results["issue12"]["errors"])
        except Exception:
            results["errors"]["issue12"] = traceback.format_exc()
            print(results["errors"]["issue12"], file=sys.stderr)
        results["meta"]["issue12_s"] = time.perf_counter() - t0
    results["meta"]["total_s"] = time.perf_counter() - t_start
    text = report.write(results, out)
    print(text)
    print(f"\nwrote {out / 'results.md'} and {out / 'results.json'} in {results['meta']['total_s']:.0f} s")
    return 1 if results["errors"] else 0


#: Issue #12's clearance figures where the worst spider of a crowd is the one with the smallest value.
SMALLEST_IS_WORST = ("leg_clearance_min_spans", "leg_clearance_beyond_hips_min_spans", "leg_body_clearance_min_spans")


def clearance_results(result: dict) -> dict:
    """Issue #12's pass marks (``check_clearance_targets``, kept apart from the walk result) on a scene's
    figures: ``clearance_failures`` per spider. A crowd's row shows the smallest clearance of any spider, with the
    bones and frame of that spider (``cases._worst`` keeps the largest value of a figure it does not know)."""
    from evaluation.metrics import check_clearance_targets

    per = [p["figures"] for p in result["per_spider"]] if result.get("per_spider") else [result["figures"]]
    fig = result["figures"]
    for key in SMALLEST_IS_WORST:
        values = [(f[key], k) for k, f in enumerate(per) if f.get(key) is not None]
        if values:
            fig[key] = min(values)[0]
    measured = [(f["leg_clearance_min_spans"], k) for k, f in enumerate(per) if f.get("leg_clearance_min_spans")
                is not None]
    if measured:
        worst = per[min(measured)[1]]
        for key in ("leg_clearance_min_frame", "leg_clearance_min_bones"):
            fig[key] = worst.get(key)
        fig["leg_clearance_min_spider"] = min(measured)[1] + 1 if len(per) > 1 else None
    body = [(f["leg_body_clearance_min_spans"], k) for k, f in enumerate(per)
            if f.get("leg_body_clearance_min_spans") is not None]
    if body:
        fig["leg_body_min_bone"] = per[min(body)[1]].get("leg_body_min_bone")
    failures = []
    for k, f in enumerate(per):
        prefix = f"spider {k + 1}: " if len(per) > 1 else ""
        failures += [prefix + text for text in check_clearance_targets(f)]
    result["clearance_failures"] = failures
    return result


def _git_commit() -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10)
    except OSError:
        return None
    commit = done.stdout.strip() or None
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "arachnid_addon"],
                           capture_output=True, text=True, timeout=10).stdout.strip()
    return f"{commit} + local changes to arachnid_addon" if commit and dirty else commit


if __name__ == "__main__":
    sys.stdout.reconfigure(line_buffering=True)
    raise SystemExit(main())
