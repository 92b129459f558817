"""Writing simulated frames onto a rig: live pose for the preview, keyframe channels for the bake."""

from __future__ import annotations

import numpy as np

from ..sim.pose import PoseMapper, RigBones, rig_bones
from ..sim.record import FrameRecord
from ..sim.skeleton import SPECIES, LegLayout, leg_layout


def contact_props(legs: LegLayout) -> tuple[str, ...]:
    """The custom properties that carry foot contact, one per leg: ``contact_L1`` ..."""
    return tuple(f"contact_{leg}" for leg in legs.names)


def legs_of(rig) -> LegLayout:
    """The legs of ``rig``'s species (no skeleton built)."""
    return leg_layout(len(SPECIES[rig.arachnid.species].leg_lengths))


def bones_of(rig) -> RigBones:
    """The bones the walk drives on ``rig``, from its species (no skeleton built)."""
    return rig_bones(legs_of(rig), SPECIES[rig.arachnid.species].segment_names)


def apply_pose(rig, mapper: PoseMapper, rec: FrameRecord) -> None:
    """Pose ``rig``'s bones (and its contact properties, if present) as in frame ``rec``."""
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


def set_rotation_modes(rig, bones: RigBones) -> None:
    """Give each driven pose bone the rotation mode its channels are written in."""
    for name, mode in bones.rotation_modes.items():
        pb = rig.pose.bones.get(name)
        if pb is not None and pb.rotation_mode != mode:
            pb.rotation_mode = mode


def reset_pose(rig) -> None:
    """Put every bone driven by Arachnid back to its rest pose."""
    for name in bones_of(rig).posed:
        pb = rig.pose.bones.get(name)
        if pb is not None:
            pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pb.rotation_euler = (0.0, 0.0, 0.0)
            pb.location = (0.0, 0.0, 0.0)


def bake_channels(mapper: PoseMapper, records: list[FrameRecord]) -> list[tuple[str, int, np.ndarray]]:
    """Keyframe channels ``(data_path, index, values (F,))`` for the bones and contact properties."""
    locs, quats, eulers = mapper.bake(records)
    channels = [('pose.bones["root"].location', i, locs[:, i]) for i in range(3)]
    for b, name in enumerate(mapper.bones.quat):
        for i in range(4):
            channels.append((f'pose.bones["{name}"].rotation_quaternion', i, quats[:, b, i]))
    for b, name in enumerate(mapper.bones.euler):
        for i in range(3):
            channels.append((f'pose.bones["{name}"].rotation_euler', i, eulers[:, b, i]))
    contact = np.array([r.contact for r in records], dtype=float)
    for k, prop in enumerate(contact_props(mapper.skeleton.legs)):
        channels.append((f'["{prop}"]', 0, contact[:, k]))
    return channels


def rig_problem(rig) -> str | None:
    """Why ``rig`` cannot be keyed: bones the walk drives are gone (the rig was edited), or a ``contact_*``
    property of the user's holds something that is not a number; else None."""
    bones = rig.pose.bones
    missing = [name for name in bones_of(rig).posed if bones.get(name) is None]
    if missing:
        shown = ", ".join(missing[:4]) + (f" and {len(missing) - 4} more" if len(missing) > 4 else "")
        return (f"{rig.name} lacks the bone{'s' * (len(missing) > 1)} {shown} that the walk drives; "
                "restore them (undo the edit) or add a new spider")
    for prop in contact_props(legs_of(rig)):
        if prop in rig and (isinstance(rig[prop], bool) or not isinstance(rig[prop], int | float)):
            return (f"{rig.name}'s custom property '{prop}' is not a number, so the bake cannot key foot "
                    "contact into it; rename or remove it")
    return None
