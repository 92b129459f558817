# SPDX-License-Identifier: GPL-3.0-or-later
"""Write and remove the add-on's baked animation: one owned action per rig, keyed in bulk.

Blender 4.4 introduced layered actions (slots, layers, keyframe strips, channelbags) and 5.0 removed the
legacy ``Action.fcurves``; 4.2 only has the legacy API. The functions here detect which one the running
Blender offers and behave the same on both.

Nothing here touches what the add-on did not write. An action is the add-on's bake of an object only when
it carries the mark :data:`OWNER_KEY` *and* the object points to it through :data:`ACTION_KEY` (a copy of
the bake, made to edit it by hand, carries the mark but is not the one the object points to). Inside that
action only the channels listed in :data:`CHANNELS_KEY` are the add-on's: keys the user adds to it (Blender
puts keys on the rig object into its assigned action) survive a re-bake and a clear. Custom properties the
add-on created on the object are listed in :data:`MADE_PROPS_KEY`; only those are removed by a clear.
"""

from __future__ import annotations

import re

import bpy
import numpy as np

OWNER_KEY = "arachnid_bake"
"""Custom property on actions the add-on created; its value is the rig object's name at bake time."""
CHANNELS_KEY = "arachnid_channels"
"""Custom property on the add-on's action: the channels it wrote, one ``data_path<TAB>index`` per line."""
ACTION_KEY = "_arachnid_action"
"""Custom property on a baked object (hidden in the UI by its underscore): the action the add-on made for it.
Duplicating the object remaps it to the duplicate's copy of the action; copying the action does not."""
MADE_PROPS_KEY = "_arachnid_props"
TAKEN_KEY = "arachnid_taken"
"""Set on an action of the user's (keying only the rig's Arachnid settings) that a bake wrote into: Clear Bake
gives it back (its owner marks go), so a later bake treats it as the user's again."""
"""Custom property on a baked object: the names of the custom properties the add-on created, one per line."""

ACTION_SUFFIX = "_ArachnidBake"
GROUP_OBJECT = "Object"
GROUP_CUSTOM = "Arachnid"

_POSE_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


def is_owned(action: bpy.types.Action | None) -> bool:
    """Whether ``action`` carries the add-on's mark :data:`OWNER_KEY` (it, or the action it was copied from,
    was made by the add-on). Whether it is an object's bake is :func:`owns`."""
    return action is not None and action.get(OWNER_KEY) is not None


def owns(obj: bpy.types.Object, action: bpy.types.Action | None) -> bool:
    """Whether ``action`` is the one the add-on made for ``obj`` (not a copy of it, not another's)."""
    if not is_owned(action):
        return False
    pointer = obj.get(ACTION_KEY)
    if pointer is None:  # baked by version 0.1, which kept no pointer: its name was never a copy's
        return action.get(OWNER_KEY) == obj.name and action.name == f"{obj.name}{ACTION_SUFFIX}"
    return pointer == action


def sharers(obj: bpy.types.Object, action: bpy.types.Action) -> list[str]:
    """The other objects that play ``action`` or hold it as their bake (a linked duplicate, Alt+D)."""
    out = []
    for other in bpy.data.objects:
        if other == obj:
            continue
        anim = other.animation_data
        if (anim is not None and anim.action == action) or other.get(ACTION_KEY) == action:
            out.append(other.name)
    return sorted(out)


def _written(action: bpy.types.Action) -> list[tuple[str, int]]:
    """The channels the add-on wrote into ``action`` (its :data:`CHANNELS_KEY` list)."""
    text = action.get(CHANNELS_KEY)
    if not isinstance(text, str):
        return []
    out = []
    for line in text.splitlines():
        path, _tab, index = line.rpartition("\t")
        if path and index.isdigit():
            out.append((path, int(index)))
    return out


def is_baked(obj: bpy.types.Object) -> bool:
    """Whether ``obj`` plays an Arachnid bake (its assigned action is the add-on's, with channels in it)."""
    anim = obj.animation_data
    return anim is not None and owns(obj, anim.action) and bool(_written(anim.action))


