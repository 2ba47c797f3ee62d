"""World: bounds, obstacles and the robot as a disc of footprint_radius plus the clearance C.

Every query is exact: circles are kept as centre and radius (never polygonised) and polygons are
measured with GEOS distances, so "clear" means no point of a segment comes closer than
`inflation` to any obstacle, not only sampled points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPolygon, Point, Polygon

from planners.errors import InvalidParameter

CLEAR_TOLERANCE = 1e-9  # metres; a segment at exactly the inflation distance counts as clear


@dataclass(frozen=True)
class Circle:
    center: tuple[float, float]
    radius: float = 0.0


@dataclass(frozen=True)
class PolygonObstacle:
    points: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Rectangle:
    min: tuple[float, float]
    max: tuple[float, float]


Obstacle = Circle | PolygonObstacle | Rectangle


def _finite(values, index: int, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(array)):
        raise InvalidParameter(f"obstacle {index}: {what} must be finite", f"obstacles.{index}")
    return array


def _polygon_of(obstacle: Obstacle, index: int) -> Polygon:
    where = f"obstacles.{index}"
    if isinstance(obstacle, Rectangle):
        lo, hi = _finite(obstacle.min, index, "min"), _finite(obstacle.max, index, "max")
        if lo.shape != (2,) or hi.shape != (2,) or np.any(lo >= hi):
            raise InvalidParameter(f"obstacle {index}: rectangle min must be < max", where)
        return shapely.box(lo[0], lo[1], hi[0], hi[1])
    points = _finite(obstacle.points, index, "points")
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 3:
        raise InvalidParameter(f"obstacle {index}: a polygon needs >= 3 points", where)
    polygon = Polygon(points)
    if polygon.area <= 1e-12:
        raise InvalidParameter(f"obstacle {index}: polygon is degenerate (zero area)", where)
    if not polygon.is_valid:
        reason = shapely.is_valid_reason(polygon)
        raise InvalidParameter(f"obstacle {index}: polygon is not simple ({reason})", where)
    return shapely.orient_polygons(polygon)


@dataclass(frozen=True)
class ConvexPiece:
    """A convex part of an obstacle: a disc (centre, radius) or a convex polygon."""

    center: np.ndarray | None = None
    radius: float = 0.0
    polygon: Polygon | None = None


@dataclass(frozen=True)
class World:
    """Bounds (min, max corners), obstacles, and how far the robot's centre must stay from them."""

    bounds_min: tuple[float, float]
    bounds_max: tuple[float, float]
    obstacles: tuple[Obstacle, ...] = ()
    footprint_radius: float = 0.0
    clearance: float = 0.0
    # Derived from the fields above (left out of equality and hashing):
    circles: np.ndarray = field(init=False, repr=False, compare=False)  # (K, 3): cx, cy, radius
    circle_list: tuple = field(init=False, repr=False, compare=False)  # plain floats, for loops
    polygons: tuple[Polygon, ...] = field(init=False, repr=False, compare=False)
    solid: MultiPolygon = field(init=False, repr=False, compare=False)
    pieces: tuple[ConvexPiece, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo = np.asarray(self.bounds_min, dtype=float)
        hi = np.asarray(self.bounds_max, dtype=float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise InvalidParameter("bounds: min must be finite and < max", "bounds")
        for name in ("footprint_radius", "clearance"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise InvalidParameter(f"{name} must be finite and >= 0", name)
        circles, polygons = [], []
        for index, obstacle in enumerate(self.obstacles):
            if isinstance(obstacle, Circle):
                center = _finite(obstacle.center, index, "center")
                radius = float(obstacle.radius)
                if center.shape != (2,) or not math.isfinite(radius) or radius < 0:
                    raise InvalidParameter(
                        f"obstacle {index}: circle needs a 2-D centre and radius >= 0",
                        f"obstacles.{index}",
                    )
                circles.append((center[0], center[1], radius))
            else:
                polygons.append(_polygon_of(obstacle, index))
        object.__setattr__(self, "circles", np.array(circles, dtype=float).reshape(-1, 3))
        object.__setattr__(self, "circle_list", tuple(circles))
        object.__setattr__(self, "polygons", tuple(polygons))
        solid = MultiPolygon(polygons)
        shapely.prepare(solid)
        object.__setattr__(self, "solid", solid)
        object.__setattr__(self, "pieces", self._convex_pieces())

    @property
    def inflation(self) -> float:
        """Least distance between the robot's centre and any obstacle: footprint + clearance."""
        return self.footprint_radius + self.clearance

    def in_bounds(self, point) -> bool:
        p = np.asarray(point, dtype=float)
        return bool(np.all(p >= self.bounds_min) and np.all(p <= self.bounds_max))

    def segments_clearance(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Exact least distance from each segment (M starts, M ends) to any obstacle."""
        starts = np.asarray(starts, dtype=float).reshape(-1, 2)
        ends = np.asarray(ends, dtype=float).reshape(-1, 2)
        best = np.full(len(starts), np.inf)
        if len(self.circles):
            centers, radii = self.circles[:, :2], self.circles[:, 2]
            ab = ends - starts
            denom = np.maximum(np.einsum("md,md->m", ab, ab), 1e-300)
            rel = centers[None, :, :] - starts[:, None, :]
            t = np.clip(np.einsum("mkd,md->mk", rel, ab) / denom[:, None], 0.0, 1.0)
            foot = starts[:, None, :] + t[..., None] * ab[:, None, :]
            gap = np.linalg.norm(foot - centers[None], axis=2) - radii[None]
            best = np.minimum(best, np.min(gap, axis=1))
        if self.polygons:
            lines = shapely.linestrings(np.stack([starts, ends], axis=1))
            same = np.all(starts == ends, axis=1)
            if np.any(same):
                lines[same] = shapely.points(starts[same])
            best = np.minimum(best, shapely.distance(lines, self.solid))
        return best

    def segments_clear(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Whether each segment keeps the inflation distance from every obstacle."""
        return self.segments_clearance(starts, ends) >= self.inflation - CLEAR_TOLERANCE

    def segment_clear(self, a, b) -> bool:
        """Scalar form of segments_clear, the planner's hot path (one call per OMPL edge)."""
        limit = self.inflation - CLEAR_TOLERANCE
        ax, ay = float(a[0]), float(a[1])
        dx, dy = float(b[0]) - ax, float(b[1]) - ay
        norm = dx * dx + dy * dy
        for cx, cy, radius in self.circle_list:
            t = 0.0 if norm == 0.0 else min(1.0, max(0.0, ((cx - ax) * dx + (cy - ay) * dy) / norm))
            if math.hypot(ax + t * dx - cx, ay + t * dy - cy) - radius < limit:
                return False
        if not self.polygons:
            return True
        shape = Point(ax, ay) if norm == 0.0 else LineString([(ax, ay), (ax + dx, ay + dy)])
        if limit > 0:  # dwithin is "<=": just below the limit means "closer than the limit"
            return not shapely.dwithin(shape, self.solid, math.nextafter(limit, 0.0))
        return not shapely.intersects(shape, self.solid)

    def is_free(self, point) -> bool:
        return self.in_bounds(point) and self.segment_clear(point, point)

    def polyline_clearance(self, points: np.ndarray) -> float:
        points = np.asarray(points, dtype=float)
        return float(np.min(self.segments_clearance(points[:-1], points[1:])))

    def _convex_pieces(self) -> tuple[ConvexPiece, ...]:
        """The obstacles as convex parts (a polygon by constrained Delaunay triangles)."""
        pieces = [ConvexPiece(center=c[:2].copy(), radius=float(c[2])) for c in self.circles]
        for polygon in self.polygons:
            if abs(polygon.convex_hull.area - polygon.area) <= 1e-12 * max(polygon.area, 1.0):
                pieces.append(ConvexPiece(polygon=polygon))
            else:
                triangles = shapely.constrained_delaunay_triangles(polygon).geoms
                pieces.extend(ConvexPiece(polygon=t) for t in triangles)
        return tuple(pieces)


def bounding_box(points: list, obstacles: tuple[Obstacle, ...], margin: float):
    """The box around the given points and obstacles, grown by margin on every side."""
    xy = [np.asarray(p, dtype=float) for p in points]
    for obstacle in obstacles:
        if isinstance(obstacle, Circle):
            c, r = np.asarray(obstacle.center, dtype=float), float(obstacle.radius)
            xy += [c - r, c + r]
        elif isinstance(obstacle, Rectangle):
            xy += [np.asarray(obstacle.min, dtype=float), np.asarray(obstacle.max, dtype=float)]
        else:
            xy += list(np.asarray(obstacle.points, dtype=float))
    stack = np.array(xy)
    return tuple(stack.min(axis=0) - margin), tuple(stack.max(axis=0) + margin)

