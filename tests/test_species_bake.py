"""Every generated species (``bpy.ops.arachnid.spider_add(species=..., span=...)``) bakes walks that meet every
walk figure of the issue after reload in a Blender without the add-on, and its skin still deforms with it.

Built like the adopted-rig campaign (``tests/test_adopt.py``): per species ONE scene with the eight walks placed
far apart (plane, room floor -> wall -> ceiling, floor with a box, noise terrain; to a target and wandering),
each with its own surface collection, at its own span, seeds and headings (one rig built at half its span under
an object scaled 2x); bake, save the .blend, and measure it in a fresh process with no add-on installed
(``tests/measure_adopted.py``, two files at a time, while the next species bakes). Limits are those of the
spiders: ``evaluation.metrics.check_issue_targets`` returns nothing, a target walk ends within 1 S of its
target, and the body mesh's foot vertices follow the ``<leg>.tarsus`` tails.
"""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys
import time
import traceback

import bpy
import numpy as np
import pytest
from mathutils import Euler

from tests.test_adopt import SPACING_S, SPEED_S, TARGET_FRAMES, WANDER_FRAMES, scene_for
from tests.test_shell import select_only

ROOT = pathlib.Path(__file__).resolve().parent.parent
#: Leg span per species, metres: four sizes, so no walk is one tuned case.
SPANS = {"huntsman": 0.25, "wolf": 0.05, "harvestman": 1.0, "ant": 0.01}
SPECIES = tuple(SPANS)
#: The walks: scene -> frames (a target scene walks to the scene's target), as in test_adopt.
WALKS = {"plane_wander": WANDER_FRAMES, "plane_target": TARGET_FRAMES, "room_wander": WANDER_FRAMES,
         "room_ceiling": TARGET_FRAMES, "box_wander": WANDER_FRAMES, "floor_box": TARGET_FRAMES,
         "terrain_wander": WANDER_FRAMES, "terrain_target": TARGET_FRAMES}
#: Per species: the first walk's seed (the next walks count up) and first heading (degrees about the vertical).
SEED0 = {"huntsman": 3, "wolf": 17, "harvestman": 29, "ant": 41}
YAW0_DEG = {"huntsman": 0.0, "wolf": 25.0, "harvestman": 70.0, "ant": 145.0}
#: Each walk's rig is turned this much more than the one before (degrees).
YAW_DEG = 50.0
#: The walk whose rig is added at half its span under an object scaled 2x.
SCALED = "terrain_target"
#: Skin tolerance: a foot-tip vertex within this of the tarsus tail, in spans.
SKIN_TOL_S = 1e-4


def _mesh_object(name, vertices, triangles, collection):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(vertices).tolist(), [], np.asarray(triangles).tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def _add(species: str, name: str, span: float, location, yaw_deg: float, scale: float):
    """A generated rig of ``species`` at ``location``, turned and scaled; returns (rig, its body mesh)."""
    scene = bpy.context.scene
    scene.cursor.location = (0.0, 0.0, 0.0)
    assert bpy.ops.arachnid.spider_add(species=species, span=span) == {"FINISHED"}
    rig = bpy.context.active_object
    rig.name = name
    rig.location = tuple(location)
    rig.rotation_euler = Euler((0.0, 0.0, math.radians(yaw_deg)))
    rig.scale = (scale,) * 3
    skins = [c for c in rig.children if c.type == "MESH"]
    assert len(skins) == 1, f"{name}: the rig has {len(skins)} body meshes"
    skins[0].name = f"{name}.body"
    bpy.context.view_layer.update()
    return rig, skins[0]


