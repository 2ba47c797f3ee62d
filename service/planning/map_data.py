"""A stored map version as planning takes it: one frozen, cheaply pickled value.

The API process reads a version from the database once (an LRU keyed by its uid) and sends it
with every plan request that names it; numpy arrays pickle in microseconds, so this is cheaper
than a worker reading the database (see docs/benchmarks.md). The worker keeps the World built
from it (service/planning/pipeline.py), so the obstacles are decomposed and grown once per worker,
footprint and heading.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from planners.geometry.world import Circle, Obstacle, PolygonObstacle, Rectangle


@dataclass(frozen=True)
class MapData:
    id: str
    version: int
    uid: str  # unique to this stored version: what caches key on
    bounds: tuple[tuple[float, float], tuple[float, float]] | None  # a grid's extent
    extent: tuple[tuple[float, float], tuple[float, float]] | None  # the obstacles' box
    rectangles: np.ndarray  # (K, 4): min x, min y, max x, max y
    circles: np.ndarray  # (K, 3): centre x, centre y, radius
    polygons: tuple[np.ndarray, ...]  # each (N, 2)

    @property
    def pieces(self) -> int:
        """How many obstacles the map holds (what an export's estimate counts)."""
        return len(self.rectangles) + len(self.circles) + len(self.polygons)

    def obstacles(self) -> tuple[Obstacle, ...]:
        """Circles, rectangles, polygons: the order of the pieces in the map's World."""
        return (tuple(Circle((c[0], c[1]), c[2]) for c in self.circles.tolist())
                + tuple(Rectangle((r[0], r[1]), (r[2], r[3])) for r in self.rectangles.tolist())
                + tuple(PolygonObstacle(tuple(map(tuple, p.tolist()))) for p in self.polygons))

    @property
    def ref(self) -> dict:
        return {"id": self.id, "version": self.version}


def map_data(map_id: str, version: int, uid: str, summary: dict, obstacles: str) -> MapData:
    """The value from a stored version (its summary and obstacles JSON)."""
    items = json.loads(obstacles)
    rectangles = [o["min"] + o["max"] for o in items if o["type"] == "rectangle"]
    circles = [o["center"] + [o["radius"]] for o in items if o["type"] == "circle"]
    polygons = tuple(np.array(o["points"], dtype=float) for o in items if o["type"] == "polygon")
    return MapData(map_id, version, uid, _box(summary.get("bounds")), _box(summary.get("extent")),
                   np.array(rectangles, dtype=float).reshape(-1, 4),
                   np.array(circles, dtype=float).reshape(-1, 3), polygons)


def _box(value) -> tuple[tuple[float, float], tuple[float, float]] | None:
    return None if value is None else (tuple(value[0]), tuple(value[1]))
