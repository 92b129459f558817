"""Writing simulated frames onto a rig: live pose for the preview, keyframe channels for the bake.

A generated rig is posed through :class:`~..sim.pose.PoseMapper` (its own bone names and rotation modes);
an adopted rig through :class:`~..sim.rig_pose.AdoptedPoseMapper` (the user's bones in their own modes).
"""

from __future__ import annotations

import re
import weakref

import numpy as np

from ..sim.pose import PoseMapper, RigBones, rig_bones
from ..sim.record import FrameRecord
from ..sim.rig_pose import AdoptedPoseMapper
from ..sim.skeleton import SPECIES, LegLayout, leg_layout
from . import adopted


def contact_props(legs: LegLayout) -> tuple[str, ...]:
    """The custom properties that carry foot contact, one per leg: ``contact_L1`` ..."""
    return tuple(f"contact_{leg}" for leg in legs.names)


def legs_of(rig) -> LegLayout:
    """The legs of ``rig``: its species', or an adopted rig's leg list (no skeleton built)."""
    if adopted.is_adopted(rig):
        return leg_layout(max(len(rig.arachnid.legs) // 2, 1))
    return leg_layout(len(SPECIES[rig.arachnid.species].leg_lengths))


def bones_of(rig) -> RigBones:
    """The bones the walk drives on a generated ``rig``, from its species (no skeleton built)."""
    return rig_bones(legs_of(rig), SPECIES[rig.arachnid.species].segment_names)


def posed_bones(rig) -> tuple[str, ...]:
    """The bones the walk drives on ``rig``: a generated rig's, or an adopted rig's body bone and leg chains
    (as far as they can be found)."""
    if not adopted.is_adopted(rig):
        return bones_of(rig).posed
    names = [rig.arachnid.body_bone, *([rig.arachnid.abdomen_bone] if rig.arachnid.abdomen_bone else [])]
    for leg in rig.arachnid.legs:
        try:
            names += adopted.leg_chain(rig, leg)
        except ValueError:
            names += [leg.root_bone, leg.tip_bone]
    return tuple(names)


_CHANNEL = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.(\w+)$')

#: Pose-bone channels written in bulk, and their sizes.
_BULK = {"location": 3, "rotation_quaternion": 4, "rotation_euler": 3, "rotation_axis_angle": 4}
#: Blender's rotation modes as ``foreach_get`` reads them (the enum's values), by name.
_MODE_VALUES: dict[str, int] = {}


def _mode_value(mode: str) -> int:
    if not _MODE_VALUES:
        import bpy

        items = bpy.types.PoseBone.bl_rna.properties["rotation_mode"].enum_items
        _MODE_VALUES.update({item.identifier: item.value for item in items})
    return _MODE_VALUES[mode]


class _PosePlan:
    """Where one mapper's channels go among a rig's pose bones, for posing them in bulk: per pose property,
    the flat indices into ``pose.bones.foreach_get(prop)`` of each value the mapper writes, and the bones
    whose rotation mode must be set first (generated rigs). Built for one list of bone names (the rig's
    ``pose.bones.keys()``): a rig whose bones change gets a new plan."""

    def __init__(self, names: list[str], mapper):
        self.names = names
        self.index = index = {name: k for k, name in enumerate(names)}
        self.slots: dict[str, list[tuple[int, int]]] = {}  # prop -> [(value position, flat index)]
        self.modes: list[tuple[int, str, int]] = []  # (bone index, mode, mode value)
        if isinstance(mapper, AdoptedPoseMapper):
            self.kind = "adopted"
            self.paths: dict[tuple[str, int], tuple[str, int] | None] = {}
            return
        self.kind = "generated"
        bones = mapper.bones
        slots = self.slots
        root = index.get("root")
        if root is not None:
            slots["location"] = [(i, 3 * root + i) for i in range(3)]
        quat, euler = [], []
        for b, name in enumerate(bones.quat):
            k = index.get(name)
            if k is not None:
                quat += [(4 * b + i, 4 * k + i) for i in range(4)]
                self.modes.append((k, "QUATERNION", _mode_value("QUATERNION")))
        for b, name in enumerate(bones.euler):
            k = index.get(name)
            if k is not None:
                euler += [(3 * b + i, 3 * k + i) for i in range(3)]
                mode = bones.rotation_modes[name]
                self.modes.append((k, mode, _mode_value(mode)))
        slots["rotation_quaternion"], slots["rotation_euler"] = quat, euler
        self.mode_bones = np.array([k for k, _m, _v in self.modes], dtype=np.int64)
        self.mode_values = np.array([v for _k, _m, v in self.modes], dtype=np.int32)
        self.arrays = {prop: (np.array([v for v, _f in pairs], dtype=np.int64),
                              np.array([f for _v, f in pairs], dtype=np.int64)) for prop, pairs in slots.items()}

    def adopted_slot(self, path: str, index: int) -> tuple[str, int] | None:
        """(prop, flat index) of an adopted mapper's channel ``path``[``index``] (``"", bone index`` for a
        property not written in bulk), or None (no such bone)."""
        key = (path, index)
        if key not in self.paths:
            name, prop = _CHANNEL.match(path).groups()
            k = self.index.get(name)
            self.paths[key] = None if k is None else (prop, _BULK[prop] * k + index) if prop in _BULK else \
                ("", k)
        return self.paths[key]


#: mapper -> its latest plan (a mapper poses one rig; the plan goes with the mapper).
_plans: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _plan(rig, mapper) -> _PosePlan:
    """The bulk-posing plan of ``mapper`` on ``rig``'s current bones (rebuilt when their names change)."""
    names = rig.pose.bones.keys()
    plan = _plans.get(mapper)
    if plan is None or plan.names != names:
        plan = _plans[mapper] = _PosePlan(names, mapper)
    return plan


def _write_bulk(rig, values: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """Write pose properties in bulk: ``prop -> (flat indices, values)`` into ``pose.bones``; the other
    bones' values are read first and written back unchanged. Then the rig is tagged for re-evaluation, as
    setting a pose channel one at a time does."""
    bones = rig.pose.bones
    count = len(bones)
    for prop, (flat, vals) in values.items():
        if not len(flat):
            continue
        buf = np.empty(_BULK[prop] * count, dtype=np.float32)
        bones.foreach_get(prop, buf)
        buf[flat] = vals
        bones.foreach_set(prop, buf)
    rig.update_tag(refresh={"DATA"})


def _apply_adopted(rig, mapper: AdoptedPoseMapper, rec: FrameRecord) -> None:
    plan = _plan(rig, mapper)
    grouped: dict[str, tuple[list, list]] = {}
    for path, index, values in mapper.bake([rec]):
        slot = plan.adopted_slot(path, index)
        if slot is not None and not slot[0]:  # not a pose channel written in bulk: one value at a time
            getattr(rig.pose.bones[slot[1]], _CHANNEL.match(path).group(2))[index] = float(values[0])
        elif slot is not None:
            flat, vals = grouped.setdefault(slot[0], ([], []))
            flat.append(slot[1])
            vals.append(float(values[0]))
    _write_bulk(rig, {prop: (np.array(flat, dtype=np.int64), np.array(vals)) for prop, (flat, vals)
                      in grouped.items()})


def _set_contacts(rig, legs: LegLayout, contact) -> None:
    for prop, value in zip(contact_props(legs), contact, strict=True):
        if prop in rig:
            rig[prop] = float(value)


def apply_pose(rig, mapper: PoseMapper | AdoptedPoseMapper, rec: FrameRecord) -> None:
    """Pose ``rig``'s bones (and its contact properties, if present) as in frame ``rec``.

    The channels are written in bulk (one ``foreach_set`` per pose property for all bones); a generated
    rig's driven bones get the rotation mode their channels are in first, where they have another."""
    if isinstance(mapper, AdoptedPoseMapper):
        _apply_adopted(rig, mapper, rec)
        _set_contacts(rig, mapper.skeleton.legs, rec.contact)
        return
    plan = _plan(rig, mapper)
    bones = rig.pose.bones
    if plan.modes:
        modes = np.empty(len(bones), dtype=np.int32)
        bones.foreach_get("rotation_mode", modes)
        for i in np.flatnonzero(modes[plan.mode_bones] != plan.mode_values).tolist():
            k, mode, _value = plan.modes[i]
            bones[k].rotation_mode = mode
    loc, quats, eulers = mapper.channels(rec)
    flat = {"location": loc, "rotation_quaternion": quats.ravel(), "rotation_euler": eulers.ravel()}
    _write_bulk(rig, {prop: (plan.arrays[prop][1], flat[prop][plan.arrays[prop][0]]) for prop in plan.arrays})
    _set_contacts(rig, mapper.skeleton.legs, rec.contact)


def set_rotation_modes(rig, mapper: PoseMapper | AdoptedPoseMapper) -> None:
    """Give each driven pose bone of a generated rig the rotation mode its channels are written in (an
    adopted rig's bones keep the user's modes: their channels are written in them)."""
    if isinstance(mapper, AdoptedPoseMapper):
        return
    for name, mode in mapper.bones.rotation_modes.items():
        pb = rig.pose.bones.get(name)
        if pb is not None and pb.rotation_mode != mode:
            pb.rotation_mode = mode


def reset_pose(rig) -> None:
    """Put every bone driven by Arachnid back to its rest pose."""
    for name in posed_bones(rig):
        pb = rig.pose.bones.get(name)
        if pb is not None:
            pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pb.rotation_euler = (0.0, 0.0, 0.0)
            pb.rotation_axis_angle = (0.0, 0.0, 1.0, 0.0)
            pb.location = (0.0, 0.0, 0.0)


def bake_channels(mapper: PoseMapper, records: list[FrameRecord]) -> list[tuple[str, int, np.ndarray]]:
    """Keyframe channels ``(data_path, index, values (F,))`` for the bones and contact properties."""
    channels = mapper.bake(records) if isinstance(mapper, AdoptedPoseMapper) else _generated_channels(mapper, records)
    contact = np.array([r.contact for r in records], dtype=float)
    for k, prop in enumerate(contact_props(mapper.skeleton.legs)):
        channels.append((f'["{prop}"]', 0, contact[:, k]))
    return channels


def _generated_channels(mapper: PoseMapper, records: list[FrameRecord]) -> list[tuple[str, int, np.ndarray]]:
    locs, quats, eulers = mapper.bake(records)
    channels = [('pose.bones["root"].location', i, locs[:, i]) for i in range(3)]
    for b, name in enumerate(mapper.bones.quat):
        for i in range(4):
            channels.append((f'pose.bones["{name}"].rotation_quaternion', i, quats[:, b, i]))
    for b, name in enumerate(mapper.bones.euler):
        for i in range(3):
            channels.append((f'pose.bones["{name}"].rotation_euler', i, eulers[:, b, i]))
    return channels


def rig_problem(rig) -> str | None:
    """Why ``rig`` cannot be keyed: bones the walk drives are gone (the rig was edited), or a ``contact_*``
    property of the user's holds something that is not a number; else None."""
    bones = rig.pose.bones
    if adopted.is_adopted(rig):
        try:
            adopted.adoption_of(rig)
        except ValueError as exc:
            return f"{exc} (or press Detect in the sidebar to adopt the rig again)"
    missing = [name for name in posed_bones(rig) if bones.get(name) is None]
    if missing:
        shown = ", ".join(missing[:4]) + (f" and {len(missing) - 4} more" if len(missing) > 4 else "")
        return (f"{rig.name} lacks the bone{'s' * (len(missing) > 1)} {shown} that the walk drives; "
                "restore them (undo the edit) or add a new spider")
    for prop in contact_props(legs_of(rig)):
        if prop in rig and (isinstance(rig[prop], bool) or not isinstance(rig[prop], int | float)):
            return (f"{rig.name}'s custom property '{prop}' is not a number, so the bake cannot key foot "
                    "contact into it; rename or remove it")
    return None
