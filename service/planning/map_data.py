"""A stored map version as planning takes it: one frozen value, read and parsed in the worker.

The API process does no geometry and parses no obstacles (issue 20): it checks that the version
exists and sends the worker a StoredMap (its names, its small summary and how to read its
obstacles from the store, a few hundred bytes whatever the map's size). The worker reads and
parses the version once into MapData (`load`, an LRU keyed by the version's uid) and keeps the
World built from it (service/planning/convert.py), so the obstacles are decomposed and grown
once per worker, footprint and heading.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Callable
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


@dataclass(frozen=True)
class StoredMap:
    """A stored version as the API process names it to a worker: never its obstacles."""

    id: str
    version: int
    uid: str  # unique to this stored version: what the worker's LRU keys on
    summary: dict  # as stored beside the obstacles: bounds, extent, counts
    read: Callable[[str], str]  # picklable: the obstacles JSON of a version uid, from the store

    @property
    def ref(self) -> dict:
        return {"id": self.id, "version": self.version}


CACHED_MAPS = 16  # MapData this worker keeps, by version uid
_loaded: OrderedDict[str, MapData] = OrderedDict()


def load(value: MapData | StoredMap | None) -> MapData | None:
    """The MapData of what a job names: a StoredMap read and parsed here (once per version, in
    this worker), a MapData as it is (benches and tests build their own)."""
    if not isinstance(value, StoredMap):
        return value
    if value.uid in _loaded:
        _loaded.move_to_end(value.uid)
        return _loaded[value.uid]
    data = map_data(value.id, value.version, value.uid, value.summary, value.read(value.uid))
    _loaded[value.uid] = data
    while len(_loaded) > CACHED_MAPS:
        _loaded.popitem(last=False)
    return data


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
