"""Baking the walk into keyframes, and clearing the bake.

Bad input is reported as a warning (shown in the status bar) and the operator returns {'CANCELLED'}: an
error report would raise in scripts instead of returning, and render-farm scripts check the result.
"""

from __future__ import annotations

import time

import bpy
import numpy as np
from bpy.props import IntProperty

from ..blender import adopted, keys, motion, posing, scene_io, session
from ..blender.scene_io import InputError
from ..sim.simulate import Simulation

#: Seconds spent in each phase of the last bake (for the benchmark and for profiling): ``prepare_s`` (reading
#: and checking the scene, building the surface and the start states), of which ``surface_s`` (reading the
#: surface meshes and building the World); ``simulate_s``; ``write_s`` (pose channels and keys), of which
#: ``channels_s`` (mapping records to pose channels); ``finish_s`` (the scene updated, the report); ``total_s``.
LAST_TIMING: dict[str, float] = {}


def _frame_range(op, scene) -> tuple[int, int]:
    start = op.frame_start if op.properties.is_property_set("frame_start") else scene.frame_start
    end = op.frame_end if op.properties.is_property_set("frame_end") else scene.frame_end
    if end < start:
        raise InputError(f"Empty frame range: end frame {end} is before start frame {start}")
    return start, end


def _prepare_all(op, context):
    """Validate everything and build the simulations; raises InputError before anything is changed.

    The scene is read as it is at the bake's first frame (a target moved by a constraint), whatever frame it is
    at now; it is put back at its frame afterwards. A surface that moves by itself is walked on in its own frame
    (as it is at the first frame) and the records carried onto it frame by frame before writing (``motion``).
    """
    rigs = scene_io.selected_spiders(context)
    start, end = _frame_range(op, context.scene)
    for rig in rigs:
        problem = keys.bake_conflict(rig) or scene_io.linked_problem(rig) or posing.rig_problem(rig)
        if problem:
            raise InputError(problem)
    # Where something the walk reads moves by itself, the first frame is evaluated even when the scene is at it
    # (keys set since the last frame change count); a static scene is read as it is.
    memo: dict = {}  # each surface's objects listed once for all the rigs on it
    moving = any(session.time_dependent(context.scene, context.view_layer, rig, memo) for rig in rigs)
    with scene_io.at_frame(context.scene, start, evaluate=moving):
        return rigs, start, end, _simulations(context, rigs, start, end)


def _simulations(context, rigs, start: int, end: int):
    scene, view_layer = context.scene, context.view_layer
    depsgraph = context.evaluated_depsgraph_get()
    memo: dict = {}  # each surface read once for all the rigs on it
    prepared = [session.prepare(scene, view_layer, depsgraph, rig, (start, end), memo) for rig in rigs]
    # Spiders the live preview walks on the same surfaces take part too (not written): spiders keep their
    # distance from each other, so the bake must see the same crowd as the preview did.
    batches = {session.batch_key(p.key) for p in prepared}
    baking = {rig.session_uid for rig in rigs}
    for other in scene.objects:
        if other.session_uid in baking or not scene_io.is_spider(other) or not other.arachnid.preview \
                or keys.is_baked(other):
            continue
        try:
            if session.batch_key(session.prepare_key(scene, view_layer, other, (start, end), memo)) in batches:
                ghost = session.prepare(scene, view_layer, depsgraph, other, (start, end), memo)
                ghost.write = False
                prepared.append(ghost)
        except InputError:
            continue  # a spider that cannot walk there is not part of the crowd
    fps = scene_io.scene_fps(scene)
    # Spiders on the same surface are simulated together (one IK batch for all their legs).
    groups: dict[tuple, list] = {}
    for p in prepared:
        groups.setdefault(session.batch_key(p.key), []).append(p)
    return [(group, Simulation(group[0].world, [p.spider for p in group], [p.start for p in group], fps))
            for group in groups.values()]


