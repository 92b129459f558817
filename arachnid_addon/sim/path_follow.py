"""Following a route: progress along a polyline over the surface, the point to steer toward ahead of the
spider, and the distance left (arrive steering slows down on it)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .topology import check_point, check_points


@dataclass
class PathFollower:
    """Progress along a route polyline, advancing monotonically.

    Each query projects the given point onto the polyline, searching only from the current progress to
    ``window`` metres of arclength further, so a route that loops back near itself is never cut short and
    never walked backward. Plain numpy state: safe to ``copy.deepcopy``.

    Attributes
    ----------
    points : (K, 3) float array, the route, metres; ``K >= 1``.
    window : metres of arclength ahead of the progress searched by each query (inf: all the rest).
    progress : metres of arclength already covered.
    """

    points: np.ndarray
    window: float = math.inf
    progress: float = 0.0
    _cumulative: np.ndarray = field(init=False, repr=False)
    _segments: np.ndarray = field(init=False, repr=False)
    _lengths: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.points = check_points(self.points, "points", rows="K").copy()
        if len(self.points) == 0:
            raise ValueError("points must hold at least one point, got shape (0, 3)")
        if not self.window > 0.0:
            raise ValueError(f"window must be > 0 metres, got {self.window}")
        self._segments = np.diff(self.points, axis=0)
        self._lengths = np.linalg.norm(self._segments, axis=1)
        self._cumulative = np.concatenate([[0.0], np.cumsum(self._lengths)])
        self.progress = float(np.clip(self.progress, 0.0, self.total))

    @property
    def total(self) -> float:
        """Arclength of the whole route, metres."""
        return float(self._cumulative[-1])

    def point_at(self, s: float) -> np.ndarray:
        """The polyline point (3,) at arclength ``s`` metres, clamped to the route."""
        s = max(float(s), 0.0)
        if len(self._lengths) == 0 or s >= self.total:
            return self.points[-1].copy()
        i = int(np.clip(np.searchsorted(self._cumulative, s, side="right") - 1, 0, len(self._lengths) - 1))
        length = self._lengths[i]
        t = (s - self._cumulative[i]) / length if length > 0.0 else 0.0
        return self.points[i] + self._segments[i] * min(max(t, 0.0), 1.0)

    def advance(self, point: np.ndarray) -> float:
        """Move the progress to the route point nearest ``point`` (3,) ahead of it; returns the progress."""
        point = check_point(point, "point")
        if len(self._lengths) == 0:
            return self.progress
        s0, s1 = self.progress, self.progress + self.window
        cum = self._cumulative
        seg = np.flatnonzero((cum[1:] >= s0) & (cum[:-1] <= s1))
        if seg.size == 0:
            return self.progress
        lengths = self._lengths[seg]
        safe = np.where(lengths > 0.0, lengths, 1.0)
        t_min = np.where(lengths > 0.0, (s0 - cum[seg]) / safe, 0.0).clip(0.0, 1.0)
        t_max = np.where(lengths > 0.0, (s1 - cum[seg]) / safe, 0.0).clip(0.0, 1.0)
        d = self._segments[seg]
        t = np.einsum("ij,ij->i", point - self.points[seg], d) / (safe * safe)
        t = np.clip(t, t_min, t_max)
        gap = np.linalg.norm(self.points[seg] + d * t[:, None] - point, axis=1)
        k = int(np.argmin(gap))
        self.progress = max(self.progress, float(cum[seg[k]] + t[k] * lengths[k]))
        return self.progress

    def lookahead(self, point: np.ndarray, distance: float) -> np.ndarray:
        """The route point (3,) ``distance`` metres further along than the route point nearest ``point``."""
        return self.point_at(self.advance(point) + float(distance))

    def remaining(self, point: np.ndarray) -> float:
        """Arclength in metres from the route point nearest ``point`` (3,) to the end of the route."""
        return self.total - self.advance(point)
