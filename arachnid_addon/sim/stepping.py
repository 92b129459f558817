"""Where a foot lands and how it gets there: stride targets on the real topography, and swing arcs.

World-space (3,) numpy vectors in metres throughout.
"""

from __future__ import annotations

import numpy as np

from .surface import Hit, Surface, Walker, norm3


def find_foothold(surface: Surface, ground: np.ndarray, normal: np.ndarray, offset: np.ndarray, hip: np.ndarray,
                  reach: float, probe_radius: float) -> Hit | None:
    """The end of a stride: walk ``offset`` (3,) over the surface from ``ground``, then ray along ±up.

    Parameters
    ----------
    ground : (3,) surface point under the body.  normal : (3,) its normal (facing the spider).
    offset : (3,) where the foot should go relative to ``ground``, in the body's tangent plane.
    hip : (3,) the hip's world position when the foot lands.  reach : longest usable hip-to-foot distance.
    probe_radius : how far above the surface the probe travels, metres.

    The probe follows the surface (it climbs a wall in the way and wraps over an edge) instead of
    projecting in a straight line, so the foothold is never in mid-air or inside geometry. When the
    stride would land out of reach it is shortened; a foothold hidden from the hip by geometry is
    replaced by the surface point in the way.
    """
    length = float(norm3(offset))
    for scale in (1.0, 0.75, 0.5, 0.25):
        walker = Walker(ground + normal * probe_radius, normal.copy(), probe_radius)
        if length > 1e-9:
            walker.advance(surface, offset / length, length * scale, max_step=3.0 * probe_radius,
                           max_roll=np.deg2rad(50.0))
        hit = surface.foothold(walker.ground, walker.normal, 2.0 * probe_radius)
        if hit is None:
            hit = surface.nearest(walker.center)
        if hit is None:
            continue
        to_foot = hit.point - hip
        dist = float(norm3(to_foot))
        if dist < 1e-9:
            continue
        blocker = surface.ray(hip, to_foot / dist, dist)
        if blocker is not None and blocker.distance < dist - 0.5 * probe_radius:
            hit = blocker
            dist = blocker.distance
        elif scale > 0.25:
            # A foot just around an edge the leg would have to wrap: the raised knee needs some room
            # above the foothold as seen from the hip. Otherwise try a shorter stride.
            above = hit.point + hit.normal * (2.0 * probe_radius) - hip
            room = float(norm3(above))
            if surface.ray(hip, above / room, room) is not None:
                continue
        if dist <= reach:
            return hit
    return None


def swing_control(surface: Surface, start: np.ndarray, end: np.ndarray, n_start: np.ndarray, n_end: np.ndarray,
                  height: float, hip: np.ndarray) -> np.ndarray:
    """(3,) control point of the quadratic swing arc from ``start`` to ``end``, lifted ``height`` metres.

    The arc lies in the plane of the start and end points and their mean normal, its apex ``height``
    above the chord. When the chord cuts through geometry (a foot stepping around an edge), the apex is
    pulled back toward the ``hip`` (which sees both footholds) until it is ``height`` clear of the surface.
    The arc is then checked and raised further until no part of it passes through the surface.
    """
    mid = 0.5 * (start + end)
    n = n_start + n_end
    norm = norm3(n)
    n = n / norm if norm > 1e-9 else n_start
    apex = mid + n * height
    to_apex = apex - hip
    dist = float(norm3(to_apex))
    blocked = False
    if dist > 1e-9:
        hit = surface.ray(hip, to_apex / dist, dist + height)
        if hit is not None:
            apex = hip + to_apex / dist * max(hit.distance - height, 0.0)
            blocked = True
    ctrl = 2.0 * apex - mid
    if not blocked and float(n_start @ n_end) > 0.98:
        return ctrl  # a step across open, nearly flat ground: the lifted arc is clear
    lift = hip - mid
    lift_len = norm3(lift)
    lift = lift / lift_len if lift_len > 1e-9 else n
    eps = 1e-3 * height
    for _ in range(4):
        pts = swing_point(start[None, :], ctrl[None, :], end[None, :], _ARC_SAMPLES)
        seg = pts[1:] - pts[:-1]
        lens = np.sqrt(np.einsum("ij,ij->i", seg, seg))
        clear = True
        for k in range(len(seg)):  # skip a sliver at the ends, which touch the surface by design
            if lens[k] > 4 * eps:
                d = seg[k] / lens[k]
                if surface.ray(pts[k] + d * eps, d, lens[k] - 2 * eps) is not None:
                    clear = False
                    break
        if clear:
            break
        ctrl = ctrl + lift * height
    return ctrl


_ARC_SAMPLES = np.linspace(0.0, 1.0, 6)


def swing_point(start: np.ndarray, ctrl: np.ndarray, end: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points on the swing arcs at progress ``t`` (N,) in [0, 1], eased to start and land softly.

    start, ctrl, end : (N, 3), or (1, 3) to sample one arc at every ``t``. Returns (N, 3).
    """
    u = (0.5 - 0.5 * np.cos(np.pi * np.clip(t, 0.0, 1.0)))[:, None]
    return (1 - u) ** 2 * start + 2 * u * (1 - u) * ctrl + u ** 2 * end
