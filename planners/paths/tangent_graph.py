"""The exact shortest path with the heading held: bitangents and boundary arcs, searched by A*.

Every configuration-space piece is a convex core (point, segment or polygon) grown by a radius
R = its radius + the clearance, so its boundary is the offset edges and, at each core vertex,
an arc of the circle (vertex, R) over the vertex's normal cone. A shortest path among such
pieces runs along straight segments tangent to these circles (an offset edge is one too: the
outer bitangent of two neighbouring vertices) and along the circles' arcs between tangent
points. So the graph is built in bulk:

- circles: every core vertex with its cone; those whose whole cone arc lies inside the pieces'
  union are dropped (proven: samples of the arc at most COVER_SAMPLE_M apart all lie in the
  union, drawn inside the true outline, eroded by COVER_SAMPLE_M);
- tangents: the four oriented bitangents of every pair of circles (numpy), kept when each
  tangent point lies in its vertex's cone (the line touches the piece from outside) and in
  the bounds; those that meet the union drawn inside are blocked for sure, the rest get the
  World's exact clearance test (_clear), all in bulk;
- arcs: on each circle, per turning sense, consecutive tangent points are chained by the arc
  between them, screened at points no more than ARC_SAMPLE_M apart (the returned polyline is
  then checked exactly, and an arc it cannot clear is removed and the search repeated).

Start and goal in different parts of the bounds minus the union drawn inside are refused
before any of this (`apart`): that region holds the whole free space. (On a World extending a
stored map's, by the map's parts first; its own, cut by the added pieces, only once a search
found nothing: cutting the warehouse's free part was 9 ms a plan.)

A stored map's graph is built once and kept; a request's own pieces do not rebuild it. Its
tangents they block are marked blocked, their circles are appended, and each query adds only
the tangents between an added circle and another that a path no longer than a limit may use
(start to one circle, the tangent, the other to the goal, each leg at least the distance of
the centres less the radii): FIRST_LIMIT times the straight line first; when its path is
longer, the query is made again up to that path's length (with no path, with every tangent),
so the answer is the one a graph built afresh gives.

A* with the straight-line heuristic searches it. The geodesic's length is the optimum; the
returned polyline circumscribes each arc with the fewest tangent segments whose extra length
keeps the whole path within ARC_TARGET of it, so it stays outside every circle it wraps and
is checked exactly by the World; then corners are merged while it stays within LENGTH_TARGET.
The bounds are convex, so where they cross a piece the free space has a convex corner, never a
bend of a shortest path; tangents and arcs are only kept inside the bounds. A search that
exhausts the graph proves start and goal lie in different components of the free space, up to
the arcs' sampling and one case left out: a passage between a piece and a bound too narrow for
the straight tangents, where the path would have to run along the bound.
"""

from __future__ import annotations

import copy
import heapq
import math
from dataclasses import dataclass

import numpy as np
import shapely

from planners.geometry.polyline import path_length
from planners.geometry.world import CLEAR_TOLERANCE, World
from planners.paths.vertex_merge import merge_vertices

# The polyline may be this much longer than the geodesic (the old auto's vertex merge allowed
# 1e-3 on its tightened path): the arcs are circumscribed within ARC_TARGET, then neighbouring
# corners merged (planners/paths/vertex_merge.py) while the whole stays within LENGTH_TARGET.
LENGTH_TARGET, ARC_TARGET = 1.00095, 1.0004
# arcs between tangent points are checked at points this far apart (at most ARC_SAMPLES): a
# screen only, the polyline round them is checked exactly
ARC_SAMPLE_M, ARC_SAMPLES = 0.05, 24
COVER_SAMPLE_M = 0.02  # a circle is dropped when samples this far apart are deep inside others
INSIDE_M, INNER_QUAD = 1e-6, 8  # the union drawn inside the true outline (_inner)
CONE_TOLERANCE = 1e-9  # (a sine) a tangent along an offset edge lies on both cones' borders
CONE_SCREEN = 1e-6  # (radians) the screen before the cone test is this much wider
# A request's own tangents (from its start, to its goal, of its added pieces) are first screened
# on a raster of cells wholly inside the union (_raster), cells of RASTER_CELL_M (larger on
# worlds whose bounds would need more than RASTER_MAX_CELLS: a 2 km square at 0.1 m took 68 s and
# 6.5 GB, a 20 km one asked for 298 GiB), when there are at least RASTER_FROM of them: sampled
# by halving until the samples are RASTER_STOP_M apart.
# The static graph's only for STATIC_LEVELS rounds (15 samples), and only from STATIC_RASTER
# circles: on the 300-rack world most of its tangents are clear, and the full sampling made its
# build 3x slower (a clear segment costs twice its length over RASTER_STOP_M samples); on
# bench/warehouse.py's map (4397 circles) 4 rounds leave 19 000 of 437 000 tangents to the
# exact screens (the disc's build 3.7 s -> 2.3 s of CPU).
RASTER_CELL_M, RASTER_STOP_M, RASTER_FROM, RASTER_BATCH = 0.1, 0.4, 2_000, 4_000_000
RASTER_MAX_CELLS = 2_000_000
RASTER_LEVELS, STATIC_LEVELS, STATIC_RASTER = 64, 4, 1_000
PAIR_CHUNK = 200_000  # circle pairs per numpy pass (bounds the memory of the tangent step)
# A query on a graph with added pieces first takes their tangents a path up to FIRST_LIMIT times
# the straight line may use (_added_pairs), then more if its path is longer
FIRST_LIMIT, LIMIT_TOLERANCE = 1.15, 1e-9
MAX_REFINE = 8  # an arc's segments are doubled up to this factor, then the arc is refused
TWO_PI = 2 * math.pi


@dataclass(frozen=True)
class Geodesic:
    """The shortest path found: its length, and the polyline that circumscribes its arcs."""

    length: float
    points: np.ndarray


@dataclass(frozen=True)
class Circles:
    """Core vertices as circles: centre (N, 2), radius, normal cone (start angle, ccw span)."""

    centre: np.ndarray
    radius: np.ndarray
    cone_start: np.ndarray
    cone_span: np.ndarray


def _vertex_circles(cores: np.ndarray, radii: np.ndarray) -> Circles:
    """Every vertex of every grown piece's core (circle radius: its piece's `radii`), with its
    normal cone (vectorised over all cores: a ring's closing point dropped, clockwise rings
    reversed)."""
    if not len(cores):
        return Circles(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0))
    coords, owner = shapely.get_coordinates(cores, return_index=True)
    polygon = shapely.get_type_id(cores) == 3
    counts = np.bincount(owner, minlength=len(cores))
    first = np.cumsum(counts) - counts
    keep = ~(polygon[owner] & (np.arange(len(owner)) == (first + counts - 1)[owner]))
    coords, owner = coords[keep], owner[keep]
    counts = counts - polygon
    first = np.cumsum(counts) - counts
    rank = np.arange(len(owner)) - first[owner]
    clockwise = np.zeros(len(cores), dtype=bool)
    clockwise[polygon] = ~shapely.is_ccw(shapely.get_exterior_ring(cores[polygon]))
    rank = np.where(clockwise[owner], counts[owner] - 1 - rank, rank)
    points = np.empty_like(coords)
    points[first[owner] + rank] = coords  # every ring counter-clockwise (groups stay put)
    rank = np.arange(len(owner)) - first[owner]
    size = counts[owner]
    after = first[owner] + np.mod(rank + 1, size)
    edge = points[after] - points  # edge k runs from vertex k to the next one
    normal = np.arctan2(-edge[:, 0], edge[:, 1])  # outward for a ccw ring (and a 2-gon)
    before = normal[first[owner] + np.mod(rank - 1, size)]
    single = size == 1
    start = np.where(single, 0.0, before)
    span = np.where(single, TWO_PI, np.mod(normal - before, TWO_PI))
    return Circles(points, radii[owner], start, span)


