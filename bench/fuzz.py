"""Fuzz test of the bake: random scenes through the installed extension, checked for the issue's guarantees.

Each case is built from ``(seed, index)`` alone (:func:`make_spec`, pure Python, no ``bpy``): random meshes
(planes, noisy grids, cubes, rooms, UV spheres inside and out, cylinders, tori, clusters of objects, empty and
degenerate meshes) under random transforms (rotations, non-uniform and mirrored scales, modifiers), a spider of
log-uniform span 1 mm .. 3 m placed on, near, under or far from a surface, random settings within and at the
edges of their ranges, a random target (none, an empty near the surface, far away, another object, keyframed,
the spider itself, NaN) and a random frame range. :func:`run_case` bakes it with ``bpy.ops.arachnid.bake`` and
checks:

* no Python exception escapes the operator (nor ``bake_clear``);
* FINISHED: every baked key is finite, the keys cover the frame range, and nothing but the baked rigs' own
  keys, contact properties and poses changed; then ``bake_clear`` leaves no ``contact_*`` property, no owned
  action and the rest of the scene as before the bake;
* CANCELLED: the scene is exactly as before (objects, custom properties, animation data, pose bones,
  actions, datablock counts), and a message was reported;
* wall time: a bake over :data:`SLOW_S` seconds is a failure ("slow"); a case over the hard limit is killed.

Usage::

    .venv/bin/python bench/fuzz.py --cases 500 --seed 0 --out out/fuzz      # the full run (subprocess workers)
    .venv/bin/python bench/fuzz.py --seed 0 --case 123 --blend out/c.blend # one case, in process, verbose
    .venv/bin/python bench/fuzz.py --seed 0 --indices 3,17,40-45           # chosen cases, as in the full run

The full run builds the zip with ``tools/build_zip.py`` into a temporary folder, and each worker process
installs it into its own temporary ``BLENDER_USER_RESOURCES`` (set before ``bpy`` is imported), as the tests do.
Cases run one at a time in worker subprocesses; a case that exceeds ``--timeout`` seconds or ``--memory-gb``
of resident memory is killed and recorded, and a fresh worker goes on with the next case. Writes
``<out>/fuzz.json`` (summary and every case) and ``<out>/summary.txt`` (also printed).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import pathlib
import queue
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback

ROOT = pathlib.Path(__file__).resolve().parent.parent
ADDON_MODULE = "bl_ext.user_default.arachnid"
SLOW_S = 5.0
"""A bake slower than this (seconds of wall time) is a failure: the issue asks for no case slower than a few s."""
HARD_TIMEOUT_S = 20.0
"""A case still running after this is killed (subprocess runs) or interrupted (in-process runs)."""
MEMORY_LIMIT_GB = 6.0
MARK = "@@FUZZ@@ "
OWNER_KEY = "arachnid_bake"
LEGS = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")

KINDS = ("plane", "noise_grid", "cube", "room", "sphere", "sphere_inside", "cylinder", "torus", "cluster",
         "degenerate")
"""Scene kinds, cycled by case index (so any run of ten consecutive cases has one of each)."""


# --- the spec: everything random, drawn from (seed, index) -----------------------------------------------------


def _loguniform(rng: random.Random, lo: float, hi: float) -> float:
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def _pick(rng: random.Random, weighted: dict):
    """One key of ``weighted`` ({choice: weight})."""
    return rng.choices(list(weighted), weights=list(weighted.values()))[0]


def _transform(rng: random.Random, spread: float, hostile: bool = True) -> dict:
    """A random object transform: location within ``spread``, rotation, and a scale that may be non-uniform,
    mirrored or collapsed."""
    loc = [rng.uniform(-spread, spread) for _ in range(3)] if rng.random() < 0.6 else [0.0, 0.0, 0.0]
    rot_kind = _pick(rng, {"none": 4, "tilt": 3, "random": 3})
    if rot_kind == "none":
        rot = [0.0, 0.0, rng.uniform(-math.pi, math.pi) if rng.random() < 0.5 else 0.0]
    elif rot_kind == "tilt":
        rot = [rng.gauss(0, 0.3), rng.gauss(0, 0.3), rng.uniform(-math.pi, math.pi)]
    else:
        rot = [rng.uniform(-math.pi, math.pi) for _ in range(3)]
    mode = _pick(rng, {"XYZ": 6, "ZXY": 1, "YXZ": 1, "QUATERNION": 1, "AXIS_ANGLE": 1})
    scale_kind = _pick(rng, {"one": 4, "uniform": 3, "nonuniform": 3, "mirrored": 0.6 if hostile else 0,
                             "flat": 0.3 if hostile else 0})
    if scale_kind == "one":
        scale = [1.0, 1.0, 1.0]
    elif scale_kind == "uniform":
        scale = [_loguniform(rng, 0.2, 5.0)] * 3
    elif scale_kind == "nonuniform":
        scale = [_loguniform(rng, 0.2, 5.0) for _ in range(3)]
    elif scale_kind == "mirrored":
        scale = [_loguniform(rng, 0.5, 2.0) * rng.choice((1, -1)) for _ in range(3)]
        scale[rng.randrange(3)] *= -1 if all(s > 0 for s in scale) else 1
    else:
        scale = [1.0, 1.0, 1.0]
        scale[rng.randrange(3)] = rng.choice((0.0, 1e-6))
    return {"location": loc, "rotation": rot, "rotation_mode": mode, "scale": scale, "scale_kind": scale_kind}


def _modifier(rng: random.Random) -> dict | None:
    if rng.random() > 0.15:
        return None
    kind = rng.choice(("SUBSURF", "SOLIDIFY", "ARRAY", "MIRROR", "TRIANGULATE"))
    return {"type": kind, "amount": rng.uniform(-0.2, 0.2) if kind == "SOLIDIFY" else rng.randint(1, 2)}


def _shape(rng: random.Random, shape: str, size: float, span: float) -> dict:
    """One mesh object's geometry parameters (built by :func:`mesh_data`)."""
    spec: dict = {"shape": shape, "size": size}
    if shape == "plane":
        spec["n"] = rng.choice((1, 1, 2, 5))
    elif shape == "noise_grid":
        spec["n"] = rng.choice((4, 10, 20, 40, 60))
        # Bumps from a fraction of the spider's height to a fraction of the grid size.
        spec["amplitude"] = rng.choice((span * rng.uniform(0.01, 1.0), size * rng.uniform(0.0, 0.3)))
        spec["waves"] = [[rng.uniform(0.5, 12), rng.uniform(0.5, 12), rng.uniform(0, 6.3), rng.uniform(0.2, 1)]
                         for _ in range(rng.randint(1, 4))]
        spec["jitter"] = rng.choice((0.0, 0.0, 0.1, 1.0))
        spec["noise_seed"] = rng.randrange(1 << 30)
    elif shape in ("cube", "room"):
        spec["n"] = rng.choice((1, 1, 1, 3))
    elif shape in ("sphere", "sphere_inside"):
        spec["segments"], spec["rings"] = rng.choice(((8, 4), (16, 8), (32, 16), (64, 32)))
    elif shape == "cylinder":
        spec["segments"] = rng.choice((3, 6, 16, 48))
        spec["caps"] = rng.choice(("ngon", "fan", "none"))
        spec["height"] = _loguniform(rng, 0.2, 5.0)
    elif shape == "torus":
        spec["segments"], spec["minor"] = rng.choice(((12, 6), (24, 12), (48, 16)))
        spec["ratio"] = rng.uniform(0.1, 0.6)
    elif shape == "degenerate":
        spec["variant"] = _pick(rng, {"empty": 2, "points": 1, "edges": 1, "zero_area": 2, "coincident": 1,
                                      "tiny": 1, "sliver": 1, "nan_vertex": 0.5, "duplicate_faces": 1})
    return spec


def _anchor(rng: random.Random) -> dict:
    """A point on the surface, chosen when the scene is built: object pick, triangle pick, barycentrics."""
    a, b = rng.random(), rng.random()
    if a + b > 1:
        a, b = 1 - a, 1 - b
    return {"object": rng.random(), "triangle": rng.random(), "bary": [a, b]}


def _setting(rng: random.Random, lo: float, hi: float, beyond: float | None = None, p_set: float = 0.5):
    """None (leave the default), a value in [lo, hi], an edge, or rarely one beyond the soft maximum."""
    r = rng.random()
    if r > p_set:
        return None
    r = rng.random()
    if r < 0.65:
        return rng.uniform(lo, hi)
    if r < 0.93 or beyond is None:
        return rng.choice((lo, hi))
    return beyond


