"""The shapes a creature's body mesh is made of, in numpy: lathed shells, tapered tubes, cones and spheres
along bone frames, and the cuticle's mottle and smooth steps."""

from __future__ import annotations

import numpy as np


def lathe(origin: np.ndarray, frame: np.ndarray, s: np.ndarray, rx: np.ndarray, rz_top: np.ndarray,
           rz_bottom: np.ndarray, sides: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed shell swept along a frame's Y axis: a pole, rings, a pole.

    Ring ``k`` is the curve ``x = rx cos t``, ``z = sin t (A + B sin t)`` at ``y = s[k]`` (local frame),
    with ``A + B = rz_top`` and ``A - B = rz_bottom``: an ellipse whose upper and lower halves may differ,
    still smooth at the sides.

    Parameters
    ----------
    origin : (3,) position of the local origin.
    frame : (3, 3) right-handed rotation; its columns are the local X, Y (the sweep axis), Z.
    s : (K,) increasing axial positions; ``s[0]`` and ``s[-1]`` are the poles (their radii are ignored).
    rx, rz_top, rz_bottom : (K,) semi-axes of each ring, metres.
    sides : vertices per ring.

    Returns
    -------
    vertices : (2 + (K - 2) sides, 3).  loops : (4 (K - 3) sides + 6 sides,).  loop_start : (faces,).
    """
    s, rx, rz_top, rz_bottom = (np.asarray(a, float) for a in (s, rx, rz_top, rz_bottom))
    if s.ndim != 1 or len(s) < 3 or not (rx.shape == rz_top.shape == rz_bottom.shape == s.shape):
        raise ValueError(f"need matching (K>=3,) profiles, got shapes {s.shape} {rx.shape} {rz_top.shape}")
    t = 2.0 * np.pi * np.arange(sides) / sides
    c, sn = np.cos(t), np.sin(t)
    a = 0.5 * (rz_top + rz_bottom)[1:-1, None]
    b = 0.5 * (rz_top - rz_bottom)[1:-1, None]
    local = np.stack([rx[1:-1, None] * c, np.broadcast_to(s[1:-1, None], (len(s) - 2, sides)),
                      sn * (a + b * sn)], -1).reshape(-1, 3)
    poles = np.array([[0.0, s[0], 0.0], [0.0, s[-1], 0.0]])
    local = np.concatenate([poles[:1], local, poles[1:]])
    verts = origin + local @ frame.T

    n_rings = len(s) - 2
    ring = 1 + np.arange(n_rings)[:, None] * sides + np.arange(sides)[None, :]  # (rings, sides)
    nxt = np.roll(ring, -1, axis=1)
    last = 1 + n_rings * sides
    fan0 = np.stack([np.zeros(sides, int), ring[0], nxt[0]], -1)
    quads = np.stack([ring[:-1], ring[1:], nxt[1:], nxt[:-1]], -1).reshape(-1, 4)
    fan1 = np.stack([ring[-1], np.full(sides, last), nxt[-1]], -1)
    loops = np.concatenate([fan0.ravel(), quads.ravel(), fan1.ravel()])
    starts = np.concatenate([3 * np.arange(sides), 3 * sides + 4 * np.arange(len(quads)),
                             3 * sides + 4 * len(quads) + 3 * np.arange(sides)])
    return verts, loops, starts


def bone_frame(head: np.ndarray, tail: np.ndarray, z_axis: np.ndarray) -> np.ndarray:
    """(3, 3) the bone's rest rotation: Y along head->tail, Z toward ``z_axis``, X = Y x Z."""
    y = tail - head
    y = y / np.linalg.norm(y)
    z = z_axis - np.dot(z_axis, y) * y
    if np.linalg.norm(z) < 1e-9:  # z_axis along the bone: any perpendicular will do
        z = np.cross(y, [1.0, 0.0, 0.0] if abs(y[0]) < 0.9 else [0.0, 1.0, 0.0])
    z = z / np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z], -1)


