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
before any of this (`apart`): that region holds the whole free space.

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
PAIR_CHUNK = 200_000  # circle pairs per numpy pass (bounds the memory of the tangent step)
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


def _vertex_circles(world: World) -> Circles:
    """Every vertex of every grown piece's core, with its normal cone (vectorised over all
    cores: a ring's closing point dropped, clockwise rings reversed)."""
    cores = world.cores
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
    return Circles(points, (world.radii + world.clearance)[owner], start, span)


def _inner(world: World) -> tuple:
    """The union of the grown pieces drawn a hair *inside* their true outline (a chord of a
    GEOS buffer lies inside its arc), and that union eroded by COVER_SAMPLE_M: a point in the
    first is surely blocked, a sample in the second has its whole COVER_SAMPLE_M disc
    blocked. Both prepared, memoised per clearance."""
    key = ("inner", world.clearance)
    if key not in world.memo:
        if not len(world.radii):
            world.memo[key] = (shapely.Polygon(), shapely.Polygon())
        else:
            reach = np.maximum(world.radii + world.clearance - INSIDE_M, 0.0)
            union = shapely.union_all(shapely.buffer(world.cores, reach, quad_segs=INNER_QUAD))
            eroded = union.buffer(-COVER_SAMPLE_M, quad_segs=INNER_QUAD)
            shapely.prepare(union)
            shapely.prepare(eroded)
            world.memo[key] = (union, eroded)
    return world.memo[key]


def apart(world: World, start, goal) -> bool:
    """Whether start and goal lie in different parts of the bounds minus the union drawn
    inside the pieces (_inner): that region holds the whole free space, so this proves them
    disconnected, before any graph is built."""
    key = ("free parts", world.clearance)
    if key not in world.memo:
        box = shapely.box(*world.bounds_min, *world.bounds_max)
        parts = shapely.get_parts(box.difference(_inner(world)[0]))
        shapely.prepare(parts)
        world.memo[key] = parts
    parts = world.memo[key]
    if len(parts) < 2:
        return False
    ends = np.array([start, goal], dtype=float)
    inside = [np.flatnonzero(shapely.intersects_xy(parts, *p)) for p in ends]
    return bool(len(inside[0]) and len(inside[1]) and not set(inside[0]) & set(inside[1]))


def _clear(world: World, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """World.segments_clear's exact test (no core closer than its radius plus the clearance,
    less CLEAR_TOLERANCE) with the candidates from a tree of each grown piece's own box, so a
    segment meets only the pieces whose box it crosses (memoised per clearance)."""
    key = ("grown boxes", world.clearance)
    if key not in world.memo:
        box = shapely.bounds(world.cores).reshape(-1, 4)
        grow = world.radii + world.clearance
        world.memo[key] = shapely.STRtree(shapely.box(box[:, 0] - grow, box[:, 1] - grow,
                                                      box[:, 2] + grow, box[:, 3] + grow))
    clear = np.ones(len(a), dtype=bool)
    if not len(world.radii) or not len(a):
        return clear
    lines = shapely.linestrings(np.stack([a, b], axis=1))
    same = np.all(a == b, axis=1)
    lines[same] = shapely.points(a[same])
    which, piece = world.memo[key].query(lines, predicate="intersects")
    limit = world.clearance - CLEAR_TOLERANCE
    reach = np.maximum(np.nextafter(limit + world.radii[piece], -np.inf), 0.0)
    clear[which[shapely.dwithin(lines[which], world.cores[piece], reach)]] = False
    return clear


def _exposed(world: World, circles: Circles) -> np.ndarray:
    """False for the circles whose cone arc is proven to lie inside the pieces' union: every
    sample of it (at most COVER_SAMPLE_M apart) is that far inside (_inner)."""
    arc = circles.radius * circles.cone_span
    counts = np.maximum(2, np.ceil(arc / COVER_SAMPLE_M).astype(int) + 1)
    owner = np.repeat(np.arange(len(arc)), counts)
    step = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    angle = circles.cone_start[owner] + circles.cone_span[owner] * step / (counts[owner] - 1)
    x = circles.centre[owner, 0] + circles.radius[owner] * np.cos(angle)
    y = circles.centre[owner, 1] + circles.radius[owner] * np.sin(angle)
    covered = shapely.contains_xy(_inner(world)[1], x, y)
    exposed = np.zeros(len(arc), dtype=bool)
    exposed[owner[~covered]] = True
    return exposed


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


def _tangents(circles: Circles, edges: np.ndarray, a, b, lo, hi) -> list[Tangents]:
    """For each pair (a, b) and each pair of senses (start and goal, the first and last
    circle, ccw only), the bitangent leaving a with sense sa and reaching b with sense sb,
    kept if it exists, touches both cones and stays in the bounds (cheapest tests first)."""
    centre, radius = circles.centre, circles.radius
    last = len(radius) - 1
    d = centre[b] - centre[a]
    dist = np.hypot(d[:, 0], d[:, 1])
    a, b, d, dist = a[dist > 0], b[dist > 0], d[dist > 0], dist[dist > 0]
    ux, uy = d[:, 0] / dist, d[:, 1] / dist
    ra, rb = radius[a], radius[b]
    out = []
    for sa in (1.0, -1.0):
        for sb in (1.0, -1.0):
            cos = (sa * ra - sb * rb) / dist
            keep = np.abs(cos) <= 1.0
            if sa < 0:
                keep &= a != 0
            if sb < 0:
                keep &= b != last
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


def _all_tangents(world: World, circles: Circles, start, goal) -> tuple[Tangents, Circles]:
    """Circles 0 (start) and n-1 (goal) are points; the rest are the exposed vertex circles.
    The clear tangents between them, start and goal with one sense only."""
    keep = _exposed(world, circles)
    every = Circles(np.vstack([start, circles.centre[keep], goal]),
                    np.concatenate([[0.0], circles.radius[keep], [0.0]]),
                    np.concatenate([[0.0], circles.cone_start[keep], [0.0]]),
                    np.concatenate([[TWO_PI], circles.cone_span[keep], [TWO_PI]]))
    n = len(every.radius)
    lo, hi = np.asarray(world.bounds_min), np.asarray(world.bounds_max)
    i, j = np.triu_indices(n, k=1)
    keep = (i != 0) | (j != n - 1)  # not start-goal: the straight line was tried first
    i, j = i[keep], j[keep]
    parts, edges = [], _cone_edges(every)
    for first in range(0, len(i), PAIR_CHUNK):
        parts += _tangents(every, edges, i[first:first + PAIR_CHUNK],
                           j[first:first + PAIR_CHUNK], lo, hi)
    found = Tangents(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in Tangents.__dataclass_fields__))
    union = _inner(world)[0]
    clear = ~shapely.contains_xy(union, found.pa[:, 0], found.pa[:, 1])
    clear &= ~shapely.contains_xy(union, found.pb[:, 0], found.pb[:, 1])
    rows = np.flatnonzero(clear)
    lines = shapely.linestrings(np.stack([found.pa[rows], found.pb[rows]], axis=1))
    rows = rows[~shapely.intersects(union, lines)]
    clear[:] = False
    clear[rows[_clear(world, found.pa[rows], found.pb[rows])]] = True
    return Tangents(*(getattr(found, f)[clear] for f in Tangents.__dataclass_fields__)), every


