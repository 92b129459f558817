"""The world the spiders walk in: the static surface and what is built on it once and shared by every
spider (the polygon sensor's connectivity map, route graphs per bridge reach, open-border indices)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from mathutils import Vector

from .borders import Borders
from .orientation import PolygonTracker
from .route import RouteGraph
from .surface import Surface
from .topology import boundary_edges

MAX_GRAPHS = 4
"""Route graphs (and border indices) kept per world, one per bridge reach (spider size)."""


@dataclass
class World:
    """The static surface and its sensors, shared by every spider in it."""

    surface: Surface
    tracker: PolygonTracker
    route_graphs: dict = field(default_factory=dict)  # route graphs by bridge reach (see route)
    rims: dict = field(default_factory=dict)  # open-border indices by piece length (see nearest_rim)

    @classmethod
    def build(cls, vertices: np.ndarray, triangles: np.ndarray) -> World:
        surface = Surface(vertices, triangles)
        return cls(surface, PolygonTracker(surface))

    def nearest_rim(self, point, radius: float) -> tuple[Vector, float] | None:
        """The point (3,) of the surface's open borders nearest ``point`` (3,) and its distance in metres,
        if within ``radius`` metres; None otherwise or on a closed surface.

        The index of the borders is built on first use for each radius (wandering spiders avoid walking
        off a terrain's edge onto its underside), from the rim edges cut into pieces of about ``radius``
        (a bounded number per edge: its size depends on the mesh, never on the spider's size).
        """
        key = float(f"{radius:.4g}")  # spans read from Blender's single-precision settings differ in the 8th digit
        borders = self.rims.get(key, self.rims)
        if borders is self.rims:
            if len(self.rims) >= MAX_GRAPHS:
                self.rims.pop(next(iter(self.rims)))
            tris, welded = self.tracker.welded  # the connectivity map the tracker already built
            rim = boundary_edges(tris)
            borders = self.rims[key] = Borders(welded[rim[:, 0]], welded[rim[:, 1]], key) if len(rim) else None
        return None if borders is None else borders.nearest(point, radius)

    def route(self, start: np.ndarray, goal: np.ndarray, reach: float):
        """A polyline over the surface from ``start`` to ``goal`` (both (3,)), or None if unreachable.

        ``reach`` (metres) is the widest gap between separate objects the route may jump; one route graph is
        built (on first use) and kept per reach, so spiders of different sizes on one world each get theirs.
        """
        key = float(f"{reach:.4g}")
        graph = self.route_graphs.get(key)
        if graph is None:
            if len(self.route_graphs) >= MAX_GRAPHS:  # a span slider dragged in the preview: keep the latest
                self.route_graphs.pop(next(iter(self.route_graphs)))
            graph = self.route_graphs[key] = RouteGraph.build(self.surface.vertices, self.surface.triangles,
                                                              self.surface.bvh, key)
        return graph.path(start, goal)