def made_props(obj: bpy.types.Object) -> list[str]:
    """The custom properties of ``obj`` that the add-on created (see :data:`MADE_PROPS_KEY`)."""
    text = obj.get(MADE_PROPS_KEY)
    return [name for name in text.splitlines() if name] if isinstance(text, str) else []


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
    if anim.action is not None and not owns(obj, anim.action) and not settings_only(obj, anim.action):
        if is_owned(anim.action):
            return (f"'{obj.name}' plays the action '{anim.action.name}', a copy of an Arachnid bake (yours "
                    "to edit, so a bake will not replace it); unassign it (or push it down to the NLA) "
                    "before baking")
        return (f"'{obj.name}' already has the action '{anim.action.name}', which Arachnid did not create; "
                "unassign it (or push it down to the NLA) before baking")
    if anim.action is not None:
        others = sharers(obj, anim.action)
        if others:
            return (f"'{obj.name}' shares its bake '{anim.action.name}' with {', '.join(others)} (a linked "
                    "duplicate): baking would change theirs too. Make it single-user first (Object > Relations "
                    "> Make Single User > Object Animation)")
    return None


def settings_only(obj: bpy.types.Object, action: bpy.types.Action | None) -> bool:
    """Whether ``action`` (not the add-on's) only keys ``obj``'s Arachnid settings (a keyframed Speed): a
    bake takes it over and writes its channels beside those keys, which it never touches."""
    if action is None or is_owned(action) or action.users != 1 or action.use_fake_user:
        return False  # another object (or an NLA strip) uses it too: baking into it would change theirs
    if _uses_slots(action) and (len(action.slots) != 1 or len(action.layers) > 1):
        return False  # it animates something else too (the armature data, another object)
    fcurves = fcurves_of(obj, action)
    return fcurves is not None and len(fcurves) > 0 and all(fc.data_path.startswith("arachnid.") for fc in fcurves)


def _group_for(data_path: str) -> str:
    """The fcurve group for a channel: the bone's name for pose bones, else "Arachnid" or "Object"."""
    found = _groups.get(data_path)
    if found is None:
        if len(_groups) > 4096:
            _groups.clear()
        found = _groups[data_path] = _group_of(data_path)
    return found


_groups: dict[str, str] = {}


def _group_of(data_path: str) -> str:
    match = _POSE_BONE_PATH.match(data_path)
    if match:
        return bpy.utils.unescape_identifier(match.group(1))
    return GROUP_CUSTOM if data_path.startswith("[") else GROUP_OBJECT


def _check_inputs(obj: bpy.types.Object, channels, frames,
                  new_props=()) -> tuple[np.ndarray, list[tuple[str, int, np.ndarray]]]:
    """Validate everything before anything is created, so a bad call leaves the file untouched.

    ``new_props`` are custom properties that will be created before writing: their channels
    (``'["name"]'``, index 0) need not resolve yet.
    """
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 1 or frames.size == 0:
        raise ValueError(f"frames must have shape (F,) with F >= 1, got {frames.shape}")
    if not np.all(np.isfinite(frames)) or np.any(np.diff(frames) <= 0.0):
        raise ValueError("frames must be finite and strictly increasing")
    if not channels:
        raise ValueError("no channels to bake")

    pending = {f'["{name}"]' for name in new_props if name not in obj}
    checked = []
    seen = set()
    arrays = [np.asarray(values, dtype=np.float64) for _path, _index, values in channels]
    # Every channel at once when all are well formed (the usual case); else one by one, in order, so the
    # first bad channel is the one named.
    whole = all(a.shape == frames.shape for a in arrays) and bool(np.isfinite(np.stack(arrays)).all())
    lengths: dict[str, int] = {}  # data path -> its length (each path resolved once)
    for (data_path, index, _values), values in zip(channels, arrays, strict=True):
        if not whole:
            if values.shape != frames.shape:
                raise ValueError(f"channel {data_path}[{index}]: values have shape {values.shape}, "
                                 f"frames have shape {frames.shape}")
            if not np.isfinite(values).all():
                raise ValueError(f"channel {data_path}[{index}]: values are not all finite")
        if (data_path, index) in seen:
            raise ValueError(f"channel {data_path}[{index}] is given twice")
        seen.add((data_path, index))
        length = lengths.get(data_path)
        if length is None and data_path in pending:
            length = 1
        elif length is None:
            try:
                target = obj.path_resolve(data_path)
            except ValueError:
                raise ValueError(f"'{obj.name}' has no property at data path {data_path!r}") from None
            if isinstance(target, str):
                raise ValueError(f"'{obj.name}': the property at {data_path!r} is text and cannot be keyed")
            length = lengths[data_path] = len(target) if hasattr(target, "__len__") else 1
        if not 0 <= index < length:
            raise ValueError(f"channel {data_path}[{index}]: index out of range (length {length})")
        checked.append((data_path, int(index), values))
    return frames, checked


