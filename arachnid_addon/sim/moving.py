"""Walks on moving and deforming surfaces: the walk is simulated on the surface as it is at the start
(the surface's own frame) and every frame's record is carried onto the surface as it is in that frame.

A surface moving as one rigid body carries the whole spider by that frame's rigid transform
(:func:`carry_rigid`). A surface that deforms with a fixed set of triangles carries every point of the spider
by the triangle it is over: the body by its ground point, each foot by its own place, each as (triangle,
barycentric coordinates, offset in the triangle's frame); the legs are then solved again to reach the carried
feet (:class:`Deformation`). A planted foot keeps its (triangle, barycentric) place, so it stays on the same
spot of the surface while the surface carries it. Targets are mapped the other way, into the start frame
(:func:`to_surface_frame`, :meth:`Deformation.to_rest`).

Every point and direction is a numpy array in metres; frames are (3, 3) rotations with columns right,
forward, up; rigid transforms are (4, 4) matrices taking the surface's start-frame world space to a frame's
world space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from .record import FrameRecord
from .skeleton import leg_fk
from .surface import Surface


@dataclass(frozen=True)
class MotionSettings:
    """Tunables of carrying a walk onto a moving surface.

    rigid_tol : two objects' frame transforms (start-frame world -> this frame's world, (4, 4)) differing by at
        most this (rotation entries; translations: this times 1 + the largest coordinate of the objects'
        positions, as single-precision matrices are exact to about that) move as one rigid body; a transform
        whose 3 x 3 part is this close to a rotation is rigid, and one this close to the identity does not
        move the surface.
    ik_iterations : iterations of the leg solve that reaches the carried feet (the walk's own per-frame solve
        uses 8, from last frame's angles; this one starts from the simulated angles, already close).
    still_share : carried feet this close (shares of the leg span S) to where the simulated legs put them in
        the body frame need no new leg solve (the surface moved the spider but did not bend under it).
    """

    rigid_tol: float = 1e-6
    ik_iterations: int = 8
    still_share: float = 1e-7


def is_rigid(transform: np.ndarray, tol: float = MotionSettings.rigid_tol) -> bool:
    """Whether ``transform`` (4, 4) is a rotation and a translation (no scale, shear or mirror)."""
    r = np.asarray(transform, float)[:3, :3]
    return bool(np.abs(r.T @ r - np.eye(3)).max() <= tol and np.linalg.det(r) > 0.0
                and np.abs(np.asarray(transform, float)[3] - (0.0, 0.0, 0.0, 1.0)).max() <= tol)


def common_transform(starts: list[np.ndarray], nows: list[np.ndarray],
                     tol: float = MotionSettings.rigid_tol) -> np.ndarray | None:
    """The one rigid transform (4, 4) that takes every object from its start matrix to its matrix now, or None
    when they moved differently or not rigidly. ``starts``, ``nows``: each object's (4, 4) world matrix at the
    start frame and now, in the same order."""
    found = None
    size = 1.0 + max(max(np.abs(np.asarray(m, float)[:3, 3]).max() for m in starts),
                     max(np.abs(np.asarray(m, float)[:3, 3]).max() for m in nows))
    for start, now in zip(starts, nows, strict=True):
        t = np.asarray(now, float) @ np.linalg.inv(np.asarray(start, float))
        if found is None:
            if not is_rigid(t, tol):
                return None
            found = t
        elif np.abs(t[:3, :3] - found[:3, :3]).max() > tol or np.abs(t[:3, 3] - found[:3, 3]).max() > tol * size:
            return None
    return found


def carry_rigid(rec: FrameRecord, transform: np.ndarray) -> FrameRecord:
    """``rec`` (simulated in the surface's start-frame world space) placed by ``transform`` (4, 4, rigid): the
    body origin moved and its frame turned; joint angles, contacts and the abdomen unchanged."""
    t = np.asarray(transform, float)
    rot = t[:3, :3]
    return FrameRecord(rec.skeleton, rot @ rec.origin + t[:3, 3], rot @ rec.frame, rec.angles, rec.abdomen_pitch,
                       rec.palps, rec.contact, rec.abdomen_sway)


def to_surface_frame(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """World points (N, 3) of a frame whose surface is placed by ``transform`` (4, 4, rigid) into the
    surface's start-frame world space (N, 3)."""
    t = np.asarray(transform, float)
    return (np.asarray(points, float) - t[:3, 3]) @ t[:3, :3]


def triangle_frames(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T, 3, 3) one orthonormal frame per triangle (columns: along its first edge, across it, its unit normal
    by winding) of ``vertices`` (V, 3) and ``triangles`` (T, 3). A triangle's frame before and after a
    deformation gives the rotation the deformation turns it by."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    e1 = b - a
    n = np.cross(e1, c - a)
    e1 = e1 / np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-300)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return np.stack([e1, np.cross(n, e1), n], axis=2)


@dataclass
class Anchors:
    """Points tied to a surface: per point its triangle (N,) int, barycentric coordinates (N, 3) and offset
    from its surface point in that triangle's frame (N, 3), metres."""

    tri: np.ndarray
    bary: np.ndarray
    offset: np.ndarray


def _barycentric(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (N, 3) of ``points`` (N, 3) lying in their triangles ``corners`` (N, 3, 3)
    ((1, 0, 0) in a triangle with no area)."""
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-300, den, np.inf)  # a triangle with no area: its first corner
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.stack([1.0 - v - w, v, w], axis=1)


class Deformation:
    """Carries points and walks from a surface as it was at the start (``rest``, the simulation's
    :class:`Surface`) onto the same triangles deformed (the vertices of one frame, in the same order).

    Parameters
    ----------
    rest : the Surface the walk is simulated on (its vertices (V, 3) and triangles (T, 3) define the
        triangles and their order; its BVH finds the triangle a point is over).
    settings : :class:`MotionSettings`.
    """

    def __init__(self, rest: Surface, settings: MotionSettings | None = None):
        self.rest = rest
        self.settings = settings or MotionSettings()
        self.triangles = rest.triangles
        self.rest_frames = triangle_frames(rest.vertices, rest.triangles)

    def anchor(self, points: np.ndarray) -> Anchors:
        """Tie rest-space points (N, 3) to the rest triangle nearest each."""
        points = np.asarray(points, float).reshape(-1, 3)
        tri = np.empty(len(points), dtype=np.int64)
        near = np.empty((len(points), 3))
        find = self.rest.ties.find_nearest
        for i, p in enumerate(points.tolist()):
            loc, _normal, index, _dist = find(Vector(p))
            tri[i], near[i] = index, loc
        corners = self.rest.vertices[self.triangles[tri]]
        offset = np.einsum("nji,nj->ni", self.rest_frames[tri], points - near)
        return Anchors(tri, _barycentric(near, corners), offset)

    def place(self, anchors: Anchors, vertices: np.ndarray, frames: np.ndarray | None = None):
        """Where ``anchors`` are on the surface deformed to ``vertices`` (V, 3): points (N, 3) and the rotation
        (N, 3, 3) that the deformation turned each one's triangle by (none for a triangle squashed to no area).
        ``frames``: the deformed triangles' frames (:func:`triangle_frames`), computed when None."""
        tri = anchors.tri
        corners = vertices[self.triangles[tri]]
        frames = triangle_frames(vertices, self.triangles[tri]) if frames is None else frames[tri]
        # A triangle squashed to no area has no frame: it keeps the one it had at the start (no turn).
        flat = np.abs(np.linalg.det(frames) - 1.0) > 1e-6
        if flat.any():
            frames = frames.copy()
            frames[flat] = self.rest_frames[tri[flat]]
        points = np.einsum("nk,nkj->nj", anchors.bary, corners) + np.einsum("nij,nj->ni", frames, anchors.offset)
        turn = frames @ np.transpose(self.rest_frames[tri], (0, 2, 1))
        return points, turn

    def carry(self, spider, rec: FrameRecord, vertices: np.ndarray) -> FrameRecord:
        """``rec`` (simulated on the rest surface) on the surface deformed to ``vertices`` (V, 3): the body
        carried by its ground point's triangle (origin moved, frame turned with it), every foot tip by its
        own, and the legs solved again (from the simulated angles) to reach the carried feet.

        ``spider`` : the :class:`~.model.Spider` of ``rec`` (its skeleton and IK solver).
        """
        return self.carry_all([spider], [rec], vertices, spider.solver)[0]

    def carry_all(self, spiders: list, recs: list[FrameRecord], vertices: np.ndarray, solver=None) -> list:
        """:meth:`carry` for several spiders' records of one frame, their legs solved in one batch (``solver``:
        their IK solvers concatenated in this order, ``IKSolver.concat``; built when None). A leg's solution
        does not depend on its batch, so each record is what :meth:`carry` gives it alone."""
        vertices = np.asarray(vertices, float)
        feet, tips = [], []
        for rec in recs:
            skel = rec.skeleton
            joints, _ = leg_fk(skel.hips, skel.mounts, skel.lengths, rec.angles)
            tips.append(joints[:, -1])
            feet.append(rec.origin + joints[:, -1] @ rec.frame.T)  # (L, 3) rest space
        counts = [len(f) for f in feet]
        anchors = self.anchor(np.vstack([np.vstack([rec.origin, f]) for rec, f in zip(recs, feet, strict=True)]))
        points, turns = self.place(anchors, vertices)
        placed, locals_, moved = [], [], []
        at = 0
        for spider, rec, tip, count in zip(spiders, recs, tips, counts, strict=True):
            origin, frame = points[at], turns[at] @ rec.frame
            local = (points[at + 1:at + 1 + count] - origin) @ frame
            at += 1 + count
            placed.append((origin, frame))
            locals_.append(local)
            moved.append(np.abs(local - tip).max() > self.settings.still_share * spider.S)
        solved = [rec.angles for rec in recs]
        if any(moved):
            if solver is None:
                from .ik import IKSolver

                solver = spiders[0].solver if len(spiders) == 1 else IKSolver.concat([sp.solver for sp in spiders])
            angles, _residual = solver.solve(np.concatenate([rec.angles for rec in recs]), np.concatenate(locals_),
                                             iterations=self.settings.ik_iterations)
            starts = np.cumsum([0, *counts])
            solved = [angles[a:b] if m else rec.angles
                      for a, b, m, rec in zip(starts[:-1], starts[1:], moved, recs, strict=True)]
        return [FrameRecord(rec.skeleton, origin, frame, angles, rec.abdomen_pitch, rec.palps, rec.contact,
                            rec.abdomen_sway)
                for rec, (origin, frame), angles in zip(recs, placed, solved, strict=True)]

    def to_rest(self, points: np.ndarray, vertices: np.ndarray, bvh: BVHTree | None = None) -> np.ndarray:
        """World points (N, 3) of a frame whose surface is deformed to ``vertices`` (V, 3) carried back to the
        rest surface (N, 3): each by the deformed triangle nearest it (``bvh``, of ``vertices`` and this
        surface's triangles in order; built when None)."""
        vertices = np.asarray(vertices, float)
        points = np.asarray(points, float).reshape(-1, 3)
        if bvh is None:
            bvh = BVHTree.FromPolygons(vertices.tolist(), self.triangles.tolist(), all_triangles=True)
        tri = np.empty(len(points), dtype=np.int64)
        near = np.empty((len(points), 3))
        for i, p in enumerate(points.tolist()):
            loc, _normal, index, _dist = bvh.find_nearest(Vector(p))
            tri[i], near[i] = index, loc
        frames = triangle_frames(vertices, self.triangles[tri])
        flat = np.abs(np.linalg.det(frames) - 1.0) > 1e-6  # squashed to no area: no turn (see place)
        frames[flat] = self.rest_frames[tri[flat]]
        offset = np.einsum("nji,nj->ni", frames, points - near)
        bary = _barycentric(near, vertices[self.triangles[tri]])
        rest = np.einsum("nk,nkj->nj", bary, self.rest.vertices[self.triangles[tri]])
        return rest + np.einsum("nij,nj->ni", self.rest_frames[tri], offset)