def _settings(rng: random.Random, span: float) -> dict:
    s: dict = {}
    if rng.random() < 0.5:  # speeds that make sense for the size: 0.1 .. 10 spans per second
        s["speed"] = span * _loguniform(rng, 0.1, 10.0)
    else:
        s["speed"] = _setting(rng, 0.0, 3.0, beyond=30.0)
    s["seed"] = rng.choice((0, rng.randrange(1000), rng.randrange(2**31 - 1), 2**31 - 1))
    s["wander_size"] = _setting(rng, 0.0, 3.14, beyond=20.0)
    s["wander_rate"] = _setting(rng, 0.0, 20.0, beyond=200.0)
    s["wander_bias"] = _setting(rng, -3.14, 3.14, beyond=rng.choice((-30.0, 30.0)))
    s["gait"] = rng.choice((None, "TETRAPOD", "WAVE"))
    s["stride"] = _setting(rng, 0.3, 2.0, beyond=5.0)
    s["step_height"] = _setting(rng, 0.0, 3.0, beyond=10.0)
    s["body_height"] = _setting(rng, 0.5, 1.5, beyond=3.0)
    s["pause"] = rng.choice((None, True, False))
    s["pause_rate"] = _setting(rng, 0.0, 1.0, beyond=20.0)
    if rng.random() < 0.5:
        s["pause_min"] = _setting(rng, 0.0, 10.0, p_set=1.0)
        s["pause_max"] = s["pause_min"] + _setting(rng, 0.0, 10.0, p_set=1.0)
        if rng.random() < 0.08:  # below pause_min: must be refused
            s["pause_min"], s["pause_max"] = s["pause_max"] + 0.5, s["pause_min"]
    s["orient_interp"] = rng.choice((None, "LINEAR", "COSINE", "SMOOTH"))
    s["orient_time"] = _setting(rng, 0.0, 1.0, beyond=10.0)
    s["preview"] = rng.choice((None, True, False))
    return {k: v for k, v in s.items() if v is not None}


def make_spec(seed: int, index: int) -> dict:
    """The random scene of case ``index`` of run ``seed``, as plain JSON-able data (no ``bpy`` needed)."""
    rng = random.Random(f"arachnid-fuzz:{seed}:{index}")
    kind = KINDS[index % len(KINDS)]
    span = _loguniform(rng, 1e-3, 3.0)
    r = rng.random()
    extreme = r < 0.1
    if extreme:  # a tiny spider on a big surface: 1-4 mm on 20-100 m
        span, size = _loguniform(rng, 1e-3, 4e-3), _loguniform(rng, 20.0, 100.0)
    elif r < 0.55:
        size = min(100.0, max(0.01, span * _loguniform(rng, 1.5, 300.0)))  # a surface that suits the spider
    else:
        size = _loguniform(rng, 0.01, 100.0)  # any surface, up to a 100 m floor
    objects = []
    if kind == "cluster":
        objects.append({**_shape(rng, rng.choice(("plane", "noise_grid")), size, span),
                        "transform": _transform(rng, 0.0, hostile=False)})
        for _ in range(rng.randint(2, 6)):
            shape = rng.choice(("cube", "sphere", "cylinder", "torus", "plane", "room"))
            sub = rng.choice((span * _loguniform(rng, 0.3, 5.0), size * rng.uniform(0.05, 0.4)))
            t = _transform(rng, size / 2)
            t["location"][2] = rng.choice((0.0, sub / 2, rng.uniform(-sub, size / 3)))
            objects.append({**_shape(rng, shape, sub, span), "transform": t})
    elif kind == "degenerate":
        objects.append({**_shape(rng, "degenerate", size, span), "transform": _transform(rng, size)})
        if rng.random() < 0.6:
            objects.append({**_shape(rng, "degenerate", size, span), "transform": _transform(rng, size)})
        if rng.random() < 0.4:  # something to walk on besides the junk
            objects.append({**_shape(rng, "plane", size, span), "transform": _transform(rng, 0.0, hostile=False)})
    else:
        objects.append({**_shape(rng, kind, size, span), "transform": _transform(rng, size)})
        if rng.random() < 0.25:  # a second, unrelated object somewhere
            shape = rng.choice(("cube", "sphere", "plane", "torus"))
            objects.append({**_shape(rng, shape, size * rng.uniform(0.1, 1.0), span),
                            "transform": _transform(rng, 2 * size)})
    for i, obj in enumerate(objects):
        obj["modifier"] = _modifier(rng)
        # The main object is rarely hidden or left out of the surface collection (then the bake is refused).
        obj["hidden"] = rng.random() < (0.02 if i == 0 else 0.1)
        obj["in_surface"] = rng.random() < (0.98 if i == 0 else 0.8)
    offset = [0.0, 0.0, 0.0]
    if rng.random() < 0.05:  # the whole scene far from the origin (float32 precision)
        offset = [rng.choice((1e3, 1e4, 1e5, -1e5)) * rng.uniform(0.5, 1) for _ in range(3)]

    surface = _pick(rng, {"collection": 5, "nested": 1, "none": 4, "empty_collection": 0.15, "no_mesh": 0.15})
    placement = _pick(rng, {"on": 4, "near": 3, "above": 1, "under": 1, "far": 0.6, "origin": 0.5})
    if extreme and rng.random() < 0.7:
        placement = "closest"  # on the surface nearest the origin, where single precision resolves a millimetre
        objects[0]["transform"]["location"] = [0.0, 0.0, 0.0]
    orient = _pick(rng, {"aligned": 5, "upright": 2, "random": 2})
    rig_scale = _pick(rng, {"one": 20, "uniform": 3, "nonuniform": 0.6, "negative": 0.4, "zero": 0.3,
                            "huge": 0.3, "inf": 0.2})
    target_mode = _pick(rng, {"none": 8, "near": 6, "far": 1, "object": 1.5, "keyed": 3, "keyed_parent": 1,
                              "camera": 0.4, "self": 0.3, "body": 0.3, "other_spider": 0.4, "nan": 0.3, "inf": 0.2})
    target: dict = {"mode": target_mode, "anchor": _anchor(rng), "lift": rng.choice((0.005, 0.05, 0.5, 2.0))}
    if target_mode in ("keyed", "keyed_parent"):
        n_keys = rng.randint(2, 4)
        target["keys"] = [{"anchor": _anchor(rng), "at": rng.uniform(-0.2, 1.2)} for _ in range(n_keys)]
        target["interpolation"] = _pick(rng, {"BEZIER": 5, "LINEAR": 2, "CONSTANT": 2})
        target["extrapolation"] = _pick(rng, {"CONSTANT": 6, "LINEAR": 2})
        target["cycles"] = rng.random() < 0.15
        target["spin"] = rng.uniform(-6.3, 6.3)

    frame_start = rng.choice((1, 1, 1, 0, rng.randint(-50, 200)))
    length = _pick(rng, {"one": 1, "two": 1, "short": 3, "medium": 4, "long": 2, "empty": 0.4})
    frame_end = frame_start + {"one": 0, "two": 1, "short": rng.randint(2, 10), "medium": rng.randint(11, 40),
                               "long": rng.randint(41, 60), "empty": -rng.randint(1, 5)}[length]
    extras = {
        "fps": _pick(rng, {24: 6, 12: 1, 30: 1, 60: 1, 1: 0.2}),
        "fps_base": _pick(rng, {1.0: 8, 1.001: 1}),
        "frames_from_scene": rng.random() < 0.1,  # call bake without frame arguments
        "user_action": rng.random() < 0.04,  # the rig plays a hand-made action: must be refused
        "prebake": rng.random() < 0.12,  # baked once before (the case's bake re-bakes or is refused)
        "second_spider": _pick(rng, {"none": 8, "selected": 1, "ghost": 1}),
        "select_stranger": rng.random() < 0.03,
        "select_body": rng.random() < 0.05,
        "nothing_selected": rng.random() < 0.015,
    }
    return {
        "seed": seed, "index": index, "kind": kind, "span": span, "size": size, "extreme": extreme,
        "species": rng.choice(("huntsman", "wolf", "harvestman", "ant")), "objects": objects, "offset": offset,
        "surface": surface,
        "placement": placement, "placement_anchor": _anchor(rng), "placement_offset": rng.random(),
        "placement_far": _loguniform(rng, 5.0, 1e4), "orient": orient, "yaw": rng.uniform(-math.pi, math.pi),
        "tilt": [rng.uniform(-math.pi, math.pi) for _ in range(3)], "rig_scale": rig_scale,
        "rig_scale_value": _loguniform(rng, 0.1, 10.0), "settings": _settings(rng, span), "target": target,
        "frame_start": frame_start, "frame_end": frame_end, **extras,
    }


