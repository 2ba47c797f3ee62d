"""Merge repeated and overlapping obstacles before planning, by exact set union.

Repeated obstacles multiply every clearance query and made the tightening QP degenerate (issue 9:
the README obstacle 300 times hung a worker). The merged tuple covers exactly the same points:
exact duplicates are dropped, a circle inside another circle is dropped, and polygons and
rectangles that repeat or overlap are replaced by their shapely union; coordinates are never
rounded. Circles stay circles (the World measures them exactly), so a circle that only overlaps a
polygon is kept as it is. A union with a hole (free space ringed by obstacles) is not merged, as
an obstacle has no holes; nor is a malformed shape, so that World still names it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from planners.geometry.world import Circle, Obstacle, PolygonObstacle, Rectangle

AREA_EPS = 1e-12  # World's least polygon area; smaller shapes are left for World to refuse


@dataclass(frozen=True)
class Merged:
    obstacles: tuple[Obstacle, ...]
    origins: tuple[int, ...]  # per merged obstacle, the index of the first input it came from


def merge(obstacles: tuple[Obstacle, ...]) -> Merged:
    """The same obstacle set, smaller: circles first, then polygons, in first-seen order."""
    first: dict[Obstacle, int] = {}
    for index, obstacle in enumerate(obstacles):
        first.setdefault(obstacle, index)
    circles = [o for o in first if isinstance(o, Circle)]
    out = [(circles[i], first[circles[i]]) for i in _uncovered(circles)]
    out += _polygons([o for o in first if not isinstance(o, Circle)], first)
    return Merged(tuple(o for o, _ in out), tuple(i for _, i in out))


def _uncovered(circles: list[Circle]) -> list[int]:
    """Indices of the circles not inside another one (of two equal ones, the first is kept)."""
    if not circles:
        return []
    centers = np.array([c.center for c in circles], dtype=float)
    radii = np.array([c.radius for c in circles], dtype=float)
    gap = np.linalg.norm(centers[:, None] - centers[None], axis=2)
    inside = gap + radii[:, None] <= radii[None]  # [i, j]: circle i lies within circle j
    earlier = np.tril(np.ones_like(inside), -1)  # j < i
    covered = inside & (~inside.T | earlier)
    np.fill_diagonal(covered, False)
    return [int(i) for i in np.flatnonzero(~covered.any(axis=1))]


def _polygons(shapes: list[Obstacle], first: dict[Obstacle, int]) -> list[tuple[Obstacle, int]]:
    if not shapes:
        return []
    geometries = _geometries(shapes)
    good = [g is not None for g in geometries]
    indexed = np.array([g if g is not None else Polygon() for g in geometries], dtype=object)
    a, b = shapely.STRtree(indexed).query(indexed, predicate="intersects")
    joined = [(i, j) for i, j in zip(a, b, strict=True) if good[i] and good[j]]
    out = []
    for members in _components(len(shapes), joined):
        origin = first[shapes[members[0]]]
        if len(members) == 1:
            out.append((shapes[members[0]], origin))
            continue
        union = shapely.union_all([geometries[m] for m in members])
        parts = getattr(union, "geoms", [union])
        if any(part.interiors for part in parts):
            out += [(shapes[m], first[shapes[m]]) for m in members]
        else:
            out += [(PolygonObstacle(tuple(tuple(p) for p in part.exterior.coords[:-1])), origin)
                    for part in parts]
    return out


def _geometries(shapes: list[Obstacle]) -> list[Polygon | None]:
    """_geometry of each shape, built in bulk (GEOS makes all the polygons in one call, as many
    as a map's 50 000 took seconds one by one); shape by shape if the bulk call refuses one."""
    polygons = [k for k, o in enumerate(shapes) if not isinstance(o, Rectangle)]
    try:
        rings = [np.asarray(shapes[k].points, dtype=float).reshape(-1, 2) for k in polygons]
        counts = [len(ring) for ring in rings]
        made = shapely.polygons(shapely.linearrings(
            np.concatenate(rings), indices=np.repeat(np.arange(len(rings)), counts))) \
            if rings else np.array([], dtype=object)
    except (ValueError, TypeError, shapely.errors.GEOSException):
        return [_geometry(o) for o in shapes]
    out: list[Polygon | None] = [None] * len(shapes)
    for k, shape in zip(polygons, made, strict=True):
        out[k] = shape
    for k, obstacle in enumerate(shapes):
        if isinstance(obstacle, Rectangle):
            out[k] = _geometry(obstacle)
    keep = np.array([g is not None for g in out])
    ok = np.zeros(len(out), dtype=bool)
    if np.any(keep):
        kept = np.array([g for g in out if g is not None], dtype=object)
        ok[keep] = shapely.is_valid(kept) & (shapely.area(kept) > AREA_EPS)
    return [g if good else None for g, good in zip(out, ok, strict=True)]


def _geometry(obstacle: Obstacle) -> Polygon | None:
    """The shape as a valid polygon, or None if World would refuse it (it is then not merged)."""
    try:
        if isinstance(obstacle, Rectangle):
            if not all(lo < hi for lo, hi in zip(obstacle.min, obstacle.max, strict=True)):
                return None
            shape = shapely.box(*obstacle.min, *obstacle.max)
        else:
            shape = Polygon(obstacle.points)
    except (ValueError, TypeError):
        return None
    return shape if shape.is_valid and shape.area > AREA_EPS else None


def _components(count: int, pairs: list[tuple[int, int]]) -> list[list[int]]:
    """Groups of indices joined by the pairs, each group in index order, groups by first index."""
    parent = list(range(count))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in pairs:
        ra, rb = root(int(a)), root(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for i in range(count):
        groups.setdefault(root(i), []).append(i)
    return list(groups.values())