def fcurves_of(obj: bpy.types.Object, action: bpy.types.Action):
    """The fcurve collection of ``action`` that animates ``obj`` (its slot's channelbag on 4.4+), or None."""
    if not _uses_slots(action):
        return action.fcurves
    from bpy_extras import anim_utils

    anim = obj.animation_data
    slot = anim.action_slot if anim is not None and anim.action == action else None
    if slot is None:
        return None
    bag = anim_utils.action_get_channelbag_for_slot(action, slot)
    return bag.fcurves if bag is not None else None


def fcurve_signature(fc: bpy.types.FCurve) -> tuple:
    """Everything that decides an fcurve's values (its path, keys, handles, interpolation, extrapolation and
    how many modifiers it has), as a hashable value: caches of sampled curves key on it."""
    points = fc.keyframe_points
    data = np.empty((3, 2 * len(points)), dtype=np.float32)
    for row, attr in zip(data, ("co", "handle_left", "handle_right"), strict=True):
        points.foreach_get(attr, row)
    return (fc.data_path, fc.array_index, fc.extrapolation, len(fc.modifiers), data.tobytes(),
            tuple(p.interpolation for p in points))


def _new_fcurve_factory(action: bpy.types.Action, obj: bpy.types.Object):
    """A function ``(data_path, index, group) -> FCurve`` creating fcurves where this Blender keeps them,
    in a new action (with a slot for ``obj`` on 4.4+), or in ``obj``'s assigned ``action``.

    Returns it together with the slot for the object (None on 4.2, or when ``action`` is already assigned).
    """
    if not _uses_slots(action):
        action.id_root = 'OBJECT'

        def new_legacy(data_path, index, group):
            return action.fcurves.new(data_path, index=index, action_group=group)

        return new_legacy, None
    fcurves = fcurves_of(obj, action)
    slot = None
    if fcurves is None:
        slot = action.slots.new(id_type='OBJECT', name=obj.name)
        layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
        strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type='KEYFRAME')
        fcurves = strip.channelbag(slot, ensure=True).fcurves

    def new(data_path, index, group):
        return fcurves.new(data_path, index=index, group_name=group)

    return new, slot


def _key_arrays(frames: np.ndarray, checked) -> tuple[np.ndarray, np.ndarray]:
    """Every channel's keys as :func:`_fill_fcurve` writes them: (C, 2F) float32 rows ``frame, value, ...``
    and the number of keys of each (C,), from all channels at once.

    A channel that holds one value throughout (as stored: float32) gets a single key at the first frame:
    it evaluates the same on every frame (an fcurve extrapolates its end keys flat), and about 40 % of a
    spider's channels are such (hinge axes, the chelicerae, the palps outside pauses).
    """
    stored = np.stack([values for _path, _index, values in checked]).astype(np.float32)
    co = np.empty((len(stored), 2 * frames.size), dtype=np.float32)
    co[:, 0::2] = frames
    co[:, 1::2] = stored
    counts = np.where((stored == stored[:, :1]).all(axis=1), 1, frames.size)
    return co, counts


