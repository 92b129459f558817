"""From a simulated frame to the rig's pose channels: pose-bone rotations and the root bone's motion.

Bones that turn about one or two fixed axes (the leg hinges, abdomen, chelicerae, palps) are posed with
Euler angles, one changing channel per hinge (exact, and it interpolates evenly between keys); the root
and the 3-DOF coxae with quaternions ``(w, x, y, z)`` as in mathutils. A pose-bone rotation is relative
to the bone's rest frame (Blender's ``matrix_basis``). The root bone carries the body's motion in
armature space, so the rig object itself stays where the user put it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .record import FrameRecord
from .skeleton import LegLayout, Skeleton, hip_rotation


@dataclass(frozen=True)
class RigBones:
    """The bones of a rig that the simulation poses, by name, in channel order.

    posed : every driven bone.  quat : quaternion-posed bones (the root, then each leg's hip bone).
    euler : Euler-posed bones (the abdomen, palps and chelicerae, then each leg's hinges, hip to foot).
    rotation_modes : Blender's rotation mode of every posed bone. A palp pitches about X after it yaws
        about Z: in Blender's 'ZYX' order Z is applied first.
    """

    posed: tuple[str, ...]
    quat: tuple[str, ...]
    euler: tuple[str, ...]
    rotation_modes: dict[str, str]


def rig_bones(legs: LegLayout, segment_names: tuple[str, ...]) -> RigBones:
    """The posed bones of a generated rig with these legs, each of bones ``segment_names`` (hip to foot)."""
    legs, segs = legs.names, segment_names
    head = ("abdomen", "palp.L", "palp.R", "chelicera.L", "chelicera.R")
    quat = ("root", *(f"{leg}.{segs[0]}" for leg in legs))
    euler = (*head, *(f"{leg}.{seg}" for leg in legs for seg in segs[1:]))
    posed = ("root", *head, *(f"{leg}.{seg}" for leg in legs for seg in segs))
    modes = {**{b: "QUATERNION" for b in quat}, **{b: "XYZ" for b in euler}, "palp.L": "ZYX", "palp.R": "ZYX"}
    return RigBones(posed, quat, euler, modes)


#: The off-diagonal sums and differences each quaternion candidate divides (see matrix_to_quaternion):
#: _NUMERATOR[k, j] indexes the (N, 6) table [m21 - m12, m02 - m20, m10 - m01, m01 + m10, m02 + m20,
#: m12 + m21] for component j of candidate k (the diagonal, -1, is the candidate's own magnitude).
_NUMERATOR = np.array([[-1, 0, 1, 2], [0, -1, 3, 4], [1, 3, -1, 5], [2, 4, 5, -1]])


def matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) of rotation matrices (..., 3, 3), w >= 0."""
    m = np.asarray(m, float)
    lead = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    t = m00 + m11 + m22
    # Shepperd's method: of the four candidates (w, x, y or z largest) only the one with the largest
    # magnitude is computed, for stability.
    cand = np.empty((len(m), 4))
    cand[:, 0] = t
    cand[:, 1:] = m[:, [0, 1, 2], [0, 1, 2]]
    k = np.argmax(cand, axis=-1)
    mag = np.empty((len(m), 4))
    mag[:, 0] = 1.0 + t
    mag[:, 1] = 1.0 + m00 - m11 - m22
    mag[:, 2] = 1.0 - m00 + m11 - m22
    mag[:, 3] = 1.0 - m00 - m11 + m22
    rows = np.arange(len(m))
    big = np.sqrt(np.maximum(mag[rows, k], 0.0)) / 2
    pairs = np.empty((len(m), 6))
    pairs[:, 0] = m[:, 2, 1] - m[:, 1, 2]
    pairs[:, 1] = m[:, 0, 2] - m[:, 2, 0]
    pairs[:, 2] = m[:, 1, 0] - m[:, 0, 1]
    pairs[:, 3] = m[:, 0, 1] + m[:, 1, 0]
    pairs[:, 4] = m[:, 0, 2] + m[:, 2, 0]
    pairs[:, 5] = m[:, 1, 2] + m[:, 2, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        q = pairs[rows[:, None], _NUMERATOR[k]] / (4 * big)[:, None]
    q[rows, k] = big
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q).reshape(*lead, 4)


class PoseMapper:
    """Turns frame records of one spider into pose channels of its rig.

    Parameters
    ----------
    skeleton : the simulated skeleton (world-size, metres).
    rig_matrix : (4, 4) the rig object's world matrix (rotation and uniform scale, no shear).
    rest : the skeleton the rig's bones were built from, world-size (default ``skeleton``). With another
        Body Height the simulated hips stand higher or lower than the rig's: the root bone is raised by the
        difference, and rotations are taken from the rig's own rest pose.
    """

    def __init__(self, skeleton: Skeleton, rig_matrix: np.ndarray, rest: Skeleton | None = None):
        self.skeleton = skeleton
        self.rest = rest = skeleton if rest is None else rest
        self.lift = skeleton.body_height - rest.body_height  # metres along the body's up
        self.bones = rig_bones(skeleton.legs, skeleton.segment_names)
        m = np.asarray(rig_matrix, float)
        self.scale = float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))
        self.rotation = m[:3, :3] / self.scale
        self.translation = m[:3, 3]
        self.coxa_rest = hip_rotation(rest.mounts, rest.rest_angles)  # (L, 3, 3)
        self._tiled: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def channels(self, rec: FrameRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One frame: root location (3,) in armature space, quaternions (len(bones.quat), 4) and Euler
        angles (len(bones.euler), 3) radians."""
        locs, quats, eulers = self.bake([rec], continuous=False)
        return locs[0], quats[0], eulers[0]

    def bake(self, records: list[FrameRecord], continuous: bool = True):
        """Root locations (F, 3), quaternions (F, len(bones.quat), 4) and Euler angles (F, len(bones.euler),
        3) radians for a run of frames; ``continuous``: quaternion signs kept continuous in time."""
        n = len(records)
        origins = np.array([r.origin for r in records])
        frames = np.array([r.frame for r in records])
        angles = np.array([r.angles for r in records])  # (F, L, B + 2)
        n_legs, n_joints = angles.shape[1:]
        pitch = np.array([r.abdomen_pitch for r in records])
        sway = np.array([r.abdomen_sway for r in records])
        palps = np.array([r.palps for r in records])  # (F, 2, 2)
        if self.lift:
            origins = origins + frames[:, :, 2] * self.lift
        locs = (origins - self.translation) @ self.rotation / self.scale
        quats = np.empty((n, len(self.bones.quat), 4))
        tiled = self._tiled.get(n)
        if tiled is None:  # the leg mounts and coxa rest frames repeated for n frames (kept: the preview asks 1)
            if len(self._tiled) > 4:
                self._tiled.clear()
            tiled = self._tiled[n] = (np.tile(self.skeleton.mounts, (n, 1, 1)),
                                      np.tile(np.transpose(self.coxa_rest, (0, 2, 1)), (n, 1, 1)))
        mounts, rest_t = tiled
        hips = hip_rotation(mounts, angles.reshape(-1, n_joints))
        # The root's and the hips' rotations in one batch (each quaternion depends on its own matrix alone).
        q = matrix_to_quaternion(np.concatenate([np.einsum("ji,fjk->fik", self.rotation, frames), rest_t @ hips]))
        quats[:, 0] = q[:n]
        quats[:, 1:] = q[n:].reshape(n, n_legs, 4)
        eulers = np.zeros((n, len(self.bones.euler), 3))
        # The abdomen bone points backward, so its local X is the body's -X: the bend's sign flips; its local Z
        # is the body's up, and XYZ Euler angles turn about X first, then Z: the bend, then the sway
        # (skeleton.abdomen_rotation).
        eulers[:, 0, 0], eulers[:, 0, 2] = -pitch, sway
        eulers[:, 1:3, 0], eulers[:, 1:3, 2] = palps[..., 0], palps[..., 1]
        eulers[:, 3:5, 0] = -0.5 * palps[..., 0]
        eulers[:, 5:, 0] = (angles[..., 3:] - self.rest.rest_angles[None, :, 3:]).reshape(n, -1)
        # q and -q are the same rotation; keep neighbours on the same side so keys interpolate the short way.
        # Frame f is flipped when an odd number of the sign changes up to it flip: a running product.
        if continuous and n > 1:
            turn = np.where(np.einsum("fbi,fbi->fb", quats[1:], quats[:-1]) < 0, -1.0, 1.0)
            quats[1:] *= np.cumprod(turn, axis=0)[:, :, None]
        return locs, quats, eulers
