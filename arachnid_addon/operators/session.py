"""Setting up a simulation for spider rigs: the surface world (cached), the spider and its start state.

Shared by the bake operator and the live preview, so both start from exactly the same state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim.pose import PoseMapper
from ..sim.spider import Spider, SpiderState, World, start_state
from . import scene_io
from .scene_io import InputError

#: Bumped whenever a non-spider mesh changes geometry or moves (see handler.on_depsgraph_update).
GEOMETRY_REVISION = [0]
_worlds: dict[tuple, World] = {}
_MAX_WORLDS = 4


def surface_key(objects) -> tuple:
    """A fingerprint of the surface: its objects, their transforms and the geometry revision."""
    return (GEOMETRY_REVISION[0],) + tuple(
        (o.name, tuple(round(v, 7) for row in o.matrix_world for v in row)) for o in objects)


def world_for(depsgraph, objects) -> tuple[World, tuple]:
    """The simulation world of these surface objects, rebuilt only when their geometry changed."""
    key = surface_key(objects)
    world = _worlds.get(key)
    if world is None:
        verts, tris = scene_io.read_surface(depsgraph, objects)
        try:
            world = World.build(verts, tris)
        except ValueError as exc:
            raise InputError(f"Cannot walk on {', '.join(o.name for o in objects)}: {exc}") from exc
        if len(_worlds) >= _MAX_WORLDS:
            _worlds.pop(next(iter(_worlds)))
        _worlds[key] = world
    return world, key


def clear_worlds() -> None:
    _worlds.clear()


@dataclass
class Prepared:
    """A spider ready to simulate: its world, model, start state and pose mapping."""

    rig_name: str
    world: World
    spider: Spider
    start: SpiderState
    mapper: PoseMapper
    key: tuple
    write: bool = True  # False for spiders that only take part in a bake (others keep their distance)


def prepare_key(scene, view_layer, rig, frames: tuple[int, int] | None = None) -> tuple:
    """What a simulation of ``rig`` depends on: settings (a keyframed target's path over ``frames``, the
    scene's range by default), surface, rig placement, frame rate, start frame.

    Cheap to compute (nothing is read from the meshes), so the preview can tell when its cache is stale.
    """
    return _key_and_surface(scene, view_layer, rig, frames)[0]


def _key_and_surface(scene, view_layer, rig, frames=None) -> tuple[tuple, list]:
    params = scene_io.spider_params(rig, scene, frames)
    objects = scene_io.surface_objects(scene, view_layer, rig)
    key = (surface_key(objects), params, tuple(round(v, 7) for row in rig.matrix_world for v in row),
           scene_io.scene_fps(scene), scene.frame_start)
    return key, objects


def prepare(scene, view_layer, depsgraph, rig, frames: tuple[int, int] | None = None) -> Prepared:
    """Validate ``rig``'s settings and surface and build its start state for a simulation of ``frames``
    (first, last; default the scene's range); raises InputError on bad input."""
    key, objects = _key_and_surface(scene, view_layer, rig, frames)
    params = key[1]
    world, _skey = world_for(depsgraph, objects)
    origin, forward, up = scene_io.rig_start(rig)
    near = world.surface.nearest(origin)
    limit = 2.0 * params.span
    if near is None or near.distance > limit:
        dist = float("inf") if near is None else near.distance
        raise InputError(f"{rig.name} is {dist:.2f} m from the nearest surface; move it within {limit:.2f} m "
                         "of the surface it should walk on")
    spider = Spider(params)
    state = start_state(world, spider, origin, forward, up_hint=up)
    if params.target is not None and not state.route_found:
        raise InputError(f"{rig.name} cannot reach its target {rig.arachnid.target.name} over the surface "
                         "(no route: is the target near a surface the spider can walk to?)")
    mapper = PoseMapper(spider.skeleton, np.array(rig.matrix_world, dtype=np.float64))
    return Prepared(rig.name, world, spider, state, mapper, key)