def describe(spec: dict) -> str:
    """A one-line description of a case, for the report."""
    objs = "+".join(o.get("variant", o["shape"]) for o in spec["objects"])
    t = spec["target"]["mode"]
    extras = [k for k in ("user_action", "prebake", "select_stranger", "select_body", "nothing_selected",
                          "frames_from_scene") if spec[k]]
    if spec["second_spider"] != "none":
        extras.append(f"second spider {spec['second_spider']}")
    if spec.get("extreme"):
        extras.append("tiny spider on a big surface")
    if any(spec["offset"]):
        extras.append(f"offset {max(abs(v) for v in spec['offset']):.0e}")
    scales = {o["transform"]["scale_kind"] for o in spec["objects"]} - {"one"}
    return (f"{spec['kind']}: {objs} size {spec['size']:.3g} m{' scale ' + '/'.join(sorted(scales)) if scales else ''}"
            f", {spec['species']} span {spec['span'] * 1000:.3g} mm placed {spec['placement']} ({spec['orient']}"
            f", rig scale {spec['rig_scale']}), surface {spec['surface']}, target {t}, frames {spec['frame_start']}"
            f"..{spec['frame_end']} @ {spec['fps']} fps, settings {json.dumps(spec['settings'], sort_keys=True)}"
            + (f", {', '.join(extras)}" if extras else ""))


def repro_command(spec: dict) -> str:
    return (f".venv/bin/python bench/fuzz.py --seed {spec['seed']} --case {spec['index']} "
            f"--blend out/fuzz/case_{spec['seed']}_{spec['index']}.blend")


# --- geometry (numpy) -----------------------------------------------------------------------------------------


def _grid(n: int):
    import numpy as np

    xs = np.linspace(-0.5, 0.5, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    verts = np.stack([X, Y, np.zeros_like(X)], -1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    faces = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    return verts, faces.tolist()


def _box(n: int):
    """A unit cube centred on the origin, each side ``n`` x ``n`` quads, faces outward."""
    import numpy as np

    verts, faces = [], []
    g, gf = _grid(n)
    for axis in range(3):
        for sign in (1.0, -1.0):
            v = g.copy()
            v[:, 2] = 0.5
            if sign < 0:
                v[:, 0] *= -1  # mirror so the winding faces -z after the flip below
                v[:, 2] *= -1
            v = np.roll(v, axis + 1, axis=1) if axis != 2 else v
            base = sum(len(p) for p in verts)
            verts.append(v)
            faces.extend([[base + i for i in f] for f in gf])
    verts = np.concatenate(verts)
    # Weld the shared edges of the sides (same positions) so the cube is one closed surface.
    keys = np.round(verts * 1e6).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    welded = verts[first[order]]
    faces = [[int(remap[inverse.ravel()[i]]) for i in f] for f in faces]
    return welded, _orient(welded, faces, lambda c: np.zeros(3))


def _sphere(segments: int, rings: int):
    import numpy as np

    verts = [(0.0, 0.0, 0.5)]
    for k in range(1, rings):
        theta = math.pi * k / rings
        for j in range(segments):
            phi = 2 * math.pi * j / segments
            verts.append((0.5 * math.sin(theta) * math.cos(phi), 0.5 * math.sin(theta) * math.sin(phi),
                          0.5 * math.cos(theta)))
    verts.append((0.0, 0.0, -0.5))
    bottom = len(verts) - 1

    def ring(k, j):
        return 1 + (k - 1) * segments + j % segments

    faces = [[0, ring(1, j), ring(1, j + 1)] for j in range(segments)]
    for k in range(1, rings - 1):
        faces += [[ring(k, j), ring(k + 1, j), ring(k + 1, j + 1), ring(k, j + 1)] for j in range(segments)]
    faces += [[bottom, ring(rings - 1, j + 1), ring(rings - 1, j)] for j in range(segments)]
    verts = np.array(verts)
    return verts, _orient(verts, faces, lambda c: np.zeros(3))


def _cylinder(segments: int, height: float, caps: str):
    import numpy as np

    ang = [2 * math.pi * j / segments for j in range(segments)]
    verts = [(0.5 * math.cos(a), 0.5 * math.sin(a), z) for z in (-height / 2, height / 2) for a in ang]
    faces = [[j, (j + 1) % segments, segments + (j + 1) % segments, segments + j] for j in range(segments)]
    if caps == "ngon":
        faces += [list(range(segments)), list(range(segments, 2 * segments))]
    elif caps == "fan":
        verts += [(0.0, 0.0, -height / 2), (0.0, 0.0, height / 2)]
        lo, hi = 2 * segments, 2 * segments + 1
        faces += [[lo, j, (j + 1) % segments] for j in range(segments)]
        faces += [[hi, segments + j, segments + (j + 1) % segments] for j in range(segments)]
    verts = np.array(verts)

    def centre(c):  # outward from the axis on the side, from the middle on the caps
        return np.array([0.0, 0.0, c[2]]) if abs(abs(c[2]) - height / 2) > 1e-9 else np.zeros(3)

    return verts, _orient(verts, faces, centre)


def _torus(segments: int, minor: int, ratio: float):
    import numpy as np

    R, r = 0.5 / (1 + ratio), 0.5 * ratio / (1 + ratio)
    verts = []
    for i in range(segments):
        u = 2 * math.pi * i / segments
        for j in range(minor):
            v = 2 * math.pi * j / minor
            verts.append(((R + r * math.cos(v)) * math.cos(u), (R + r * math.cos(v)) * math.sin(u), r * math.sin(v)))
    faces = [[i * minor + j, ((i + 1) % segments) * minor + j, ((i + 1) % segments) * minor + (j + 1) % minor,
              i * minor + (j + 1) % minor] for i in range(segments) for j in range(minor)]
    verts = np.array(verts)

    def core(c):
        d = np.array([c[0], c[1], 0.0])
        return R * d / max(float(np.linalg.norm(d)), 1e-12)

    return verts, _orient(verts, faces, core)


def _orient(verts, faces, inside):
    """Wind every face so its normal points away from ``inside(centroid)``."""
    import numpy as np

    out = []
    for f in faces:
        p = verts[f]
        normal = np.cross(p[1] - p[0], p[2] - p[0]) if len(f) == 3 else np.cross(p[2] - p[0], p[3] - p[1])
        c = p.mean(axis=0)
        out.append(f if float(np.dot(normal, c - inside(c))) >= 0 else f[::-1])
    return out


def _degenerate(variant: str, noise_seed: int):
    import numpy as np

    rng = random.Random(noise_seed)
    if variant == "empty":
        return np.zeros((0, 3)), [], []
    if variant == "points":
        return np.array([[rng.uniform(-0.5, 0.5) for _ in range(3)] for _ in range(7)]), [], []
    if variant == "edges":
        v = np.array([[rng.uniform(-0.5, 0.5) for _ in range(3)] for _ in range(5)])
        return v, [[i, i + 1] for i in range(4)], []
    if variant == "zero_area":  # colinear corners
        return np.array([[-0.5, 0, 0], [0, 0, 0], [0.5, 0, 0], [0.25, 0, 0]]), [], [[0, 1, 2], [0, 3, 2]]
    if variant == "coincident":  # distinct vertices at one point
        return np.zeros((4, 3)), [], [[0, 1, 2], [0, 2, 3]]
    if variant == "tiny":
        return np.array([[0, 0, 0], [1e-7, 0, 0], [0, 1e-7, 0]]), [], [[0, 1, 2]]
    if variant == "sliver":
        return np.array([[-0.5, 0, 0], [0.5, 0, 0], [0, 1e-7, 0], [0, -1e-7, 0]]), [], [[0, 1, 2], [1, 0, 3]]
    if variant == "nan_vertex":
        v, f = _grid(3)
        v[5] = (math.nan, 0.0, 0.0)
        return v, [], f
    if variant == "duplicate_faces":  # a quad twice, the second flipped (a zero-thickness double wall)
        v = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]] * 2, dtype=float)
        return v, [], [[0, 1, 2, 3], [7, 6, 5, 4]]
    raise ValueError(variant)


def mesh_data(obj: dict):
    """(vertices (V, 3) numpy, edges, faces) of one object spec, in object space (metres)."""
    import numpy as np

    shape, size = obj["shape"], obj["size"]
    edges: list = []
    if shape == "plane":
        verts, faces = _grid(obj["n"])
    elif shape == "noise_grid":
        verts, faces = _grid(obj["n"])
        rng = random.Random(obj["noise_seed"])
        x, y = verts[:, 0], verts[:, 1]
        z = np.zeros(len(verts))
        for fx, fy, phase, amp in obj["waves"]:
            z += amp * np.sin(2 * math.pi * (fx * x + fy * y) + phase)
        z /= max(1.0, sum(w[3] for w in obj["waves"]))
        z += obj["jitter"] * np.array([rng.uniform(-0.5, 0.5) for _ in range(len(verts))])
        verts = verts * size
        verts[:, 2] = z * obj["amplitude"]
        return verts, edges, faces
    elif shape in ("cube", "room"):
        verts, faces = _box(obj["n"])
        if shape == "room":
            faces = [f[::-1] for f in faces]
    elif shape in ("sphere", "sphere_inside"):
        verts, faces = _sphere(obj["segments"], obj["rings"])
        if shape == "sphere_inside":
            faces = [f[::-1] for f in faces]
    elif shape == "cylinder":
        verts, faces = _cylinder(obj["segments"], obj["height"], obj["caps"])
    elif shape == "torus":
        verts, faces = _torus(obj["segments"], obj["minor"], obj["ratio"])
    elif shape == "degenerate":
        verts, edges, faces = _degenerate(obj["variant"], int(size * 1e6) % (1 << 30))
    else:
        raise ValueError(shape)
    return np.asarray(verts, dtype=float) * size, edges, faces


