"""The robot's outline in its own frame, as a union of convex parts, and the configuration space.

A part is a convex core (a point, a segment or a convex polygon) grown by a radius, so discs,
stadiums and rounded polygons are all exact and a distance to a part is a GEOS distance to its
core minus the radius. The robot's own body is one such union
(planners/robot/body.py builds it as sim/model.py does).

With the heading held, the body only translates: it keeps distance C from an obstacle O exactly
when the reference point keeps distance C from O + (-A) for every part A turned to the heading
(the Minkowski sum with the reflected part). For a convex O that sum is again a core grown by a
radius: a disc O gives (centre - core, R + radius), a convex polygon O gives
(hull of O's vertices minus the core's, radius).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from planners.errors import InvalidParameter

# covers(): arcs as chords of 64 per quarter circle lie within 3e-5 m of a 0.35 m disc's arc
COVER_QUAD_SEGS, COVER_TOLERANCE_M = 64, 1e-4


@dataclass(frozen=True)
class Part:
    """A convex core (1 point, 2 segment ends, or >= 3 convex polygon vertices) grown by radius."""

    core: tuple[tuple[float, float], ...]
    radius: float = 0.0

    def turned(self, heading: float) -> np.ndarray:
        """The core's points turned from the robot frame by `heading` (radians)."""
        c, s = math.cos(heading), math.sin(heading)
        return np.asarray(self.core, dtype=float) @ np.array([[c, s], [-s, c]])


def core_geometry(points: np.ndarray) -> BaseGeometry:
    """A point, a segment or a convex polygon (the hull of the points), as GEOS geometry."""
    points = np.asarray(points, dtype=float)
    if len(points) == 1:
        return shapely.points(points[0])
    return shapely.MultiPoint(points).convex_hull


@dataclass(frozen=True)
class Footprint:
    """The robot's outline in its frame (x forward, y left, metres): a union of convex parts."""

    kind: str  # "body", "circle" or "polygon", as the request named it
    parts: tuple[Part, ...]
    source: str = "request"  # where the outline came from: "body", "request", a factsheet field

    @staticmethod
    def circle(radius: float) -> Footprint:
        if not math.isfinite(radius) or radius < 0:
            raise InvalidParameter("footprint radius must be finite and >= 0", "footprint")
        return Footprint("circle", (Part(((0.0, 0.0),), float(radius)),))

    @staticmethod
    def polygon(points, source: str = "request") -> Footprint:
        """A simple polygon: one part when convex, else its exact convex parts (never the
        hull, which would add area the robot does not cover)."""
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 3 or not np.all(
                np.isfinite(points)):
            raise InvalidParameter("a footprint polygon needs >= 3 finite 2-D points",
                                   "footprint.points")
        polygon = shapely.Polygon(points)
        if not polygon.is_valid:
            raise InvalidParameter("the footprint polygon must be simple (no self-crossing)",
                                   "footprint.points")
        if polygon.area <= 1e-12:
            raise InvalidParameter("the footprint polygon has no area", "footprint.points")
        return Footprint("polygon", tuple(Part(_vertices(p)) for p in convex_parts(polygon)),
                         source)

    @property
    def round(self) -> bool:
        """Discs about the reference point only (a circle footprint): the body is the same at
        every heading, so nothing derived from it depends on the heading."""
        return all(len(part.core) == 1 and part.core[0] == (0.0, 0.0) for part in self.parts)

    @property
    def reach(self) -> float:
        """The largest distance of any point of the outline from the reference point."""
        return max(float(np.max(np.linalg.norm(np.asarray(p.core), axis=1))) + p.radius
                   for p in self.parts)

    def shape(self, pose=(0.0, 0.0, 0.0), quad_segs: int = 16) -> BaseGeometry:
        """The outline at pose (x, y, heading) as one GEOS geometry (arcs as fine chords, so
        for drawing and for independent checks, never for the planner's exact tests)."""
        x, y, heading = pose
        shapes = [core_geometry(p.turned(heading) + (x, y)).buffer(p.radius, quad_segs)
                  if p.radius > 0 else core_geometry(p.turned(heading) + (x, y))
                  for p in self.parts]
        return shapely.union_all(shapes)

    def covers(self, other: Footprint, tolerance: float = COVER_TOLERANCE_M) -> bool:
        """Whether this outline holds `other` (both in the robot frame), to within `tolerance`
        (their arcs are drawn as chords)."""
        return bool(self.shape(quad_segs=COVER_QUAD_SEGS).buffer(tolerance).covers(
            other.shape(quad_segs=COVER_QUAD_SEGS)))


