"""The open borders of a surface (a terrain's rim): the nearest border point within a radius, from the rim
edges cut into a bounded number of pieces (its size depends on the mesh, never on the spider's size)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mathutils import Vector
from mathutils.geometry import intersect_point_line
from mathutils.kdtree import KDTree


@dataclass(frozen=True)
class BorderSettings:
    """Tunables of :class:`Borders`.

    pieces_per_edge_max : a border edge is cut into at most this many pieces, however long it is, so the
        index holds at most this many pieces per edge whatever the spider's size.
    """

    pieces_per_edge_max: int = 16


class Borders:
    """Nearest-point queries on a set of segments (a surface's open borders) within a search radius.

    Each segment is cut into pieces of about ``piece_length`` metres, at most
    ``settings.pieces_per_edge_max`` of them (so the index grows with the number of segments, never with
    their length measured in pieces). Pieces are grouped by length, within a factor of two; each group is a
    KD-tree of piece midpoints searched at the query radius plus the group's longest half piece, and the
    candidates' exact point-to-segment distances decide. Answers do not depend on the piece length.

    Parameters
    ----------
    starts, ends : (E, 3) float arrays, the segments' end points, metres.
    piece_length : metres, > 0: the length pieces are cut to where the per-edge limit allows (best
        about the query radius: fewer candidates per query).
    settings : :class:`BorderSettings`, defaults when None.
    """

    def __init__(self, starts: np.ndarray, ends: np.ndarray, piece_length: float,
                 settings: BorderSettings | None = None):
        settings = settings or BorderSettings()
        starts = np.asarray(starts, dtype=np.float64)
        ends = np.asarray(ends, dtype=np.float64)
        if starts.ndim != 2 or starts.shape[1] != 3 or ends.shape != starts.shape:
            raise ValueError(f"starts and ends must both have shape (E, 3), got {starts.shape} and {ends.shape}")
        piece_length = float(piece_length)
        if not piece_length > 0.0 or not math.isfinite(piece_length):
            raise ValueError(f"piece_length must be a finite length > 0 metres, got {piece_length}")
        lengths = np.linalg.norm(ends - starts, axis=1)
        count = np.clip(np.ceil(lengths / piece_length), 1, settings.pieces_per_edge_max).astype(np.int64)
        edge = np.repeat(np.arange(len(lengths)), count)
        rank = np.arange(len(edge)) - np.repeat(np.cumsum(count) - count, count)
        step = (ends - starts)[edge] / count[edge, None]
        a = starts[edge] + step * rank[:, None]
        b = np.where((rank == count[edge] - 1)[:, None], ends[edge], a + step)
        half = 0.5 * lengths[edge] / count[edge]
        group = np.maximum(0, np.ceil(np.log2(np.maximum(2.0 * half, 1e-300) / piece_length))).astype(np.int64)
        self.n_pieces = len(edge)
        # Per length group: KD-tree of midpoints, longest half piece, piece starts, ends and piece numbers.
        self._groups = []
        for g in np.unique(group).tolist():
            ids = np.flatnonzero(group == g)
            tree = KDTree(len(ids))
            for i, p in enumerate(((a[ids] + b[ids]) / 2.0).tolist()):
                tree.insert(p, i)
            tree.balance()
            self._groups.append((tree, float(half[ids].max()), [Vector(p) for p in a[ids].tolist()],
                                 [Vector(p) for p in b[ids].tolist()], ids.tolist()))

    def nearest(self, point, radius: float) -> tuple[Vector, float] | None:
        """The point (3,) of the segments nearest ``point`` (3,) and its distance, if within ``radius`` metres.

        Among points at exactly the same distance, the one on the first piece (in segment order) wins.
        """
        point = Vector(point)
        best, best_d, best_id = None, float(radius), -1
        for tree, half, starts, ends, ids in self._groups:
            for _co, i, _dist in tree.find_range(point, radius + half):
                a, b = starts[i], ends[i]
                closest, t = intersect_point_line(point, a, b)
                if t <= 0.0:
                    closest = a
                elif t >= 1.0:
                    closest = b
                d = (point - closest).length
                if d < best_d or (d == best_d and (best is None or ids[i] < best_id)):
                    best, best_d, best_id = closest, d, ids[i]
        return None if best is None else (best.copy(), best_d)
