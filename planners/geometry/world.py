"""World: bounds, obstacles, and the robot's body with the clearance C it must keep from them.

Every query is exact. With the heading held the body only translates, so the world is kept as
configuration-space pieces: each convex part of each obstacle grown by each convex part of the
reflected body turned to the heading (planners/geometry/footprint.py), a GEOS core plus a
radius. The clearance of the body at a reference point, or along a straight move of it, is the
least GEOS distance to a core minus its radius: discs stay discs, nothing is polygonised.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from planners.errors import InvalidParameter
from planners.geometry.footprint import POINT, Footprint, grown
from planners.geometry.rings import convex_rings

CLEAR_TOLERANCE = 1e-9  # metres; a move at exactly the clearance counts as clear
TREE_ABOVE_PIECES = 48  # measured: below this a Python bounding-circle pass beats a tree query
QUERY_PIECE_M = 4.0  # segments_clear queries the tree with pieces of moves at most this long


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


def _boxes(obstacles: tuple[Obstacle, ...]) -> dict[int, Polygon]:
    """The rectangles' polygons by index, made in one GEOS call (a map's thousands: one at a
    time they took a third of its World's build); empty when any rectangle is malformed, so
    _polygon_of meets it in order and names it."""
    at = [i for i, o in enumerate(obstacles) if isinstance(o, Rectangle)]
    try:
        lo = np.array([obstacles[i].min for i in at], dtype=float).reshape(len(at), 2)
        hi = np.array([obstacles[i].max for i in at], dtype=float).reshape(len(at), 2)
    except (TypeError, ValueError):
        return {}
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        return {}
    return dict(zip(at, shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]).tolist(),
                    strict=True))


@dataclass(frozen=True)
class ConvexPiece:
    """A convex part of an obstacle: a disc (centre, radius) or a convex polygon."""

    center: np.ndarray | None = None
    radius: float = 0.0
    polygon: Polygon | None = None

    @property
    def core(self) -> np.ndarray:
        if self.polygon is None:
            return self.center[None, :]
        return np.asarray(self.polygon.exterior.coords[:-1], dtype=float)


def _rings(polygons: np.ndarray) -> list[np.ndarray]:
    """Each polygon's vertices (the closing one left out; a World's polygons have no holes),
    read in one GEOS call."""
    coords, owner = shapely.get_coordinates(polygons, return_index=True)
    if not len(coords):
        return []
    return [ring[:-1] for ring in np.split(coords, np.flatnonzero(np.diff(owner)) + 1)]


def _cores(pieces: tuple[ConvexPiece, ...]) -> list[np.ndarray]:
    """Each piece's `core`, the polygons' read at once."""
    rings = iter(_rings(np.asarray([p.polygon for p in pieces if p.polygon is not None],
                                   dtype=object)))
    return [p.center[None, :] if p.polygon is None else next(rings) for p in pieces]


@dataclass(frozen=True)
class World:
    """Bounds (min, max corners) for the reference point, obstacles, the body and its heading,
    and the clearance C kept between the body outline and every obstacle.

    `footprint` may be given as a number, the radius of a disc robot (0: the paper's point).
    """

    bounds_min: tuple[float, float]
    bounds_max: tuple[float, float]
    obstacles: tuple[Obstacle, ...] = ()
    footprint: Footprint | float = POINT
    clearance: float = 0.0
    heading: float = 0.0
    # Derived from the fields above (left out of equality and hashing):
    circles: np.ndarray = field(init=False, repr=False, compare=False)  # (K, 3): cx, cy, radius
    polygons: tuple[Polygon, ...] = field(init=False, repr=False, compare=False)
    pieces: tuple[ConvexPiece, ...] = field(init=False, repr=False, compare=False)
    cores: np.ndarray = field(init=False, repr=False, compare=False)  # configuration space
    radii: np.ndarray = field(init=False, repr=False, compare=False)
    tree: shapely.STRtree = field(init=False, repr=False, compare=False)
    bounding_circles: tuple = field(init=False, repr=False, compare=False)  # (cx, cy, r) floats
    # What planners derive from the pieces (a grown union, a grid), keyed by clearance and
    # bounds; shared by with_clearance copies, so a cached World keeps it across requests.
    memo: dict = field(init=False, repr=False, compare=False)
    base: World | None = field(init=False, repr=False, compare=False)  # see with_obstacles

    def __post_init__(self) -> None:
        lo = np.asarray(self.bounds_min, dtype=float)
        hi = np.asarray(self.bounds_max, dtype=float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise InvalidParameter("bounds: min must be finite and < max", "bounds")
        if not isinstance(self.footprint, Footprint):
            object.__setattr__(self, "footprint", Footprint.circle(float(self.footprint)))
        for name in ("clearance", "heading"):
            value = getattr(self, name)
            if not math.isfinite(value) or (name == "clearance" and value < 0):
                raise InvalidParameter(f"{name} must be finite and >= 0", name)
        circles, polygons = [], []
        boxes = _boxes(self.obstacles)
        for index, obstacle in enumerate(self.obstacles):
            if index in boxes:
                polygons.append(boxes[index])
            elif isinstance(obstacle, Circle):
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
        object.__setattr__(self, "polygons", tuple(polygons))
        object.__setattr__(self, "pieces", self._convex_pieces())
        cores, radii = grown(_cores(self.pieces),
                             np.array([piece.radius for piece in self.pieces]),
                             self.footprint.parts, self.heading)
        object.__setattr__(self, "cores", cores)
        object.__setattr__(self, "radii", radii)
        self._index()

    def _index(self) -> None:
        object.__setattr__(self, "tree", shapely.STRtree(self.cores))
        shapely.prepare(self.cores)
        box = shapely.bounds(self.cores).reshape(-1, 4)
        circles = np.column_stack([(box[:, 0] + box[:, 2]) / 2, (box[:, 1] + box[:, 3]) / 2,
                                   np.hypot(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]) / 2
                                   + self.radii])
        object.__setattr__(self, "bounding_circles", tuple(map(tuple, circles.tolist())))
        object.__setattr__(self, "memo", {})
        object.__setattr__(self, "base", None)

    def with_obstacles(self, obstacles: tuple[Obstacle, ...], bounds_min=None,
                       bounds_max=None) -> World:
        """This world with more obstacles (and other bounds, if given), its pieces reused: only
        the added obstacles are decomposed and grown. A map's World is cached and the request's
        own obstacles are added on top; a malformed one is named by its index in `obstacles`."""
        lo = self.bounds_min if bounds_min is None else tuple(bounds_min)
        hi = self.bounds_max if bounds_max is None else tuple(bounds_max)
        if not obstacles:
            if (lo, hi) == (self.bounds_min, self.bounds_max):
                return self
            other = copy.copy(self)
            object.__setattr__(other, "bounds_min", lo)
            object.__setattr__(other, "bounds_max", hi)
            return other
        extra = World(lo, hi, tuple(obstacles), self.footprint, self.clearance, self.heading)
        joined = copy.copy(self)
        for name in ("bounds_min", "bounds_max"):
            object.__setattr__(joined, name, getattr(extra, name))
        object.__setattr__(joined, "obstacles", self.obstacles + extra.obstacles)
        object.__setattr__(joined, "circles", np.vstack([self.circles, extra.circles]))
        object.__setattr__(joined, "polygons", self.polygons + extra.polygons)
        object.__setattr__(joined, "pieces", self.pieces + extra.pieces)
        object.__setattr__(joined, "cores", np.concatenate([self.cores, extra.cores]))
        object.__setattr__(joined, "radii", np.concatenate([self.radii, extra.radii]))
        joined._index()
        object.__setattr__(joined, "base", self)
        return joined

    def only(self, pieces) -> World:
        """This world with only the pieces at the indices `pieces` (in order), each then an
        obstacle of its own; nothing is decomposed, grown or checked again, so a piece too thin
        to be given as an obstacle (an edge of a 1e-9 m rectangle) is kept as it is."""
        chosen = [int(i) for i in pieces]
        parts = len(self.footprint.parts)
        rows = [i * parts + k for i in chosen for k in range(parts)]
        kept = tuple(self.pieces[i] for i in chosen)
        subset = copy.copy(self)
        object.__setattr__(subset, "obstacles", tuple(
            Circle(tuple(p.center.tolist()), p.radius) if p.polygon is None
            else PolygonObstacle(tuple(map(tuple, p.polygon.exterior.coords[:-1])))
            for p in kept))
        object.__setattr__(subset, "circles", np.array(
            [(*p.center, p.radius) for p in kept if p.polygon is None],
            dtype=float).reshape(-1, 3))
        object.__setattr__(subset, "polygons", tuple(p.polygon for p in kept
                                                     if p.polygon is not None))
        object.__setattr__(subset, "pieces", kept)
        object.__setattr__(subset, "cores", self.cores[rows] if rows else np.array(
            [], dtype=object))
        object.__setattr__(subset, "radii", self.radii[rows])
        subset._index()
        return subset

    @property
    def influence(self) -> float:
        """How far beyond an obstacle the reference point can be held off by it: the body's
        reach plus the clearance (the inflation of a disc robot)."""
        return self.footprint.reach + self.clearance

    @property
    def max_radius(self) -> float:
        return float(self.radii.max()) if len(self.radii) else 0.0

    def with_clearance(self, clearance: float) -> World:
        """The same world and body keeping another clearance (the pieces do not depend on it,
        so they are shared, not rebuilt)."""
        if not math.isfinite(clearance) or clearance < 0:
            raise InvalidParameter("clearance must be finite and >= 0", "clearance")
        other = copy.copy(self)
        object.__setattr__(other, "clearance", float(clearance))
        return other

    def at_heading(self, heading: float) -> World:
        """The same obstacles, bounds, body and clearance with the body turned to `heading`
        (the configuration-space pieces depend on it, so they are grown again, once per
        heading: kept in this world's memo)."""
        if heading == self.heading:
            return self
        if self.footprint.round:  # the same pieces, and what planners derived from them
            other = copy.copy(self)
            object.__setattr__(other, "heading", float(heading))
            return other
        key = ("at_heading", float(heading))
        if key not in self.memo:
            self.memo[key] = World(self.bounds_min, self.bounds_max, self.obstacles,
                                   self.footprint, self.clearance, float(heading))
        return self.memo[key].with_clearance(self.clearance)

    def in_bounds(self, point) -> bool:
        p = np.asarray(point, dtype=float)
        return bool(np.all(p >= self.bounds_min) and np.all(p <= self.bounds_max))

    def segments_clearance(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Exact least distance from the body to any obstacle while its reference point moves
        along each segment (M starts, M ends); inf without obstacles."""
        starts = np.asarray(starts, dtype=float).reshape(-1, 2)
        ends = np.asarray(ends, dtype=float).reshape(-1, 2)
        best = np.full(len(starts), np.inf)
        if not len(self.radii) or not len(starts):
            return best
        lines = _moves(starts, ends)
        # The nearest core bounds the answer: no piece further than that plus the spread of the
        # radii can be the closest once radii are subtracted.
        near, core_gap = self.tree.query_nearest(lines, return_distance=True, all_matches=False)
        reach = np.full(len(starts), np.inf)
        reach[near[0]] = core_gap
        spread = self.max_radius - float(self.radii.min())
        which, piece = self.tree.query(lines, predicate="dwithin", distance=reach + spread + 1e-9)
        gaps = shapely.distance(lines[which], self.cores[piece]) - self.radii[piece]
        np.minimum.at(best, which, gaps)
        return best

    def segments_clear(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Whether each move keeps the clearance from every obstacle: no piece closer than it
        (the same test as segments_clearance >= clearance, without finding the nearest).
        Long moves are queried in pieces of at most QUERY_PIECE_M, whose small boxes meet few
        pieces' boxes in the tree (a move across a warehouse meets thousands)."""
        starts = np.asarray(starts, dtype=float).reshape(-1, 2)
        ends = np.asarray(ends, dtype=float).reshape(-1, 2)
        clear = np.ones(len(starts), dtype=bool)
        if not len(self.radii) or not len(starts):
            return clear
        counts = np.maximum(1, np.ceil(np.linalg.norm(ends - starts, axis=1)
                                       / QUERY_PIECE_M)).astype(int)
        owner = np.repeat(np.arange(len(starts)), counts)
        step = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
        t0, t1 = step / counts[owner], (step + 1) / counts[owner]
        delta = ends[owner] - starts[owner]
        a = starts[owner] + t0[:, None] * delta
        b = np.where((step + 1 == counts[owner])[:, None], ends[owner],
                     starts[owner] + t1[:, None] * delta)
        lines = _moves(a, b)
        limit = self.clearance - CLEAR_TOLERANCE
        which, piece = self.tree.query(lines, predicate="dwithin",
                                       distance=max(limit + self.max_radius, 0.0))
        gaps = shapely.distance(lines[which], self.cores[piece]) - self.radii[piece]
        clear[owner[which[gaps < limit]]] = False
        return clear

    def segment_clear(self, a, b) -> bool:
        """Scalar form of segments_clear, the planner's hot path (one call per OMPL edge).

        Pieces whose bounding circle is further than the clearance are skipped in plain Python
        (faster than a tree query for the few dozen pieces of a typical world); the rest get the
        exact GEOS distance.
        """
        if not len(self.radii):
            return True
        ax, ay = float(a[0]), float(a[1])
        dx, dy = float(b[0]) - ax, float(b[1]) - ay
        limit = self.clearance - CLEAR_TOLERANCE
        norm = dx * dx + dy * dy
        shape = Point(ax, ay) if norm == 0.0 else LineString([(ax, ay), (ax + dx, ay + dy)])
        if len(self.bounding_circles) > TREE_ABOVE_PIECES:  # boxes that overlap, then exact
            grow = limit + self.max_radius
            near = self.tree.query(shapely.box(min(ax, ax + dx) - grow, min(ay, ay + dy) - grow,
                                               max(ax, ax + dx) + grow, max(ay, ay + dy) + grow))
        else:
            near = []
            for index, (cx, cy, reach) in enumerate(self.bounding_circles):
                t = 0.0 if norm == 0.0 else min(1.0, max(0.0, ((cx - ax) * dx + (cy - ay) * dy)
                                                         / norm))
                if math.hypot(ax + t * dx - cx, ay + t * dy - cy) - reach < limit:
                    near.append(index)
        if not len(near):
            return True
        # dwithin is "<=" (and uses the prepared cores): just below the limit is "closer than"
        reach = np.maximum(np.nextafter(limit + self.radii[near], -np.inf), 0.0)
        return not bool(np.any(shapely.dwithin(shape, self.cores[near], reach)))

    def is_free(self, point) -> bool:
        return self.in_bounds(point) and self.segment_clear(point, point)

    def polyline_clearance(self, points: np.ndarray) -> float:
        points = np.asarray(points, dtype=float)
        return float(np.min(self.segments_clearance(points[:-1], points[1:])))

    def _convex_pieces(self) -> tuple[ConvexPiece, ...]:
        """The obstacles as convex parts (a polygon by constrained Delaunay triangles)."""
        pieces = [ConvexPiece(center=c[:2].copy(), radius=float(c[2])) for c in self.circles]
        polygons = np.asarray(self.polygons, dtype=object)
        convex = convex_rings(_rings(polygons))[1]  # surely convex: every turn one way
        doubt = np.flatnonzero(~convex)  # else convex when its hull adds no area
        area = shapely.area(polygons[doubt])
        convex[doubt] = np.abs(shapely.area(shapely.convex_hull(polygons[doubt])) - area) \
            <= 1e-12 * np.maximum(area, 1.0)
        for polygon, whole in zip(self.polygons, convex.tolist(), strict=True):
            if whole:
                pieces.append(ConvexPiece(polygon=polygon))
            else:
                triangles = shapely.constrained_delaunay_triangles(polygon).geoms
                pieces.extend(ConvexPiece(polygon=t) for t in triangles)
        return tuple(pieces)


def _moves(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Segments as GEOS geometries; a move of zero length is its point."""
    lines = shapely.linestrings(np.stack([starts, ends], axis=1))
    same = np.all(starts == ends, axis=1)
    if np.any(same):
        lines[same] = shapely.points(starts[same])
    return lines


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
