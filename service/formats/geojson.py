"""Obstacles from GeoJSON polygons in the map frame (metres, not longitude and latitude).

A Polygon, MultiPolygon, Feature, FeatureCollection or GeometryCollection; every polygon is an
obstacle. A polygon with holes (free space ringed by an obstacle) is cut into its constrained
Delaunay triangles, exactly, since a mecaplan obstacle has no holes. Anything else (points,
lines, a ring that does not close, a self-crossing ring) is refused naming where it is.
"""

from __future__ import annotations

import math

import shapely
from shapely.geometry import Polygon

from planners.errors import MecaplanError
from planners.geometry.world import Obstacle, PolygonObstacle

MAX_DEPTH = 3  # FeatureCollection > Feature > GeometryCollection


def _invalid(detail: str, field: str) -> MecaplanError:
    return MecaplanError(detail, field, code="INVALID_MAP")


def obstacles_from_geojson(document: object, limit: int, field: str = "geojson",
                           coordinate_limit_m: float = math.inf) -> tuple[Obstacle, ...]:
    """The document's polygons as obstacles; MAP_TOO_COMPLEX beyond `limit` of them; a
    position past `coordinate_limit_m` (what a plan request may name) is INVALID_MAP naming
    it."""
    out: list[Obstacle] = []
    _collect(document, field, out, limit, 0, coordinate_limit_m)
    if not out:
        raise _invalid("the GeoJSON holds no polygon", field)
    return tuple(out)


def _collect(node: object, field: str, out: list, limit: int, depth: int,
             reach: float) -> None:
    if not isinstance(node, dict) or not isinstance(node.get("type"), str):
        raise _invalid("a GeoJSON object with a type is expected", field)
    kind = node["type"]
    if kind == "FeatureCollection" and depth < MAX_DEPTH:
        features = node.get("features")
        if not isinstance(features, list):
            raise _invalid("a FeatureCollection needs a features list", f"{field}.features")
        for i, feature in enumerate(features):
            _collect(feature, f"{field}.features.{i}", out, limit, depth + 1, reach)
    elif kind == "Feature" and depth < MAX_DEPTH:
        _collect(node.get("geometry"), f"{field}.geometry", out, limit, depth + 1, reach)
    elif kind == "GeometryCollection" and depth < MAX_DEPTH:
        geometries = node.get("geometries")
        if not isinstance(geometries, list):
            raise _invalid("a GeometryCollection needs a geometries list", f"{field}.geometries")
        for i, geometry in enumerate(geometries):
            _collect(geometry, f"{field}.geometries.{i}", out, limit, depth + 1, reach)
    elif kind == "Polygon":
        _polygon(node.get("coordinates"), f"{field}.coordinates", out, limit, reach)
    elif kind == "MultiPolygon":
        parts = node.get("coordinates")
        if not isinstance(parts, list):
            raise _invalid("MultiPolygon coordinates must be a list", f"{field}.coordinates")
        for i, rings in enumerate(parts):
            _polygon(rings, f"{field}.coordinates.{i}", out, limit, reach)
    else:
        raise _invalid(f"a GeoJSON {kind} is not an obstacle: give Polygons or MultiPolygons",
                       f"{field}.type")


def _ring(value: object, field: str, reach: float) -> list[tuple[float, float]]:
    if not isinstance(value, list) or len(value) < 4:
        raise _invalid("a linear ring needs at least 4 positions", field)
    points = []
    for i, position in enumerate(value):
        if (not isinstance(position, list) or len(position) < 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool)
                           and math.isfinite(v) for v in position[:2])):
            raise _invalid("a position is [x, y] in finite metres", f"{field}.{i}")
        if max(abs(position[0]), abs(position[1])) > reach:
            raise _invalid(f"a position must lie within {reach:g} m of the origin, got "
                           f"{position[:2]}", f"{field}.{i}")
        points.append((float(position[0]), float(position[1])))
    if points[0] != points[-1]:
        raise _invalid("a linear ring must end where it starts", field)
    return points[:-1]


def _polygon(rings: object, field: str, out: list, limit: int, reach: float) -> None:
    if not isinstance(rings, list) or not rings:
        raise _invalid("a Polygon is a list of linear rings", field)
    shell, *holes = (_ring(r, f"{field}.{i}", reach) for i, r in enumerate(rings))
    polygon = Polygon(shell, holes)
    if not polygon.is_valid or polygon.area <= 1e-12:
        raise _invalid(f"the polygon is not simple or has no area "
                       f"({shapely.is_valid_reason(polygon)})", field)
    parts = ([polygon] if not holes
             else list(shapely.constrained_delaunay_triangles(polygon).geoms))
    if len(out) + len(parts) > limit:
        raise MecaplanError(f"the GeoJSON makes more than {limit} obstacles", field,
                            code="MAP_TOO_COMPLEX")
    out += [PolygonObstacle(tuple(part.exterior.coords[:-1])) for part in parts]