# --- building the scene (bpy) ---------------------------------------------------------------------------------


def _apply_transform(obj, t: dict, offset=(0.0, 0.0, 0.0)) -> None:
    from mathutils import Euler

    obj.rotation_mode = t["rotation_mode"]
    euler = Euler(t["rotation"], "XYZ")
    if t["rotation_mode"] == "QUATERNION":
        obj.rotation_quaternion = euler.to_quaternion()
    elif t["rotation_mode"] == "AXIS_ANGLE":
        axis, angle = euler.to_quaternion().to_axis_angle()
        obj.rotation_axis_angle = (angle, *axis)
    else:
        obj.rotation_euler = euler
    obj.location = [a + b for a, b in zip(t["location"], offset, strict=True)]
    obj.scale = t["scale"]


def _add_modifier(obj, mod: dict | None) -> None:
    if mod is None:
        return
    m = obj.modifiers.new(mod["type"].title(), mod["type"])
    if mod["type"] == "SUBSURF":
        m.levels = m.render_levels = int(mod["amount"])
    elif mod["type"] == "SOLIDIFY":
        m.thickness = float(mod["amount"]) * max(obj.dimensions) if max(obj.dimensions) > 0 else 0.01
    elif mod["type"] == "ARRAY":
        m.count = int(mod["amount"]) + 1


def _surface_points(objects) -> list:
    """Per object: world-space triangles (T, 3, 3) of its evaluated mesh (may be empty)."""
    import bpy
    import numpy as np

    depsgraph = bpy.context.evaluated_depsgraph_get()
    out = []
    for obj in objects:
        ev = obj.evaluated_get(depsgraph)
        mesh = ev.to_mesh()
        try:
            mesh.calc_loop_triangles()
            n_v, n_t = len(mesh.vertices), len(mesh.loop_triangles)
            if n_v == 0 or n_t == 0:
                out.append(np.zeros((0, 3, 3)))
                continue
            co = np.empty(n_v * 3)
            mesh.vertices.foreach_get("co", co)
            tri = np.empty(n_t * 3, dtype=np.int64)
            mesh.loop_triangles.foreach_get("vertices", tri)
            m = np.array(ev.matrix_world)
            co = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
            out.append(co[tri.reshape(-1, 3)])
        finally:
            ev.to_mesh_clear()
    return out


def _anchor_point(tris_per_object, anchor: dict):
    """(point, unit normal) on the surface for an anchor spec, or None when no object has a usable triangle."""
    import numpy as np

    usable = []
    for tris in tris_per_object:
        if len(tris):
            n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
            area = np.linalg.norm(n, axis=1)
            ok = np.flatnonzero(np.isfinite(area) & (area > 1e-18))
            if len(ok):
                usable.append((tris[ok], n[ok] / area[ok, None]))
    if not usable:
        return None
    tris, normals = usable[min(int(anchor["object"] * len(usable)), len(usable) - 1)]
    t = min(int(anchor["triangle"] * len(tris)), len(tris) - 1)
    a, b = anchor["bary"]
    p = tris[t, 0] + a * (tris[t, 1] - tris[t, 0]) + b * (tris[t, 2] - tris[t, 0])
    return p, normals[t]


def _closest_point(tris_per_object, origin):
    """(point, unit normal) of the surface point nearest ``origin``, or None."""
    import numpy as np
    from mathutils import Vector
    from mathutils.geometry import closest_point_on_tri

    best, o = None, Vector(origin)
    for tris in tris_per_object:
        for tri in tris:
            n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            area = float(np.linalg.norm(n))
            if not np.isfinite(area) or area <= 1e-18:
                continue
            p = closest_point_on_tri(o, *(Vector(v) for v in tri))
            d = (p - o).length
            if best is None or d < best[0]:
                best = (d, np.array(p), n / area)
    return None if best is None else (best[1], best[2])


def build_scene(spec: dict) -> dict:
    """Build the case in the current (empty) scene; returns names of what was made and how the bake is called."""
    import bpy
    import numpy as np
    from mathutils import Euler, Quaternion, Vector

    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = int(spec["fps"]), float(spec["fps_base"])
    timings: dict[str, float] = {}
    span = spec["span"]
    surface_coll = None
    if spec["surface"] in ("collection", "nested", "empty_collection", "no_mesh"):
        surface_coll = bpy.data.collections.new("FuzzSurface")
        scene.collection.children.link(surface_coll)
    home = surface_coll
    if spec["surface"] == "nested":
        home = bpy.data.collections.new("FuzzNested")
        surface_coll.children.link(home)
    if spec["surface"] in ("empty_collection", "no_mesh"):
        home = None
    meshes = []
    for i, o in enumerate(spec["objects"]):
        verts, edges, faces = mesh_data(o)
        mesh = bpy.data.meshes.new(f"Fuzz{i}_{o['shape']}")
        mesh.from_pydata(verts.tolist(), edges, faces)
        mesh.update()
        obj = bpy.data.objects.new(mesh.name, mesh)
        coll = home if (home is not None and o["in_surface"]) else scene.collection
        coll.objects.link(obj)
        _apply_transform(obj, o["transform"], spec["offset"])
        _add_modifier(obj, o["modifier"])
        if o["hidden"]:
            obj.hide_set(True)
        meshes.append(obj)
    if spec["surface"] == "no_mesh":
        empty = bpy.data.objects.new("FuzzNotAMesh", None)
        surface_coll.objects.link(empty)
    bpy.context.view_layer.update()
    tris = _surface_points(meshes)
    found = _anchor_point(tris, spec["placement_anchor"])
    if spec["placement"] == "closest":
        found = _closest_point(tris, spec["offset"]) or found
    offset = Vector(spec["offset"])
    point, normal = (Vector(found[0]), Vector(found[1])) if found is not None else (offset.copy(), Vector((0, 0, 1)))

    # The spider.
    u = spec["placement_offset"]
    place = spec["placement"]
    if place in ("on", "closest"):
        loc = point + normal * (0.05 * u * span)
    elif place == "near":
        side = normal.orthogonal().normalized()
        loc = point + normal * ((0.1 + 1.4 * u) * span) + side * (0.5 * u * span)
    elif place == "above":
        loc = point + normal * ((1.5 + u) * span)
    elif place == "under":
        loc = point - normal * (0.5 * u * span)
    elif place == "far":
        loc = point + Vector((0.3, -0.5, 1.0)).normalized() * (spec["placement_far"] * span)
    else:
        loc = offset.copy()
    scene.cursor.location = loc
    rigs = []
    result = bpy.ops.arachnid.spider_add(span=span, species=spec["species"])
    if result != {"FINISHED"}:
        raise RuntimeError(f"spider_add returned {result}")
    rig = bpy.context.active_object
    rigs.append(rig)
    yaw = Quaternion(normal, spec["yaw"])
    if spec["orient"] == "aligned":
        q = yaw @ normal.to_track_quat("Z", "Y")
    elif spec["orient"] == "upright":
        q = Quaternion((0, 0, 1), spec["yaw"])
    else:
        q = Euler(spec["tilt"]).to_quaternion()
    rig.rotation_mode = "QUATERNION"
    rig.rotation_quaternion = q
    rs = spec["rig_scale_value"]
    rig.scale = {"one": (1, 1, 1), "uniform": (rs, rs, rs), "nonuniform": (rs, 1, 1), "negative": (-1, -1, -1),
                 "zero": (0, 0, 0), "huge": (1e30, 1e30, 1e30), "inf": (math.inf,) * 3}[spec["rig_scale"]]
    for key, value in spec["settings"].items():
        setattr(rig.arachnid, key, value)
    if surface_coll is not None:
        rig.arachnid.surface = surface_coll

    other = None
    if spec["second_spider"] != "none" or spec["target"]["mode"] == "other_spider":
        t_found = _anchor_point(tris, spec["target"]["anchor"])
        scene.cursor.location = Vector(t_found[0]) + Vector(t_found[1]) * 0.02 * span if t_found else loc
        # Another creature: a spider beside an ant walks in a batch of its own
        bpy.ops.arachnid.spider_add(span=span * 0.8, species="ant" if spec["species"] != "ant" else "huntsman")
        other = bpy.context.active_object
        other.arachnid.seed = (spec["settings"].get("seed", 0) + 1) % (2**31 - 1)
        if surface_coll is not None:
            other.arachnid.surface = surface_coll
        if spec["second_spider"] == "selected":
            rigs.append(other)

    # The target.
    tspec = spec["target"]
    mode = tspec["mode"]
    target = None
    if mode in ("near", "far", "nan", "inf", "camera"):
        t_found = _anchor_point(tris, tspec["anchor"])
        tp = (Vector(t_found[0]) + Vector(t_found[1]) * tspec["lift"] * span) if t_found else offset.copy()
        if mode == "camera":
            cam = bpy.data.cameras.new("FuzzCamera")
            target = bpy.data.objects.new("FuzzCamera", cam)
        else:
            target = bpy.data.objects.new("FuzzTarget", None)
        if mode == "far":
            tp = tp + Vector((0.0, 0.0, 1.0)) * (50.0 + spec["placement_far"])
        elif mode == "nan":
            tp = Vector((math.nan, tp.y, tp.z))
        elif mode == "inf":
            tp = Vector((tp.x, -math.inf, tp.z))
        target.location = tp
        scene.collection.objects.link(target)
    elif mode == "object" and meshes:
        target = meshes[min(int(tspec["anchor"]["object"] * len(meshes)), len(meshes) - 1)]
    elif mode == "self":
        target = rig
    elif mode == "body":
        target = rig.children[0] if rig.children else rig
    elif mode == "other_spider":
        target = other
    elif mode in ("keyed", "keyed_parent"):
        target = bpy.data.objects.new("FuzzTarget", None)
        scene.collection.objects.link(target)
        first, last = spec["frame_start"], max(spec["frame_end"], spec["frame_start"] + 1)
        holder = target
        if mode == "keyed_parent":
            pivot = bpy.data.objects.new("FuzzPivot", None)
            scene.collection.objects.link(pivot)
            pivot.location = point
            target.parent = pivot
            holder = pivot
            pivot.keyframe_insert("rotation_euler", index=2, frame=first)
            pivot.rotation_euler.z = tspec["spin"]
            pivot.keyframe_insert("rotation_euler", index=2, frame=last)
        for key in tspec["keys"]:
            k_found = _anchor_point(tris, key["anchor"])
            kp = (Vector(k_found[0]) + Vector(k_found[1]) * tspec["lift"] * span) if k_found else offset.copy()
            if holder is not target:
                kp = kp - point
            target.location = kp
            frame = round(first + key["at"] * (last - first))
            target.keyframe_insert("location", frame=frame)
        for obj in {target, holder}:
            for fc in fcurves_of(obj):
                fc.extrapolation = tspec["extrapolation"]
                for p in fc.keyframe_points:
                    p.interpolation = tspec["interpolation"]
                if tspec["cycles"]:
                    fc.modifiers.new("CYCLES")
    if target is not None:
        rig.arachnid.target = target

    if spec["prebake"]:  # an earlier bake of this rig, replaced (or kept, if the case's bake is refused)
        select(rigs)
        t0 = time.perf_counter()
        with captured_output():
            bpy.ops.arachnid.bake(frame_start=spec["frame_start"], frame_end=spec["frame_start"] + 3)
        timings["prebake_s"] = time.perf_counter() - t0
    if spec["user_action"]:
        action = bpy.data.actions.new("Hand keyed")
        action.use_fake_user = True
        (rig.animation_data or rig.animation_data_create()).action = action
    selection = list(rigs)
    if spec["select_body"] and rig.children:
        selection[0] = rig.children[0]
    if spec["select_stranger"] and meshes:
        selection.append(meshes[0])
    if spec["nothing_selected"]:
        selection = []
    select(selection)
    if spec["frames_from_scene"]:
        scene.frame_start, scene.frame_end = spec["frame_start"], spec["frame_end"]
        scene.frame_current = scene.frame_start
        kwargs = {}
        frames = (scene.frame_start, scene.frame_end)  # Blender keeps the scene's range at frame 0 and after
    else:
        kwargs = {"frame_start": spec["frame_start"], "frame_end": spec["frame_end"]}
        frames = (spec["frame_start"], spec["frame_end"])
    # As a user sees it: the live preview has posed every previewed spider at the current frame.
    t0 = time.perf_counter()
    scene.frame_set(scene.frame_current)
    timings["preview_s"] = time.perf_counter() - t0
    bpy.context.view_layer.update()
    n_tris = int(sum(len(t) for t in tris))
    return {"rigs": [r.name for r in rigs], "spiders": [r.name for r in (rig, other) if r is not None],
            "kwargs": kwargs, "frames": frames, "timings": timings, "triangles": n_tris,
            "meshes": [m.name for m in meshes],
            "rig_matrix": np.array(rig.matrix_world).tolist()}


