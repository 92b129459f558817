"""The live preview: simulates and poses the previewed spiders at the scene's current frame.

Frame N always looks the same however the timeline got there (playing, jumping, scrubbing back): states
are kept at checkpoints from the scene's start frame and recomputed only when something the simulation
depends on changes (settings, surface geometry, rig placement, frame rate, start frame). The scene is read
as it is at the start frame, as the bake reads it; on a surface that moves by itself the cached frames are in
the surface's own frame and each is carried onto the surface as the current frame evaluates it (``motion``).
Memory is bounded: a checkpoint every ``CHECKPOINT_EVERY`` frames, at most ``MAX_RECORDS`` frame records per
group, and only live groups kept.
"""

from __future__ import annotations

import contextlib
import uuid
from collections import OrderedDict

import bpy

from ..sim.simulate import Simulation
from . import keys, motion, posing, scene_io, session
from .scene_io import InputError

_MAX_CACHED_FRAMES = 20000
CHECKPOINT_EVERY = 32
"""Frames between the states the preview keeps (a state in between is recomputed from the one before)."""
MAX_RECORDS = 2048
"""Frame records kept per group (least recently used go first)."""


class PreviewGroup:
    """Spiders on one surface, simulated together (they keep their distance from each other) by one
    :class:`Simulation`, with states at checkpoints (offsets from the scene's start frame that are
    multiples of ``CHECKPOINT_EVERY``), the latest state, and a bounded cache of frame records."""

    def __init__(self, prepared: list[session.Prepared]):
        self.prepared = prepared
        self.sim = Simulation(prepared[0].world, [p.spider for p in prepared], [p.start for p in prepared],
                              prepared[0].key.fps, keep=False)
        self.checkpoints = {0: [st.copy() for st in self.sim.states]}
        self.offset = 0  # the frame offset the simulation's states are at
        self.records: OrderedDict[int, list] = OrderedDict({0: self.sim.latest})

    def records_at(self, offset: int):
        """The frame records of every spider ``offset`` frames after the start (negative: the start)."""
        offset = max(0, min(offset, _MAX_CACHED_FRAMES))
        found = self.records.get(offset)
        if found is not None:
            self.records.move_to_end(offset)
            return found
        sim = self.sim
        if self.offset > offset:
            self.offset = max(k for k in self.checkpoints if k <= offset)
            sim.restore(self.checkpoints[self.offset])
        recs = sim.latest
        while self.offset < offset:
            recs = sim.advance()
            self.offset += 1
            if self.offset % CHECKPOINT_EVERY == 0 and self.offset not in self.checkpoints:
                self.checkpoints[self.offset] = [st.copy() for st in sim.states]
        self.records[offset] = recs
        while len(self.records) > MAX_RECORDS:
            self.records.popitem(last=False)
        return recs


_groups: dict[tuple, tuple] = {}  # rig ids -> (their keys, PreviewGroup or None, ids of rigs in it)
#: The last problem per rig (shown in the panel instead of failing silently).
errors: dict[str, str] = {}


def cache_id(rig) -> int:
    """The preview's key for ``rig``: its datablock's id in this Blender session (a duplicate has its own)."""
    return rig.session_uid


def unique_uids(scene) -> None:
    """Every spider rig keeps its own ``rig_uid``: a duplicate (Shift+D copies the setting) gets a new one."""
    seen = {}
    for obj in sorted((o for o in scene.objects if scene_io.is_spider(o)), key=lambda o: o.session_uid):
        uid = obj.arachnid.rig_uid
        if not uid or uid in seen:
            obj.arachnid.rig_uid = uuid.uuid4().hex
        seen[obj.arachnid.rig_uid] = obj


def live_groups(scene, view_layer, rigs, memo: dict | None = None) -> list[list[tuple]]:
    """The previewed rigs grouped by the surface they walk on: [[(rig, key), ...], ...], each group sorted
    by rig id. A rig whose settings or surface are bad is left out and its problem recorded. ``memo``: a
    dict shared by the calls of one moment (see ``session._surface``)."""
    memo = {} if memo is None else memo
    groups: dict[tuple, list] = {}
    for rig in rigs:
        try:
            key = session.prepare_key(scene, view_layer, rig, memo=memo)
        except InputError as exc:
            errors[cache_id(rig)] = str(exc)
            continue
        groups.setdefault(session.batch_key(key), []).append((rig, key))
    return [sorted(members, key=lambda m: cache_id(m[0])) for members in groups.values()]


