"""The surface-following probe: a point kept at a radius from the surface while it travels over it (the
body rides one; foothold probes are others)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from mathutils import Vector

from .surface import Surface


@dataclass
class Walker:
    """A point kept at ``radius`` from the surface while it travels over it (the surface-following probe).

    It clips at walls ahead (the walker turns up a concave corner) and wraps over convex edges (it rolls
    around them), carrying its direction of travel with it; the paper's proposed fix (section 5.1).

    Attributes
    ----------
    center : mathutils.Vector (3,), position at ``radius`` from the surface, metres.
    normal : mathutils.Vector (3,), unit direction from the nearest surface point to ``center``.
    radius : metres.

    Vectors are mathutils', the BVH's own type (single precision): much cheaper than numpy for single
    3-vectors, and this runs for the body every step and for every foothold probe.
    """

    center: Vector
    normal: Vector
    radius: float

    @classmethod
    def drop(cls, surface: Surface, point, radius: float, up_hint=None) -> Walker:
        """Place a walker on the surface point nearest ``point`` (3,), on the side ``point`` is on."""
        point = Vector(point)
        hit = surface.nearest(point)
        n = Vector(hit.normal)
        offset = point - Vector(hit.point)
        dist = offset.length
        if dist > 0.05 * radius:  # clearly off the surface (the BVH works in single precision)
            n = offset / dist
        elif up_hint is not None and n.dot(Vector(up_hint)) < 0:
            n = -n
        w = cls(Vector(hit.point) + n * radius, n, radius)
        w.settle(surface)
        return w

    @property
    def ground(self) -> Vector:
        """(3,) the surface point under the walker."""
        return self.center - self.normal * self.radius

    def settle(self, surface: Surface, iterations: int = 4) -> None:
        """Re-project to exactly ``radius`` from the surface (a concave corner may need a few rounds)."""
        radius = self.radius
        for _ in range(iterations):
            surface.ray_count += 1
            loc, face, index, dist = surface.ties.find_nearest(self.center, 2.0 * radius)
            if loc is None:
                return
            offset = self.center - loc
            face = Vector(surface.normals[index])
            if offset.dot(face) < 0.0:
                face = -face  # facing the walker
            n = offset / dist if dist > 1e-12 else face
            if n.dot(self.normal) < -0.5 and dist < 0.5 * radius:
                n = face if face.dot(self.normal) > 0 else -face
            self.normal = n
            self.center = loc + n * radius
            if abs(dist - radius) < 1e-6 * radius:
                return

    def glide(self, surface: Surface, direction, distance: float, flat_cos: float) -> bool:
        """Travel ``distance`` metres along ``direction`` (3,) in one straight step when the way is open
        and flat: no surface in the way, and the surface at the end at the walker's radius and within
        ``acos(flat_cos)`` of the walker's normal. Returns whether it did (otherwise nothing changes).

        On open ground this is what :meth:`advance` would do, for two BVH queries instead of two a step.
        """
        n = self.normal
        d = Vector(direction)
        d -= d.dot(n) * n
        norm = d.length
        if norm < 1e-12 or distance <= 0:
            return False
        d /= norm
        radius = self.radius
        surface.ray_count += 2
        if surface.bvh.ray_cast(self.center, d, distance + 1e-3 * radius)[0] is not None:
            return False  # (only whether it hits: which triangle does not matter)
        target = self.center + d * distance
        loc, _normal, _index, dist = surface.ties.find_nearest(target, 2.0 * radius + distance)
        if loc is None or abs(dist - radius) > 0.2 * radius:
            return False
        new_n = (target - loc) / dist
        if new_n.dot(n) < flat_cos:
            return False
        self.center = loc + new_n * radius
        self.normal = new_n
        return True

    def advance(self, surface: Surface, direction, distance: float,
                max_step: float | None = None, max_roll: float | None = None) -> Vector:
        """Travel ``distance`` metres along the surface, starting along ``direction`` (3,).

        ``max_roll`` (radians), if given, stops the walker where it has rolled that far forward over a
        convex edge (its normal tipped toward the travel direction): a foot should not be placed around
        a corner the leg cannot reach around.
        Returns the direction of travel at the end (unit Vector, in the tangent plane), carried over edges.
        """
        n = self.normal
        d = Vector(direction)
        d -= d.dot(n) * n
        norm = d.length
        if norm < 1e-12 or distance <= 0:
            return d / norm if norm > 1e-12 else d
        d /= norm
        radius = self.radius
        step_len = max_step or 0.5 * radius
        remaining = float(distance)
        n0, d0 = n, d.copy()
        sin_roll = math.sin(max_roll) if max_roll is not None else 2.0
        cos_roll = math.cos(max_roll) if max_roll is not None else -2.0
        center = self.center
        ray_cast, find_nearest = surface.ties.ray_cast, surface.ties.find_nearest
        normals = surface.normals
        while remaining > 1e-12:
            step = min(step_len, remaining)
            remaining -= step
            surface.ray_count += 2
            wall = ray_cast(center, d, step + 1e-3 * radius)[0]
            if wall is not None:
                # Something is in the way: stop just short of it; the re-projection turns us onto it.
                target = center + d * max((wall - center).length - 0.02 * radius, 0.0)
            else:
                target = center + d * step
            loc, _normal, index, dist = find_nearest(target, 2.0 * radius + step)
            if loc is None:
                loc, _normal, index, dist = find_nearest(target)
            offset = target - loc
            new_n = offset / dist if dist > 1e-9 * radius else Vector(normals[index])
            if new_n.dot(n) < -0.2:
                face = Vector(normals[index])
                new_n = face if face.dot(n) > 0 else -face
            if new_n.dot(d0) > sin_roll and new_n.dot(n0) < cos_roll:
                break
            center = loc + new_n * radius
            if new_n.dot(n) < 1.0 - 1e-12:
                d = n.rotation_difference(new_n) @ d
            n = new_n
            d -= d.dot(n) * n
            dn = d.length
            if dn < 1e-9:
                break
            d /= dn
        self.center = center
        self.normal = n
        return d
