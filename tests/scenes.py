"""Test scenes as plain numpy meshes: the surfaces from the project's issue, with a start and a target.

Every length is in leg spans ``S`` (argument ``span``, metres per span), so one scene fits spiders of any
size. Vertices are world-space ``(V, 3)`` float64, triangles ``(T, 3)`` int64 wound counter-clockwise
around the face normal. Starts and targets lie ``SIDE_OFFSET_S`` off the surface on the spider's side, so
the side the spider walks on is never ambiguous (``start_up``/``target_up`` are the surface normals on that
side). Building the arrays needs numpy only; :func:`scene_bvh` needs ``bpy`` (which brings ``mathutils``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: How far starts and targets sit off the surface, on the spider's side, in S.
SIDE_OFFSET_S = 0.005


@dataclass
class Scene:
    """A test surface with where the spider is dropped and where it should go.

    Attributes
    ----------
    name : str
        Short identifier, e.g. ``"cube_inside"``.
    vertices : (V, 3) float64 array, metres.
    triangles : (T, 3) int64 array of vertex indices.
    start : (3,) float64 array, metres
        Drop point, within ``SIDE_OFFSET_S`` of the surface on the spider's side.
    target : (3,) float64 array or None, metres
        Where the spider should walk to, on the surface like ``start``.
    notes : str
        What the scene tests.
    start_up, target_up : (3,) float64 unit arrays or None
        Surface normal at start/target, pointing to the side the spider is on.
    span : float
        Leg span S in metres that the scene was built for.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    start: np.ndarray
    target: np.ndarray | None
    notes: str = ""
    start_up: np.ndarray | None = None
    target_up: np.ndarray | None = None
    span: float = 1.0


# --------------------------------------------------------------------------------------------------------------
# Building blocks


def _grid_triangles(nu: int, nv: int, offset: int = 0) -> np.ndarray:
    """Triangles of a ``(nu + 1) x (nv + 1)`` vertex grid indexed ``i * (nv + 1) + j``, wound around u x v."""
    i = np.arange(nu)[:, None]
    j = np.arange(nv)[None, :]
    a = (i * (nv + 1) + j).ravel()
    b = a + (nv + 1)
    c = b + 1
    d = a + 1
    tris = np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])
    return tris.astype(np.int64) + offset


#: Box faces as (normal, u, v) axis triples with u x v = normal.
_BOX_FACES = (
    ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    ((-1, 0, 0), (0, 0, 1), (0, 1, 0)),
    ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
    ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    ((0, 0, -1), (0, 1, 0), (1, 0, 0)),
)


