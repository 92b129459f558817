"""The live preview: a persistent frame-change handler that simulates and poses spiders as time moves.

Frame N always looks the same however the timeline got there (playing, jumping, scrubbing back): states
are cached per frame from the scene's start frame and recomputed only when something the simulation
depends on changes (settings, surface geometry, rig placement, frame rate, start frame).
"""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from .operators import keys, posing, scene_io, session
from .operators.scene_io import InputError
from .sim.spider import record, step

_MAX_CACHED_FRAMES = 20000


class PreviewCache:
    """One rig's simulation, cached per frame (offset from the scene's start frame)."""

    def __init__(self, prepared: session.Prepared):
        self.prepared = prepared
        self.states = {0: prepared.start.copy()}
        self.records = {0: record(prepared.spider, prepared.start)}

    def record_at(self, offset: int):
        """The frame record ``offset`` frames after the start (negative offsets: the start pose)."""
        offset = max(0, min(offset, _MAX_CACHED_FRAMES))
        if offset in self.records:
            return self.records[offset]
        known = max(k for k in self.states if k <= offset)
        state = self.states[known].copy()
        p = self.prepared
        dt = 1.0 / p.key[3]
        for k in range(known + 1, offset + 1):
            step(p.world, p.spider, state, dt)
            self.states[k] = state.copy()
            self.records[k] = record(p.spider, state)
        return self.records[offset]


_caches: dict[str, PreviewCache] = {}
#: The last problem per rig (shown in the panel instead of failing silently).
errors: dict[str, str] = {}


def _cache_id(rig) -> str:
    return rig.arachnid.rig_uid or rig.name


def preview_record(scene, view_layer, depsgraph, rig, frame: int):
    """The simulated frame record of ``rig`` at ``frame``, from the cache (built or rebuilt as needed)."""
    cid = _cache_id(rig)
    key = session.prepare_key(scene, view_layer, rig)
    cache = _caches.get(cid)
    if cache is None or cache.prepared.key != key:
        cache = PreviewCache(session.prepare(scene, view_layer, depsgraph, rig))
        _caches[cid] = cache
    return cache.prepared, cache.record_at(frame - scene.frame_start)


def clear_caches() -> None:
    _caches.clear()
    errors.clear()
    session.clear_worlds()


def pose_spiders(scene, depsgraph=None) -> None:
    """Pose every previewed, unbaked spider of ``scene`` at the current frame."""
    view_layer = bpy.context.view_layer if bpy.context.view_layer is not None else scene.view_layers[0]
    if depsgraph is None:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    for obj in scene.objects:
        if not scene_io.is_spider(obj) or not obj.arachnid.preview or keys.is_baked(obj):
            continue
        try:
            prepared, rec = preview_record(scene, view_layer, depsgraph, obj, scene.frame_current)
        except InputError as exc:
            errors[_cache_id(obj)] = str(exc)
            continue
        errors.pop(_cache_id(obj), None)
        posing.apply_pose(obj, prepared.mapper, rec)


@persistent
def arachnid_frame_change(scene, depsgraph=None):
    pose_spiders(scene, depsgraph)


@persistent
def arachnid_depsgraph_update(scene, depsgraph):
    for update in depsgraph.updates:
        obj = getattr(update.id, "original", update.id)
        if isinstance(obj, bpy.types.Object) and obj.type == "MESH" and scene_io.spider_of(obj) is None \
                and (update.is_updated_geometry or update.is_updated_transform):
            session.GEOMETRY_REVISION[0] += 1
            return


@persistent
def arachnid_load_post(*_args):
    clear_caches()


_HANDLERS = (
    (bpy.app.handlers.frame_change_pre, arachnid_frame_change),
    (bpy.app.handlers.depsgraph_update_post, arachnid_depsgraph_update),
    (bpy.app.handlers.load_post, arachnid_load_post),
)


def _remove_ours(handler_list, name: str) -> None:
    for fn in [f for f in handler_list if getattr(f, "__name__", "") == name]:
        handler_list.remove(fn)


def register() -> None:
    for handler_list, fn in _HANDLERS:
        _remove_ours(handler_list, fn.__name__)  # never twice, even after a reload
        handler_list.append(fn)


def unregister() -> None:
    for handler_list, fn in _HANDLERS:
        _remove_ours(handler_list, fn.__name__)
    clear_caches()