POINT = Footprint.circle(0.0)


def _vertices(polygon: shapely.Polygon) -> tuple[tuple[float, float], ...]:
    return tuple(map(tuple, np.asarray(polygon.exterior.coords[:-1]).tolist()))


def _convex(polygon: BaseGeometry) -> bool:
    return abs(polygon.convex_hull.area - polygon.area) <= 1e-9 * polygon.convex_hull.area


def convex_parts(polygon: shapely.Polygon) -> list[shapely.Polygon]:
    """Convex polygons whose union is exactly `polygon` (their vertices are its own): its
    hull when it is convex, else its constrained Delaunay triangles, two neighbours (sharing a
    side) merged while their union is convex (Hertel-Mehlhorn, greedily), so that fewer parts
    grow the obstacles."""
    if _convex(polygon):
        return [polygon.convex_hull]
    parts = list(shapely.constrained_delaunay_triangles(polygon).geoms)

    def sides(part: shapely.Polygon) -> set[frozenset]:
        ring = part.exterior.coords[:-1]
        return {frozenset((ring[k - 1], ring[k])) for k in range(len(ring))}

    edges = [sides(p) for p in parts]
    i = 0
    while i < len(parts):  # grow part i by each later neighbour it stays convex with
        j = i + 1
        while j < len(parts):
            if not edges[i] & edges[j]:  # no shared side
                j += 1
                continue
            a, b = parts[i], parts[j]
            hull = shapely.MultiPoint([*a.exterior.coords, *b.exterior.coords]).convex_hull
            if abs(hull.area - a.area - b.area) <= 1e-9 * hull.area:
                parts[i], edges[i] = hull, sides(hull)
                del parts[j], edges[j]
                j = i + 1  # part i changed: its earlier misses may merge now
            else:
                j += 1
        i += 1
    return parts


def grown(obstacle_cores: list[np.ndarray], obstacle_radii: np.ndarray, parts: tuple[Part, ...],
          heading: float) -> tuple[np.ndarray, np.ndarray]:
    """O + (-A) for each convex obstacle piece O (core points, radius) and each part A of the
    body turned to `heading`, piece by piece and part by part (piece-major): the cores (the
    hull of all vertex differences: a point, a segment or a convex polygon, as core_geometry
    makes them) and their radii. The differences of all cores with as many vertices and one
    part are one array, hulled in one GEOS call as lines through them (the same hulls as of
    their points, without making a point of each: a map's thousands of pieces took 5x as
    long)."""
    if not len(obstacle_cores):
        return np.array([], dtype=object), np.zeros(0)
    turned = [part.turned(heading) for part in parts]
    sizes = np.array([len(core) for core in obstacle_cores])
    hulls = np.empty(len(obstacle_cores) * len(turned), dtype=object)
    for size in np.unique(sizes):
        which = np.flatnonzero(sizes == size)
        cores = np.stack([np.asarray(obstacle_cores[i], dtype=float) for i in which])
        for j, part in enumerate(turned):
            diffs = (cores[:, :, None, :] - part[None, None, :, :]).reshape(len(which), -1, 2)
            through = shapely.points(diffs[:, 0]) if diffs.shape[1] == 1 else \
                shapely.linestrings(diffs)
            hulls[which * len(turned) + j] = shapely.convex_hull(through)
    radii = (np.asarray(obstacle_radii, dtype=float)[:, None]
             + np.array([part.radius for part in parts])[None, :]).ravel()
    return hulls, radii
