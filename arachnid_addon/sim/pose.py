"""From a simulated frame to the rig's pose channels: pose-bone quaternions and the root bone's motion.

Quaternions are ``(w, x, y, z)`` as in mathutils. A pose-bone rotation is relative to the bone's rest
frame (Blender's ``matrix_basis``). The root bone carries the body's motion in armature space, so the
rig object itself stays where the user put it.
"""

from __future__ import annotations

import numpy as np

from .skeleton import LEG_NAMES, SEGMENT_NAMES, Skeleton, hip_rotation
from .spider import FrameRecord

#: Bones whose rotation the simulation drives, in channel order.
POSED_BONES: tuple[str, ...] = (
    "root", "abdomen", "palp.L", "palp.R", "chelicera.L", "chelicera.R",
    *(f"{leg}.{seg}" for leg in LEG_NAMES for seg in SEGMENT_NAMES),
)


def matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) of rotation matrices (..., 3, 3), w >= 0."""
    m = np.asarray(m, float)
    t = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    q = np.empty(m.shape[:-2] + (4,))
    # Shepperd's method: pick the largest of the four candidates for stability.
    cand = np.stack([t, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    k = np.argmax(cand, axis=-1)
    w = np.sqrt(np.maximum(1.0 + t, 0.0)) / 2
    x = np.sqrt(np.maximum(1.0 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], 0.0)) / 2
    y = np.sqrt(np.maximum(1.0 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], 0.0)) / 2
    z = np.sqrt(np.maximum(1.0 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2], 0.0)) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        q0 = np.stack([w, (m[..., 2, 1] - m[..., 1, 2]) / (4 * w), (m[..., 0, 2] - m[..., 2, 0]) / (4 * w),
                       (m[..., 1, 0] - m[..., 0, 1]) / (4 * w)], -1)
        q1 = np.stack([(m[..., 2, 1] - m[..., 1, 2]) / (4 * x), x, (m[..., 0, 1] + m[..., 1, 0]) / (4 * x),
                       (m[..., 0, 2] + m[..., 2, 0]) / (4 * x)], -1)
        q2 = np.stack([(m[..., 0, 2] - m[..., 2, 0]) / (4 * y), (m[..., 0, 1] + m[..., 1, 0]) / (4 * y), y,
                       (m[..., 1, 2] + m[..., 2, 1]) / (4 * y)], -1)
        q3 = np.stack([(m[..., 1, 0] - m[..., 0, 1]) / (4 * z), (m[..., 0, 2] + m[..., 2, 0]) / (4 * z),
                       (m[..., 1, 2] + m[..., 2, 1]) / (4 * z), z], -1)
    q = np.choose(k[..., None], [q0, q1, q2, q3])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _axis_quat(axis: int, angle: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions of rotations by ``angle`` (...,) radians about the bone's local X, Y or Z."""
    angle = np.asarray(angle, float)
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(angle / 2)
    q[..., 1 + axis] = np.sin(angle / 2)
    return q


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


class PoseMapper:
    """Turns frame records of one spider into pose channels of its rig.

    Parameters
    ----------
    skeleton : the simulated skeleton (world-size, metres).
    rig_matrix : (4, 4) the rig object's world matrix (rotation and uniform scale, no shear).
    """

    def __init__(self, skeleton: Skeleton, rig_matrix: np.ndarray):
        self.skeleton = skeleton
        m = np.asarray(rig_matrix, float)
        self.scale = float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))
        self.rotation = m[:3, :3] / self.scale
        self.translation = m[:3, 3]
        self.coxa_rest = hip_rotation(skeleton.mounts, skeleton.rest_angles)  # (8, 3, 3)

    def channels(self, rec: FrameRecord) -> tuple[np.ndarray, np.ndarray]:
        """Root location (3,) in armature space and quaternions (len(POSED_BONES), 4) for one frame."""
        loc = self.rotation.T @ (rec.origin - self.translation) / self.scale
        quats = np.empty((len(POSED_BONES), 4))
        quats[0] = matrix_to_quaternion(self.rotation.T @ rec.frame)
        # The abdomen bone points backward, so its local X is the body's -X: the sign flips.
        quats[1] = _axis_quat(0, -rec.abdomen_pitch)
        palp = rec.palps
        quats[2:4] = _quat_mul(_axis_quat(0, palp[:, 0]), _axis_quat(2, palp[:, 1]))
        quats[4:6] = _axis_quat(0, -0.5 * palp[:, 0])
        skel = self.skeleton
        coxa = matrix_to_quaternion(np.transpose(self.coxa_rest, (0, 2, 1)) @ hip_rotation(skel.mounts, rec.angles))
        hinges = _axis_quat(0, rec.angles[:, 3:7] - skel.rest_angles[:, 3:7])  # (8, 4, 4)
        legs = np.concatenate([coxa[:, None, :], hinges], axis=1)  # (8, 5, 4)
        quats[6:] = legs.reshape(-1, 4)
        return loc, quats

    def bake(self, records: list[FrameRecord]) -> tuple[np.ndarray, np.ndarray]:
        """Root locations (F, 3) and quaternions (F, B, 4) for a run of frames, sign-continuous in time.

        The same channels as :meth:`channels`, computed for all frames at once.
        """
        n = len(records)
        origins = np.array([r.origin for r in records])
        frames = np.array([r.frame for r in records])
        angles = np.array([r.angles for r in records])  # (F, 8, 7)
        pitch = np.array([r.abdomen_pitch for r in records])
        palps = np.array([r.palps for r in records])  # (F, 2, 2)
        locs = (origins - self.translation) @ self.rotation / self.scale
        quats = np.empty((n, len(POSED_BONES), 4))
        quats[:, 0] = matrix_to_quaternion(np.einsum("ji,fjk->fik", self.rotation, frames))
        quats[:, 1] = _axis_quat(0, -pitch)
        quats[:, 2:4] = _quat_mul(_axis_quat(0, palps[..., 0]), _axis_quat(2, palps[..., 1]))
        quats[:, 4:6] = _axis_quat(0, -0.5 * palps[..., 0])
        skel = self.skeleton
        flat = angles.reshape(-1, 7)
        mounts = np.tile(skel.mounts, (n, 1, 1))
        rest_t = np.tile(np.transpose(self.coxa_rest, (0, 2, 1)), (n, 1, 1))
        coxa = matrix_to_quaternion(rest_t @ hip_rotation(mounts, flat)).reshape(n, 8, 1, 4)
        hinges = _axis_quat(0, angles[..., 3:7] - skel.rest_angles[None, :, 3:7])  # (F, 8, 4, 4)
        quats[:, 6:] = np.concatenate([coxa, hinges], axis=2).reshape(n, -1, 4)
        # q and -q are the same rotation; keep neighbours on the same side so keys interpolate the short way.
        # Frame f is flipped when an odd number of the sign changes up to it flip: a running product.
        if n > 1:
            turn = np.where(np.einsum("fbi,fbi->fb", quats[1:], quats[:-1]) < 0, -1.0, 1.0)
            quats[1:] *= np.cumprod(turn, axis=0)[:, :, None]
        return locs, quats
