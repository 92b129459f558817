"""How thick an adopted rig's legs are: each leg bone's radius measured from the skin vertices it drives.

The walk keeps neighbouring legs apart by the sum of their bones' radii (``leg_ik``); a generated spider's
radii come from its own render mesh (``body_mesh.leg_tube_radii``), an adopted rig's from its skin, measured
once when it is adopted. Everything here is in the armature's own space and units, rest pose (the Blender
shell reads the vertices and their weights; see ``blender.adopted``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SkinRadiusSettings:
    """How a bone's radius is read from its skin.

    enclosed_share : share (0..1] of a bone's skin vertices its radius encloses; the rest (spines, claws,
        hairs) stick out of the capsule without counting.
    """

    enclosed_share: float = 0.9


SKIN_RADIUS = SkinRadiusSettings()


def bone_radii(points: np.ndarray, owner: np.ndarray, heads: np.ndarray, tails: np.ndarray,
               settings: SkinRadiusSettings = SKIN_RADIUS) -> np.ndarray:
    """The skin radius of each of M bones: the ``settings.enclosed_share`` quantile of the distances from the
    bone's centre line (the segment head to tail) of the skin vertices it owns.

    Parameters
    ----------
    points : (V, 3) float array
        The skin's vertices in the rest pose, armature space (armature units).
    owner : (V,) int array
        Which bone (0..M-1) each vertex belongs to (the one that drives it most), -1 for none of them.
    heads, tails : (M, 3) float arrays
        The bones' rest heads and tails, armature space (armature units).

    Returns
    -------
    (M,) float array
        Armature units; NaN for a bone that owns no vertex.

    Raises ValueError naming the bad shape.
    """
    points = np.asarray(points, dtype=np.float64)
    owner = np.asarray(owner)
    heads = np.asarray(heads, dtype=np.float64)
    tails = np.asarray(tails, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (V, 3), got {points.shape}")
    if owner.shape != (len(points),):
        raise ValueError(f"owner must have shape ({len(points)},), got {owner.shape}")
    if heads.ndim != 2 or heads.shape[1] != 3 or tails.shape != heads.shape:
        raise ValueError(f"heads and tails must have the same shape (M, 3), got {heads.shape} and {tails.shape}")
    if not 0.0 < settings.enclosed_share <= 1.0:
        raise ValueError(f"enclosed_share must lie in (0, 1], got {settings.enclosed_share}")
    out = np.full(len(heads), np.nan)
    for bone in np.unique(owner[(owner >= 0) & (owner < len(heads))]).tolist():
        pts = points[owner == bone]
        head, axis = heads[bone], tails[bone] - heads[bone]
        along = np.clip((pts - head) @ axis / max(float(axis @ axis), 1e-300), 0.0, 1.0)
        dist = np.linalg.norm(pts - head - along[:, None] * axis, axis=1)
        out[bone] = float(np.quantile(dist, settings.enclosed_share))
    return out


def chain_radii(measured: dict[str, float], bones: tuple[str, ...]) -> tuple[float, ...] | None:
    """The radius of each bone of a leg (``bones``, hip to foot) from the ``measured`` ones (bone name to
    radius, armature units): a bone not measured takes the radius of the nearest measured bone of the same leg
    (the nearer to the hip on a tie). None when no bone of the leg is measured."""
    have = [i for i, name in enumerate(bones) if name in measured]
    if not have:
        return None
    return tuple(float(measured[bones[min(have, key=lambda i: (abs(i - b), i))]]) for b in range(len(bones)))
