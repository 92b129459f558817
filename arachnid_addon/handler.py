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
from .sim.ik import IKSolver
from .sim.spider import record, step_spiders

_MAX_CACHED_FRAMES = 20000


class PreviewGroup:
    """Spiders on one surface, simulated together (they keep their distance from each other) and cached
    per frame (offset from the scene's start frame)."""

    def __init__(self, prepared: list[session.Prepared]):
        self.prepared = prepared
        self.keys = tuple(p.key for p in prepared)
        self.spiders = [p.spider for p in prepared]
        self.world = prepared[0].world
        self.dt = 1.0 / prepared[0].key[3]
        self.solver = IKSolver.concat([sp.solver for sp in self.spiders]) if len(prepared) > 1 else None
        self.states = {0: [p.start.copy() for p in prepared]}
        self.records = {0: [record(p.spider, p.start) for p in prepared]}

    def records_at(self, offset: int):
        """The frame records of every spider ``offset`` frames after the start (negative: the start)."""
        offset = max(0, min(offset, _MAX_CACHED_FRAMES))
        if offset in self.records:
            return self.records[offset]
        known = max(k for k in self.states if k <= offset)
        states = [st.copy() for st in self.states[known]]
        for k in range(known + 1, offset + 1):
            step_spiders(self.world, self.spiders, states, self.dt, solver=self.solver)
            self.states[k] = [st.copy() for st in states]
            self.records[k] = [record(sp, st) for sp, st in zip(self.spiders, states, strict=True)]
        return self.records[offset]


_groups: dict[tuple, tuple] = {}  # rig ids -> (their keys, PreviewGroup or None, ids of rigs in it)
#: The last problem per rig (shown in the panel instead of failing silently).
errors: dict[str, str] = {}


def _cache_id(rig) -> str:
    return rig.arachnid.rig_uid or rig.name


def live_groups(scene, view_layer, rigs) -> list[list[tuple]]:
    """The previewed rigs grouped by the surface they walk on: [[(rig, key), ...], ...], each group sorted
    by rig id. A rig whose settings or surface are bad is left out and its problem recorded."""
    groups: dict[tuple, list] = {}
    for rig in rigs:
        try:
            key = session.prepare_key(scene, view_layer, rig)
        except InputError as exc:
            errors[_cache_id(rig)] = str(exc)
            continue
        groups.setdefault(key[0], []).append((rig, key))
    return [sorted(members, key=lambda m: _cache_id(m[0])) for members in groups.values()]


def group_records(scene, view_layer, depsgraph, members, frame: int):
    """Frame records at ``frame`` for a group of (rig, key), from the cache (built or rebuilt as needed).

    ``depsgraph`` may be None (the frame-change handler gets none): it is then fetched only if the
    cache must be rebuilt.

    Returns [(rig, prepared, record)], without the rigs that could not be prepared (their problem is in
    ``errors``; the group stays cached as it is until some member's settings change).
    """
    gid = tuple(_cache_id(rig) for rig, _key in members)
    keys_now = tuple(key for _rig, key in members)
    cached = _groups.get(gid)
    if cached is None or cached[0] != keys_now:
        if depsgraph is None:  # evaluating it costs a scene update: only when the meshes must be read
            depsgraph = bpy.context.evaluated_depsgraph_get()
        prepared, kept = [], []
        for rig, _key in members:
            try:
                prepared.append(session.prepare(scene, view_layer, depsgraph, rig))
                kept.append(_cache_id(rig))
            except InputError as exc:
                errors[_cache_id(rig)] = str(exc)
        cached = (keys_now, PreviewGroup(prepared) if prepared else None, tuple(kept))
        _groups[gid] = cached
    _keys, group, kept = cached
    if group is None:
        return []
    rigs = {_cache_id(rig): rig for rig, _key in members}
    records = group.records_at(frame - scene.frame_start)
    return [(rigs[cid], p, rec) for cid, p, rec in zip(kept, group.prepared, records, strict=True)]


def clear_caches() -> None:
    _groups.clear()
    errors.clear()
    session.clear_worlds()


def previewed_rigs(scene) -> list:
    """Spider rigs of ``scene`` that the live preview drives: preview on and not baked."""
    return [obj for obj in scene.objects
            if scene_io.is_spider(obj) and obj.arachnid.preview and not keys.is_baked(obj)]


def pose_spiders(scene, depsgraph=None) -> None:
    """Pose every previewed, unbaked spider of ``scene`` at the current frame."""
    rigs = previewed_rigs(scene)
    if not rigs:
        return
    view_layer = bpy.context.view_layer if bpy.context.view_layer is not None else scene.view_layers[0]
    for members in live_groups(scene, view_layer, rigs):
        for rig, prepared, rec in group_records(scene, view_layer, depsgraph, members, scene.frame_current):
            errors.pop(_cache_id(rig), None)
            posing.apply_pose(rig, prepared.mapper, rec)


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
