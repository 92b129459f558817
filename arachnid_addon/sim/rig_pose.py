"""From a simulated frame to the pose channels of a user's own rig: the body bone's location and rotation,
and each leg bone's rotation, in the rotation mode the user gave each bone.

Conventions as in :mod:`.pose`: a pose channel is relative to the bone's rest frame (Blender's
``matrix_basis``); a bone's armature-space pose is ``parent pose @ parent rest⁻¹ @ rest @ basis``. The body
bone carries the body's motion; leg bones only rotate (their heads stay where their parents put them).
Rotation modes: ``QUATERNION`` (w, x, y, z), ``AXIS_ANGLE`` (angle, x, y, z), or an Euler order (``XYZ`` ...).
"""

from __future__ import annotations

import numpy as np
from mathutils import Euler, Matrix

from .pose import matrix_to_quaternion
from .record import FrameRecord
from .rig_fit import CreatureBuild
from .skeleton import Skeleton, abdomen_rotation, leg_fk

_PATHS = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}


def rotation_channels(rot: np.ndarray, mode: str) -> tuple[str, np.ndarray]:
    """The pose property and its values (F, 3 or 4) of rotations ``rot`` (F, 3, 3) in ``mode``, continuous
    in time (neighbouring quaternions on the same side, Euler angles unwrapped)."""
    if mode in _PATHS:
        q = matrix_to_quaternion(rot)
        if len(q) > 1:
            turn = np.where(np.einsum("fi,fi->f", q[1:], q[:-1]) < 0, -1.0, 1.0)
            q[1:] *= np.cumprod(turn)[:, None]
        if mode == "QUATERNION":
            return "rotation_quaternion", q
        w = np.clip(q[:, 0], -1.0, 1.0)
        s = np.sqrt(np.maximum(1.0 - w * w, 0.0))
        axis = np.where(s[:, None] > 1e-9, q[:, 1:] / np.maximum(s, 1e-12)[:, None], np.array([0.0, 1.0, 0.0]))
        return "rotation_axis_angle", np.c_[2.0 * np.arccos(w), axis]
    out = np.empty((len(rot), 3))
    prev = None
    for f, m in enumerate(rot):
        e = Matrix(m.tolist()).to_euler(mode) if prev is None else Matrix(m.tolist()).to_euler(mode, prev)
        out[f] = e
        prev = Euler(e, mode)
    return "rotation_euler", out


def posed_bones(build: CreatureBuild) -> tuple[str, ...]:
    """The bones a walk of ``build`` keys: the body bone, the abdomen bone if any, every leg bone."""
    return (build.body_bone, *((build.abdomen_bone,) if build.abdomen_bone else ()),
            *(n for leg in build.legs for n in leg.bones))


