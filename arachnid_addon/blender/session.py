"""Setting up a simulation for spider rigs: the surface world (cached), the spider and its start state.

Shared by the bake operator and the live preview, so both start from exactly the same state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..sim.direct import CourseError
from ..sim.model import Spider, SpiderParams, SpiderState, start_state
from ..sim.pose import PoseMapper
from ..sim.rig_pose import AdoptedPoseMapper
from ..sim.world import World
from . import adopted, motion, scene_io
from .scene_io import InputError

#: Bumped whenever a surface object changes geometry or moves (see the handlers in ``handler``).
GEOMETRY_REVISION = [0]
_worlds: dict[tuple, World] = {}
_MAX_WORLDS = 4
#: Seconds spent reading surface meshes and building worlds since the bake operator last reset it.
SURFACE_SECONDS = [0.0]


class SurfaceKey(NamedTuple):
    """A fingerprint of a surface: the geometry revision, its objects' names and world transforms, and the
    frame it was read at when some of it moves or deforms by itself (None when nothing does)."""

    revision: int
    objects: tuple[tuple[str, tuple[float, ...]], ...]
    frame: int | None = None


@dataclass(frozen=True)
class SimKey:
    """Everything a simulation of one rig depends on (two equal keys give the same walk)."""

    surface: SurfaceKey
    params: SpiderParams
    placement: tuple[float, ...]  # the rig's world matrix, row by row, rounded
    fps: float
    frame_start: int


def batch_key(key: SimKey) -> tuple:
    """Rigs with equal batch keys are simulated together (one IK batch; they keep their distance from each
    other): the same surface and the same leg layout (a six-legged ant and a spider step apart)."""
    return key.surface, key.params.layout


def _rounded(matrix) -> tuple[float, ...]:
    return tuple(round(v, 7) for row in matrix for v in row)


def surface_key(objects, frame: int) -> SurfaceKey:
    """A fingerprint of the surface as read at ``frame``: its objects, their transforms, the geometry
    revision, and the frame when some object moves or deforms by itself."""
    moving = any(moves_by_itself(o) for o in objects)
    return SurfaceKey(GEOMETRY_REVISION[0], tuple((o.name, _rounded(o.matrix_world)) for o in objects),
                      frame if moving else None)


class _Surface:
    """One surface as the rigs sharing it see it at one moment: its objects, whether some of them move by
    themselves, and (on first use) its fingerprint's object entries."""

    __slots__ = ("objects", "moving", "_entries")

    def __init__(self, objects):
        self.objects = objects
        self.moving = any(moves_by_itself(o) for o in objects)
        self._entries = None

    def key(self, frame: int) -> SurfaceKey:
        """:func:`surface_key` of these objects at ``frame``."""
        if self._entries is None:
            self._entries = tuple((o.name, _rounded(o.matrix_world)) for o in self.objects)
        return SurfaceKey(GEOMETRY_REVISION[0], self._entries, frame if self.moving else None)


def _surface(scene, view_layer, rig, memo: dict | None) -> _Surface:
    """``rig``'s surface (raises InputError as :func:`scene_io.surface_objects`). ``memo``, a dict shared by
    calls made at one moment (one frame, nothing edited in between), reads a surface collection (or the
    scene's visible meshes) once for all the rigs that walk on it."""
    coll = rig.arachnid.surface
    tag = coll.session_uid if coll is not None else None
    found = memo.get(tag) if memo is not None else None
    if found is None:
        found = _Surface(scene_io.surface_objects(scene, view_layer, rig))
        if memo is not None:
            memo[tag] = found
    return found


def world_for(depsgraph, objects, frame: int) -> tuple[World, SurfaceKey]:
    """The simulation world of these surface objects as they are at ``frame`` (the scene is evaluated
    there), rebuilt only when their geometry changed."""
    key = surface_key(objects, frame)
    return _world(depsgraph, objects, key), key


def _world(depsgraph, objects, key: SurfaceKey, keep: bool = True) -> World:
    """The world of ``objects`` fingerprinted ``key`` (see :func:`world_for`); one read now is cached only with
    ``keep`` (False: the scene is not at the frame the key names, as under a render)."""
    world = _worlds.get(key)
    if world is None:
        t0 = time.perf_counter()
        verts, tris = scene_io.read_surface(depsgraph, objects)
        try:
            world = World.build(verts, tris)
        except ValueError as exc:
            raise InputError(f"Cannot walk on {', '.join(o.name for o in objects)}: {exc}") from exc
        finally:
            SURFACE_SECONDS[0] += time.perf_counter() - t0
        if not keep:
            return world
        if len(_worlds) >= _MAX_WORLDS:
            _worlds.pop(next(iter(_worlds)))
        _worlds[key] = world
    return world


def clear_worlds() -> None:
    _worlds.clear()
    SELF_UPDATING.clear()
    motion.clear()


#: Objects seen updated by two frame changes in a row with nobody editing them (deformed through a
#: dependency: a Displace driven by an animated empty, a Shrinkwrap onto a moving target): time-dependent.
SELF_UPDATING: set[str] = set()




def moves_by_itself(obj) -> bool:
    """Whether ``obj`` may move or deform over time with nobody editing it: keys, drivers, NLA, constraints,
    a parent that does, or time-dependent modifiers (a conservative guess)."""
    while obj is not None:
        if obj.name in SELF_UPDATING:
            return True
        anim = obj.animation_data
        if anim is not None and (anim.action is not None or len(anim.drivers) or len(anim.nla_tracks)):
            return True
        data_anim = getattr(obj.data, "animation_data", None) if obj.data is not None else None
        keys_anim = getattr(getattr(obj.data, "shape_keys", None), "animation_data", None)
        if data_anim is not None or keys_anim is not None or len(obj.constraints):
            return True
        if any(m.type in scene_io.TIME_MODIFIERS for m in getattr(obj, "modifiers", ())):
            return True
        obj = obj.parent
    return False


