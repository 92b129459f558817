"""Where a foot lands and how it gets there: stride targets on the real topography, and swing arcs.

World-space (3,) numpy vectors in metres throughout.
"""

from __future__ import annotations

import numpy as np

from .surface import Hit, Surface, Walker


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
    length = float(np.linalg.norm(offset))
    for scale in (1.0, 0.75, 0.5, 0.25):
        walker = Walker(ground + normal * probe_radius, normal.copy(), probe_radius)
        if length > 1e-9:
            walker.advance(surface, offset / length, length * scale, max_step=1.5 * probe_radius)
        hit = surface.foothold(walker.ground, walker.normal, 2.0 * probe_radius)
        if hit is None:
            hit = surface.nearest(walker.center)
        if hit is None:
            continue
        to_foot = hit.point - hip
        dist = float(np.linalg.norm(to_foot))
        if dist < 1e-9:
            continue
        blocker = surface.ray(hip, to_foot / dist, dist)
        if blocker is not None and blocker.distance < dist - 0.5 * probe_radius:
            hit = blocker
            dist = blocker.distance
        if dist <= reach:
            return hit
    return None


def swing_control(surface: Surface, start: np.ndarray, end: np.ndarray, n_start: np.ndarray, n_end: np.ndarray,
                  height: float) -> np.ndarray:
    """(3,) control point of the quadratic swing arc from ``start`` to ``end``, lifted ``height`` metres.

    The arc lies in the plane through the start and end points and their mean normal; its apex is
    ``height`` above the surface point under the chord's middle, so it clears an edge between them.
    """
    mid = 0.5 * (start + end)
    n = n_start + n_end
    norm = np.linalg.norm(n)
    n = n / norm if norm > 1e-9 else n_start
    probe = mid + n * height
    hit = surface.nearest(probe)
    if hit is not None:
        away = probe - hit.point
        d = np.linalg.norm(away)
        apex = hit.point + (away / d if d > 1e-9 else n) * height
        # never lower than the plain lift above the chord
        if np.dot(apex - mid, n) < height:
            apex = apex + n * (height - np.dot(apex - mid, n))
    else:
        apex = probe
    return 2.0 * apex - mid


def swing_point(start: np.ndarray, ctrl: np.ndarray, end: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points on the swing arcs at progress ``t`` (N,) in [0, 1], eased to start and land softly.

    start, ctrl, end : (N, 3). Returns (N, 3).
    """
    u = (0.5 - 0.5 * np.cos(np.pi * np.clip(t, 0.0, 1.0)))[:, None]
    return (1 - u) ** 2 * start + 2 * u * (1 - u) * ctrl + u ** 2 * end