def _write(context, start: int, sims) -> int:
    """Write the simulated frames as keyframes; returns the number of rigs baked.

    Every rig is checked again before any is written (a modal bake leaves the UI live: a rig may have been
    deleted, renamed, given an action or edited meanwhile), so a refusal leaves every rig as it was.
    """
    objects = {obj.session_uid: obj for obj in context.scene.objects}
    jobs = []
    for group, sim in sims:
        for p, records in zip(group, sim.records, strict=True):
            if not p.write:
                continue
            rig = objects.get(p.rig_id)
            if rig is None:
                raise InputError(f"{p.rig_name} was deleted during the bake; nothing was written")
            problem = keys.bake_conflict(rig) or scene_io.linked_problem(rig) or posing.rig_problem(rig)
            if problem:
                raise InputError(f"{problem} (changed during the bake; nothing was written)")
            frames = np.arange(start, start + len(records), dtype=np.float64)
            t0 = time.perf_counter()
            channels = posing.bake_channels(p.mapper, records)
            LAST_TIMING["channels_s"] = LAST_TIMING.get("channels_s", 0.0) + time.perf_counter() - t0
            new_props = posing.contact_props(p.spider.skeleton.legs)
            checked = keys.check_bake(rig, channels, frames, new_props)
            jobs.append((rig, p, checked, new_props))
    for rig, p, checked, new_props in jobs:
        keys.write_bake(rig, checked, None, new_props=new_props)
        posing.set_rotation_modes(rig, p.mapper)  # a rig from an older version may have other modes
    return len(jobs)


def _object_keyed(scene, sims) -> list[str]:
    """A note per baked rig whose own object transform is keyed (it moves, and the walk with it)."""
    return [f"{rig.name}'s own location, rotation or scale is keyed: the walk moves with it and its feet slide; "
            "remove those keys for a walk planted on the surface"
            for rig in _baked_rigs(scene, sims) if scene_io.transform_fcurves(rig)]


def _baked_rigs(scene, sims) -> list:
    """The rigs a bake wrote, found by their datablock (renamed meanwhile or not)."""
    objects = {obj.session_uid: obj for obj in scene.objects}
    return [objects[p.rig_id] for group, _sim in sims for p in group if p.write and p.rig_id in objects]


def _capped_speeds(scene, sims) -> list[str]:
    """A note per baked rig whose Speed was above its species' top speed (and was walked at the top speed)."""
    notes = []
    for rig in _baked_rigs(scene, sims):
        _speed, top, capped = scene_io.speed_limit(rig)
        if capped:
            creature = scene_io.creature_name(rig)
            article = "an" if creature[:1].lower() in "aeiou" else "a"
            notes.append(f"{rig.name}'s speed {rig.arachnid.speed:.3g} m/s was capped at {top:.3g} m/s, "
                         f"the top speed of {article} {creature} of its size")
    return notes


def _fighting_constraints(scene, sims) -> list[str]:
    """A note per baked adopted rig with constraints on the bones the walk keys (left as they are)."""
    notes = []
    for group, _sim in sims:
        for p in group:
            creature = p.spider.params.creature
            rig = scene.objects.get(p.rig_name)
            if p.write and creature is not None and rig is not None:
                found = adopted.fighting_constraints(rig, creature)
                if found:
                    notes.append(f"{rig.name}: constraints override the baked keys of {', '.join(found)} "
                                 "(mute them to see the walk)")
    return notes


