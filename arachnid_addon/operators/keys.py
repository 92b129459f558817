# SPDX-License-Identifier: GPL-3.0-or-later
"""Write and remove the add-on's baked animation: one owned action per rig, keyed in bulk.

Blender 4.4 introduced layered actions (slots, layers, keyframe strips, channelbags) and 5.0 removed the
legacy ``Action.fcurves``; 4.2 only has the legacy API. The functions here detect which one the running
Blender offers and behave the same on both. Nothing here touches an action the add-on did not create: an
action is ours when it carries the custom property :data:`OWNER_KEY`.
"""

from __future__ import annotations

import re

import bpy
import numpy as np

OWNER_KEY = "arachnid_bake"
"""Custom property on actions the add-on created; its value is the rig object's name at bake time."""

ACTION_SUFFIX = "_ArachnidBake"
GROUP_OBJECT = "Object"
GROUP_CUSTOM = "Arachnid"

_POSE_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


def is_owned(action: bpy.types.Action | None) -> bool:
    """Whether ``action`` was created by the add-on (carries :data:`OWNER_KEY`)."""
    return action is not None and action.get(OWNER_KEY) is not None


def is_baked(obj: bpy.types.Object) -> bool:
    """Whether ``obj`` plays an Arachnid bake (its assigned action is owned by the add-on)."""
    anim = obj.animation_data
    return anim is not None and is_owned(anim.action)


def _uses_slots(action: bpy.types.Action) -> bool:
    """Whether this Blender has layered actions (4.4+); 4.2 keys into ``action.fcurves`` directly."""
    return hasattr(action, "slots") and hasattr(action, "layers")


def bake_conflict(obj: bpy.types.Object) -> str | None:
    """The reason a bake of ``obj`` would overwrite the user's animation, or None if baking is safe."""
    anim = obj.animation_data
    if anim is None:
        return None
    if anim.use_tweak_mode:
        return f"'{obj.name}' is in NLA tweak mode; exit tweak mode before baking or clearing the bake"
    if anim.action is not None and not is_owned(anim.action):
        return (f"'{obj.name}' already has the action '{anim.action.name}', which Arachnid did not create; "
                "unassign it (or push it down to the NLA) before baking")
    return None


def _group_for(data_path: str) -> str:
    """The fcurve group for a channel: the bone's name for pose bones, else "Arachnid" or "Object"."""
    match = _POSE_BONE_PATH.match(data_path)
    if match:
        return bpy.utils.unescape_identifier(match.group(1))
    return GROUP_CUSTOM if data_path.startswith("[") else GROUP_OBJECT


def _check_inputs(obj: bpy.types.Object, channels, frames) -> tuple[np.ndarray, list[tuple[str, int, np.ndarray]]]:
    """Validate everything before anything is created, so a bad call leaves the file untouched."""
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 1 or frames.size == 0:
        raise ValueError(f"frames must have shape (F,) with F >= 1, got {frames.shape}")
    if not np.all(np.isfinite(frames)) or np.any(np.diff(frames) <= 0.0):
        raise ValueError("frames must be finite and strictly increasing")
    if not channels:
        raise ValueError("no channels to bake")

    checked = []
    seen = set()
    for data_path, index, values in channels:
        values = np.asarray(values, dtype=np.float64)
        if values.shape != frames.shape:
            raise ValueError(f"channel {data_path}[{index}]: values have shape {values.shape}, "
                             f"frames have shape {frames.shape}")
        if not np.isfinite(values).all():
            raise ValueError(f"channel {data_path}[{index}]: values are not all finite")
        if (data_path, index) in seen:
            raise ValueError(f"channel {data_path}[{index}] is given twice")
        seen.add((data_path, index))
        try:
            target = obj.path_resolve(data_path)
        except ValueError:
            raise ValueError(f"'{obj.name}' has no property at data path {data_path!r}") from None
        length = len(target) if hasattr(target, "__len__") and not isinstance(target, str) else 1
        if not 0 <= index < length:
            raise ValueError(f"channel {data_path}[{index}]: index out of range (length {length})")
        checked.append((data_path, int(index), values))
    return frames, checked


def _new_fcurve_factory(action: bpy.types.Action, obj: bpy.types.Object):
    """A function ``(data_path, index, group) -> FCurve`` creating fcurves where this Blender keeps them.

    Returns it together with the slot for the object (None on 4.2).
    """
    if _uses_slots(action):
        slot = action.slots.new(id_type='OBJECT', name=obj.name)
        layer = action.layers.new("Layer")
        strip = layer.strips.new(type='KEYFRAME')
        channelbag = strip.channelbag(slot, ensure=True)

        def new(data_path, index, group):
            return channelbag.fcurves.new(data_path, index=index, group_name=group)

        return new, slot

    action.id_root = 'OBJECT'

    def new_legacy(data_path, index, group):
        return action.fcurves.new(data_path, index=index, action_group=group)

    return new_legacy, None