def tube_profile(length: float, r0: float, r1: float, cap_rings: int, bulge: float,
                  tip_inside: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axial positions, radii and normalised position t in [0, 1] of a capsule-like tapered tube.

    The tube runs from 0 to ``length`` along its axis with a hemispherical cap at each end, centred on
    the joint (so neighbouring bones overlap in a ball joint whatever the angle between them). With
    ``tip_inside`` the distal cap ends at ``length`` instead (a foot or palp tip).
    """
    u = np.array([0.0, 0.07, 0.2, 0.4, 0.6, 0.8, 0.93, 1.0])

    def radius(x):
        swell = np.exp(-(x / 0.12) ** 2) + np.exp(-((1.0 - x) / 0.12) ** 2)
        return (r0 + (r1 - r0) * x) * (1.0 + bulge * swell)

    re0, re1 = radius(0.0), radius(1.0)
    end = length - re1 if tip_inside else length
    end = max(end, 0.5 * length)
    alpha = 0.5 * np.pi * np.arange(cap_rings + 1) / (cap_rings + 1)  # pole .. just before the equator
    s = np.concatenate([-re0 * np.cos(alpha), u * end, end + re1 * np.cos(alpha[::-1])])
    r = np.concatenate([re0 * np.sin(alpha), radius(u), re1 * np.sin(alpha[::-1])])
    t = np.clip(s / length, 0.0, 1.0)
    return s, r, t


def mottle(points: np.ndarray, scale: float) -> np.ndarray:
    """(N,) smooth pseudo-random values in about [-1, 1] at ``points`` (N, 3); ``scale`` is the feature size, m.

    A fixed sum of plane waves: deterministic, the same for every spider of a species and size.
    """
    rng = np.random.default_rng(20240611)
    dirs = rng.normal(size=(12, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    freq = rng.uniform(0.6, 1.6, size=12) * 2.0 * np.pi / scale
    phase = rng.uniform(0, 2 * np.pi, size=12)
    waves = np.sin(points @ (dirs * freq[:, None]).T + phase)
    return waves.sum(axis=1) / np.sqrt(12 / 2.0) / 1.6


def smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class Shell:
    """A body shell (cephalothorax or abdomen) as a function of (psi, theta): psi 0 rear pole .. pi front."""

    def __init__(self, center: np.ndarray, a: float, b: float, c_top: float, c_bottom: float,
                 front_blunt: float, rear_blunt: float, width_slope: float):
        self.center, self.a, self.b = center, a, b
        self.c_top, self.c_bottom = c_top, c_bottom
        self.front_blunt, self.rear_blunt, self.width_slope = front_blunt, rear_blunt, width_slope

    def profile(self, psi: np.ndarray):
        """Axial position, semi-axes (x, z top, z bottom) of the ring at polar angle ``psi``."""
        u = -np.cos(psi)
        power = np.where(u > 0, 1.0 - self.front_blunt * u, 1.0 + self.rear_blunt * u)
        rho = np.sin(psi) ** power
        w = 1.0 + self.width_slope * u
        return self.a * u, self.b * rho * w, self.c_top * rho, self.c_bottom * rho

    def mesh(self, sides: int, rings: int):
        psi = np.pi * np.arange(rings + 1) / rings
        s, rx, zt, zb = self.profile(psi)
        return lathe(self.center, np.eye(3), s, rx, zt, zb, sides)

    def front_psi(self, rho: float) -> float:
        """The polar angle in the front half where the normalised ring radius is ``rho`` (0 at the front pole)."""
        psi = np.linspace(0.5 * np.pi, np.pi, 512)
        u = -np.cos(psi)
        ring = np.sin(psi) ** (1.0 - self.front_blunt * u)
        return float(np.interp(rho, ring[::-1], psi[::-1]))

    def point(self, psi: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """A surface point and its outward unit normal."""

        def at(p, t):
            s, rx, zt, zb = self.profile(np.asarray(p))
            a, b = 0.5 * (zt + zb), 0.5 * (zt - zb)
            return self.center + np.array([rx * np.cos(t), s, np.sin(t) * (a + b * np.sin(t))])

        h = 1e-5
        p = at(psi, theta)
        d_psi = at(psi + h, theta) - at(psi - h, theta)
        d_theta = at(psi, theta + h) - at(psi, theta - h)
        n = np.cross(d_psi, d_theta)
        n /= np.linalg.norm(n)
        if np.dot(n, p - self.center) < 0:
            n = -n
        return p, n


def sphere(center: np.ndarray, radius: float, sides: int, rings: int, axis: np.ndarray):
    """A UV sphere with its poles along ``axis``."""
    y = axis / np.linalg.norm(axis)
    frame = bone_frame(np.zeros(3), y, np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0, 0]))
    psi = np.pi * np.arange(rings + 1) / rings
    r = radius * np.sin(psi)
    return lathe(center, frame, -radius * np.cos(psi), r, r, r, sides)


def cone(base: np.ndarray, tip: np.ndarray, z_axis: np.ndarray, radius: float, sides: int):
    """A slender closed cone (two rings) from a rounded ``base`` to a point at ``tip``."""
    frame = bone_frame(base, tip, z_axis)
    length = float(np.linalg.norm(tip - base))
    s = np.array([-0.5 * radius, 0.0, 0.45 * length, length])
    r = np.array([0.0, radius, 0.5 * radius, 0.0])
    return lathe(base, frame, s, r, r, r, sides)