def select(objs) -> None:
    import bpy

    for o in bpy.context.view_layer.objects:
        if o.select_get():
            o.select_set(False)
    for o in objs:
        if o.name in bpy.context.view_layer.objects:
            o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0] if objs else None


def fcurves_of(obj) -> list:
    """The fcurves of ``obj``'s assigned action (layered actions on 4.4+, legacy ``Action.fcurves`` on 4.2)."""
    anim = obj.animation_data
    action = anim.action if anim is not None else None
    if action is None:
        return []
    if hasattr(action, "layers"):
        from bpy_extras import anim_utils

        slot = getattr(anim, "action_slot", None)
        bag = anim_utils.action_get_channelbag_for_slot(action, slot) if slot is not None else None
        return list(bag.fcurves) if bag is not None else []
    return list(action.fcurves)


# --- checks ---------------------------------------------------------------------------------------------------


def _fmt(value) -> str:
    """A stable text form of a property value (NaN equals NaN, floats to 7 significant digits)."""
    if hasattr(value, "to_dict"):
        value = value.to_dict()
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_fmt(v)}" for k, v in sorted(value.items())) + "}"
    if isinstance(value, float):
        return f"{value:.7g}"
    if isinstance(value, str | int | bool) or value is None:
        return repr(value)
    if hasattr(value, "__len__") and not hasattr(value, "bl_rna"):
        try:
            return "[" + ", ".join(_fmt(v) for v in value) + "]"
        except TypeError:
            pass
    return repr(value)


def _matrix(m) -> str:
    return _fmt([v for row in m for v in row])


DATA_COLLECTIONS = ("objects", "meshes", "armatures", "actions", "materials", "collections", "cameras",
                    "node_groups", "images", "textures", "curves", "scenes", "worlds")


def fingerprint() -> dict:
    """Everything a bake could change, as {path: text}: objects (transforms, custom properties, animation, pose
    bones, selection), actions, mesh geometry and the number of datablocks of each kind."""
    import bpy
    import numpy as np

    bpy.context.view_layer.update()  # matrix_world is evaluated lazily: not a change the bake made
    fp = {f"count/{name}": str(len(getattr(bpy.data, name))) for name in DATA_COLLECTIONS}
    for a in bpy.data.actions:
        fp[f"action/{a.name}"] = f"owned={a.get(OWNER_KEY)!r} users={a.users} fake={a.use_fake_user}"
    scene = bpy.context.scene
    fp["scene/frames"] = f"{scene.frame_current} {scene.frame_start} {scene.frame_end}"
    for obj in bpy.data.objects:
        p = f"obj/{obj.name}"
        fp[f"{p}/matrix"] = _matrix(obj.matrix_world)
        fp[f"{p}/basis"] = f"{obj.rotation_mode} {_matrix(obj.matrix_basis)}"
        fp[f"{p}/parent"] = f"{obj.parent.name if obj.parent else None} {obj.hide_get()} {obj.hide_viewport}"
        fp[f"{p}/selected"] = str(obj.select_get())
        for k in obj.keys():  # noqa: SIM118  (ID custom properties)
            fp[f"{p}/key/{k}"] = _fmt(obj[k])
        anim = obj.animation_data
        if anim is not None:
            slot = getattr(anim, "action_slot", None)
            fp[f"{p}/anim"] = (f"{anim.action.name if anim.action else None} {slot.identifier if slot else None} "
                               f"{len(anim.nla_tracks)} {len(anim.drivers)}")
        if obj.type == "ARMATURE" and obj.pose is not None:
            for pb in obj.pose.bones:
                fp[f"{p}/pose/{pb.name}"] = f"{pb.rotation_mode} {_matrix(pb.matrix_basis)}"
    for mesh in bpy.data.meshes:
        co = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", co)
        fp[f"mesh/{mesh.name}"] = f"{len(mesh.vertices)} {len(mesh.polygons)} {_fmt(float(np.nansum(co)))}"
    return fp


def diff(before: dict, after: dict, allowed=lambda path: False) -> list[str]:
    """Paths whose value differs (or appears or disappears), except those ``allowed``."""
    out = []
    for path in sorted(set(before) | set(after)):
        if before.get(path) != after.get(path) and not allowed(path):
            out.append(f"{path}: {before.get(path, '<absent>')[:80]} -> {after.get(path, '<absent>')[:80]}")
    return out


