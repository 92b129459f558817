"""Writing simulated frames onto a rig: live pose for the preview, keyframe channels for the bake."""

from __future__ import annotations

import numpy as np

from ..sim.pose import POSED_BONES, PoseMapper
from ..sim.skeleton import LEG_NAMES
from ..sim.spider import FrameRecord

CONTACT_PROPS = tuple(f"contact_{leg}" for leg in LEG_NAMES)


def apply_pose(rig, mapper: PoseMapper, rec: FrameRecord) -> None:
    """Pose ``rig``'s bones (and its contact properties, if present) as in frame ``rec``."""
    loc, quats = mapper.channels(rec)
    bones = rig.pose.bones
    root = bones.get("root")
    if root is not None:
        root.location = loc
    for name, q in zip(POSED_BONES, quats, strict=True):
        pb = bones.get(name)
        if pb is not None:
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = q
    for prop, value in zip(CONTACT_PROPS, rec.contact, strict=True):
        if prop in rig:
            rig[prop] = float(value)


def reset_pose(rig) -> None:
    """Put every bone driven by Arachnid back to its rest pose."""
    for name in POSED_BONES:
        pb = rig.pose.bones.get(name)
        if pb is not None:
            pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pb.location = (0.0, 0.0, 0.0)


def bake_channels(mapper: PoseMapper, records: list[FrameRecord]) -> list[tuple[str, int, np.ndarray]]:
    """Keyframe channels ``(data_path, index, values (F,))`` for the bones and contact properties."""
    locs, quats = mapper.bake(records)
    channels = [('pose.bones["root"].location', i, locs[:, i]) for i in range(3)]
    for b, name in enumerate(POSED_BONES):
        for i in range(4):
            channels.append((f'pose.bones["{name}"].rotation_quaternion', i, quats[:, b, i]))
    contact = np.array([r.contact for r in records], dtype=float)
    for k, prop in enumerate(CONTACT_PROPS):
        channels.append((f'["{prop}"]', 0, contact[:, k]))
    return channels