def _inner(world: World) -> list[tuple]:
    """The union of the grown pieces drawn a hair *inside* their true outline (a chord of a
    GEOS buffer lies inside its arc), and that union eroded by COVER_SAMPLE_M: a point in the
    first is surely blocked, a sample in the second has its whole COVER_SAMPLE_M disc
    blocked. Both prepared, memoised per clearance, in layers: a World with obstacles added
    to a base World (a stored map's) has its base's layers and one of the added pieces, so
    the map's union is drawn once (a point or line meets the union if it meets a layer; an
    erosion per layer covers less than the whole union's, which only keeps more circles)."""
    key = ("inner", world.clearance)
    if key not in world.memo:
        base = world.base
        if base is not None:
            own = len(base.radii)
            world.memo[key] = _inner(base.with_clearance(world.clearance)) + [
                _layer(world.cores[own:], world.radii[own:] + world.clearance)]
        else:
            world.memo[key] = [_layer(world.cores, world.radii + world.clearance)]
    return world.memo[key]


def _layer(cores: np.ndarray, grow: np.ndarray) -> tuple:
    if not len(cores):
        return shapely.Polygon(), shapely.Polygon()
    union = shapely.union_all(shapely.buffer(cores, np.maximum(grow - INSIDE_M, 0.0),
                                             quad_segs=INNER_QUAD))
    eroded = union.buffer(-COVER_SAMPLE_M, quad_segs=INNER_QUAD)
    shapely.prepare(union)
    shapely.prepare(eroded)
    return union, eroded


def _inside(world: World, x: np.ndarray, y: np.ndarray, eroded: bool = False) -> np.ndarray:
    """Whether each point lies in the union drawn inside the pieces (or in its erosion)."""
    out = np.zeros(np.shape(x), dtype=bool)
    for layer in _inner(world):
        out |= shapely.contains_xy(layer[int(eroded)], x, y)
    return out


def apart(world: World, start, goal) -> bool:
    """Whether start and goal lie in different parts of the bounds minus the union drawn
    inside the pieces (_inner): that region holds the whole free space, so this proves them
    disconnected, before any graph is built."""
    parts = _free_parts(world)
    if len(parts) < 2:
        return False
    ends = np.array([start, goal], dtype=float)
    inside = [np.flatnonzero(shapely.intersects_xy(parts, *p)) for p in ends]
    return bool(len(inside[0]) and len(inside[1]) and not set(inside[0]) & set(inside[1]))


def _extends(world: World) -> World | None:
    """The base World (at this world's clearance) whose graph, raster and free parts this one
    extends: a World with obstacles added to a base of the same bounds (a stored map's,
    cached per worker); None for any other."""
    base = world.base
    if base is None or (base.bounds_min, base.bounds_max) != (world.bounds_min,
                                                              world.bounds_max):
        return None
    return base.with_clearance(world.clearance)


def _free_parts(world: World) -> np.ndarray:
    """The parts of the bounds minus the union drawn inside the pieces, prepared, memoised per
    clearance and bounds; a World with obstacles added to a base of the same bounds cuts only
    its base's parts that its own pieces touch (9 ms on a warehouse map: geodesic asks for
    them only once a search found nothing)."""
    key = ("free parts", world.clearance, tuple(world.bounds_min), tuple(world.bounds_max))
    if key not in world.memo:
        base = _extends(world)
        if base is not None:
            parts = _free_parts(base)
            own = _inner(world)[-1][0]
            touched = shapely.intersects(parts, own)
            parts = np.concatenate([parts[~touched], shapely.get_parts(
                shapely.difference(parts[touched], own))])
        else:
            box = shapely.box(*world.bounds_min, *world.bounds_max)
            parts = shapely.get_parts(box.difference(shapely.union_all(
                [union for union, _ in _inner(world)])))
        shapely.prepare(parts)
        world.memo[key] = parts
    return world.memo[key]