def _changes_summary(changed: list[str]) -> str:
    """What changed, by kind of entry (e.g. ``pose of Spider.001 (41 entries)``), for grouping failures."""
    kinds: dict[str, int] = {}
    for c in changed:
        parts = c.split(":")[0].split("/")
        what = f"{parts[2]} of {parts[1]}" if parts[0] == "obj" and len(parts) > 2 else parts[0]
        kinds[what] = kinds.get(what, 0) + 1
    return "changed " + ", ".join(f"{k} (x{v})" for k, v in sorted(kinds.items()))


def _written_by_bake(prop: str) -> bool:
    """Custom properties a bake may add to its rig: the keyed ``contact_<leg>`` and Arachnid's own records."""
    return prop.startswith(("contact_", "_arachnid", "arachnid_"))


def _owned_action_names() -> set:
    import bpy

    return {a.name for a in bpy.data.actions if a.get(OWNER_KEY) is not None}


def check_keys(rig, frames: tuple[int, int]) -> list[dict]:
    """Failures in a baked rig's keys: not owned, no fcurves, non-finite values, frame range not covered."""
    import numpy as np

    anim = rig.animation_data
    if anim is None or anim.action is None:
        return [{"kind": "no_action", "detail": f"FINISHED but {rig.name} has no action"}]
    if anim.action.get(OWNER_KEY) is None:
        return [{"kind": "not_owned", "detail": f"{rig.name}'s action {anim.action.name} is not Arachnid's"}]
    fcurves = fcurves_of(rig)
    if not fcurves:
        return [{"kind": "no_fcurves", "detail": f"{rig.name}'s bake has no fcurves"}]
    bad, lo, hi = [], math.inf, -math.inf
    for fc in fcurves:
        n = len(fc.keyframe_points)
        if n == 0:
            bad.append(f"{fc.data_path}[{fc.array_index}] has no keys")
            continue
        for attr in ("co", "handle_left", "handle_right"):
            co = np.empty(2 * n, dtype=np.float32)
            fc.keyframe_points.foreach_get(attr, co)
            if not np.isfinite(co).all():
                bad.append(f"{fc.data_path}[{fc.array_index}] {attr} not finite ({int((~np.isfinite(co)).sum())})")
                break
        co = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        lo = min(lo, float(co[0::2].min()))
        if n > 1:  # a channel constant throughout is one key at the first frame (keys._fill_fcurve)
            hi = max(hi, float(co[0::2].max()))
    failures = []
    if bad:
        failures.append({"kind": "nan", "detail": f"{rig.name}: {len(bad)} fcurves not finite, e.g. {bad[0]}"})
    if hi == -math.inf:
        hi = float(frames[1])  # nothing moved (speed 0, one frame): no channel shows the last frame
    if (lo, hi) != (float(frames[0]), float(frames[1])):
        failures.append({"kind": "frame_range", "detail": f"{rig.name}: keys span {lo:g}..{hi:g}, bake asked "
                                                          f"{frames[0]}..{frames[1]}"})
    legs = getattr(rig.arachnid, "legs", None)
    contacts = [f"contact_{leg.name}" for leg in legs] if legs else [f"contact_{leg}" for leg in LEGS]
    missing = [c for c in contacts if c not in rig]
    if missing:
        failures.append({"kind": "contact_missing", "detail": f"{rig.name}: no {', '.join(missing)}"})
    return failures


def _flush_all() -> None:
    """Flush Python's and C's standard streams (Blender prints its reports through C stdio)."""
    with contextlib.suppress(Exception):
        sys.stdout.flush()
        sys.stderr.flush()
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def captured_output():
    """Capture what Blender prints (its operator reports) at the file-descriptor level."""
    box = {"text": ""}
    _flush_all()
    saved = os.dup(1), os.dup(2)
    py_saved = sys.stdout, sys.stderr
    text = io.StringIO()  # where sys.stdout is not fd 1 (under pytest), Python-level prints land here
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        sys.stdout = sys.stderr = text
        try:
            yield box
        finally:
            sys.stdout, sys.stderr = py_saved
            _flush_all()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            tmp.seek(0)
            box["text"] = tmp.read().decode("utf-8", "replace") + text.getvalue()


_REPORT = re.compile(r"^(Info|Warning|Error|Error Invalid Input|Operator Warning): (.*)$", re.M)


def _reports(text: str) -> list[str]:
    return [f"{m.group(1)}: {m.group(2)}" for m in _REPORT.finditer(text)]


class CaseTimeoutError(Exception):
    """Raised by the in-process alarm when a case runs past its limit."""


@contextlib.contextmanager
def alarm(seconds: float | None):
    """Raise :class:`CaseTimeoutError` in the main thread after ``seconds`` (in-process runs; None: no limit)."""
    if not seconds or threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(_sig, _frame):
        raise CaseTimeoutError(f"case still running after {seconds:g} s")

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _exception_summary(exc: BaseException) -> str:
    """The innermost exception line of an operator failure (bpy wraps it in a RuntimeError with the traceback)."""
    text = str(exc)
    lines = [ln.strip() for ln in text.strip().splitlines() if re.match(r"^\s*[A-Za-z_][\w.]*(Error|Exception|"
                                                                         r"Timeout)\b", ln)]
    inner = lines[-1] if lines else f"{type(exc).__name__}: {text.strip().splitlines()[-1] if text.strip() else ''}"
    return inner[:300]


def _where(exc: BaseException) -> str:
    """The last add-on source line of the traceback inside an operator error, if any."""
    found = re.findall(r'File "[^"]*?(arachnid[^"]*)", line (\d+), in (\w+)', str(exc))
    return f"{found[-1][0].split('arachnid/')[-1]}:{found[-1][1]} in {found[-1][2]}" if found else ""