def time_dependent(scene, view_layer, rig, memo: dict | None = None) -> bool:
    """Whether what a walk of ``rig`` reads (its surface, its target and Look At object, its path and waypoints)
    may be elsewhere at the start frame than now: then the preview reads it at the start frame. A keyframed
    target or Look At object needs no jump (its path is sampled from its keys), but one moved by constraints,
    drivers or a bone does; the path and the waypoints are read once, so anything that moves them does.
    ``memo``: see :func:`_surface`."""
    try:
        if any(moves_by_itself(o) for o in scene_io.direction_objects(rig, scene)):
            return True
    except InputError:
        pass  # a bad path or waypoints collection: the preview reports it when it reads them
    for obj in (scene_io.live_target(rig, scene), scene_io.in_scene(rig.arachnid.look_at, scene)):
        while obj is not None:
            anim = obj.animation_data
            if len(obj.constraints) or obj.parent_type not in {"OBJECT"} and obj.parent is not None or (
                    anim is not None and (len(anim.drivers) or len(anim.nla_tracks))):
                return True
            obj = obj.parent
    try:
        return _surface(scene, view_layer, rig, memo).moving
    except InputError:
        return False


@dataclass
class Prepared:
    """A spider ready to simulate: its world, model, start state and pose mapping."""

    rig_name: str
    rig_id: int  # the rig's session_uid: it is found again even if renamed meanwhile (a modal bake)
    world: World
    spider: Spider
    start: SpiderState
    mapper: PoseMapper | AdoptedPoseMapper
    key: SimKey
    write: bool = True  # False for spiders that only take part in a bake (others keep their distance)
    motion: motion.SurfaceMotion | None = None  # a surface that moves by itself (see ``motion``), else None


def prepare_key(scene, view_layer, rig, frames: tuple[int, int] | None = None, memo: dict | None = None) -> SimKey:
    """What a simulation of ``rig`` depends on: settings (a keyframed target's path over ``frames``, the
    scene's range by default), surface, rig placement, frame rate, start frame.

    Cheap to compute (nothing is read from the meshes), so the preview can tell when its cache is stale.
    ``memo``: see :func:`_surface`.
    """
    return _key_and_surface(scene, view_layer, rig, frames, memo)[0]


def _key_and_surface(scene, view_layer, rig, frames=None, memo=None) -> tuple[SimKey, _Surface]:
    params = scene_io.spider_params(rig, scene, frames)
    surface = _surface(scene, view_layer, rig, memo)
    key = SimKey(surface.key(_start_frame(scene, frames)), params, _rounded(rig.matrix_world),
                 scene_io.scene_fps(scene), scene.frame_start)
    return key, surface


def _start_frame(scene, frames) -> int:
    """The frame a walk over ``frames`` (first, last; default the scene's range) starts at: it reads the
    scene there."""
    return frames[0] if frames is not None else scene.frame_start


def prepare(scene, view_layer, depsgraph, rig, frames: tuple[int, int] | None = None,
            memo: dict | None = None, provisional: bool = False) -> Prepared:
    """Validate ``rig``'s settings and surface and build its start state for a simulation of ``frames``
    (first, last; default the scene's range); raises InputError on bad input. ``memo``: see
    :func:`_surface`. ``provisional``: the scene could not be put at the start frame (a render is running):
    the surface read now is used but not cached under the start frame's fingerprint."""
    key, surface = _key_and_surface(scene, view_layer, rig, frames, memo)
    params = key.params
    world = _world(depsgraph, surface.objects, key.surface, keep=not provisional)
    moves = None
    if surface.moving:  # simulated in the surface's first-frame space, carried onto it frame by frame
        moves = motion.for_surface(scene, key.surface, surface.objects, world, depsgraph, SELF_UPDATING,
                                   keep=not provisional)
        first, last = frames if frames is not None else (scene.frame_start, scene.frame_end)
        params = motion.surface_frame_params(scene, moves, params, first, last)
    if params.creature is not None:
        origin, forward, up = adopted.start_pose(rig, params.creature)
    else:
        origin, forward, up = scene_io.rig_start(rig)
    near = world.surface.nearest(origin)
    limit = 2.0 * params.span
    if near is None or near.distance > limit:
        dist = float("inf") if near is None else near.distance
        raise InputError(f"{rig.name} is {dist:.2f} m from the nearest surface; move it within {limit:.2f} m "
                         "of the surface it should walk on")
    spider = Spider(params)
    try:
        state = start_state(world, spider, origin, forward, up_hint=up)
    except CourseError as exc:  # a path or waypoint that cannot be walked
        raise InputError(scene_io.course_problem(rig, exc)) from exc
    if params.target is not None and not state.route_found:
        raise InputError(f"{rig.name} cannot reach its target {rig.arachnid.target.name} over the surface "
                         "(no route: is the target near a surface the spider can walk to?)")
    if params.creature is not None:
        mapper = adopted.mapper_for(rig, spider)
    else:
        mapper = PoseMapper(spider.skeleton, np.array(rig.matrix_world, dtype=np.float64), rest=spider.rig_skeleton)
    return Prepared(rig.name, rig.session_uid, world, spider, state, mapper, key, motion=moves)
