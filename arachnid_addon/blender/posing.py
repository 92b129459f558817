"""Writing simulated frames onto a rig: live pose for the preview, keyframe channels for the bake.

A generated rig is posed through :class:`~..sim.pose.PoseMapper` (its own bone names and rotation modes);
an adopted rig through :class:`~..sim.rig_pose.AdoptedPoseMapper` (the user's bones in their own modes).
"""

from __future__ import annotations

import re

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


def _apply_adopted(rig, mapper: AdoptedPoseMapper, rec: FrameRecord) -> None:
    bones = rig.pose.bones
    for path, index, values in mapper.bake([rec]):
        name, prop = _CHANNEL.match(path).groups()
        pb = bones.get(name)
        if pb is not None:
            getattr(pb, prop)[index] = float(values[0])


def apply_pose(rig, mapper: PoseMapper | AdoptedPoseMapper, rec: FrameRecord) -> None:
    """Pose ``rig``'s bones (and its contact properties, if present) as in frame ``rec``."""
    if isinstance(mapper, AdoptedPoseMapper):
        _apply_adopted(rig, mapper, rec)
        for prop, value in zip(contact_props(mapper.skeleton.legs), rec.contact, strict=True):
            if prop in rig:
                rig[prop] = float(value)
        return
    loc, quats, eulers = mapper.channels(rec)
    bones, names = rig.pose.bones, mapper.bones
    root = bones.get("root")
    if root is not None:
        root.location = loc
    for name, q in zip(names.quat, quats, strict=True):
        pb = bones.get(name)
        if pb is not None:
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = q
    for name, e in zip(names.euler, eulers, strict=True):
        pb = bones.get(name)
        if pb is not None:
            pb.rotation_mode = names.rotation_modes[name]
            pb.rotation_euler = e
    for prop, value in zip(contact_props(mapper.skeleton.legs), rec.contact, strict=True):
        if prop in rig:
            rig[prop] = float(value)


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