def run_case(spec: dict, timeout: float | None = None, blend: str | None = None) -> dict:
    """Build and bake one case in a fresh empty scene; returns the result with its list of failures."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    res: dict = {"seed": spec["seed"], "index": spec["index"], "kind": spec["kind"], "describe": describe(spec),
                 "span": spec["span"], "size": spec["size"], "status": None, "reports": [], "failures": []}
    fail = res["failures"]
    t_case = time.perf_counter()
    try:
        with alarm(timeout):
            t0 = time.perf_counter()
            try:
                built = build_scene(spec)
            except CaseTimeoutError as exc:
                fail.append({"kind": "timeout", "detail": f"while building the scene: {exc}"})
                res["status"] = "TIMEOUT"
                return res
            except Exception as exc:  # the prebake (part of the set-up) may fail too: report it as the bake's
                res["status"] = "BUILD_ERROR"
                detail = _exception_summary(exc)
                kind = "exception" if "arachnid" in str(exc) or "Python: Traceback" in str(exc) else "harness"
                fail.append({"kind": kind, "detail": detail, "where": _where(exc), "phase": "build",
                             "traceback": traceback.format_exc()[-3000:]})
                return res
            res["build_s"] = time.perf_counter() - t0
            res["triangles"] = built["triangles"]
            if blend:
                bpy.ops.wm.save_as_mainfile(filepath=str(pathlib.Path(blend).resolve()), copy=True)
            res.update(built["timings"])
            _bake_and_check(spec, built, res)
            _check_time(res)
    except CaseTimeoutError as exc:
        fail.append({"kind": "timeout", "detail": str(exc)})
        res["status"] = res["status"] or "TIMEOUT"
    res["case_s"] = time.perf_counter() - t_case
    return res


TIMED = ("prebake_s", "preview_s", "bake_s", "clear_s")
"""The add-on's work in a case, timed: an earlier bake, the preview's first frame, the bake, the clear."""


def _check_time(res: dict) -> None:
    """A case whose add-on calls take over :data:`SLOW_S` in all is slow."""
    res["addon_s"] = sum(res.get(k) or 0.0 for k in TIMED)
    if res["addon_s"] > SLOW_S:
        parts = ", ".join(f"{k[:-2]} {res[k]:.1f} s" for k in TIMED if (res.get(k) or 0.0) > 0.05)
        res["failures"].append({"kind": "slow", "detail": f"add-on calls took {res['addon_s']:.1f} s "
                                                          f"(limit {SLOW_S:g} s): {parts}"})


def _bake_and_check(spec: dict, built: dict, res: dict) -> None:
    import bpy

    fail = res["failures"]
    before = fingerprint()
    owned_before = _owned_action_names()
    t0 = time.perf_counter()
    try:
        with captured_output() as out:
            result = bpy.ops.arachnid.bake(**built["kwargs"])
    except CaseTimeoutError:
        res["bake_s"] = time.perf_counter() - t0
        raise
    except Exception as exc:
        res["bake_s"] = time.perf_counter() - t0
        res["status"] = "EXCEPTION"
        if "CaseTimeoutError" in str(exc):
            raise CaseTimeoutError(_exception_summary(exc)) from None
        fail.append({"kind": "exception", "detail": _exception_summary(exc), "where": _where(exc),
                     "traceback": str(exc)[-3000:]})
        res["reports"] = _reports(out["text"])
        return
    res["bake_s"] = time.perf_counter() - t0
    res["reports"] = _reports(out["text"])
    res["status"] = "+".join(sorted(result))
    after = fingerprint()
    if result == {"CANCELLED"}:
        changed = diff(before, after)
        # Told apart: only pose bones of spiders changed (the live preview posed them on a frame change).
        spiders = set(built["spiders"])
        kind = "refused_changed_scene"
        if changed and all(c.split("/")[0] == "obj" and c.split("/")[1] in spiders and c.split("/")[2] == "pose"
                           for c in changed):
            kind = "refused_changed_spider_pose"
        if changed:
            fail.append({"kind": kind, "detail": _changes_summary(changed), "changes": changed[:20]})
        if not res["reports"]:
            fail.append({"kind": "refused_silently", "detail": "CANCELLED without a reported message"})
        return
    if result != {"FINISHED"}:
        fail.append({"kind": "result", "detail": f"bake returned {result}"})
        return
    rigs = [bpy.data.objects[n] for n in built["rigs"] if n in bpy.data.objects]
    frames = built["frames"]
    for rig in rigs:
        fail.extend(check_keys(rig, frames))
    baked = {r.name for r in rigs}
    spiders = set(built["spiders"])
    owned = owned_before | _owned_action_names()

    def allowed_bake(path: str) -> bool:
        parts = path.split("/")
        if parts[0] == "obj" and len(parts) >= 3:
            name, what = parts[1], parts[2]
            if name in spiders and what == "pose":
                return True  # baked rigs are keyed, previewed ones posed by the preview
            if name in baked and (what == "anim" or (what == "key" and _written_by_bake(parts[3]))):
                return True
        if parts[0] == "action" and parts[1] in owned:
            return True
        return path == "count/actions"

    changed = diff(before, after, allowed_bake)
    if changed:
        fail.append({"kind": "bake_changed_other", "detail": _changes_summary(changed),
                     "changes": changed[:20]})
    # Clear the bake: only what Arachnid wrote goes, the rest is as before the bake.
    t0 = time.perf_counter()
    try:
        with captured_output() as out:
            cleared = bpy.ops.arachnid.bake_clear()
    except Exception as exc:
        fail.append({"kind": "clear_exception", "detail": _exception_summary(exc), "where": _where(exc),
                     "traceback": str(exc)[-3000:]})
        return
    res["clear"] = "+".join(sorted(cleared))
    res["clear_s"] = time.perf_counter() - t0
    if cleared != {"FINISHED"}:
        fail.append({"kind": "clear_result", "detail": f"bake_clear returned {cleared}: {_reports(out['text'])}"})
    for rig in rigs:
        left = [k for k in rig.keys() if _written_by_bake(k)]  # noqa: SIM118
        if left:
            fail.append({"kind": "clear_left_contact", "detail": f"{rig.name} still has {', '.join(left)}"})
        if rig.animation_data is not None and rig.animation_data.action is not None:
            fail.append({"kind": "clear_left_action", "detail": f"{rig.name} still plays "
                                                                f"{rig.animation_data.action.name}"})
    if _owned_action_names():
        fail.append({"kind": "clear_left_action", "detail": f"owned actions left: {sorted(_owned_action_names())}"})

    def allowed_clear(path: str) -> bool:
        parts = path.split("/")
        if parts[0] == "obj" and len(parts) >= 3:
            name, what = parts[1], parts[2]
            if name in spiders and what == "pose":
                return True
            if name in baked and spec["prebake"] and (what == "anim" or (what == "key"
                                                                        and _written_by_bake(parts[3]))):
                return True  # the earlier bake is cleared too
        if parts[0] == "action" and parts[1] in owned:
            return True
        return path == "count/actions" and spec["prebake"]

    changed = diff(before, fingerprint(), allowed_clear)
    if changed:
        fail.append({"kind": "clear_changed_other", "detail": _changes_summary(changed),
                     "changes": changed[:20]})


# --- running many cases: worker subprocesses with a wall and memory limit -------------------------------------


def install_addon(zip_path: str | pathlib.Path):
    """Import bpy with a fresh isolated user folder (set before the import) and install + enable the zip."""
    if "bpy" in sys.modules:
        raise RuntimeError("bpy is already imported: BLENDER_USER_RESOURCES must be set before")
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="arachnid-fuzz-user-")
    import bpy

    with captured_output():
        result = bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default",
                                                          enable_on_install=True)
    if result != {"FINISHED"} or ADDON_MODULE not in bpy.context.preferences.addons:
        raise SystemExit(f"could not install and enable {zip_path}: {result}")
    return bpy


def build_zip(out_dir: str | pathlib.Path) -> pathlib.Path:
    subprocess.run([sys.executable, str(ROOT / "tools" / "build_zip.py"), "--out", str(out_dir)], check=True,
                   stdout=subprocess.DEVNULL)
    return pathlib.Path(out_dir) / "arachnid.zip"


_RESULT_FD = [1]


def _emit(obj) -> None:
    data = (MARK + json.dumps(obj) + "\n").encode()
    while data:
        data = data[os.write(_RESULT_FD[0], data):]


def worker_main(zip_path: str, seed: int, timeout: float, result_fd: int) -> int:
    """Read case indices from stdin, one a line; answer each with a result line on ``result_fd`` (a pipe of
    its own, so nothing Blender prints can mix into it)."""
    _RESULT_FD[0] = result_fd
    with contextlib.suppress(Exception):  # Linux: die with the parent (a killed run leaves no workers)
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    install_addon(zip_path)
    _emit({"ready": True})
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        index = int(line)
        _emit({"start": index})
        spec = make_spec(seed, index)
        try:
            res = run_case(spec, timeout=timeout)
        except BaseException as exc:  # a harness error must not lose the run
            res = {"seed": seed, "index": index, "kind": spec["kind"], "describe": describe(spec), "status": "HARNESS",
                   "failures": [{"kind": "harness", "detail": _exception_summary(exc),
                                 "traceback": traceback.format_exc()[-3000:]}]}
        _emit({"result": res})
    return 0


def _rss_bytes(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


class Worker:
    """One worker subprocess, fed case indices one at a time."""

    def __init__(self, zip_path, seed, timeout, log_path, threads):
        env = dict(os.environ)
        env.pop("BLENDER_USER_RESOURCES", None)
        if threads:
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                env[var] = str(threads)
        self.log = open(log_path, "ab")  # noqa: SIM115  (closed in stop())
        read_fd, write_fd = os.pipe()
        self.proc = subprocess.Popen(
            [sys.executable, str(pathlib.Path(__file__).resolve()), "--worker", "--zip", str(zip_path), "--seed",
             str(seed), "--timeout", str(timeout), "--result-fd", str(write_fd)], stdin=subprocess.PIPE,
            stdout=self.log, stderr=self.log, cwd=str(ROOT), env=env, start_new_session=True, pass_fds=(write_fd,))
        os.close(write_fd)
        self.results = os.fdopen(read_fd, "rb")
        self.lines: queue.Queue = queue.Queue()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        self.ready = False
        self.index = None
        self.started = 0.0
        self.peak_rss = 0

    def _read(self):
        for raw in self.results:
            text = raw.decode("utf-8", "replace")
            if text.startswith(MARK):
                self.lines.put(json.loads(text[len(MARK):]))
        self.lines.put(None)

    def send(self, index: int):
        self.index, self.started, self.peak_rss = index, time.perf_counter(), 0
        self.proc.stdin.write(f"{index}\n".encode())
        self.proc.stdin.flush()

    def stop(self, kill=False):
        if self.proc.poll() is None:
            if kill:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
            else:
                with contextlib.suppress(BrokenPipeError, OSError):
                    self.proc.stdin.close()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self.reader.join(timeout=5)
        self.results.close()
        self.log.close()


def run_many(seed: int, indices: list[int], zip_path, out: pathlib.Path, jobs: int = 1,
             timeout: float = HARD_TIMEOUT_S, memory_gb: float = MEMORY_LIMIT_GB, progress=True) -> list[dict]:
    """Run the cases in ``jobs`` worker subprocesses; a case over ``timeout`` s or ``memory_gb`` is killed."""
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "workers.log"
    log_path.write_bytes(b"")
    pending = list(indices)
    results: dict[int, dict] = {}
    threads = 1 if jobs > 1 else None
    workers = [Worker(zip_path, seed, timeout, log_path, threads) for _ in range(min(jobs, len(pending)))]
    hard = timeout + 15.0  # the in-process alarm fires first unless the worker is stuck in C code
    t_run = time.perf_counter()
    startup_failures = 0
    while len(results) < len(indices):
        for w_i, w in enumerate(workers):
            if w is None:
                continue
            died = lost = None
            try:
                msg = w.lines.get(timeout=0.05)
            except queue.Empty:
                msg = False
            if msg is None:
                died = f"worker exited with code {w.proc.wait()}"
            elif msg:
                if msg.get("ready"):
                    w.ready = True
                elif "result" in msg:
                    res = msg["result"]
                    res["rss_peak_mb"] = round(w.peak_rss / 2**20)
                    results[res["index"]] = res
                    w.index = None
                    if progress:
                        _progress(res, len(results), len(indices), t_run)
            if w.index is not None and died is None:
                w.peak_rss = max(w.peak_rss, _rss_bytes(w.proc.pid))
                elapsed = time.perf_counter() - w.started
                if w.peak_rss > memory_gb * 2**30:
                    lost = ("memory", f"resident memory over {memory_gb:g} GB after {elapsed:.1f} s: killed")
                elif elapsed > hard:
                    lost = ("timeout", f"still running after {elapsed:.0f} s (stuck outside Python): killed")
            if died is not None or lost is not None:
                if w.index is not None:
                    spec = make_spec(seed, w.index)
                    kind, detail = lost if lost else ("crash", died)
                    res = {"seed": seed, "index": w.index, "kind": spec["kind"], "describe": describe(spec),
                           "span": spec["span"], "size": spec["size"], "status": kind.upper(),
                           "case_s": time.perf_counter() - w.started, "rss_peak_mb": round(w.peak_rss / 2**20),
                           "failures": [{"kind": kind, "detail": detail}]}
                    results[w.index] = res
                    if progress:
                        _progress(res, len(results), len(indices), t_run)
                else:
                    startup_failures += 1
                    if startup_failures > 3:
                        raise SystemExit(f"workers keep dying before their first case ({died}); see {log_path}")
                w.stop(kill=True)
                workers[w_i] = w = Worker(zip_path, seed, timeout, log_path, threads) if pending else None
                continue
            if w.ready and w.index is None:
                if pending:
                    w.send(pending.pop(0))
                else:
                    w.stop()
                    workers[w_i] = None
    for w in workers:
        if w is not None:
            w.stop()
    return [results[i] for i in indices]


def _progress(res: dict, done: int, total: int, t_run: float) -> None:
    bad = ",".join(sorted({f["kind"] for f in res["failures"]}))
    print(f"[{done:4d}/{total}] {time.perf_counter() - t_run:6.0f}s case {res['index']:4d} {res['status'] or '?':10s}"
          f" bake {res.get('bake_s', 0.0):6.2f}s {('FAIL ' + bad) if bad else ''}", flush=True)


# --- the report -----------------------------------------------------------------------------------------------


def _normalise(text: str) -> str:
    """A failure message with its numbers and names replaced, to group failures of one cause."""
    text = re.sub(r"'[^']*'", "'…'", text)
    text = re.sub(r"\bSpider(\.\d+)?\b", "Spider", text)
    text = re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "N", text)
    return text[:160]


def summarise(results: list[dict], wall_s: float, seed: int) -> dict:
    statuses: dict[str, int] = {}
    for r in results:
        statuses[r["status"] or "?"] = statuses.get(r["status"] or "?", 0) + 1
    groups: dict[str, dict] = {}
    for r in results:
        for f in r["failures"]:
            key = f"{f['kind']}: {_normalise(f['detail'])}"
            g = groups.setdefault(key, {"kind": f["kind"], "detail": f["detail"], "where": f.get("where", ""),
                                        "cases": [], "example": None})
            g["cases"].append(r["index"])
            if g["example"] is None:
                g["example"] = {"index": r["index"], "describe": r["describe"],
                                "repro": repro_command(make_spec(seed, r["index"]))}
    failed = [r for r in results if r["failures"]]
    slowest = sorted(results, key=lambda r: -max(r.get("addon_s") or 0.0, r.get("case_s") or 0.0))[:10]
    return {
        "seed": seed, "code": code_version(), "cases": len(results), "wall_s": round(wall_s, 1),
        "statuses": statuses,
        "passed": len(results) - len(failed), "failed": len(failed),
        "failure_groups": sorted(groups.values(), key=lambda g: -len(g["cases"])),
        "slowest": [{"index": r["index"], "status": r["status"], "bake_s": round(r.get("bake_s") or 0.0, 2),
                     "addon_s": round(r.get("addon_s") or 0.0, 2),
                     "case_s": round(r.get("case_s") or 0.0, 2), "rss_peak_mb": r.get("rss_peak_mb"),
                     "describe": r["describe"]} for r in slowest],
        "time_per_case_s": {"mean": round(sum(r.get("case_s") or 0.0 for r in results) / max(len(results), 1), 3),
                            "max": round(max((r.get("case_s") or 0.0 for r in results), default=0.0), 2)},
    }


def code_version() -> str:
    """The commit the add-on was built from, and whether its sources had uncommitted changes."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "arachnid_addon", "blender_manifest.toml"],
                               cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (" + uncommitted add-on changes" if dirty else "")