class Graph:
    """Nodes: each tangent end in each sense (4 per tangent: 4t + 2 end + flipped). Edges: the
    tangent itself (both ways) and the arcs between consecutive nodes of a circle and sense."""

    def __init__(self, world: World, tangents: Tangents, circles: Circles):
        self.world, self.tangents, self.circles = world, tangents, circles
        count = len(tangents.a)
        self.size = 4 * count
        self.circle = np.empty(self.size, dtype=int)
        self.sense = np.empty(self.size)
        self.angle = np.empty(self.size)
        self.point = np.empty((self.size, 2))
        for end, (c, s, ang, p) in enumerate(((tangents.a, tangents.sa, tangents.angle_a,
                                               tangents.pa),
                                              (tangents.b, tangents.sb, tangents.angle_b,
                                               tangents.pb))):
            for flip in (0, 1):
                rows = 4 * np.arange(count) + 2 * end + flip
                self.circle[rows], self.angle[rows], self.point[rows] = c, ang, p
                self.sense[rows] = -s if flip else s
        self.length = np.linalg.norm(tangents.pb - tangents.pa, axis=1)
        self.next_on_arc = np.full(self.size, -1)
        self.arc_length = np.zeros(self.size)
        self._chain()
        order = np.argsort(self.circle, kind="stable")
        cut = np.searchsorted(self.circle[order], np.arange(len(circles.radius) + 1))
        self.on_circle = [order[cut[c]:cut[c + 1]] for c in range(len(circles.radius))]
        self.blocked: set[int] = set()  # arcs (by their first node) the exact check refused
        self.checked: dict[int, bool] = {}

    def _chain(self) -> None:
        """next_on_arc[u]: the node after u on its circle in its sense (-1 past the cone)."""
        circles = self.circles
        inner = (self.circle != 0) & (self.circle != len(circles.radius) - 1)
        nodes = np.flatnonzero(inner)
        rel = np.mod(self.angle[nodes] - circles.cone_start[self.circle[nodes]] + CONE_TOLERANCE,
                     TWO_PI)
        order = np.lexsort((rel * self.sense[nodes], self.sense[nodes], self.circle[nodes]))
        nodes, rel = nodes[order], rel[order]
        same = (self.circle[nodes[:-1]] == self.circle[nodes[1:]]) & (
            self.sense[nodes[:-1]] == self.sense[nodes[1:]])
        src, dst = nodes[:-1][same], nodes[1:][same]
        step = np.abs(rel[1:][same] - rel[:-1][same])
        self.next_on_arc[src] = dst
        self.arc_length[src] = circles.radius[self.circle[src]] * step
        full = circles.cone_span[self.circle[nodes]] >= TWO_PI - 1e-12
        # full circles (point cores) wrap: the last node of a circle and sense leads to its first
        last = np.flatnonzero(np.concatenate([~same, [True]]) & full)
        begin = np.concatenate([[0], np.flatnonzero(~same) + 1])
        first_of = np.repeat(begin, np.diff(np.concatenate([begin, [len(nodes)]])))
        for k in last:
            f = first_of[k]
            if f != k:
                self.next_on_arc[nodes[k]] = nodes[f]
                self.arc_length[nodes[k]] = circles.radius[self.circle[nodes[k]]] * (
                    TWO_PI - abs(rel[k] - rel[f]))

    def _check_circle(self, c: int) -> None:
        """Screen every arc of circle c at once (samples inside the bounds and outside the
        union drawn inside the pieces); the polyline is checked exactly later."""
        nodes = self.on_circle[c]
        nodes = nodes[self.next_on_arc[nodes] >= 0]
        if not len(nodes):
            return
        ends = self.next_on_arc[nodes]
        radius, centre = self.circles.radius[c], self.circles.centre[c]
        sense = self.sense[nodes]
        sweep = sense * np.mod(sense * (self.angle[ends] - self.angle[nodes]), TWO_PI)
        count = np.clip(np.ceil(np.abs(sweep) * radius / ARC_SAMPLE_M).astype(int) + 1, 2,
                        ARC_SAMPLES)
        owner = np.repeat(np.arange(len(nodes)), count)
        step = np.arange(len(owner)) - np.repeat(np.cumsum(count) - count, count)
        angle = self.angle[nodes][owner] + sweep[owner] * step / (count[owner] - 1)
        x, y = centre[0] + radius * np.cos(angle), centre[1] + radius * np.sin(angle)
        world = self.world
        bad = shapely.contains_xy(_inner(world)[0], x, y)
        bad |= (x < world.bounds_min[0]) | (x > world.bounds_max[0])
        bad |= (y < world.bounds_min[1]) | (y > world.bounds_max[1])
        ok = np.ones(len(nodes), dtype=bool)
        ok[owner[bad]] = False
        self.checked.update(zip(nodes.tolist(), ok.tolist(), strict=True))

    def arc_clear(self, u: int) -> bool:
        if u in self.blocked:
            return False
        if u not in self.checked:
            self._check_circle(int(self.circle[u]))
        return self.checked[u]

    def search(self, goal: np.ndarray) -> list[int] | None:
        """A* from the start's tangents to any tangent reaching the goal; the node sequence."""
        t = self.tangents
        goal_circle = len(self.circles.radius) - 1
        ahead = np.hypot(*(self.point - goal).T).tolist()  # the heuristic, per node
        circle, after = self.circle.tolist(), self.next_on_arc.tolist()
        arc, length = self.arc_length.tolist(), self.length.tolist()
        g = [math.inf] * self.size
        previous = [-1] * self.size
        heap = []
        for k in np.flatnonzero(t.a == 0).tolist():
            u = 4 * k + 2  # the tangent's far end, reached from the start
            g[u] = length[k]
            heap.append((g[u] + ahead[u], u))
        heapq.heapify(heap)
        closed = bytearray(self.size)
        while heap:
            _, u = heapq.heappop(heap)
            if closed[u]:
                continue
            closed[u] = 1
            if circle[u] == goal_circle:
                return self._trace(previous, u)
            v = after[u]
            if v >= 0 and g[u] + arc[u] < g[v] and self.arc_clear(u):
                g[v] = g[u] + arc[u]
                previous[v] = u
                heapq.heappush(heap, (g[v] + ahead[v], v))
            if u % 4 in (0, 3):  # u departs along its tangent (forward from a, back from b)
                k = u // 4
                v = 4 * k + 2 if u % 4 == 0 else 4 * k + 1
                if g[u] + length[k] < g[v]:
                    g[v] = g[u] + length[k]
                    previous[v] = u
                    heapq.heappush(heap, (g[v] + ahead[v], v))
        return None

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
    if apart(world, start, goal):
        return None
    tangents, circles = _all_tangents(world, _vertex_circles(world), start, goal)
    graph = Graph(world, tangents, circles)
    refine: dict[tuple[int, int], int] = {}
    for _ in range(max(1, searches)):
        if check is not None:
            check()
        nodes = graph.search(goal)
        if nodes is None:
            return None
        length, runs, entry = float(graph.length[nodes[0] // 4]), [], nodes[0]
        for u, v in zip(nodes[:-1], nodes[1:], strict=True):
            if u // 4 == v // 4:  # along a tangent
                runs.append((entry, u))
                length += graph.length[v // 4]
                entry = v
            else:
                length += graph.arc_length[u]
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
