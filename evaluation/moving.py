"""Measuring a walk on a surface that moves or deforms: every frame against the surface as it is in that
frame, and the planted feet in the surface's own frame.

A point is carried back to the surface's first frame by the triangle it is nearest in its frame: its
barycentric coordinates there and its offset in that triangle's frame (edge, across, normal) put it at the
same place of the first frame's triangle. A foot planted on one spot of a turntable or of a waving sheet comes
back to one point however far the surface carried it; a foot sliding over the surface does not.
Lengths are in leg spans S; surfaces are (V, 3) world vertices and (T, 3) triangles, one per frame, with the
same triangles in the same order (the measurement reads them itself, see ``tests/measure_moving.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from .metrics import FOOT, Recording, body_frames, walk_figures


def _frames(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    a, b, c = (verts[tris[:, k]] for k in range(3))
    e1 = b - a
    n = np.cross(e1, c - a)
    e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-300)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return np.stack([e1, np.cross(n, e1), n], axis=2)


def carried_back(points: np.ndarray, verts: np.ndarray, tris: np.ndarray, first: np.ndarray,
                 bvh: BVHTree | None = None) -> np.ndarray:
    """World points (N, 3) of a frame whose surface has vertices ``verts`` (V, 3) carried back to the surface's
    first frame (vertices ``first`` (V, 3), the same ``tris`` (T, 3)): (N, 3) metres."""
    bvh = bvh or BVHTree.FromPolygons(verts.tolist(), tris.tolist(), all_triangles=True)
    out = np.empty((len(points), 3))
    for i, p in enumerate(np.asarray(points, float).tolist()):
        loc, _n, k, _d = bvh.find_nearest(Vector(p))
        t = tris[k]
        a, b, c = verts[t]
        v0, v1, v2 = b - a, c - a, np.array(loc) - a
        d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
        den = d00 * d11 - d01 * d01
        v = (d11 * (v2 @ v0) - d01 * (v2 @ v1)) / den
        w = (d00 * (v2 @ v1) - d01 * (v2 @ v0)) / den
        frame = _frames(verts, t[None])[0]
        offset = frame.T @ (np.asarray(p) - np.array(loc))
        fa, fb, fc = first[t]
        out[i] = (1 - v - w) * fa + v * fb + w * fc + _frames(first, t[None])[0] @ offset
    return out


def _frame(rec: Recording, k: int) -> Recording:
    return Recording(body_center=rec.body_center[k:k + 1], body_up=rec.body_up[k:k + 1],
                     body_forward=rec.body_forward[k:k + 1], body_points=rec.body_points[k:k + 1],
                     leg_joints=rec.leg_joints[k:k + 1], contact=rec.contact[k:k + 1], span=rec.span, fps=rec.fps)


def moving_figures(rec: Recording, surfaces: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, Any]:
    """Figures of a walk ``rec`` (F frames) on a surface given per frame (``surfaces``: F pairs of vertices
    (V, 3) and triangles (T, 3), world space, the same triangles every frame).

    * ``planted_drift_max_S`` : the farthest a foot moves, in the surface's own frame (carried back to the first
      frame), from where it was when it planted, while it stays planted (``contact``); ``planted_drift_p99_S``.
    * ``world_foot_travel_max_S`` : the farthest a planted foot travels in world space while planted (shows
      that the surface carried it).
    * ``contact4_share`` : frames with half the feet or more within 0.03 S of that frame's surface.
    * ``body_inside_frames``, ``joint_inside_share``, ``max_foot_depth_S`` : as ``walk_figures`` against that
      frame's surface.
    * ``tilt_p90_deg`` : 90th percentile over frames of the body's tilt from the normal of that frame's surface
      at the body centre's nearest point; ``tilt_share_30`` the share within 30 degrees.
    * ``surface_travel_max_S`` : the farthest any surface vertex moves from the first frame (the surface moved).
    * ``max_turn_deg`` : the largest frame-to-frame turn of the body frame in the world (the surface's own turn
      included); ``max_jump_S`` : the largest frame-to-frame move of the body centre.
    """
    n = rec.frames
    if len(surfaces) != n:
        raise ValueError(f"{len(surfaces)} surfaces for {n} frames")
    first = surfaces[0][0]
    tris = surfaces[0][1]
    per = []
    back = np.empty((n, rec.leg_joints.shape[1], 3))
    for k, (verts, t) in enumerate(surfaces):
        if t.shape != tris.shape or not np.array_equal(t, tris):
            raise ValueError(f"frame {k}: the surface's triangles changed")
        bvh = BVHTree.FromPolygons(verts.tolist(), t.tolist(), all_triangles=True)
        per.append(walk_figures(_frame(rec, k), bvh))
        back[k] = carried_back(rec.leg_joints[k, :, FOOT], verts, t, first, bvh)
    drift, travel = [], []
    contact = rec.contact
    world = rec.leg_joints[:, :, FOOT]
    for leg in range(contact.shape[1]):
        k = 0
        while k < n:
            if not contact[k, leg]:
                k += 1
                continue
            end = k
            while end + 1 < n and contact[end + 1, leg]:
                end += 1
            drift.extend(np.linalg.norm(back[k:end + 1, leg] - back[k, leg], axis=1))
            travel.append(np.linalg.norm(world[k:end + 1, leg] - world[k, leg], axis=1).max())
            k = end + 1
    drift = np.array(drift) / rec.span if drift else np.zeros(1)
    tilt = np.array([f["mean_tilt_deg"] for f in per])
    moved = max(float(np.linalg.norm(v - first, axis=1).max()) for v, _t in surfaces)
    frames = body_frames(rec.body_up, rec.body_forward)
    relative = np.einsum("fji,fjk->fik", frames[:-1], frames[1:])
    cos_turn = np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    jump = np.linalg.norm(np.diff(rec.body_center, axis=0), axis=1)
    return {
        "frames": n,
        "planted_drift_max_S": float(drift.max()),
        "planted_drift_p99_S": float(np.percentile(drift, 99)),
        "world_foot_travel_max_S": float(max(travel, default=0.0)) / rec.span,
        "contact4_share": float(np.mean([f["contact4_share"] for f in per])),
        "body_inside_frames": int(sum(f["body_inside_frames"] for f in per)),
        "joint_inside_share": float(np.mean([f["joint_inside_share"] for f in per])),
        "max_foot_depth_S": float(max(f["max_foot_depth_S"] for f in per)),
        "tilt_p90_deg": float(np.percentile(tilt, 90)),
        "tilt_share_30": float(np.mean(tilt <= 30.0)),
        "surface_travel_max_S": moved / rec.span,
        "max_turn_deg": float(np.degrees(np.arccos(cos_turn)).max()) if n > 1 else 0.0,
        "max_jump_S": float(jump.max()) / rec.span if n > 1 else 0.0,
        "any_nan": bool(any(f["any_nan"] for f in per)),
    }


def moving_failures(fig: dict[str, Any], drift_S: float = 0.02, tilt_p90_deg: float = 30.0) -> list[str]:
    """The issue's pass marks for a walk on a moving surface, as sentences (empty: all met)."""
    out = []
    if not fig["planted_drift_max_S"] <= drift_S:
        out.append(f"planted feet move {fig['planted_drift_max_S']:.4f} S over the surface (limit {drift_S} S)")
    if fig["body_inside_frames"] or fig["joint_inside_share"] >= 0.01 or fig["max_foot_depth_S"] > 0.02:
        out.append(f"inside the surface: body in {fig['body_inside_frames']} frames, joints in "
                   f"{fig['joint_inside_share']:.1%}, feet {fig['max_foot_depth_S']:.3f} S deep")
    if not fig["contact4_share"] >= 0.9:
        out.append(f"half the feet down in only {fig['contact4_share']:.1%} of frames")
    if not fig["tilt_p90_deg"] <= tilt_p90_deg:
        out.append(f"tilt p90 {fig['tilt_p90_deg']:.1f} deg (limit {tilt_p90_deg} deg)")
    if not fig["max_turn_deg"] <= 15.0 or not fig["max_jump_S"] <= 0.5:
        out.append(f"the body turns {fig['max_turn_deg']:.1f} deg or jumps {fig['max_jump_S']:.2f} S in one frame")
    if fig["any_nan"]:
        out.append("NaN in the walk")
    return out