def _fill_fcurve(fcurve: bpy.types.FCurve, frames: np.ndarray, values: np.ndarray, linear: int) -> None:
    """Write all keys of one fcurve in bulk, with linear interpolation.

    A channel that holds one value throughout (as stored: float32) gets a single key at the first frame:
    it evaluates the same on every frame (an fcurve extrapolates its end keys flat), and about 40 % of a
    spider's channels are such (hinge axes, the chelicerae, the palps outside pauses).
    """
    stored = values.astype(np.float32)
    if (stored == stored[0]).all():
        frames, stored = frames[:1], stored[:1]
    count = frames.size
    points = fcurve.keyframe_points
    points.add(count)
    co = np.empty(2 * count, dtype=np.float32)
    co[0::2] = frames
    co[1::2] = stored
    points.foreach_set("co", co)
    try:
        points.foreach_set("interpolation", np.full(count, linear, dtype=np.int32))
    except (TypeError, RuntimeError):  # enum bulk access unsupported: fall back to one key at a time
        for point in points:
            point.interpolation = 'LINEAR'
    fcurve.update()


def write_bake(obj: bpy.types.Object, channels, frames, action_name: str | None = None) -> bpy.types.Action:
    """Key ``channels`` of ``obj`` at ``frames`` in a new action owned by the add-on and assign it.

    Parameters
    ----------
    obj : bpy.types.Object
        The object to animate (a rig armature object; its pose bones are keyed through ``pose.bones[...]``).
    channels : list of (str, int, numpy.ndarray)
        ``(data_path, index, values)`` per fcurve, data paths relative to ``obj`` (``"location"``,
        ``'pose.bones["L1"].rotation_quaternion'``, ``'["contact_L1"]'``); ``values`` has shape ``(F,)``.
        The properties must already exist on ``obj``.
    frames : numpy.ndarray
        Shape ``(F,)``, strictly increasing frame numbers (may be fractional).
    action_name : str, optional
        Name of the new action; default ``"<obj.name>_ArachnidBake"``.

    Returns
    -------
    bpy.types.Action
        The new action, assigned to ``obj`` (and on Blender 4.4+ to a slot for it). An earlier action owned
        by the add-on on ``obj`` is removed once nothing else uses it.

    Raises
    ------
    ValueError
        If ``obj`` has animation that is not the add-on's (see :func:`bake_conflict`) or the inputs are
        malformed; nothing is changed then.
    """
    conflict = bake_conflict(obj)
    if conflict:
        raise ValueError(conflict)
    frames, checked = _check_inputs(obj, channels, frames)
    name = action_name or f"{obj.name}{ACTION_SUFFIX}"
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value

    action = bpy.data.actions.new(name)
    try:
        action[OWNER_KEY] = obj.name
        new_fcurve, slot = _new_fcurve_factory(action, obj)
        for data_path, index, values in checked:
            _fill_fcurve(new_fcurve(data_path, index, _group_for(data_path)), frames, values, linear)
    except Exception:
        bpy.data.actions.remove(action)
        raise

    anim = obj.animation_data or obj.animation_data_create()
    old = anim.action
    anim.action = action
    if slot is not None:
        anim.action_slot = slot
    if old is not None and old != action and is_owned(old):
        _remove_if_unused(old)
    if action.name != name and name not in bpy.data.actions:
        action.name = name  # the old bake held the name until it was removed
    return action


def _remove_if_unused(action: bpy.types.Action) -> None:
    """Remove an owned action no other ID still uses (a linked duplicate of the rig may share it)."""
    if action.users == 0:
        bpy.data.actions.remove(action)


def clear_bake(obj: bpy.types.Object) -> bool:
    """Unassign and remove the add-on's action from ``obj``; returns whether there was one.

    A user's action is never touched. ``animation_data`` is cleared too when nothing is left in it (no
    action, drivers or NLA tracks).

    Raises
    ------
    ValueError
        If ``obj`` is in NLA tweak mode (the assigned action cannot be changed then).
    """
    anim = obj.animation_data
    if anim is None:
        return False
    if anim.use_tweak_mode:
        raise ValueError(f"'{obj.name}' is in NLA tweak mode; exit tweak mode before clearing the bake")
    action = anim.action
    if not is_owned(action):
        return False
    anim.action = None
    _remove_if_unused(action)
    if anim.action is None and not anim.drivers and not anim.nla_tracks:
        obj.animation_data_clear()
    return True