class AdoptedPoseMapper:
    """Turns frame records of one adopted creature into pose channels of the user's rig.

    Parameters
    ----------
    skeleton : the simulated skeleton (metres).  rest : the skeleton of the rig's rest pose (default
        ``skeleton``; they differ when Body Height is not 1: the body bone is raised by the difference).
    build : the creature (its body frame and legs; armature units).
    rig_matrix : (4, 4) the rig object's world matrix (rotation and uniform scale).
    rest_matrices : bone name -> (4, 4) rest matrix in armature space (``bone.matrix_local``) of the body
        bone and every leg bone.
    modes : bone name -> the bone's rotation mode.
    parent_offset : (4, 4) how the body bone's parent is posed away from its rest (its pose matrix times its
        rest matrix's inverse, armature space), or None when it is at rest or the body bone has no parent.
    """

    def __init__(self, skeleton: Skeleton, build: CreatureBuild, rig_matrix, rest_matrices: dict, modes: dict,
                 rest: Skeleton | None = None, parent_offset=None):
        self.skeleton = skeleton
        self.rest = rest = skeleton if rest is None else rest
        self.build = build
        self.lift = skeleton.body_height - rest.body_height
        m = np.asarray(rig_matrix, float)
        scale = float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))
        self.obj_inv = np.linalg.inv(m)
        axes = np.array(build.axes).T  # columns right, forward, up in armature space
        self.axes = axes
        body_to_arm = np.eye(4)
        body_to_arm[:3, :3] = axes / scale
        body_to_arm[:3, 3] = build.origin
        self.arm_to_body = np.linalg.inv(body_to_arm)
        self.rest_matrices = {k: np.asarray(v, float) for k, v in rest_matrices.items()}
        self.parent_inv = None if parent_offset is None else np.linalg.inv(np.asarray(parent_offset, float))
        self.modes = dict(modes)
        _j, self.rest_frames = leg_fk(rest.hips, rest.mounts, rest.lengths, rest.rest_angles)  # (L, B, 3, 3)
        self.body_bone = build.body_bone
        self.posed = posed_bones(build)

    def body_motion(self, records: list[FrameRecord]) -> np.ndarray:
        """(F, 4, 4) armature-space motion of everything carried by the body: rest placement -> frame f."""
        n = len(records)
        world = np.tile(np.eye(4), (n, 1, 1))
        world[:, :3, :3] = [r.frame for r in records]
        world[:, :3, 3] = [r.origin for r in records]
        if self.lift:
            world[:, :3, 3] += world[:, :3, 2] * self.lift
        return self.obj_inv @ world @ self.arm_to_body

    def bake(self, records: list[FrameRecord]) -> list[tuple[str, int, np.ndarray]]:
        """Keyframe channels ``(data_path, index, values (F,))`` of the body bone and the leg bones."""
        motion = self.body_motion(records)
        channels = []
        rest_body = self.rest_matrices[self.body_bone]
        # pose = parent offset @ rest @ basis must be the body's motion @ rest.
        carried = motion if self.parent_inv is None else self.parent_inv @ motion
        basis = np.linalg.inv(rest_body) @ carried @ rest_body
        for i in range(3):
            channels.append((f'pose.bones["{self.body_bone}"].location', i, basis[:, :3, 3][:, i].copy()))
        channels += self._rotation(self.body_bone, basis[:, :3, :3])
        if self.build.abdomen_bone:
            # The abdomen bends about the body's right (X) axis at the pedicel and sways about its up, as the walk
            # bends and sways it.
            bend = abdomen_rotation(np.array([r.abdomen_pitch for r in records]),
                                    np.array([r.abdomen_sway for r in records]))
            r = self.rest_matrices[self.build.abdomen_bone][:3, :3]
            r = r / np.linalg.norm(r, axis=0)
            local = r.T @ self.axes @ bend @ self.axes.T @ r
            channels += self._rotation(self.build.abdomen_bone, local)
        angles = np.array([r.angles for r in records])  # (F, L, B + 2)
        n, n_legs, n_joints = angles.shape
        skel = self.skeleton
        _j, frames = leg_fk(np.tile(skel.hips, (n, 1)), np.tile(skel.mounts, (n, 1, 1)),
                            np.tile(skel.lengths, (n, 1)), angles.reshape(-1, n_joints))
        frames = frames.reshape(n, n_legs, -1, 3, 3)
        delta = frames @ np.swapaxes(self.rest_frames, -1, -2)[None]  # (F, L, B, 3, 3) body frame
        for leg_i, leg in enumerate(self.build.legs):
            prev = np.tile(np.eye(3), (n, 1, 1))
            for k, bone in enumerate(leg.bones):
                rel = np.swapaxes(prev, -1, -2) @ delta[:, leg_i, k]
                r = self.rest_matrices[bone][:3, :3]
                r = r / np.linalg.norm(r, axis=0)
                local = r.T @ self.axes @ rel @ self.axes.T @ r
                channels += self._rotation(bone, local)
                prev = delta[:, leg_i, k]
        return channels

    def _rotation(self, bone: str, rot: np.ndarray) -> list[tuple[str, int, np.ndarray]]:
        prop, values = rotation_channels(rot, self.modes.get(bone, "QUATERNION"))
        return [(f'pose.bones["{bone}"].{prop}', i, values[:, i].copy()) for i in range(values.shape[1])]