def _clear(world: World, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """World.segments_clear's exact test (no core closer than its radius plus the clearance,
    less CLEAR_TOLERANCE) with the candidates from a tree of each grown piece's own box, so a
    segment meets only the pieces whose box it crosses (memoised per clearance)."""
    clear = np.ones(len(a), dtype=bool)
    if not len(world.radii) or not len(a):
        return clear
    lines = shapely.linestrings(np.stack([a, b], axis=1))
    same = np.all(a == b, axis=1)
    lines[same] = shapely.points(a[same])
    found = [(which, piece + first) for tree, first in _grown_boxes(world)
             for which, piece in [tree.query(lines, predicate="intersects")]]
    which = np.concatenate([w for w, _ in found])
    piece = np.concatenate([p for _, p in found])
    limit = world.clearance - CLEAR_TOLERANCE
    reach = np.maximum(np.nextafter(limit + world.radii[piece], -np.inf), 0.0)
    clear[which[shapely.dwithin(lines[which], world.cores[piece], reach)]] = False
    return clear


def _grown_boxes(world: World) -> list[tuple[shapely.STRtree, int]]:
    """Trees of the grown pieces' own boxes, each with the index of its first piece (memoised
    per clearance): a World extending a base (a stored map's, cached per worker) keeps the
    base's trees and adds one of its own pieces, so a request's few obstacles do not box the
    map's thousands again."""
    key = ("grown boxes", world.clearance)
    if key not in world.memo:
        base, first = world.base, 0
        trees = []
        if base is not None:
            trees, first = _grown_boxes(base.with_clearance(world.clearance)), len(base.radii)
        box = shapely.bounds(world.cores[first:]).reshape(-1, 4)
        grow = world.radii[first:] + world.clearance
        world.memo[key] = trees + [(shapely.STRtree(shapely.box(
            box[:, 0] - grow, box[:, 1] - grow, box[:, 2] + grow, box[:, 3] + grow)), first)]
    return world.memo[key]


def _exposed(world: World, circles: Circles) -> Circles:
    """The circles whose cone arc is not proven to lie inside the pieces' union, each cone cut
    down to the stretch that may be free: samples at most COVER_SAMPLE_M apart, a sample that
    far inside the union (_inner) covers the arc up to its neighbours, so the free part lies
    between the neighbours of the first and last uncovered samples. A tangent point outside it
    lies inside the union (the screen would refuse it later); so the cone test refuses it."""
    arc = circles.radius * circles.cone_span
    counts = np.maximum(2, np.ceil(arc / COVER_SAMPLE_M).astype(int) + 1)
    begin = np.cumsum(counts) - counts
    owner = np.repeat(np.arange(len(arc)), counts)
    step = np.arange(len(owner)) - begin[owner]
    angle = circles.cone_start[owner] + circles.cone_span[owner] * step / (counts[owner] - 1)
    x = circles.centre[owner, 0] + circles.radius[owner] * np.cos(angle)
    y = circles.centre[owner, 1] + circles.radius[owner] * np.sin(angle)
    covered = _inside(world, x, y, eroded=True)
    exposed = np.zeros(len(arc), dtype=bool)
    exposed[owner[~covered]] = True
    low = np.minimum.reduceat(np.where(covered, counts[owner], step), begin) - 1
    high = np.maximum.reduceat(np.where(covered, -1, step), begin) + 1
    full = circles.cone_span >= TWO_PI - 1e-12
    # a full circle keeps its whole cone when its free part may wrap past its start
    whole = full & ((low < 0) | (high > counts - 1))
    low = np.where(whole, 0, np.maximum(low, 0))
    high = np.where(whole, counts - 1, np.minimum(high, counts - 1))
    step_angle = circles.cone_span / (counts - 1)
    start = circles.cone_start + low * step_angle
    span = np.where(whole, circles.cone_span, (high - low) * step_angle)
    return Circles(circles.centre[exposed], circles.radius[exposed], start[exposed],
                   span[exposed])


def _cone_edges(circles: Circles) -> np.ndarray:
    """(N, 4): per circle the unit vectors of its cone's first and last direction."""
    start, end = circles.cone_start, circles.cone_start + circles.cone_span
    return np.stack([np.cos(start), np.sin(start), np.cos(end), np.sin(end)], axis=1)


def _in_cone(nx, ny, circles: Circles, edges: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Whether each unit vector (nx, ny) lies in the cone of circle `which`, by two cross
    products (a cone over pi: the complement of the reflex wedge); CONE_TOLERANCE admits the
    cone's borders."""
    e, span = edges[which], circles.cone_span[which]
    after_start = e[:, 0] * ny - e[:, 1] * nx >= -CONE_TOLERANCE
    before_end = nx * e[:, 3] - ny * e[:, 2] >= -CONE_TOLERANCE
    return np.where(span <= math.pi, after_start & before_end,
                    after_start | before_end | (span >= TWO_PI - 1e-12))


@dataclass(frozen=True)
class Tangents:
    """Oriented bitangents: circle a (sense sa, +1 ccw) to circle b (sense sb), tangent points
    pa, pb, and their angles on their circles."""

    a: np.ndarray
    b: np.ndarray
    sa: np.ndarray
    sb: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    angle_a: np.ndarray
    angle_b: np.ndarray


def _tangents(circles: Circles, edges: np.ndarray, a, b, lo, hi, point) -> list[Tangents]:
    """For each pair (a, b) and each pair of senses (a `point` circle, the start or the goal,
    ccw only), the bitangent leaving a with sense sa and reaching b with sense sb, kept if it
    exists, touches both cones and stays in the bounds (cheapest tests first)."""
    centre, radius = circles.centre, circles.radius
    dx = centre[b, 0] - centre[a, 0]
    dy = centre[b, 1] - centre[a, 1]
    dist2 = dx * dx + dy * dy
    # A screen before the tangents: a tangent's normal is within delta = asin((ra + rb) /
    # dist) of the direction a -> b turned by -90 degrees (sense +1) or +90 (sense -1), so that
    # direction must lie within half the cone's span plus delta of each end's cone bisector:
    # its dot product with the bisector at least cos(half span + delta), all scaled by dist
    # (no angle computed; CONE_SCREEN wider; a cone over pi admits every direction; two
    # circles on one centre have no tangent).
    reach = radius[a] + radius[b]
    along = np.sqrt(np.maximum(dist2 - reach * reach, 0.0))  # dist cos(delta)
    slack = CONE_SCREEN * (np.abs(dx) + np.abs(dy))
    half = circles.cone_span / 2
    bisector = circles.cone_start + half
    bx, by, ch, sh = np.cos(bisector), np.sin(bisector), np.cos(half), np.sin(half)
    wide = circles.cone_span > math.pi
    sides = {}
    for end, c in (("a", a), ("b", b)):
        turned = dy * bx[c] - dx * by[c]  # dist times the sense +1 direction's dot product
        least = ch[c] * along - sh[c] * reach - slack  # at most dist cos(half span + delta)
        sides[end, 1.0] = (turned >= least) | wide[c]
        sides[end, -1.0] = (-turned >= least) | wide[c]
    rows = np.flatnonzero((sides["a", 1.0] | sides["a", -1.0]) & (sides["b", 1.0]
                                                                   | sides["b", -1.0])
                          & (dist2 > 0))
    a, b = a[rows], b[rows]
    d = np.stack([dx[rows], dy[rows]], axis=1)
    dist = np.sqrt(dist2[rows])
    sides = {key: value[rows] for key, value in sides.items()}
    ux, uy = d[:, 0] / dist, d[:, 1] / dist
    ra, rb = radius[a], radius[b]
    out = []
    for sa in (1.0, -1.0):
        for sb in (1.0, -1.0):
            cos = (sa * ra - sb * rb) / dist
            keep = (np.abs(cos) <= 1.0) & sides["a", sa] & sides["b", sb]
            if sa < 0:
                keep &= ~point[a]
            if sb < 0:
                keep &= ~point[b]
            rows = np.flatnonzero(keep)
            cos = cos[rows]
            sin = -np.sqrt(1.0 - cos * cos)
            # m: the right-hand normal of the direction of travel (the travel is m turned +90)
            mx = cos * ux[rows] - sin * uy[rows]
            my = cos * uy[rows] + sin * ux[rows]
            keep = _in_cone(sa * mx, sa * my, circles, edges, a[rows])
            rows, mx, my = rows[keep], mx[keep], my[keep]
            keep = _in_cone(sb * mx, sb * my, circles, edges, b[rows])
            rows, mx, my = rows[keep], mx[keep], my[keep]
            m = np.stack([mx, my], axis=1)
            pa = centre[a[rows]] + (sa * ra[rows])[:, None] * m
            pb = centre[b[rows]] + (sb * rb[rows])[:, None] * m
            ok = np.all((pa >= lo) & (pa <= hi) & (pb >= lo) & (pb <= hi), axis=1)
            rows, mx, my = rows[ok], mx[ok], my[ok]
            out.append(Tangents(a[rows], b[rows], np.full(len(rows), sa), np.full(len(rows), sb),
                                pa[ok], pb[ok], np.arctan2(sa * my, sa * mx),
                                np.arctan2(sb * my, sb * mx)))
    return out


def _joined(parts: list[Tangents]) -> Tangents:
    return Tangents(*(np.concatenate([getattr(p, f) for p in parts])
                      for f in Tangents.__dataclass_fields__))


def _raster(world: World) -> tuple[np.ndarray, float, np.ndarray]:
    """The lower bound, the cell and the cells (from the lower bound) wholly inside the union
    drawn inside the pieces: their centre lies in that union eroded by half a cell's diagonal
    (and 1 mm for the chords of the erosion's arcs). Only evidence of blocking: a point in such
    a cell is blocked. The cell is RASTER_CELL_M, or larger so that there are at most about
    RASTER_MAX_CELLS. A World with added obstacles uses its base's (memoised per clearance)."""
    key = ("raster", world.clearance)
    if key not in world.memo:
        if world.base is not None:
            world.memo[key] = _raster(world.base.with_clearance(world.clearance))
        else:
            lo, hi = np.asarray(world.bounds_min), np.asarray(world.bounds_max)
            cell = max(RASTER_CELL_M, math.sqrt(float(np.prod(hi - lo)) / RASTER_MAX_CELLS))
            shape = np.ceil((hi - lo) / cell).astype(int) + 1
            eroded = _inner(world)[0][0].buffer(-(cell * math.sqrt(0.5) + 1e-3),
                                                quad_segs=INNER_QUAD)
            x = lo[0] + (np.arange(shape[0]) + 0.5) * cell
            y = lo[1] + (np.arange(shape[1]) + 0.5) * cell
            grid = shapely.contains_xy(eroded, *np.meshgrid(x, y, indexing="ij"))
            world.memo[key] = (lo, cell, grid)
    return world.memo[key]


def _in_full_cell(world: World, points: np.ndarray) -> np.ndarray:
    """Whether each point (..., 2) lies in a full cell of the raster (so it is blocked)."""
    lo, size, grid = _raster(world)
    cell = np.floor((points - lo) / size).astype(int)
    inside = np.all((cell >= 0) & (cell < grid.shape), axis=-1)
    hit = np.zeros(inside.shape, dtype=bool)
    hit[inside] = grid[cell[inside][:, 0], cell[inside][:, 1]]
    return hit


def _raster_blocked(world: World, a: np.ndarray, b: np.ndarray,
                    levels: int) -> np.ndarray:
    """Segments proven blocked by a point in a full cell (_raster): sampled by halving, the
    midpoints first, until the samples are RASTER_STOP_M apart (or after `levels` rounds),
    each round on the segments not yet proven blocked."""
    blocked = np.zeros(len(a), dtype=bool)
    length = np.hypot(*(b - a).T)
    alive, level = np.arange(len(a)), 0
    while len(alive):
        count = 2 ** level
        t = (2 * np.arange(count) + 1) / (2 * count)
        batch = max(1, RASTER_BATCH // count)
        for first in range(0, len(alive), batch):
            rows = alive[first:first + batch]
            points = a[rows, None, :] + t[None, :, None] * (b[rows] - a[rows])[:, None, :]
            blocked[rows[_in_full_cell(world, points).any(axis=1)]] = True
        level += 1
        alive = alive[~blocked[alive] & (length[alive] / count > RASTER_STOP_M)
                      & (level < levels)]
    return blocked


def _screened(world: World, found: Tangents, levels: int) -> Tangents:
    """The tangents not proven blocked: both tangent points outside the union drawn inside the
    pieces and the segment not crossing it. The World's exact test (_clear) is left to the
    search, which asks it only for the tangents of a path it found (on the 300-rack bench
    world every one of the 128 269 tangents these screens kept was clear). First, from
    RASTER_FROM of them, the raster for `levels` rounds (0: none)."""
    rows = np.arange(len(found.a))
    if levels and len(rows) >= RASTER_FROM:
        rows = rows[~(_in_full_cell(world, found.pa) | _in_full_cell(world, found.pb))]
        rows = rows[~_raster_blocked(world, found.pa[rows], found.pb[rows], levels)]
    rows = rows[~_inside(world, found.pa[rows, 0], found.pa[rows, 1])]
    rows = rows[~_inside(world, found.pb[rows, 0], found.pb[rows, 1])]
    lines = shapely.linestrings(np.stack([found.pa[rows], found.pb[rows]], axis=1))
    for union, _ in _inner(world):
        free = ~shapely.intersects(union, lines)
        rows, lines = rows[free], lines[free]
    return Tangents(*(getattr(found, f)[rows] for f in Tangents.__dataclass_fields__))


def _pair_tangents(world: World, circles: Circles, i: np.ndarray, j: np.ndarray,
                   point: np.ndarray, levels: int = RASTER_LEVELS) -> Tangents:
    """The screened tangents of the circle pairs (i, j), PAIR_CHUNK pairs at a time, `levels`
    rounds of the raster (see RASTER_FROM)."""
    lo, hi = np.asarray(world.bounds_min), np.asarray(world.bounds_max)
    edges = _cone_edges(circles)
    return _joined([_screened(world, _joined(_tangents(
        circles, edges, i[first:first + PAIR_CHUNK], j[first:first + PAIR_CHUNK], lo, hi,
        point)), levels) for first in range(0, max(len(i), 1), PAIR_CHUNK)])


def _all_pairs(n: int):
    """Every pair i < j of n circles, about PAIR_CHUNK pairs a chunk (rows of the triangle)."""
    if n < 2:
        yield np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    i0 = 0
    while i0 < n - 1:
        i1 = i0 + 1
        count = n - 1 - i0
        while i1 < n - 1 and count + (n - 1 - i1) <= PAIR_CHUNK:
            count += n - 1 - i1
            i1 += 1
        rows = np.arange(i0, i1)
        width = n - 1 - rows
        i = np.repeat(rows, width)
        j = np.arange(len(i)) - np.repeat(np.cumsum(width) - width, width) + i + 1
        yield i, j
        i0 = i1


def _node_arrays(t: Tangents) -> tuple[np.ndarray, ...]:
    """Nodes: each tangent end in each sense (4 per tangent: 4t + 2 end + flipped): their
    circle, sense, angle and point."""
    count = len(t.a)
    circle, sense = np.empty(4 * count, dtype=int), np.empty(4 * count)
    angle, point = np.empty(4 * count), np.empty((4 * count, 2))
    for end, (c, s, ang, p) in enumerate(((t.a, t.sa, t.angle_a, t.pa),
                                          (t.b, t.sb, t.angle_b, t.pb))):
        for flip in (0, 1):
            rows = 4 * np.arange(count) + 2 * end + flip
            circle[rows], angle[rows], point[rows] = c, ang, p
            sense[rows] = -s if flip else s
    return circle, sense, angle, point


def _arc_key(circles: Circles, circle, sense, angle) -> tuple[np.ndarray, np.ndarray]:
    """A node's place on its circle in its sense: v (its angle from the cone's start, signed
    by the sense, so a chain runs by increasing v) and a key ordering (circle, sense, v)."""
    v = sense * np.mod(angle - circles.cone_start[circle] + CONE_TOLERANCE, TWO_PI)
    return v, 2 * circle + (sense > 0) + (v + TWO_PI) / (2 * TWO_PI)


def _circle_list(radius_of_node, v_from, v_to, full) -> np.ndarray:
    """Arc lengths from node to node along a chain (a full circle wraps past 2 pi)."""
    step = v_to - v_from
    return radius_of_node * np.where(full & (step < 0), step + TWO_PI, step)


class Static:
    """The graph of a world without start and goal, built once per clearance and bounds and
    kept in the World's memo (a stored map's World is cached per worker, so its graph is too):
    the exposed circles, the screened bitangents between them, their nodes chained along each
    circle, and what the searches learnt (tangents the exact test passed or refused, arcs
    screened)."""

    def __init__(self, world: World, circles: Circles, tangents: Tangents,
                 state: bytearray | None = None):
        self.world, self.circles, self.tangents = world, circles, tangents
        self.full = circles.cone_span >= TWO_PI - 1e-12
        self.length = np.linalg.norm(self.tangents.pb - self.tangents.pa, axis=1)
        self.circle, self.sense, self.angle, self.point = _node_arrays(self.tangents)
        self.size = len(self.circle)
        self.v, key = _arc_key(circles, self.circle, self.sense, self.angle)
        self.order = np.argsort(key, kind="stable")
        self.key = key[self.order]
        self.next_on_arc, self.arc_length = self._chain()
        n = len(circles.radius)
        cut = np.searchsorted(self.circle[self.order], np.arange(n + 1))
        self.on_circle = [self.order[cut[c]:cut[c + 1]] for c in range(n)]
        # per tangent: 0 untested, 1 clear, 2 blocked (the World's exact test)
        self.state = bytearray(len(self.length)) if state is None else state
        self.checked: dict[int, bool] = {}  # arcs (by their first node) screened
        self.added_from = len(circles.radius)  # circles from here on have no tangents (grown)
        self.lists = (self.circle.tolist(), self.next_on_arc.tolist(), self.arc_length.tolist(),
                      self.length.tolist(), self.point[:, 0].tolist(), self.point[:, 1].tolist())

    def _chain(self) -> tuple[np.ndarray, np.ndarray]:
        """next_on_arc[u]: the node after u on its circle in its sense (-1 past the cone; a
        full circle, a point core, wraps), and the arc's length."""
        nodes, key = self.order, self.key
        after, arc = np.full(self.size, -1), np.zeros(self.size)
        if not self.size:
            return after, arc
        group = np.floor(key).astype(int)
        same = group[:-1] == group[1:]
        after[nodes[:-1][same]] = nodes[1:][same]
        begin = np.concatenate([[0], np.flatnonzero(~same) + 1]).astype(int)
        end = np.concatenate([begin[1:], [len(nodes)]]) - 1
        wrap = self.full[self.circle[nodes[end]]] & (begin != end)
        after[nodes[end[wrap]]] = nodes[begin[wrap]]
        src = np.flatnonzero(after >= 0)
        arc[src] = _circle_list(self.circles.radius[self.circle[src]], self.v[src],
                                self.v[after[src]], self.full[self.circle[src]])
        return after, arc

    def check_circle(self, c: int) -> None:
        """Screen every arc of circle c at once (samples inside the bounds and outside the
        union drawn inside the pieces); the polyline is checked exactly later."""
        nodes = self.on_circle[c]
        nodes = nodes[self.next_on_arc[nodes] >= 0]
        if len(nodes):
            ok = _arcs_clear(self.world, self.circles.centre[c], self.circles.radius[c],
                             self.angle[nodes], self.sense[nodes] * self.arc_length[nodes]
                             / self.circles.radius[c])
            self.checked.update(zip(nodes.tolist(), ok.tolist(), strict=True))

    @classmethod
    def grown(cls, base: Static, world: World, circles: Circles, blocked: np.ndarray,
              near: np.ndarray) -> Static:
        """The base's graph in `world` (the base's World with pieces added, whose exposed
        circles follow the base's in `circles`, without tangents of their own: each query
        adds those it needs, Graph): the base's tangents, nodes and chains as they are, those
        in `blocked` marked blocked, what the searches learnt kept but for the clear arcs on
        the circles `near` the added pieces. Shared with the base, not built again: on the
        warehouse map indexing its 30 847 tangents again took 0.09 s a plan."""
        static = copy.copy(base)
        static.world, static.circles = world, circles
        static.full = circles.cone_span >= TWO_PI - 1e-12
        static.on_circle = base.on_circle + [np.zeros(0, dtype=int)] * (
            len(circles.radius) - len(base.circles.radius))
        static.state = bytearray(base.state)
        np.frombuffer(static.state, dtype=np.uint8)[blocked] = 2
        static.checked = dict(base.checked)
        for c in near.tolist():
            for u in base.on_circle[c].tolist():
                if static.checked.get(u):
                    del static.checked[u]
        static.added_from = len(base.circles.radius)
        return static


def _arcs_clear(world: World, centre, radius: float, angle: np.ndarray,
                sweep: np.ndarray) -> np.ndarray:
    """Whether each arc (from `angle`, turning by `sweep`) of the circle lies in the bounds
    and outside the union drawn inside the pieces, at samples ARC_SAMPLE_M apart (at most
    ARC_SAMPLES): a screen, the polyline round it is checked exactly."""
    count = np.clip(np.ceil(np.abs(sweep) * radius / ARC_SAMPLE_M).astype(int) + 1, 2,
                    ARC_SAMPLES)
    owner = np.repeat(np.arange(len(angle)), count)
    step = np.arange(len(owner)) - np.repeat(np.cumsum(count) - count, count)
    at = angle[owner] + sweep[owner] * step / (count[owner] - 1)
    x, y = centre[0] + radius * np.cos(at), centre[1] + radius * np.sin(at)
    bad = _inside(world, x, y)
    bad |= (x < world.bounds_min[0]) | (x > world.bounds_max[0])
    bad |= (y < world.bounds_min[1]) | (y > world.bounds_max[1])
    ok = np.ones(len(angle), dtype=bool)
    ok[owner[bad]] = False
    return ok


def static_graph(world: World, check=None) -> Static:
    """The world's Static graph, from its memo (per clearance and bounds): a World with
    obstacles added to a base of the same bounds (a stored map's, cached per worker) extends
    its base's graph (_extended), any other is built afresh. `check` (a request's deadline,
    raising past it) is called before each chunk of circle pairs: the build grows with the
    pairs of exposed circles, minutes for a few thousand scattered obstacles, and a build it
    stops leaves nothing in the memo."""
    key = ("tangent graph", world.clearance, tuple(world.bounds_min), tuple(world.bounds_max))
    if key not in world.memo:
        base = _extends(world)
        if base is not None:
            world.memo[key] = _extended(world, static_graph(base, check))
        else:
            circles = _exposed(world, _vertex_circles(world.cores,
                                                      world.radii + world.clearance))
            n = len(circles.radius)
            point, levels = np.zeros(n, dtype=bool), STATIC_LEVELS if n >= STATIC_RASTER else 0
            found = []
            for i, j in _all_pairs(n):
                if check is not None:
                    check()
                found.append(_pair_tangents(world, circles, i, j, point, levels))
            world.memo[key] = Static(world, circles, _joined(found))
    return world.memo[key]


def prepare(world: World, check=None) -> None:
    """Build what a stored map's requests share, once: its Static graph (`check` as
    static_graph's), its raster and its free parts."""
    static_graph(world, check)
    _raster(world)
    _free_parts(world)


def prepared(world: World) -> bool:
    """Whether the world's Static graph is built, or its base's (so extending it is cheap)."""
    key = ("tangent graph", world.clearance, tuple(world.bounds_min), tuple(world.bounds_max))
    base = _extends(world)
    return key in world.memo or (base is not None and prepared(base))


def kept(world: World) -> dict[str, np.ndarray]:
    """What prepare built for `world` (a World of its own, no base), as plain arrays (the
    geometries as WKB), for a file that other processes restore instead of building it: the
    circles, the tangents with what the exact test learnt of them, the union drawn inside and
    its erosion, the raster and the free parts."""
    prepare(world)
    static, (union, eroded) = static_graph(world), _inner(world)[0]
    lo, cell, grid = _raster(world)
    arrays = {f"circles.{f}": getattr(static.circles, f) for f in Circles.__dataclass_fields__}
    arrays |= {f"tangents.{f}": getattr(static.tangents, f)
               for f in Tangents.__dataclass_fields__}
    arrays["state"] = np.frombuffer(bytes(static.state), dtype=np.uint8)
    arrays["raster.lo"], arrays["raster.grid"] = np.asarray(lo), grid
    arrays["raster.cell"] = np.asarray(cell)
    for name, geometries in (("inner", [union, eroded]), ("free", _free_parts(world))):
        blobs = shapely.to_wkb(np.asarray(geometries, dtype=object))
        arrays[f"{name}.wkb"] = np.frombuffer(b"".join(blobs), dtype=np.uint8)
        arrays[f"{name}.ends"] = np.cumsum([len(b) for b in blobs])
    return arrays


def restore(world: World, arrays) -> None:
    """prepare(world) from kept(...)'s arrays of the same world: its memo filled with them once
    all are read (arrays that cannot be read raise, leaving the memo as it was)."""
    def geometries(name: str) -> np.ndarray:
        blob, ends = arrays[f"{name}.wkb"].tobytes(), arrays[f"{name}.ends"].tolist()
        found = shapely.from_wkb([blob[a:b] for a, b in zip([0, *ends[:-1]], ends,
                                                             strict=True)])
        shapely.prepare(found)
        return found

    circles = Circles(*(arrays[f"circles.{f}"] for f in Circles.__dataclass_fields__))
    tangents = Tangents(*(arrays[f"tangents.{f}"] for f in Tangents.__dataclass_fields__))
    union, eroded = geometries("inner")
    static = Static(world, circles, tangents, bytearray(arrays["state"].tobytes()))
    raster = (arrays["raster.lo"], float(arrays["raster.cell"]), arrays["raster.grid"])
    parts = geometries("free")
    bounds = (tuple(world.bounds_min), tuple(world.bounds_max))  # all read: now the memo
    world.memo[("inner", world.clearance)] = [(union, eroded)]
    world.memo[("raster", world.clearance)] = raster
    world.memo[("free parts", world.clearance, *bounds)] = parts
    world.memo[("tangent graph", world.clearance, *bounds)] = static


def _extended(world: World, base: Static) -> Static:
    """The base's graph with the added pieces (Static.grown): the base's tangents the World's
    exact test finds within an added piece's reach marked blocked (the rest keep what the
    searches learnt), the added pieces' exposed circles appended."""
    own = len(base.world.radii)
    cores, grow = world.cores[own:], world.radii[own:] + world.clearance
    added = _exposed(world, _vertex_circles(cores, grow))
    t = base.tangents
    blocked = np.zeros(len(t.a), dtype=bool)
    box = shapely.bounds(cores).reshape(-1, 4) + np.stack([-grow, -grow, grow, grow], axis=1)
    piece, which = _overlapping(box, np.minimum(t.pa, t.pb), np.maximum(t.pa, t.pb))
    meet = _crossing(t.pa[which], t.pb[which], box[piece])
    piece, which = piece[meet], which[meet]
    if len(which):
        reach = np.maximum(np.nextafter(world.clearance - CLEAR_TOLERANCE
                                        + world.radii[own + piece], -np.inf), 0.0)
        lines = shapely.linestrings(np.stack([t.pa[which], t.pb[which]], axis=1))
        blocked[which[shapely.dwithin(lines, cores[piece], reach)]] = True
    circles = Circles(*(np.concatenate([getattr(base.circles, f), getattr(added, f)])
                        for f in Circles.__dataclass_fields__))
    centre, radius = base.circles.centre, base.circles.radius[:, None]
    near = np.unique(_overlapping(box, centre - radius, centre + radius)[1])
    return Static.grown(base, world, circles, blocked, near)


def _overlapping(boxes: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    """(box, item) for every (M, 4) box (x0, y0, x1, y1) and item box (lo, hi: (N, 2)) that
    overlap, a box at a time over the items' columns: a request's few pieces against a map
    graph's tangents or circles, with no tree of them to build and keep."""
    x0, y0 = np.ascontiguousarray(lo[:, 0]), np.ascontiguousarray(lo[:, 1])
    x1, y1 = np.ascontiguousarray(hi[:, 0]), np.ascontiguousarray(hi[:, 1])
    box, item = [np.zeros(0, dtype=int)], [np.zeros(0, dtype=int)]
    for k, (bx0, by0, bx1, by1) in enumerate(boxes.tolist()):
        meet = x0 <= bx1
        meet &= x1 >= bx0
        meet &= y0 <= by1
        meet &= y1 >= by0
        item.append(np.flatnonzero(meet))
        box.append(np.full(len(item[-1]), k))
    return np.concatenate(box), np.concatenate(item)


def _crossing(a: np.ndarray, b: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether each segment a-b whose box overlaps its box (x0, y0, x1, y1) meets it: the
    segment's line does not leave the box's four corners on one side (the other axes of
    separation are the boxes' own, tested by _overlapping)."""
    d = b - a
    centre, half = (boxes[:, :2] + boxes[:, 2:]) / 2, (boxes[:, 2:] - boxes[:, :2]) / 2
    side = d[:, 0] * (centre[:, 1] - a[:, 1]) - d[:, 1] * (centre[:, 0] - a[:, 0])
    return np.abs(side) <= np.abs(d[:, 0]) * half[:, 1] + np.abs(d[:, 1]) * half[:, 0]


def _added_pairs(static: Static, start: np.ndarray, goal: np.ndarray,
                 limit: float) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (i, j) of circles, i an added one (static.added_from on) and j before it,
    that a path from start to goal no longer than `limit` may join by a tangent: start to one
    circle, the tangent, the other circle to the goal, each leg at least its centres' distance
    less the radii."""
    c, r, first = static.circles.centre, static.circles.radius, static.added_from
    n = len(r)
    if not math.isfinite(limit) or n == first:
        i, j = np.nonzero(np.arange(n)[None, :] < np.arange(first, n)[:, None])
        return i + first, j
    from_start = np.hypot(*(c - start).T) - r
    to_goal = np.hypot(*(c - goal).T) - r
    # either order passes near circle j: no less than via j alone, less the added circles' sides
    j = np.flatnonzero(from_start + to_goal - 2 * r[first:].max()
                       <= limit * (1 + 2 * LIMIT_TOLERANCE))
    ci, ri, cj, rj = c[first:, None, :], r[first:, None], c[j], r[j]
    between = np.hypot(ci[..., 0] - cj[:, 0], ci[..., 1] - cj[:, 1]) - ri - rj
    least = between + np.minimum(from_start[first:, None] + to_goal[j],
                                 from_start[j] + to_goal[first:, None])
    pair = (least <= limit * (1 + 2 * LIMIT_TOLERANCE)) & (j < np.arange(first, n)[:, None])
    i, k = np.nonzero(pair)
    return i + first, j[k]


class Graph:
    """One query on a Static graph: the tangents from the start and to the goal (circles n and
    n + 1) added, and those of the added pieces' circles (Static.grown) that a path no longer
    than `limit` may use (_added_pairs: the graph is exact for paths up to `limit`), their
    nodes placed between the static nodes of their circles (an arc from the static node
    before them: `extra`), the rest shared with the Static graph."""

    def __init__(self, static: Static, start: np.ndarray, goal: np.ndarray,
                 limit: float = math.inf):
        world, s = static.world, static.circles
        n = len(s.radius)
        self.static, self.world, self.limit = static, world, limit
        self.circles = Circles(np.vstack([s.centre, start, goal]),
                               np.concatenate([s.radius, [0.0, 0.0]]),
                               np.concatenate([s.cone_start, [0.0, 0.0]]),
                               np.concatenate([s.cone_span, [TWO_PI, TWO_PI]]))
        ends = np.arange(n)
        point = np.concatenate([np.zeros(n, dtype=bool), [True, True]])
        i, j = _added_pairs(static, start, goal, limit)
        query = _pair_tangents(world, self.circles, np.concatenate([np.full(n, n), ends, i]),
                               np.concatenate([ends, np.full(n, n + 1), j]), point)
        base = static.size // 4
        self.tangents = _joined([static.tangents, query])
        self.length = np.concatenate([static.length, np.linalg.norm(query.pb - query.pa, axis=1)])
        circle, sense, angle, point_ = _node_arrays(query)
        self.v = np.concatenate([static.v, _arc_key(self.circles, circle, sense, angle)[0]])
        self.circle = np.concatenate([static.circle, circle])
        self.sense = np.concatenate([static.sense, sense])
        self.angle = np.concatenate([static.angle, angle])
        self.point = np.vstack([static.point, point_])
        self.size = len(self.circle)
        # the query's nodes on circles: arrivals from the start, departures to the goal, both
        # ends of the added pieces' tangents in both senses
        rows = 4 * np.arange(len(query.a))
        pair = rows[(query.a < n) & (query.b < n)]
        nodes = base * 4 + np.concatenate([rows[query.a == n] + 2, rows[query.b == n + 1],
                                           *(pair + k for k in range(4))])
        after, arc, self.extra = self._place(nodes)
        self.start_tangents = base + np.flatnonzero(query.a == n)
        self.goal_circle = n + 1
        self.blocked: set[int] = set()  # arcs (by their first node) the exact check refused
        self.checked: dict[tuple[int, int], bool] = {}  # arcs through query nodes, screened
        self.state = static.state + bytearray(len(query.a))
        lists = static.lists
        self.lists = (lists[0] + circle.tolist(), lists[1] + after, lists[2] + arc,
                      self.length.tolist(), lists[4] + point_[:, 0].tolist(),
                      lists[5] + point_[:, 1].tolist())

    def _place(self, nodes: np.ndarray) -> tuple[list, list, dict]:
        """Chain the query's nodes into their circles: each one's successor and arc length
        (lists over the query's node rows) and, per static node followed by query nodes, the
        first of them with the arc to it (so a path may leave a circle for the goal between
        two static nodes). On a full circle the stretch before its first static node is the
        one after its last."""
        static, base = self.static, self.static.size
        after, arc = [-1] * (self.size - base), [0.0] * (self.size - base)
        extra: dict[int, list] = {}
        none = np.zeros(0, dtype=int)
        self.query_arcs = (none, none, none, np.zeros(0))
        if not len(nodes):
            return after, arc, extra
        circle, v = self.circle[nodes], self.v[nodes]
        full, radius = static.full[circle], static.circles.radius[circle]
        group = 2 * circle + (self.sense[nodes] > 0)
        key = group + (v + TWO_PI) / (2 * TWO_PI)
        place = np.searchsorted(static.key, key)
        first = np.searchsorted(static.key, group)
        last = np.searchsorted(static.key, group + 1)  # the group's static nodes: first..last-1
        wrap = full & (place == first) & (last > first)
        place = np.where(wrap, last, place)
        order = np.lexsort((v + wrap * TWO_PI, place, group))
        nodes, v, group, place = nodes[order], v[order], group[order], place[order]
        first, last, full, radius = first[order], last[order], full[order], radius[order]
        ranked = np.concatenate([static.order, [-1]])  # index len(order): none
        has = last > first
        succ = np.where(place < last, ranked[place], np.where(full & has, ranked[first], -1))
        pred = np.where(place > first, ranked[place - 1], -1)
        same = np.concatenate([(group[1:] == group[:-1]) & (place[1:] == place[:-1]), [False]])
        head = np.concatenate([[True], ~same[:-1]])
        head_of = np.maximum.accumulate(np.where(head, np.arange(len(nodes)), 0))
        nxt = np.where(same, np.roll(nodes, -1), succ)
        # a circle and sense without static nodes: its query nodes chain (a full one wraps)
        loop = ~has & full & ~same & (head_of != np.arange(len(nodes)))
        nxt = np.where(loop, nodes[head_of], nxt)
        lengths = _circle_list(radius, v, self.v[np.maximum(nxt, 0)], full)
        for u, w, length in zip((nodes - base).tolist(), nxt.tolist(), lengths.tolist(),
                                strict=True):
            if w >= 0:
                after[u], arc[u] = w, length
        lead = head & (pred >= 0)
        to = _circle_list(radius, self.v[np.maximum(pred, 0)], v, full)
        for p, u, length in zip(pred[lead].tolist(), nodes[lead].tolist(), to[lead].tolist(),
                                strict=True):
            extra.setdefault(p, []).append((u, length))
        chained = nxt >= 0
        first = np.concatenate([nodes[chained], pred[lead]])
        order = np.argsort(self.circle[first], kind="stable")
        self.query_arcs = (self.circle[first][order], first[order],
                           np.concatenate([nxt[chained], nodes[lead]])[order],
                           np.concatenate([lengths[chained], to[lead]])[order])
        return after, arc, extra

    def _check_query_arcs(self, c: int) -> None:
        """Screen at once every arc through query nodes on circle c (as Static.check_circle)."""
        circle, first, then, length = self.query_arcs
        lo, hi = np.searchsorted(circle, [c, c + 1])
        u, w = first[lo:hi], then[lo:hi]
        radius = float(self.circles.radius[c])
        ok = _arcs_clear(self.world, self.circles.centre[c], radius, self.angle[u],
                         self.sense[u] * length[lo:hi] / radius)
        self.checked.update(zip(zip(u.tolist(), w.tolist(), strict=True), ok.tolist(),
                                strict=True))

    def arc_clear(self, u: int, v: int) -> bool:
        """The arc from node u to node v (on one circle, in u's sense) screened: a static arc
        from the Static graph's record, one through query nodes with the others of its circle
        (_check_query_arcs)."""
        if u in self.blocked:
            return False
        static = self.static
        if u < static.size and v == static.lists[1][u]:
            if u not in static.checked:
                static.check_circle(int(static.circle[u]))
            return static.checked[u]
        if (u, v) not in self.checked:
            self._check_query_arcs(int(self.circle[u]))
        return self.checked[(u, v)]

    def search(self, goal: np.ndarray) -> tuple[list[int], float] | None:
        """A* from the start's tangents to any tangent reaching the goal, skipping tangents
        the exact test refused: the node sequence and its length."""
        circle, after, arc, length, px, py = self.lists
        gx, gy = float(goal[0]), float(goal[1])
        goal_circle, extra, state = self.goal_circle, self.extra, self.state
        g = [math.inf] * self.size
        previous = [-1] * self.size
        heap = []
        for k in self.start_tangents.tolist():
            u = 4 * k + 2  # the tangent's far end, reached from the start
            g[u] = length[k]
            heap.append((g[u] + math.hypot(px[u] - gx, py[u] - gy), u))
        heapq.heapify(heap)
        closed = bytearray(self.size)
        static_size, static_after = self.static.size, self.static.lists[1]
        checked, arc_clear = self.static.checked, self.arc_clear
        push, pop, hypot = heapq.heappush, heapq.heappop, math.hypot
        while heap:
            _, u = pop(heap)
            if closed[u]:
                continue
            closed[u] = 1
            if circle[u] == goal_circle:
                return self._trace(previous, u), g[u]
            gu, v = g[u], after[u]
            if v >= 0 and gu + arc[u] < g[v] and (
                    checked.get(u, False) if u < static_size and v == static_after[u]
                    and u in checked and u not in self.blocked else arc_clear(u, v)):
                g[v] = gu + arc[u]
                previous[v] = u
                push(heap, (g[v] + hypot(px[v] - gx, py[v] - gy), v))
            side = u & 3
            if (side == 0 or side == 3) and state[u >> 2] != 2:  # u departs along its tangent
                k = u >> 2
                v = 4 * k + (2 if side == 0 else 1)
                if gu + length[k] < g[v]:
                    g[v] = gu + length[k]
                    previous[v] = u
                    push(heap, (g[v] + hypot(px[v] - gx, py[v] - gy), v))
            for v, d in extra.get(u, ()):
                if gu + d < g[v] and arc_clear(u, v):
                    g[v] = gu + d
                    previous[v] = u
                    push(heap, (g[v] + hypot(px[v] - gx, py[v] - gy), v))
        return None

    def confirm(self, nodes: list[int]) -> bool:
        """The World's exact test for the path's tangents not tested yet (what it learns is
        kept in the Static graph); whether all of them are clear."""
        tangents = {u // 4 for u, v in zip(nodes[:-1], nodes[1:], strict=True)
                    if u // 4 == v // 4} | {nodes[0] // 4}
        untested = np.array(sorted(k for k in tangents if self.state[k] == 0), dtype=int)
        if len(untested):
            clear = _clear(self.world, self.tangents.pa[untested], self.tangents.pb[untested])
            for k, ok in zip(untested.tolist(), clear.tolist(), strict=True):
                self.state[k] = 1 if ok else 2
            count = len(self.static.state)
            self.static.state[:] = self.state[:count]
        return all(self.state[k] == 1 for k in tangents)

    @staticmethod
    def _trace(previous: list[int], u: int) -> list[int]:
        order = [u]
        while previous[order[-1]] >= 0:
            order.append(previous[order[-1]])
        return order[::-1]


def _circumscribed(graph: Graph, runs: list[tuple[int, int]], slack: float,
                   refine: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Per arc (entry node, exit node): the fewest segments whose total extra length over the
    arcs stays within `slack` (at least `refine` times the fewest possible), then the polygon
    corners outside each arc, one per segment."""
    entry = np.array([u for u, _ in runs], dtype=int)
    exit_ = np.array([v for _, v in runs], dtype=int)
    sense = graph.sense[entry]
    sweeps = np.where(entry == exit_, 0.0,
                      np.mod(sense * (graph.angle[exit_] - graph.angle[entry]), TWO_PI))
    radii = graph.circles.radius[graph.circle[entry]]

    def extra(n):
        return radii * (2 * n * np.tan(sweeps / (2 * n)) - sweeps)

    counts = (np.floor(sweeps / (0.9 * math.pi)).astype(int) + 1) * refine
    while len(counts) and float(np.sum(extra(counts))) > slack:
        counts[int(np.argmax(extra(counts) - extra(counts + 1)))] += 1
    corners = []
    for u, sweep, radius, n in zip(entry, sweeps, radii, counts, strict=True):
        half = sweep / (2 * n)
        angle = graph.angle[u] + graph.sense[u] * (2 * np.arange(n) + 1) * half
        corners.append(graph.circles.centre[graph.circle[u]] + radius / math.cos(half)
                       * np.stack([np.cos(angle), np.sin(angle)], axis=1))
    return counts, corners


class Unmended(Exception):
    """The polyline round the geodesic could not be made clear (no proof of anything)."""


def geodesic(world: World, start, goal, searches: int, check=None) -> Geodesic | None:
    """The shortest path from start to goal (free points, not joined by a clear line) and a
    clear polyline within LENGTH_TARGET of it; None when the graph joins them by nothing (a
    proof that they lie in different components); Unmended if no clear polyline was found
    within `searches` searches (each after mending the last polyline)."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    base = _extends(world)
    if apart(world if base is None else base, start, goal):
        return None
    static = static_graph(world, check)
    graph = Graph(static, start, goal, math.inf if static.added_from == len(
        static.circles.radius) else FIRST_LIMIT * float(np.hypot(*(goal - start))))
    refine: dict[tuple[int, int], int] = {}
    for _ in range(max(1, searches)):
        if check is not None:
            check()
        found = _confirmed(graph, goal)
        while math.isfinite(graph.limit) and (found is None
                                              or found[1] > graph.limit * (1 + LIMIT_TOLERANCE)):
            # a path longer than the limit (or none) may use an added tangent left out: the
            # graph again up to its length (no path: with every added tangent, unless the
            # added pieces cut start and goal apart, which only now is worth proving)
            if found is None and base is not None and apart(world, start, goal):
                return None
            graph = Graph(static, start, goal, math.inf if found is None else found[1])
            refine = {}
            found = _confirmed(graph, goal)
        if found is None:
            return None
        nodes, length = found
        runs, entry = [], nodes[0]
        for u, v in zip(nodes[:-1], nodes[1:], strict=True):
            if u // 4 == v // 4:  # along a tangent
                runs.append((entry, u))
                entry = v
        counts, corners = _circumscribed(graph, runs, (ARC_TARGET - 1) * length,
                                         np.array([refine.get(r, 1) for r in runs], dtype=int))
        points = np.vstack([start, *corners, goal])
        bad = _blocked_arcs(world, points, counts)
        if not bad:
            slack = LENGTH_TARGET * length / path_length(points) - 1
            return Geodesic(length, merge_vertices(world, points, max(slack, 0.0)))
        for index in bad:
            run = runs[index]
            if refine.get(run, 1) >= MAX_REFINE:
                first, last = nodes.index(run[0]), nodes.index(run[1])
                graph.blocked.update(nodes[first:max(last, first + 1)])
            else:
                refine[run] = refine.get(run, 1) * 2
    raise Unmended(f"no clear polyline round the geodesic in {searches} searches")


def _confirmed(graph: Graph, goal: np.ndarray) -> tuple[list[int], float] | None:
    """The graph's shortest path whose tangents the exact test passes (each round drops one it
    refused), or None."""
    found = graph.search(goal)
    while found is not None and not graph.confirm(found[0]):
        found = graph.search(goal)
    return found


def _blocked_arcs(world: World, points: np.ndarray, counts: np.ndarray) -> set[int]:
    """The arcs next to a segment of the polyline that breaks the clearance or a corner that
    leaves the bounds."""
    owner = np.repeat(np.arange(len(counts)), counts)  # corner c is point c + 1
    bad_segments = np.flatnonzero(~world.segments_clear(points[:-1], points[1:]))
    outside = np.flatnonzero(~np.all((points >= world.bounds_min)
                                     & (points <= world.bounds_max), axis=1))
    corners = np.concatenate([bad_segments - 1, bad_segments, outside - 1])
    corners = corners[(corners >= 0) & (corners < len(owner))]
    return {int(a) for a in owner[corners]}