class ARACHNID_OT_bake(bpy.types.Operator):
    """Simulate the selected spiders over the frame range and bake their walk into keyframes"""

    bl_idname = "arachnid.bake"
    bl_label = "Bake Walk"
    bl_options = {"REGISTER", "UNDO"}

    frame_start: IntProperty(name="Start Frame", default=1, description="First frame of the bake "
                             "(default: the scene's start frame)")
    frame_end: IntProperty(name="End Frame", default=250, description="Last frame of the bake "
                           "(default: the scene's end frame)")

    _timer = None

    def execute(self, context):
        t_start = time.perf_counter()
        LAST_TIMING.clear()
        session.SURFACE_SECONDS[0] = 0.0
        try:
            _rigs, start, end, sims = _prepare_all(self, context)
        except InputError as exc:
            self.report({"WARNING"}, str(exc))
            return {"CANCELLED"}
        t0 = time.perf_counter()
        LAST_TIMING.update(prepare_s=t0 - t_start, surface_s=session.SURFACE_SECONDS[0])
        wm = context.window_manager
        total = end - start
        wm.progress_begin(0, max(total, 1))
        try:
            for f in range(total):
                for _group, sim in sims:
                    sim.advance()
                wm.progress_update(f + 1)
        finally:
            wm.progress_end()
        LAST_TIMING["simulate_s"] = time.perf_counter() - t0
        result = self._finish(context, start, end, sims, t0)
        LAST_TIMING["total_s"] = time.perf_counter() - t_start
        return result

    def _finish(self, context, start, end, sims, t0):
        t_carry = time.perf_counter()
        try:
            motion.carry_bake(context.scene, sims, start)  # walks on moving surfaces, frame by frame
            t_write = time.perf_counter()
            LAST_TIMING["carry_s"] = t_write - t_carry
            count = _write(context, start, sims)
        except ValueError as exc:
            self.report({"WARNING"}, str(exc))
            return {"CANCELLED"}
        t_finish = time.perf_counter()
        LAST_TIMING["write_s"] = t_finish - t_write
        context.scene.frame_set(context.scene.frame_current)
        message = (f"Baked {count} spider{'s' * (count != 1)} over frames {start}-{end} "
                   f"in {time.perf_counter() - t0:.1f} s")
        notes = (_capped_speeds(context.scene, sims) + _object_keyed(context.scene, sims)
                 + _fighting_constraints(context.scene, sims))
        self.report({"WARNING"} if notes else {"INFO"}, "; ".join([message, *notes]))
        LAST_TIMING["finish_s"] = time.perf_counter() - t_finish
        return {"FINISHED"}

    def invoke(self, context, event):
        if context.window is None:  # no window (background, scripts): bake in one go
            return self.execute(context)
        try:
            _rigs, self._start, self._end, self._sims = _prepare_all(self, context)
        except InputError as exc:
            self.report({"WARNING"}, str(exc))
            return {"CANCELLED"}
        self._frame = 0
        self._t0 = time.perf_counter()
        wm = context.window_manager
        wm.progress_begin(0, max(self._end - self._start, 1))
        self._timer = wm.event_timer_add(0.001, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        wm = context.window_manager
        if event.type == "ESC":
            self._stop(context)
            self.report({"WARNING"}, "Bake cancelled: nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        total = self._end - self._start
        budget = time.perf_counter() + 0.05  # stay responsive: simulate in slices of about 50 ms
        while self._frame < total and time.perf_counter() < budget:
            for _group, sim in self._sims:
                sim.advance()
            self._frame += 1
        wm.progress_update(self._frame)
        if context.workspace is not None:
            context.workspace.status_text_set(f"Arachnid: baking frame {self._start + self._frame} of "
                                              f"{self._end} (Esc to cancel)")
        if self._frame < total:
            return {"RUNNING_MODAL"}
        self._stop(context)
        return self._finish(context, self._start, self._end, self._sims, self._t0)

    def _stop(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)


class ARACHNID_OT_bake_clear(bpy.types.Operator):
    """Remove the baked walk of the selected spiders (only what Arachnid wrote)"""

    bl_idname = "arachnid.bake_clear"
    bl_label = "Clear Bake"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            rigs = scene_io.selected_spiders(context)
            for rig in rigs:
                anim = rig.animation_data
                if anim is not None and anim.use_tweak_mode:
                    raise InputError(f"'{rig.name}' is in NLA tweak mode; exit tweak mode before clearing")
                problem = scene_io.linked_problem(rig)
                if problem:
                    raise InputError(problem)
        except InputError as exc:
            self.report({"WARNING"}, str(exc))
            return {"CANCELLED"}
        cleared = 0
        for rig in rigs:
            if keys.clear_bake(rig):
                cleared += 1
                posing.reset_pose(rig)
        if not cleared:
            self.report({"WARNING"}, "No Arachnid bake on the selected spiders")
            return {"CANCELLED"}
        context.scene.frame_set(context.scene.frame_current)
        self.report({"INFO"}, f"Cleared the bake of {cleared} spider{'s' * (cleared != 1)}")
        return {"FINISHED"}


classes = (ARACHNID_OT_bake, ARACHNID_OT_bake_clear)
