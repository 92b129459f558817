"""Where a foot lands and how it gets there: stride targets on the real topography, and swing arcs.

World space, metres. Single points are mathutils Vectors inside (cheap for 3-vectors); inputs may be numpy.
"""

from __future__ import annotations

import math

import numpy as np
from mathutils import Vector

from .surface import Hit, Surface, Walker

_MAX_ROLL = math.radians(50.0)  # the foothold probe stops rolling over a convex edge past this
_FLAT_COS = math.cos(math.radians(5.0))  # ground this flat under a whole stride is crossed in one probe step
#: Eased parameters of the six arc samples checked for clearance (progress 0, 0.2, ... 1).
_ARC_EASED = (0.5 - 0.5 * np.cos(np.pi * np.linspace(0.0, 1.0, 6))).tolist()


def find_foothold(surface: Surface, ground, normal, offset, hip, reach: float, probe_radius: float) -> Hit | None:
    """The end of a stride: walk ``offset`` (3,) over the surface from ``ground``, then ray along ±up.

    Parameters
    ----------
    ground : (3,) surface point under the body.  normal : (3,) its normal (facing the spider).
    offset : (3,) where the foot should go relative to ``ground``, in the body's tangent plane.
    hip : (3,) the hip's world position when the foot lands.  reach : longest usable hip-to-foot distance.
    probe_radius : how far above the surface the probe travels, metres.
    Vectors may be numpy arrays or mathutils Vectors.

    The probe follows the surface (it climbs a wall in the way and wraps over an edge) instead of
    projecting in a straight line, so the foothold is never in mid-air or inside geometry. When the
    stride would land out of reach it is shortened; a foothold hidden from the hip by geometry is
    replaced by the surface point in the way. Returns a Hit of mathutils Vectors (see Surface.cast).
    """
    normal, offset, hip = Vector(normal), Vector(offset), Vector(hip)
    start = Vector(ground) + normal * probe_radius
    length = offset.length
    direction = offset / length if length > 1e-9 else None
    for scale in (1.0, 0.75, 0.5, 0.25):
        walker = Walker(start, normal, probe_radius)  # the walker replaces, never mutates, its vectors
        if direction is not None and not walker.glide(surface, direction, length * scale, _FLAT_COS):
            walker.advance(surface, direction, length * scale, max_step=3.0 * probe_radius, max_roll=_MAX_ROLL)
        hit = surface.foothold(walker.ground, walker.normal, 2.0 * probe_radius)
        if hit is None:
            near = surface.nearest(walker.center)
            if near is None:
                continue
            hit = Hit(Vector(near.point), Vector(near.normal), near.index, near.distance)
        to_foot = hit.point - hip
        dist = to_foot.length
        if dist < 1e-9:
            continue
        blocker = surface.cast(hip, to_foot / dist, dist)
        if blocker is not None and blocker.distance < dist - 0.5 * probe_radius:
            hit = blocker
            dist = blocker.distance
        elif scale > 0.25:
            # A foot just around an edge the leg would have to wrap: the raised knee needs some room
            # above the foothold as seen from the hip. Otherwise try a shorter stride.
            above = hit.point + hit.normal * (2.0 * probe_radius) - hip
            room = above.length
            if surface.cast(hip, above / room, room) is not None:
                continue
        if dist <= reach:
            return hit
    return None