def format_summary(s: dict) -> str:
    code = s.get("zip") or s["code"]
    lines = [f"Arachnid fuzz: seed {s['seed']}, add-on {code}, {s['cases']} cases in {s['wall_s']:.0f} s wall time "
             f"(mean {s['time_per_case_s']['mean']:.2f} s, max {s['time_per_case_s']['max']:.1f} s per case)",
             "results: " + ", ".join(f"{k} {v}" for k, v in sorted(s["statuses"].items())),
             f"passed {s['passed']}, failed {s['failed']}", ""]
    if s["failure_groups"]:
        lines.append("failures, grouped (kind: message — cases — one repro):")
        for g in s["failure_groups"]:
            cases = g["cases"]
            shown = ", ".join(map(str, cases[:15])) + (f", … ({len(cases)} in all)" if len(cases) > 15 else "")
            lines.append(f"* {g['kind']} ×{len(cases)}: {g['detail'][:200]}" + (f"  [{g['where']}]" if g["where"]
                                                                               else ""))
            lines.append(f"    cases: {shown}")
            lines.append(f"    e.g. case {g['example']['index']}: {g['example']['describe'][:400]}")
            lines.append(f"    repro: {g['example']['repro']}")
        lines.append("")
    lines.append("slowest cases:")
    for r in s["slowest"]:
        lines.append(f"  case {r['index']:4d} {r['status'] or '?':10s} bake {r['bake_s']:6.2f} s, add-on "
                     f"{r['addon_s']:6.2f} s, case "
                     f"{r['case_s']:6.2f} s, peak {r['rss_peak_mb']} MB: {r['describe'][:160]}")
    return "\n".join(lines)


def _parse_indices(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        if "-" in part.strip()[1:]:
            a, b = part.split("-", 1)
            out.extend(range(int(a), int(b) + 1))
        elif part.strip():
            out.append(int(part))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=500, help="number of cases (indices 0..N-1)")
    parser.add_argument("--seed", type=int, default=0, help="run seed; a case is (seed, index)")
    parser.add_argument("--indices", default="", help="run these case indices instead, e.g. 3,17,40-45")
    parser.add_argument("--case", type=int, default=None, help="run one case in this process and print it all")
    parser.add_argument("--blend", default=None, help="with --case: save the scene before the bake here")
    parser.add_argument("--out", default="out/fuzz", help="output folder for fuzz.json and summary.txt")
    parser.add_argument("--zip", default=None, help="an already built arachnid.zip (default: build one)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (1 keeps the timings clean)")
    parser.add_argument("--timeout", type=float, default=HARD_TIMEOUT_S, help="seconds before a case is killed")
    parser.add_argument("--memory-gb", type=float, default=MEMORY_LIMIT_GB, help="resident memory limit per case")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--result-fd", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker_main(args.zip, args.seed, args.timeout, args.result_fd)
    with tempfile.TemporaryDirectory(prefix="arachnid-fuzz-zip-") as tmp:
        zip_path = pathlib.Path(args.zip) if args.zip else build_zip(tmp)
        if args.case is not None:
            spec = make_spec(args.seed, args.case)
            print(json.dumps(spec, indent=1))
            install_addon(zip_path)
            res = run_case(spec, timeout=args.timeout, blend=args.blend)
            print(json.dumps(res, indent=1))
            return 1 if res["failures"] else 0
        indices = _parse_indices(args.indices) if args.indices else list(range(args.cases))
        out = (ROOT / args.out) if not pathlib.Path(args.out).is_absolute() else pathlib.Path(args.out)
        t0 = time.perf_counter()
        results = run_many(args.seed, indices, zip_path, out, jobs=args.jobs, timeout=args.timeout,
                           memory_gb=args.memory_gb)
        summary = summarise(results, time.perf_counter() - t0, args.seed)
        summary["zip"] = str(args.zip) if args.zip else f"built from the working tree ({summary['code']})"
    text = format_summary(summary)
    (out / "fuzz.json").write_text(json.dumps({"summary": summary, "cases": results}, indent=1))
    (out / "summary.txt").write_text(text + "\n")
    print()
    print(text)
    return 1 if summary["failed"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
