"""Reading the Blender scene for the simulation: which rigs are spiders, their settings, the surface meshes.

Everything here reads; nothing changes the scene.
"""

from __future__ import annotations

import numpy as np

from ..sim.behaviour import PauseSettings
from ..sim.spider import SpiderParams


class InputError(ValueError):
    """Bad input, with a message meant for the user's status bar."""


def is_spider(obj) -> bool:
    """True for an armature made by Arachnid."""
    return obj is not None and obj.type == "ARMATURE" and getattr(obj, "arachnid", None) is not None \
        and obj.arachnid.is_spider


def spider_of(obj):
    """The spider rig an object belongs to (the rig itself, or the rig of its body mesh), else None."""
    while obj is not None:
        if is_spider(obj):
            return obj
        obj = obj.parent
    return None


def selected_spiders(context) -> list:
    """The selected spider rigs (a selected body mesh counts as its rig).

    Raises InputError when nothing selected is a spider, or when a selected object is not part of one.
    """
    rigs, strangers = [], []
    for obj in context.selected_objects:
        rig = spider_of(obj)
        if rig is None:
            strangers.append(obj.name)
        elif rig not in rigs:
            rigs.append(rig)
    if strangers:
        raise InputError(f"Not an Arachnid spider: {', '.join(sorted(strangers))}. Select only spider rigs")
    if not rigs:
        raise InputError("Select a spider rig first (add one with Add > Spider)")
    return rigs


def surface_objects(scene, view_layer, rig) -> list:
    """The mesh objects ``rig`` walks on: its surface collection (recursively), else every visible mesh."""
    coll = rig.arachnid.surface
    if coll is not None:
        objects = [o for o in coll.all_objects if o.type == "MESH" and spider_of(o) is None]
        if not objects:
            raise InputError(f"The surface collection '{coll.name}' of {rig.name} has no mesh objects")
        return sorted(objects, key=lambda o: o.name)
    objects = [o for o in scene.objects if o.type == "MESH" and spider_of(o) is None and o.visible_get(
        view_layer=view_layer)]
    if not objects:
        raise InputError(f"No surface for {rig.name}: the scene has no visible mesh to walk on "
                         "(add one, or set a Surface collection)")
    return sorted(objects, key=lambda o: o.name)


def read_surface(depsgraph, objects) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices (V, 3) and triangles (T, 3) of the evaluated meshes (modifiers, shape keys)."""
    verts, tris, offset = [], [], 0
    for obj in objects:
        ev = obj.evaluated_get(depsgraph)
        mesh = ev.to_mesh()
        try:
            mesh.calc_loop_triangles()
            n_v, n_t = len(mesh.vertices), len(mesh.loop_triangles)
            if n_v == 0 or n_t == 0:
                continue
            co = np.empty(n_v * 3, dtype=np.float64)
            mesh.vertices.foreach_get("co", co)
            tri = np.empty(n_t * 3, dtype=np.int64)
            mesh.loop_triangles.foreach_get("vertices", tri)
            m = np.array(ev.matrix_world, dtype=np.float64)
            co = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
            verts.append(co)
            tris.append(tri.reshape(-1, 3) + offset)
            offset += n_v
        finally:
            ev.to_mesh_clear()
    if not tris:
        names = ", ".join(o.name for o in objects)
        raise InputError(f"The surface meshes ({names}) have no faces to walk on")
    return np.concatenate(verts), np.concatenate(tris)


def rig_scale(rig) -> float:
    """The rig's uniform world scale; raises InputError for non-uniform or mirrored scale."""
    m = np.array(rig.matrix_world, dtype=np.float64)[:3, :3]
    cols = np.linalg.norm(m, axis=0)
    if cols.min() <= 1e-9 or cols.max() - cols.min() > 1e-4 * cols.max() or np.linalg.det(m) < 0:
        raise InputError(f"{rig.name} has a non-uniform or negative scale; apply or reset its scale")
    return float(cols.mean())


def spider_params(rig, scene) -> SpiderParams:
    """The simulation parameters of ``rig`` from its ``arachnid`` settings, in world units."""
    s = rig.arachnid
    scale = rig_scale(rig)
    target = None
    if s.target is not None:
        if s.target == rig or spider_of(s.target) == rig:
            raise InputError(f"{rig.name}'s target is the spider itself; pick another object")
        target = tuple(float(c) for c in s.target.matrix_world.translation)
    if s.pause_max < s.pause_min:
        raise InputError(f"{rig.name}: Pause Max ({s.pause_max:.2f} s) is shorter than Pause Min")
    return SpiderParams(
        span=s.span * scale, species=s.species, speed=s.speed, seed=s.seed, target=target,
        wander_size=s.wander_size, wander_rate=s.wander_rate, wander_bias=s.wander_bias, gait=s.gait,
        stride=s.stride, step_height=s.step_height, body_height=s.body_height,
        pause=PauseSettings(enabled=s.pause, rate_hz=s.pause_rate, min_s=s.pause_min, max_s=s.pause_max),
        orient_interp=s.orient_interp, orient_time=s.orient_time,
    )


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def rig_start(rig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rig origin (3,), its forward +Y (3,) and up +Z (3,) in world space: where the walk starts."""
    m = np.array(rig.matrix_world, dtype=np.float64)
    return m[:3, 3].copy(), m[:3, 1] / np.linalg.norm(m[:3, 1]), m[:3, 2] / np.linalg.norm(m[:3, 2])