def swing_control(surface: Surface, start, end, n_start, n_end, height: float, hip,
                  edge_height: float = 0.0) -> np.ndarray:
    """(3,) control point of the quadratic swing arc from ``start`` to ``end``, lifted ``height`` metres.

    The arc lies in the plane of the start and end points and their mean normal, its apex ``height``
    above the chord. When the chord cuts through geometry (a foot stepping around an edge), the apex is
    pulled back toward the ``hip`` (which sees both footholds) until it is ``height`` clear of the surface.
    The arc is then checked and raised further until no part of it passes through the surface; around
    an edge it is lifted at least ``edge_height`` metres (so that even flat steps clear edges).
    Inputs are (3,) numpy arrays or Vectors.
    """
    start, end, n_start, n_end, hip = Vector(start), Vector(end), Vector(n_start), Vector(n_end), Vector(hip)
    mid = 0.5 * (start + end)
    n = n_start + n_end
    norm = n.length
    n = n / norm if norm > 1e-9 else n_start
    apex = mid + n * height
    to_apex = apex - hip
    dist = to_apex.length
    blocked = False
    if dist > 1e-9:
        hit = surface.cast(hip, to_apex / dist, dist + height)
        if hit is not None:
            apex = hip + to_apex / dist * max(hit.distance - height, 0.0)
            blocked = True
    ctrl = 2.0 * apex - mid
    if not blocked and n_start.dot(n_end) > 0.98:
        return np.array(ctrl)  # a step across open, nearly flat ground: the lifted arc is clear
    height = max(height, edge_height)
    lift = hip - mid
    lift_len = lift.length
    lift = lift / lift_len if lift_len > 1e-9 else n
    eps = 1e-3 * max(height, 1e-6)
    raised = ctrl
    for _ in range(4):
        if _arc_clear(surface, start, raised, end, eps):
            return np.array(raised)
        raised = raised + lift * height
    # Still through the surface (a long stride around an edge, where raising toward the hip tips the arc
    # into the face it leaves): an arc over both faces' planes, which clears any one edge, convex or
    # concave (see _over_both_planes).
    over = _over_both_planes(start, end, n_start, n_end, height)
    return np.array(over if _arc_clear(surface, start, over, end, eps) else raised)


def _arc_clear(surface: Surface, start: Vector, ctrl: Vector, end: Vector, eps: float) -> bool:
    """Whether the swing arc misses the surface (tested chord by chord between its samples; a sliver
    ``eps`` metres long at each end is skipped: the arc touches the surface there by design)."""
    pts = [_arc_point(start, ctrl, end, u) for u in _ARC_EASED]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        seg = b - a
        seg_len = seg.length
        if seg_len > 4 * eps:
            d = seg / seg_len
            if surface.cast(a + d * eps, d, seg_len - 2 * eps) is not None:
                return False
    return True


def _over_both_planes(start: Vector, end: Vector, n_start: Vector, n_end: Vector, height: float) -> Vector:
    """The control point ``H`` above both the start face's plane and the end face's plane.

    A quadratic arc with that control point stays above the start plane for its first half and above the
    end plane for its second, once ``H`` is at least half of how far each end lies behind the other's
    plane: so it clears the edge between the two faces, whether the solid is convex there (outside one
    plane is outside the solid) or the free space is (inside both planes is free).
    """
    mid = 0.5 * (start + end)
    behind = max(-(end - start).dot(n_start), -(start - end).dot(n_end), 0.0)
    lift = max(2.0 * height, 0.5 * behind + height)
    c = n_start.dot(n_end)
    det = 1.0 - c * c
    if det < 1e-6:
        return mid + n_start * lift
    # ctrl = mid + x n_start + y n_end with (ctrl - start) . n_start = (ctrl - end) . n_end = lift
    r1 = lift - (mid - start).dot(n_start)
    r2 = lift - (mid - end).dot(n_end)
    x, y = (r1 - c * r2) / det, (r2 - c * r1) / det
    return mid + n_start * x + n_end * y


def _arc_point(start: Vector, ctrl: Vector, end: Vector, u: float) -> Vector:
    """The quadratic arc's point at eased parameter ``u`` (see :func:`swing_point`)."""
    return (1 - u) ** 2 * start + (2 * u * (1 - u)) * ctrl + u ** 2 * end


def swing_point(start: np.ndarray, ctrl: np.ndarray, end: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points on the swing arcs at progress ``t`` (N,) in [0, 1], eased to start and land softly.

    start, ctrl, end : (N, 3), or (1, 3) to sample one arc at every ``t``. Returns (N, 3).
    """
    u = (0.5 - 0.5 * np.cos(np.pi * np.clip(t, 0.0, 1.0)))[:, None]
    return (1 - u) ** 2 * start + 2 * u * (1 - u) * ctrl + u ** 2 * end
