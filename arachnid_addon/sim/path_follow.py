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

    A closed course (a cyclic path walked until the bake ends) sets ``loop_from``: the polyline's end is
    the point at arclength ``loop_from``, and the progress runs on past the end, round the loop again and
    again (arclengths beyond ``total`` wrap back into the loop). The queries take an optional ``upto``
    (metres of arclength): the progress never passes it (a stop on the way).

    Attributes
    ----------
    points : (K, 3) float array, the route, metres; ``K >= 1``.
    window : metres of arclength ahead of the progress searched by each query (inf: all the rest).
    progress : metres of arclength already covered (laps included on a loop).
    loop_from : arclength (metres) where the loop starts, or None for a route that ends.
    """

    points: np.ndarray
    window: float = math.inf
    progress: float = 0.0
    loop_from: float | None = None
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
        if self.loop_from is not None:
            self.loop_from = float(self.loop_from)
            if not 0.0 <= self.loop_from < self.total:
                raise ValueError(f"loop_from must be in [0, {self.total}) metres, got {self.loop_from}")
            self.progress = max(float(self.progress), 0.0)
            return
        self.progress = float(np.clip(self.progress, 0.0, self.total))

    @property
    def total(self) -> float:
        """Arclength of the whole route, metres."""
        return float(self._cumulative[-1])

    def wrap(self, s: float) -> float:
        """Arclength ``s`` (metres, laps included) as an arclength on the polyline: past the end of a loop,
        back round it; otherwise unchanged."""
        s = float(s)
        if self.loop_from is None or s <= self.total:
            return s
        return self.loop_from + (s - self.loop_from) % (self.total - self.loop_from)

    def point_at(self, s: float) -> np.ndarray:
        """The polyline point (3,) at arclength ``s`` metres, clamped to the route (wrapped round a loop)."""
        s = max(self.wrap(s), 0.0)
        if len(self._lengths) == 0 or s >= self.total:
            return self.points[-1].copy()
        i = int(np.clip(np.searchsorted(self._cumulative, s, side="right") - 1, 0, len(self._lengths) - 1))
        length = self._lengths[i]
        t = (s - self._cumulative[i]) / length if length > 0.0 else 0.0
        return self.points[i] + self._segments[i] * min(max(t, 0.0), 1.0)

    def advance(self, point: np.ndarray, upto: float = math.inf) -> float:
        """Move the progress to the route point nearest ``point`` (3,) ahead of it, not past arclength
        ``upto``; returns the progress."""
        point = check_point(point, "point")
        if len(self._lengths) == 0:
            return self.progress
        if self.loop_from is not None:
            return self._advance_loop(point, upto)
        s0, s1 = self.progress, min(self.progress + self.window, upto)
        if s1 <= s0:
            return self.progress
        found = self._nearest(point, s0, s1)
        if found is not None:
            self.progress = max(self.progress, found[0])
        return self.progress

    def _advance_loop(self, point: np.ndarray, upto: float) -> float:
        """:meth:`advance` round a loop: the window searched piece by piece, wrapping past the end."""
        lap = self.total - self.loop_from
        s0 = self.progress
        s1 = min(s0 + min(self.window, lap), upto)
        best, start = None, s0
        while start < s1:
            local = self.wrap(start)
            if local >= self.total:  # exactly at the end: the same point as the loop's start
                local = self.loop_from
            piece = min(s1 - start, self.total - local)
            found = self._nearest(point, local, local + piece)
            if found is not None and (best is None or found[1] < best[1]):
                best = (found[0] - local + start, found[1])
            start += max(piece, 1e-12 * max(lap, 1.0))
        if best is not None:
            self.progress = max(self.progress, best[0])
        return self.progress

    def _nearest(self, point: np.ndarray, s0: float, s1: float) -> tuple[float, float] | None:
        """The arclength of the polyline point nearest ``point`` between arclengths ``s0`` and ``s1``, and
        its distance (metres); None when no segment lies there."""
        cum = self._cumulative
        seg = np.flatnonzero((cum[1:] >= s0) & (cum[:-1] <= s1))
        if seg.size == 0:
            return None
        lengths = self._lengths[seg]
        safe = np.where(lengths > 0.0, lengths, 1.0)
        t_min = np.where(lengths > 0.0, (s0 - cum[seg]) / safe, 0.0).clip(0.0, 1.0)
        t_max = np.where(lengths > 0.0, (s1 - cum[seg]) / safe, 0.0).clip(0.0, 1.0)
        d = self._segments[seg]
        t = np.einsum("ij,ij->i", point - self.points[seg], d) / (safe * safe)
        t = np.clip(t, t_min, t_max)
        gap = np.linalg.norm(self.points[seg] + d * t[:, None] - point, axis=1)
        k = int(np.argmin(gap))
        return float(cum[seg[k]] + t[k] * lengths[k]), float(gap[k])

    def lookahead(self, point: np.ndarray, distance: float) -> np.ndarray:
        """The route point (3,) ``distance`` metres further along than the route point nearest ``point``."""
        return self.point_at(self.advance(point) + float(distance))

    def remaining(self, point: np.ndarray) -> float:
        """Arclength in metres from the route point nearest ``point`` (3,) to the end of the route (inf round
        a loop)."""
        if self.loop_from is not None:
            self.advance(point)
            return math.inf
        return self.total - self.advance(point)