def _fill_fcurve(fcurve: bpy.types.FCurve, co: np.ndarray, count: int, linear: np.ndarray) -> None:
    """Write the first ``count`` keys of ``co`` (a row of :func:`_key_arrays`) into a new fcurve in bulk,
    with linear interpolation (``linear``: LINEAR's enum value, at least ``count`` of them)."""
    points = fcurve.keyframe_points
    points.add(count)
    points.foreach_set("co", co[:2 * count])
    try:
        points.foreach_set("interpolation", linear[:count])
    except (TypeError, RuntimeError):  # enum bulk access unsupported: fall back to one key at a time
        for point in points:
            point.interpolation = 'LINEAR'
    fcurve.update()


def _remove_channels(fcurves, channels) -> None:
    """Remove the fcurves of ``channels`` [(data_path, index)] from ``fcurves`` (missing ones are skipped)."""
    for data_path, index in channels:
        fcurve = fcurves.find(data_path, index=index)
        if fcurve is not None:
            fcurves.remove(fcurve)


class CheckedBake:
    """Channels and frames :func:`check_bake` accepted for one object: :func:`write_bake` takes them as they
    are (``channels``) instead of checking them again."""

    __slots__ = ("obj", "frames", "channels", "new_props")

    def __init__(self, obj, frames, channels, new_props):
        self.obj, self.frames, self.channels, self.new_props = obj, frames, channels, tuple(new_props)


def check_bake(obj: bpy.types.Object, channels, frames, new_props=()) -> CheckedBake:
    """Raises ValueError when :func:`write_bake` with these arguments would refuse; changes nothing.
    Returns the checked inputs, for :func:`write_bake` (as ``channels``, with ``frames`` None)."""
    conflict = bake_conflict(obj)
    if conflict:
        raise ValueError(conflict)
    frames, checked = _check_inputs(obj, channels, frames, new_props)
    return CheckedBake(obj, frames, checked, new_props)


def write_bake(obj: bpy.types.Object, channels, frames, action_name: str | None = None,
               new_props=()) -> bpy.types.Action:
    """Key ``channels`` of ``obj`` at ``frames`` in the action the add-on owns for ``obj`` and assign it.

    Parameters
    ----------
    obj : bpy.types.Object
        The object to animate (a rig armature object; its pose bones are keyed through ``pose.bones[...]``).
    channels : list of (str, int, numpy.ndarray), or CheckedBake
        ``(data_path, index, values)`` per fcurve, data paths relative to ``obj`` (``"location"``,
        ``'pose.bones["L1"].rotation_quaternion'``, ``'["contact_L1"]'``); ``values`` has shape ``(F,)``.
        The properties must exist on ``obj``, or be named in ``new_props``. Or what :func:`check_bake`
        returned for ``obj`` just before (nothing changed in between), with ``frames`` None and the same
        ``new_props``: written without checking the channels again.
    frames : numpy.ndarray
        Shape ``(F,)``, strictly increasing frame numbers (may be fractional).
    action_name : str, optional
        Name of a new action; default ``"<obj.name>_ArachnidBake"``.
    new_props : iterable of str
        Float custom properties to create on ``obj`` (after validation) where missing; the ones created are
        recorded as the add-on's (:func:`made_props`), and removed again if writing fails.

    Returns
    -------
    bpy.types.Action
        The action, assigned to ``obj`` (and on Blender 4.4+ to a slot for it). Re-baking writes into the
        add-on's own action again: the channels the earlier bake wrote are replaced, every other channel in
        it (keys the user added) is kept.

    Raises
    ------
    ValueError
        If ``obj`` has animation that is not the add-on's (see :func:`bake_conflict`) or the inputs are
        malformed; nothing is changed then.
    """
    conflict = bake_conflict(obj)
    if conflict:
        raise ValueError(conflict)
    if isinstance(channels, CheckedBake):
        if channels.obj != obj or frames is not None or channels.new_props != tuple(new_props):
            raise ValueError("write_bake: checked channels are for another object or other properties")
        frames, checked = channels.frames, channels.channels
    else:
        frames, checked = _check_inputs(obj, channels, frames, new_props)
    linear = np.full(frames.size, bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value,
                     dtype=np.int32)
    anim = obj.animation_data
    taken = anim is not None and settings_only(obj, anim.action)  # the user's keyed settings: bake beside them
    action = anim.action if anim is not None and (owns(obj, anim.action) or taken) else None
    created = action is None
    made = [name for name in dict.fromkeys(new_props) if name not in obj]
    for name in made:
        obj[name] = 0.0
    slot = None
    try:
        if created:
            action = bpy.data.actions.new(action_name or f"{obj.name}{ACTION_SUFFIX}")
            action[OWNER_KEY] = obj.name
        else:
            # Everything was validated: the old bake's channels go, the user's stay.
            fcurves = fcurves_of(obj, action)
            if fcurves is not None:
                _remove_channels(fcurves, _written(action) + [(path, index) for path, index, _v in checked])
        new_fcurve, slot = _new_fcurve_factory(action, obj)
        co, counts = _key_arrays(frames, checked)
        for (data_path, index, _values), row, count in zip(checked, co, counts.tolist(), strict=True):
            _fill_fcurve(new_fcurve(data_path, index, _group_for(data_path)), row, count, linear)
        action[CHANNELS_KEY] = "\n".join(f"{path}\t{index}" for path, index, _v in checked)
    except Exception:
        if created:
            bpy.data.actions.remove(action)
        for name in made:
            del obj[name]
        raise

    if taken:
        action[OWNER_KEY] = obj.name
        action[TAKEN_KEY] = 1
        obj[ACTION_KEY] = action
        # Channels added to an assigned action (custom properties created just now among them) are not
        # evaluated until the action is assigned again: Blender rebuilds its animation relations then.
        identifier = anim.action_slot.identifier if _uses_slots(action) and anim.action_slot is not None else None
        anim.action = None
        anim.action = action
        if identifier is not None and anim.action_slot is None:
            anim.action_slot = action.slots.get(identifier)
    if created:
        anim = obj.animation_data or obj.animation_data_create()
        anim.action = action
        if slot is not None and anim.action_slot is None:
            anim.action_slot = action.slots[-1]  # the slot just made (a fresh reference: see below)
        obj[ACTION_KEY] = action
    if made:
        obj[MADE_PROPS_KEY] = "\n".join(dict.fromkeys(made_props(obj) + made))
    return action