def _box_faces(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Six separate face grids of the cube ``[-1, 1]^3``; ``samples`` are the grid coordinates along u and v."""
    n = len(samples) - 1
    s, t = np.meshgrid(samples, samples, indexing="ij")
    verts, tris = [], []
    for k, (normal, u, v) in enumerate(_BOX_FACES):
        normal, u, v = (np.asarray(x, dtype=np.float64) for x in (normal, u, v))
        pts = normal + s[..., None] * u + t[..., None] * v
        verts.append(pts.reshape(-1, 3))
        tris.append(_grid_triangles(n, n, offset=k * (n + 1) ** 2))
    return np.concatenate(verts), np.concatenate(tris)


def _box(half: np.ndarray, subdivisions: int = 0, inward: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A box centred on the origin built like Blender's primitive: each face has its own vertices.

    ``half`` (3,) are the half extents; ``subdivisions`` cuts per face edge, so a face has
    ``(subdivisions + 2) ** 2`` vertices (24 vertices in all without cuts).
    """
    verts, tris = _box_faces(np.linspace(-1.0, 1.0, subdivisions + 2))
    if inward:
        tris = tris[:, ::-1].copy()
    return verts * np.asarray(half, dtype=np.float64), tris


def _rotation_xyz(degrees: tuple[float, float, float]) -> np.ndarray:
    """Rotation matrix (3, 3) of Euler angles applied in X, then Y, then Z order (Blender's ``'XYZ'``)."""
    x, y, z = np.radians(degrees)
    rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _on_side(point, up, span: float) -> tuple[np.ndarray, np.ndarray]:
    """``point`` moved ``SIDE_OFFSET_S`` along the unit ``up``, and ``up`` as float arrays."""
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    return np.asarray(point, dtype=np.float64) + SIDE_OFFSET_S * span * up, up


def _heights(x: np.ndarray, y: np.ndarray, extent: float, amplitude: float, seed: int,
             n_waves: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth noise: a sum of plane sine waves with seeded directions, wavelengths and phases.

    Lengths in the caller's unit (already scaled by the span). Returns the height and its x and y
    derivatives, all shaped like ``x``. Scaled so the peak over a fixed reference grid is ``amplitude``,
    which keeps the shape the same for every resolution.
    """
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, np.pi, n_waves)
    wavelength = extent * rng.uniform(0.35, 0.75, n_waves)
    phase = rng.uniform(0.0, 2.0 * np.pi, n_waves)
    weight = rng.uniform(0.5, 1.0, n_waves)
    kx = 2.0 * np.pi * np.cos(angle) / wavelength
    ky = 2.0 * np.pi * np.sin(angle) / wavelength

    def field(px, py):
        arg = px[..., None] * kx + py[..., None] * ky + phase
        return (weight * np.sin(arg)).sum(-1), (weight * np.cos(arg))

    ref = np.linspace(-extent / 2, extent / 2, 65)
    rx, ry = np.meshgrid(ref, ref, indexing="ij")
    scale = amplitude / np.abs(field(rx, ry)[0]).max()
    h, cos_terms = field(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    return scale * h, scale * (cos_terms * kx).sum(-1), scale * (cos_terms * ky).sum(-1)


def _terrain(name: str, span: float, resolution: int, seed: int, extent_S: float, amplitude_S: float,
             notes: str) -> Scene:
    extent = extent_S * span
    n = int(resolution)
    if n < 1:
        raise ValueError(f"resolution must be at least 1, got {resolution}")
    coords = np.linspace(-extent / 2, extent / 2, n + 1)
    gx, gy = np.meshgrid(coords, coords, indexing="ij")
    h, _, _ = _heights(gx, gy, extent, amplitude_S * span, seed)
    vertices = np.stack([gx, gy, h], axis=-1).reshape(-1, 3)
    triangles = _grid_triangles(n, n)

    def vertex_near(x, y):
        i = int(np.abs(coords - x).argmin())
        j = int(np.abs(coords - y).argmin())
        _, hx, hy = _heights(coords[i:i + 1], coords[j:j + 1], extent, amplitude_S * span, seed)
        return _on_side(vertices[i * (n + 1) + j], (-hx[0], -hy[0], 1.0), span)

    start, start_up = vertex_near(-3.0 * span, 0.0)
    target, target_up = vertex_near(3.0 * span, 0.0)
    return Scene(name, vertices, triangles, start, target, notes, start_up, target_up, span)


# --------------------------------------------------------------------------------------------------------------
# The scenes


def plane(span: float = 1.0) -> Scene:
    """A flat 20 S x 20 S square at z = 0 made of 8 large triangles, normals +Z; walk 6 S along +X."""
    half = 10.0 * span
    coords = np.linspace(-half, half, 3)
    gx, gy = np.meshgrid(coords, coords, indexing="ij")
    vertices = np.stack([gx, gy, np.zeros_like(gx)], axis=-1).reshape(-1, 3)
    start, up = _on_side((-3.0 * span, 0.5 * span, 0.0), (0, 0, 1), span)
    target, _ = _on_side((3.0 * span, 0.5 * span, 0.0), (0, 0, 1), span)
    return Scene("plane", vertices, _grid_triangles(2, 2), start, target,
                 "flat ground with triangles much larger than the spider", up, up.copy(), span)


def noise_terrain(span: float = 1.0, resolution: int = 120, seed: int = 0, extent_S: float = 16.0,
                  amplitude_S: float = 1.0) -> Scene:
    """Rolling ground: a ``resolution`` x ``resolution`` quad grid over ``extent_S`` with smooth seeded noise.

    Heights peak at about ``amplitude_S``; start and target are grid vertices near (-3 S, 0) and (3 S, 0).
    """
    return _terrain("noise_terrain", span, resolution, seed, extent_S, amplitude_S,
                    "hills of about 1 S amplitude and 6-12 S wavelength; steps land on slopes")


def _uv_sphere(radius: float, segments: int = 32, rings: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Blender-like UV sphere: poles on +-Z, ``rings - 1`` latitude rings of ``segments`` vertices, outward."""
    theta = np.pi * np.arange(1, rings) / rings
    phi = 2.0 * np.pi * np.arange(segments) / segments
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    ring_pts = radius * np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    vertices = np.concatenate([[(0.0, 0.0, radius)], ring_pts.reshape(-1, 3), [(0.0, 0.0, -radius)]])
    top, bottom = 0, len(vertices) - 1
    k = np.arange(segments)
    k1 = (k + 1) % segments

    def ring(r, kk):
        return 1 + r * segments + kk

    tris = [np.stack([np.full(segments, top), ring(0, k), ring(0, k1)], axis=1)]
    for r in range(rings - 2):
        a, b, c, d = ring(r, k), ring(r + 1, k), ring(r + 1, k1), ring(r, k1)
        tris += [np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)]
    tris.append(np.stack([np.full(segments, bottom), ring(rings - 2, k1), ring(rings - 2, k)], axis=1))
    return vertices, np.concatenate(tris).astype(np.int64)


def sphere_outside(span: float = 1.0, segments: int = 32, rings: int = 16) -> Scene:
    """UV sphere of radius 2 S centred on the origin, normals outward; walk outside from the top to the bottom."""
    r = 2.0 * span
    vertices, triangles = _uv_sphere(r, segments, rings)
    start, start_up = _on_side((0, 0, r), (0, 0, 1), span)
    target, target_up = _on_side((0, 0, -r), (0, 0, -1), span)
    return Scene("sphere_outside", vertices, triangles, start, target,
                 "convex: the body must roll forward over a curve and end upside down",
                 start_up, target_up, span)


def sphere_inside(span: float = 1.0, segments: int = 32, rings: int = 16) -> Scene:
    """The same sphere (normals still outward) walked inside, from the bottom up to the top."""
    r = 2.0 * span
    vertices, triangles = _uv_sphere(r, segments, rings)
    start, start_up = _on_side((0, 0, -r), (0, 0, 1), span)
    target, target_up = _on_side((0, 0, r), (0, 0, -1), span)
    return Scene("sphere_inside", vertices, triangles, start, target,
                 "concave, and the normals face away from the spider: the side must come from the spider",
                 start_up, target_up, span)


def cube_outside(span: float = 1.0, subdivisions: int = 0) -> Scene:
    """Cube of side 3 S centred on the origin, 24 vertices (each face its own); top centre to bottom centre.

    ``subdivisions`` cuts every face edge that many times (faces still have separate vertices).
    """
    h = 1.5 * span
    vertices, triangles = _box(np.array([h, h, h]), subdivisions)
    start, start_up = _on_side((0, 0, h), (0, 0, 1), span)
    target, target_up = _on_side((0, 0, -h), (0, 0, -1), span)
    return Scene("cube_outside", vertices, triangles, start, target,
                 "convex 90 degree edges between faces that share no vertices",
                 start_up, target_up, span)


def cube_inside(span: float = 1.0, subdivisions: int = 0) -> Scene:
    """A room: cube of side 4 S with its floor at z = 0 and normals inward; floor centre to ceiling centre."""
    h = 2.0 * span
    vertices, triangles = _box(np.array([h, h, h]), subdivisions, inward=True)
    vertices = vertices + (0.0, 0.0, h)
    start, start_up = _on_side((0, 0, 0), (0, 0, 1), span)
    target, target_up = _on_side((0, 0, 2 * h), (0, 0, -1), span)
    return Scene("cube_inside", vertices, triangles, start, target,
                 "concave 90 degree edges: floor to wall to ceiling", start_up, target_up, span)


def floor_box(span: float = 1.0) -> Scene:
    """A 20 S floor (2 triangles) and a separate 2 x 2 x 1.5 S box standing on it, centred on the origin.

    The box's bottom face lies on the floor at z = 0 but shares no vertices with it. Start on the floor 4 S
    from the box's -X face, target the centre of the box top.
    """
    f = 10.0 * span
    floor = np.array([(-f, -f, 0.0), (f, -f, 0.0), (f, f, 0.0), (-f, f, 0.0)])
    floor_tris = np.array([(0, 1, 2), (0, 2, 3)], dtype=np.int64)
    box_v, box_t = _box(np.array([1.0, 1.0, 0.75]) * span)
    box_v = box_v + (0.0, 0.0, 0.75 * span)
    vertices = np.concatenate([floor, box_v])
    triangles = np.concatenate([floor_tris, box_t + len(floor)])
    start, start_up = _on_side((-5.0 * span, 0.0, 0.0), (0, 0, 1), span)
    target, target_up = _on_side((0.0, 0.0, 1.5 * span), (0, 0, 1), span)
    return Scene("floor_box", vertices, triangles, start, target,
                 "two separate objects: climb from the floor up a 1.5 S wall onto the box top",
                 start_up, target_up, span)


def _bevel_samples(bevel: float, segments: int, inner_cuts: int) -> np.ndarray:
    """Grid coordinates along one face axis of the cube ``[-1, 1]^3`` with rounded edges of radius ``bevel``."""
    flat = 1.0 - bevel
    step = 0.5 * np.pi / segments
    angles = np.arange(1, segments + 1) * step
    angles = np.append(angles[angles < 0.25 * np.pi - 1e-9], 0.25 * np.pi)
    band = flat + bevel * np.tan(angles)
    inner = np.linspace(-flat, flat, inner_cuts + 1)
    return np.concatenate([-band[::-1], inner, band])


def bevelled_box(span: float = 1.0, size_S: tuple[float, float, float] = (4.0, 2.5, 1.5), bevel: float = 0.2,
                 segments: int = 4, rotation_deg: tuple[float, float, float] = (35.0, -20.0, 50.0)) -> Scene:
    """A box with rounded (bevelled) edges and corners, scaled non-uniformly to ``size_S`` and rotated.

    Built like an object in Blender: a cube of side 2 bevelled with radius ``bevel`` and ``segments`` per
    quarter circle, then scaled (so the rounds become elliptical) and rotated by ``rotation_deg`` (Euler XYZ).
    The centre stays at the origin. Start at the centre of the local +Z face, target at the centre of -Z.
    """
    if not 0.0 < bevel < 1.0:
        raise ValueError(f"bevel must be in (0, 1), got {bevel}")
    samples = _bevel_samples(bevel, max(int(segments), 1), inner_cuts=4)
    pts, tris = _box_faces(samples)
    inner = np.clip(pts, -(1.0 - bevel), 1.0 - bevel)
    out = pts - inner
    pts = inner + bevel * out / np.linalg.norm(out, axis=1, keepdims=True)
    # Weld the face borders (they coincide after rounding) so the box is one closed surface.
    _, first, inverse = np.unique(np.round(pts, 9), axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    remap = np.empty(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    pts = pts[first[order]]
    tris = remap[inverse.ravel()][tris]
    scale = 0.5 * np.asarray(size_S, dtype=np.float64) * span
    rot = _rotation_xyz(rotation_deg)
    vertices = (pts * scale) @ rot.T
    up = rot[:, 2]
    start, start_up = _on_side(rot @ (0.0, 0.0, scale[2]), up, span)
    target, target_up = _on_side(rot @ (0.0, 0.0, -scale[2]), -up, span)
    return Scene("bevelled_box", vertices, tris.astype(np.int64), start, target,
                 "rounded edges, non-uniform scale and a rotation: no face is axis-aligned",
                 start_up, target_up, span)


def dense_terrain(n_triangles: int, span: float = 1.0, seed: int = 0) -> Scene:
    """The noise terrain with about ``n_triangles`` triangles (grid of ``round(sqrt(n / 2))`` quads a side).

    For benchmarks: 1M triangles build in well under a second.
    """
    resolution = max(1, round(np.sqrt(n_triangles / 2.0)))
    return _terrain(f"dense_terrain_{n_triangles}", span, resolution, seed, 16.0, 1.0,
                    f"noise terrain with {2 * resolution * resolution} triangles, for timing")


def all_scenes(span: float = 1.0) -> list[Scene]:
    """The eight walking scenes of the issue, in order: plane ... bevelled_box."""
    return [plane(span), noise_terrain(span), sphere_outside(span), sphere_inside(span), cube_outside(span),
            cube_inside(span), floor_box(span), bevelled_box(span)]


def scene_bvh(scene: Scene):
    """A ``mathutils.bvhtree.BVHTree`` over the scene's triangles (imports ``bpy`` first, as mathutils needs)."""
    import bpy  # noqa: F401  (mathutils only imports after bpy in the bpy wheel)
    from mathutils.bvhtree import BVHTree

    return BVHTree.FromPolygons(scene.vertices.tolist(), scene.triangles.tolist(), all_triangles=True)