def _bake_species(species: str, out: pathlib.Path) -> dict:
    """Add and bake every walk of ``species`` in one scene; save it."""
    span = SPANS[species]
    res = {"errors": {}, "spec": [], "baked": {}}
    rigs = {}
    for i, walk in enumerate(WALKS):
        sc = scene_for(walk, span)
        offset = np.array([i * SPACING_S * span, 0.0, 0.0])
        coll = bpy.data.collections.new(f"{species}.{walk}")
        bpy.context.scene.collection.children.link(coll)
        _mesh_object(f"{species}.{walk}.surface", sc.vertices + offset, sc.triangles, coll)
        size = 0.5 if walk == SCALED else 1.0
        try:
            rig, skin = _add(species, f"{species}.{walk}", size * span, sc.start + offset,
                             YAW0_DEG[species] + YAW_DEG * i, 1.0 / size)
        except Exception:  # noqa: BLE001 (recorded; the test of this walk reports it)
            res["errors"][walk] = traceback.format_exc()
            continue
        settings = rig.arachnid
        settings.surface = coll
        settings.speed = SPEED_S * span
        settings.seed = SEED0[species] + i
        target = None
        if sc.target is not None:
            target = bpy.data.objects.new(f"{species}.{walk}.target", None)
            target.location = tuple(sc.target + offset)
            target.empty_display_size = 0.1 * span
            bpy.context.scene.collection.objects.link(target)
            settings.target = target
            settings.pause = False
        rigs[walk] = rig
        legs = list(settings.legs)
        res["spec"].append({"rig": rig.name, "collection": coll.name, "start": 1, "end": WALKS[walk],
                            "target": None if target is None else list(target.location), "skin": skin.name,
                            "feet": [leg.tip_bone for leg in legs], "legs": [leg.name for leg in legs],
                            "channels": ["root", settings.body_bone, "abdomen", legs[0].root_bone,
                                         legs[-1].tip_bone], "span": span, "walk": walk})
    for frames in sorted(set(WALKS.values())):
        group = [rigs[w] for w in rigs if WALKS[w] == frames]
        if not group:
            continue
        select_only(*group)
        try:
            result = str(bpy.ops.arachnid.bake(frame_start=1, frame_end=frames))
        except Exception:  # noqa: BLE001
            result = traceback.format_exc()
        res["baked"].update({w: result for w in rigs if WALKS[w] == frames})
    scene = bpy.context.scene
    for spec in res["spec"]:  # the channels as baked, to compare after reload
        rig = rigs[spec["walk"]]
        spec["channels_here"] = []
        for frame in (1, (1 + spec["end"]) // 2, spec["end"]):
            scene.frame_set(frame)
            spec["channels_here"].append([np.array(rig.pose.bones[n].matrix_basis).ravel().tolist()
                                          for n in spec["channels"]])
    path = out / f"{species}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    res["blend"] = str(path)
    return res


def _measure_cmd(res: dict, out: pathlib.Path, species: str) -> list[str]:
    spec = out / f"{species}.json"
    spec.write_text(json.dumps([{k: v for k, v in s.items() if k != "channels_here"} for s in res["spec"]]))
    res["measured_path"] = str(out / f"{species}.measured.json")
    return [sys.executable, str(ROOT / "tests" / "measure_adopted.py"), res["blend"], str(spec),
            res["measured_path"]]


@pytest.fixture(scope="module")
def campaign(installed_addon, tmp_path_factory) -> dict:
    """Per species: the bakes and the measurements of the saved file in a fresh process (data only)."""
    out = tmp_path_factory.mktemp("species")
    results, running = {}, []
    t0 = time.perf_counter()
    for species in SPECIES:
        bpy.ops.wm.read_homefile(use_empty=True)
        try:
            res = _bake_species(species, out)
        except Exception:  # noqa: BLE001
            res = {"fatal": traceback.format_exc()}
        results[species] = res
        if "blend" in res and res["spec"]:
            while sum(p.poll() is None for _s, p, _f in running) >= 2:
                time.sleep(0.2)
            log = open(out / f"{species}.log", "w")  # noqa: SIM115 (closed below)
            running.append((species, subprocess.Popen(_measure_cmd(res, out, species), stdout=log, stderr=log),
                            log))
    for species, proc, log in running:
        try:
            proc.wait(timeout=900)
        finally:
            log.close()
        res = results[species]
        path = pathlib.Path(res["measured_path"])
        if proc.returncode == 0 and path.exists():
            res["measured"] = json.loads(path.read_text())
        else:
            res["measure_error"] = (out / f"{species}.log").read_text()[-4000:]
    bpy.ops.wm.read_homefile(use_empty=True)
    print(f"species campaign: {time.perf_counter() - t0:.1f} s")
    return results


@pytest.mark.parametrize("walk", WALKS)
@pytest.mark.parametrize("species", SPECIES)
def test_baked_species_walk_meets_every_figure_after_reload_without_the_addon(campaign, species, walk):
    res = campaign[species]
    assert "fatal" not in res, res.get("fatal")
    assert walk not in res["errors"], res["errors"][walk]
    assert res["baked"].get(walk) == "{'FINISHED'}", f"{species}.{walk} was not baked: {res['baked'].get(walk)}"
    assert "measured" in res, res.get("measure_error")
    measured = res["measured"]
    assert not measured["addon"]["addons"] and not measured["addon"]["settings_registered"], measured["addon"]
    name = f"{species}.{walk}"
    m = measured["walks"][name]
    assert "error" not in m, m.get("error")
    fig = m["figures"]
    keys = ("target_error_S", "frames_to_reach", "contact4_share", "contact3_share", "slip_ratio",
            "max_foot_depth_S", "body_inside_frames", "joint_inside_share", "tilt_share_30", "max_turn_deg",
            "max_jump_S", "neighbour_swing_frames")
    summary = {k: fig.get(k) for k in keys}
    print(name, summary)
    assert not m["failures"], f"{name}: {m['failures']} {summary}"
    if not walk.endswith("_wander"):
        assert fig["reached"] and fig["target_error_S"] <= 1.0, summary
    assert m["read_span"] == pytest.approx(SPANS[species], rel=1e-5), "the reloaded rig reads another span"
    assert m["skin_tip_S"] < SKIN_TOL_S, f"a foot-tip vertex is {m['skin_tip_S']:.2e} S from its tarsus tail"
    assert m["skin_group_S"] < SKIN_TOL_S, f"a foot's vertex group strays {m['skin_group_S']:.2e} S from its bone"
    spec = next(s for s in res["spec"] if s["rig"] == name)
    assert m["contacts"] == sorted(f"contact_{leg}" for leg in spec["legs"]), "contact properties lost on reload"
    assert m["contact_swings"] > 0, "no foot ever swings by the reloaded contact properties"
    np.testing.assert_allclose(m["channels"], spec["channels_here"], atol=1e-5,
                               err_msg="the keys read back differently")
