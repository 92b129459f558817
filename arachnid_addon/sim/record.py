"""What one simulated frame of a spider looks like: the record the pose writer, the bake and the
measurements read."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .skeleton import Skeleton, abdomen_rotation, leg_fk

if TYPE_CHECKING:
    from .model import Spider, SpiderState


class FrameRecord:
    """What one frame of a spider looks like, world space: enough to pose a rig or measure a walk.

    origin (3,), frame (3, 3), angles (L, B + 2) radians, abdomen_pitch and abdomen_sway radians (the
    abdomen's bend and sway about the pedicel, :func:`.skeleton.abdomen_rotation`), palps (2, 2) radians and
    contact (L,) bool are stored; the world-space body centre, body points (P, 3) and leg joints
    (L, B + 1, 3) are computed on first use (the bake does not need them, the measurements do).
    """

    __slots__ = ("skeleton", "origin", "frame", "angles", "abdomen_pitch", "palps", "contact", "abdomen_sway",
                 "_joints", "_points")

    def __init__(self, skeleton: Skeleton, origin, frame, angles, abdomen_pitch, palps, contact,
                 abdomen_sway: float = 0.0):
        self.skeleton = skeleton
        self.origin, self.frame, self.angles = origin, frame, angles
        self.abdomen_pitch, self.palps, self.contact = abdomen_pitch, palps, contact
        self.abdomen_sway = abdomen_sway
        self._joints = self._points = None

    @property
    def body_center(self) -> np.ndarray:
        return self.origin + self.frame[:, 2] * self.skeleton.body_height

    @property
    def leg_joints(self) -> np.ndarray:
        if self._joints is None:
            skel = self.skeleton
            joints, _ = leg_fk(skel.hips, skel.mounts, skel.lengths, self.angles)
            self._joints = self.origin + joints @ self.frame.T
        return self._joints

    @property
    def body_points(self) -> np.ndarray:
        if self._points is None:
            skel = self.skeleton
            pts = skel.body_points()
            # abdomen points follow the abdomen's bend and sway about the pedicel
            ab = pts[:, 1] < skel.pedicel_y
            pivot = np.array([0.0, skel.pedicel_y, skel.body_height])
            rot = abdomen_rotation(self.abdomen_pitch, self.abdomen_sway)
            pts[ab] = (pts[ab] - pivot) @ rot.T + pivot
            self._points = self.origin + pts @ self.frame.T
        return self._points


def record(spider: Spider, state: SpiderState) -> FrameRecord:
    """The pose of ``state`` (copied, so later steps do not change it)."""
    return FrameRecord(spider.skeleton, state.origin.copy(), state.frame.copy(), state.angles.copy(),
                       state.abdomen_pitch, state.pause.palps.copy(), state.contact.copy(), state.abdomen_sway)