def _remove_if_unused(action: bpy.types.Action) -> None:
    """Remove an owned action no other ID still uses (a linked duplicate of the rig may share it)."""
    if action.users == 0:
        bpy.data.actions.remove(action)


def clear_bake(obj: bpy.types.Object) -> bool:
    """Remove what the add-on wrote on ``obj``: its channels, and the custom properties it created; returns
    whether there was a bake.

    The user's channels in the add-on's action stay (the action stays assigned while any are left); an action
    the add-on did not make for ``obj`` is never touched, and one shared with other objects (a linked
    duplicate) is only unassigned from ``obj``. ``animation_data`` is cleared too when nothing is
    left in it (no action, drivers or NLA tracks).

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
    if not owns(obj, action) or not _written(action):
        return False
    if sharers(obj, action):
        # A linked duplicate's bake is the other rigs' too: this rig only stops playing it.
        anim.action = None
        del obj[ACTION_KEY]
        if not anim.drivers and not anim.nla_tracks:
            obj.animation_data_clear()
        return True
    fcurves = fcurves_of(obj, action)
    if fcurves is not None:
        _remove_channels(fcurves, _written(action))
    action[CHANNELS_KEY] = ""
    for name in made_props(obj):
        if name in obj:
            del obj[name]
    if MADE_PROPS_KEY in obj:
        del obj[MADE_PROPS_KEY]
    if action.get(TAKEN_KEY) is not None:  # the user's action (their keyed settings): theirs again
        for key in (TAKEN_KEY, OWNER_KEY, CHANNELS_KEY):
            del action[key]
        if ACTION_KEY in obj:
            del obj[ACTION_KEY]
        return True
    if fcurves is None or len(fcurves) == 0:
        anim.action = None
        if ACTION_KEY in obj:
            del obj[ACTION_KEY]
        _remove_if_unused(action)
        if anim.action is None and not anim.drivers and not anim.nla_tracks:
            obj.animation_data_clear()
    return True