def _group(scene, view_layer, depsgraph, members, provisional: bool = False) -> tuple:
    """The cache entry (keys, PreviewGroup or None, ids of the rigs in it, provisional) of a group of
    (rig, key), built or rebuilt when some member's key changed. Reads the scene: called at the start frame.

    ``provisional``: the scene could not be read at the start frame (a render is running and what the walk
    reads moves over time): an entry built now is rebuilt at the next frame change outside the render.

    ``depsgraph`` may be None (the frame-change handler gets none): it is then fetched only if the
    cache must be rebuilt. Rigs that cannot be prepared are left out (their problem is in ``errors``; the
    group stays cached as it is until some member's key changes).
    """
    gid = tuple(cache_id(rig) for rig, _key in members)
    keys_now = tuple(key for _rig, key in members)
    cached = _groups.get(gid)
    if cached is None or cached[0] != keys_now or (cached[3] and not provisional):
        if depsgraph is None:  # evaluating it costs a scene update: only when the meshes must be read
            depsgraph = bpy.context.evaluated_depsgraph_get()
        prepared, kept = [], []
        for rig, _key in members:
            try:
                prepared.append(session.prepare(scene, view_layer, depsgraph, rig, provisional=provisional))
                kept.append(cache_id(rig))
            except InputError as exc:
                errors[cache_id(rig)] = str(exc)
        cached = (keys_now, PreviewGroup(prepared) if prepared else None, tuple(kept), provisional)
        _groups[gid] = cached
    return cached


def _records(scene, members, cached) -> list[tuple]:
    """[(rig, prepared, record)] at the current frame for a group's cache entry (see :func:`_group`)."""
    _keys, group, kept, _provisional = cached
    if group is None:
        return []
    rigs = {cache_id(rig): rig for rig, _key in members}
    records = group.records_at(scene.frame_current - scene.frame_start)
    return [(rigs[cid], p, rec) for cid, p, rec in zip(kept, group.prepared, records, strict=True)]


def clear_caches() -> None:
    rendering[0] = False
    _groups.clear()
    errors.clear()
    session.clear_worlds()


def previewed_rigs(scene) -> list:
    """Spider rigs of ``scene`` that the live preview drives: preview on and not baked."""
    return [obj for obj in scene.objects
            if scene_io.is_spider(obj) and obj.arachnid.preview and not keys.is_baked(obj)]


rendering = [False]  # between render_init and render_complete/cancel (set by the handlers)
_busy = [False]  # inside pose_spiders (its frame jumps to the start frame call the handlers again)


def busy() -> bool:
    """Whether the preview is posing spiders right now (its jumps to the start frame re-enter the handlers)."""
    return _busy[0]


@contextlib.contextmanager
def held():
    """No posing inside the block: frames visited to read a moving surface (``motion``) leave the spiders be."""
    was = _busy[0]
    _busy[0] = True
    try:
        yield
    finally:
        _busy[0] = was


def _evaluated(depsgraph, jumped: bool):
    """What reads a deforming surface at the current frame (see ``motion.SurfaceMotion.now``): after a jump to
    the start frame and back, the context's depsgraph (evaluated there already); else the handler's, or None
    (under a render: fetching the context's would evaluate the scene and renew every cache)."""
    return bpy.context.evaluated_depsgraph_get if jumped else depsgraph


def pose_spiders(scene, depsgraph=None) -> None:
    """Pose every previewed, unbaked spider of ``scene`` at the current frame."""
    if _busy[0]:
        return
    rigs = previewed_rigs(scene)
    if not rigs:
        return
    _busy[0] = True
    try:
        view_layer = bpy.context.view_layer if bpy.context.view_layer is not None else scene.view_layers[0]
        # Read the scene as the bake does, at the start frame; jump there only when something the walk
        # reads moves over time (and never while rendering).
        memo: dict = {}  # each surface read once for all the rigs on it (until the frame changes)
        moving = any(session.time_dependent(scene, view_layer, rig, memo) for rig in rigs)
        in_render = rendering[0] or bpy.app.is_job_running("RENDER")
        jump = moving and not in_render
        with scene_io.at_frame(scene, scene.frame_start, evaluate=True) if jump else contextlib.nullcontext():
            if jump:
                depsgraph = None  # the frame changed under it
                memo = {}
            groups = [(members, _group(scene, view_layer, depsgraph, members, provisional=moving and in_render))
                      for members in live_groups(scene, view_layer, rigs, memo)]
        live = {tuple(cache_id(rig) for rig, _key in members) for members, _cached in groups}
        for gid in [g for g in _groups if g not in live]:
            del _groups[gid]  # rigs regrouped, deleted or baked: their cache goes
        surfaces: dict = {}  # a moving surface read once, at this frame (the jump above evaluated it again)
        for members, cached in groups:
            for rig, prepared, rec in _records(scene, members, cached):
                try:
                    rec = motion.carried(prepared, rec, scene, _evaluated(depsgraph, jump), surfaces)
                except InputError as exc:
                    errors[cache_id(rig)] = str(exc)
                    continue
                errors.pop(cache_id(rig), None)
                posing.apply_pose(rig, prepared.mapper, rec)
    finally:
        _busy[0] = False
