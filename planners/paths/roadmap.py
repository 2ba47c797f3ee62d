"""A seeded visibility roadmap checked in bulk: auto's homotopy search.

A shortest path in the plane bends only where it touches a grown obstacle, so the nodes are the
convex corners of the union of the configuration-space pieces, each grown by its radius and the
clearance as a polygon drawn a hair *outside* the true offset curve (so every node is clear),
plus seeded random samples for what the corners miss. Only edges tangent at both ends can be on
a shortest path; those candidates (in large worlds only the local ones) are checked exactly, a
chunk of edges at a time in one vectorised World query (OMPL's planners call back into Python
once per edge, which made them the slow part of `auto`); Dijkstra
picks the shortest. Tightening then pulls the result taut in its homotopy class. Everything is
counted (nodes, neighbours), nothing is timed.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import Delaunay, cKDTree

from planners.geometry.world import World, bounding_box

QUAD_SEGMENTS = 8  # per quarter circle of a grown outline: nodes lie at most 1.1 % further out
ALL_PAIRS_NODES = 600  # up to this many nodes every tangent pair is a candidate edge
NEIGHBOURS = 32  # per node beyond that, with the Delaunay edges
EDGE_CHUNK = 2048  # nearby edges per World query of the obstacles near them


def roadmap_path(world: World, start, goal, samples: int, seed: int,
                 check=None) -> np.ndarray | None:
    """The shortest start-goal path in the roadmap, or None.

    `check` runs between edge chunks and may raise (the request's deadline) to abort."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(world.bounds_min), np.asarray(world.bounds_max)
    corner, before, after = corners(world)
    random = lo + rng.random((samples, 2)) * (hi - lo)
    points = np.vstack([corner, random])
    before = np.vstack([before, np.full_like(random, np.nan)])
    after = np.vstack([after, np.full_like(random, np.nan)])
    keep = np.all((points >= lo) & (points <= hi), axis=1)
    keep[keep] = world.segments_clear(points[keep], points[keep])
    nodes = np.vstack([start, goal, points[keep]])
    before = np.vstack([np.full((2, 2), np.nan), before[keep]])
    after = np.vstack([np.full((2, 2), np.nan), after[keep]])
    if len(nodes) <= ALL_PAIRS_NODES:
        pairs = np.stack(np.triu_indices(len(nodes), k=1), axis=1)
        pairs = pairs[_tangent(nodes, before, after, pairs)]
    else:
        pairs = _local_pairs(nodes)
    pairs = pairs[_clear(world, nodes, pairs, check)]
    weights = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1)
    graph = coo_matrix((weights, (pairs[:, 0], pairs[:, 1])), shape=(len(nodes),) * 2).tocsr()
    dist, previous = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        return None
    order = [1]
    while order[-1] != 0:
        order.append(int(previous[order[-1]]))
    return nodes[order[::-1]]


def _clear(world: World, nodes: np.ndarray, pairs: np.ndarray, check) -> np.ndarray:
    """Exact clearance of every pair's segment, a chunk of edges per World query (the World's
    tree finds the pieces near each edge); `check` runs between chunks."""
    clear = np.zeros(len(pairs), dtype=bool)
    for first in range(0, len(pairs), EDGE_CHUNK):
        if check is not None:
            check()
        chunk = pairs[first:first + EDGE_CHUNK]
        clear[first:first + EDGE_CHUNK] = world.segments_clear(nodes[chunk[:, 0]],
                                                               nodes[chunk[:, 1]])
    return clear


def obstacle_boxes(obstacles) -> np.ndarray:
    """(K, 4) rows min x, min y, max x, max y of each obstacle."""
    rows = [bounding_box([], (o,), 0.0) for o in obstacles]
    return np.array([[*lo, *hi] for lo, hi in rows], dtype=float).reshape(-1, 4)


def _local_pairs(nodes: np.ndarray) -> np.ndarray:
    """Candidate edges when every pair is too many: each node's nearest neighbours (mostly on
    its own outline) and the Delaunay edges (which cross the gaps between outlines)."""
    _, near = cKDTree(nodes).query(nodes, k=NEIGHBOURS + 1)
    a = np.repeat(np.arange(len(nodes)), NEIGHBOURS)
    b = near[:, 1:].ravel()
    triangles = Delaunay(nodes).simplices
    a = np.concatenate([a, triangles[:, 0], triangles[:, 1], triangles[:, 2]])
    b = np.concatenate([b, triangles[:, 1], triangles[:, 2], triangles[:, 0]])
    return np.unique(np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1), axis=0)


def grown_shapes(world: World, which: slice = slice(None)) -> list:
    """The pieces (`which` of them) grown by their radius and the clearance, as polygons drawn
    a hair outside the true offset curve."""
    # GEOS rounds an arc's segment count, so a chord spans up to 1.5 quarter / q and lies
    # R cos(3 pi / 8q) from the arc's centre: grow R so that every chord clears.
    outside = (1 + 1e-9) / math.cos(3 * math.pi / (8 * QUAD_SEGMENTS))
    return list(shapely.buffer(world.cores[which], (world.radii[which] + world.clearance
                                                    + 1e-9) * outside, quad_segs=QUAD_SEGMENTS))


def grown_union(world: World):
    """The union of grown_shapes, once per World and clearance (World.memo)."""
    key = ("union", world.clearance)
    if key not in world.memo:
        world.memo[key] = shapely.union_all(grown_shapes(world))
    return world.memo[key]


def corners(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convex corners of the grown pieces' union, with each corner's two outline neighbours."""
    if not len(world.radii):
        return (np.zeros((0, 2)),) * 3
    union = grown_union(world)
    found = []
    for polygon in getattr(union, "geoms", [union]):
        polygon = shapely.orient_polygons(polygon)
        for ring in [polygon.exterior, *polygon.interiors]:
            pts = np.asarray(ring.coords)[:-1]
            prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
            into, out = pts - prev, nxt - pts
            # Exterior counter-clockwise, holes clockwise: the obstacle is on the left, so a
            # left turn is a corner the free space wraps around.
            convex = into[:, 0] * out[:, 1] - into[:, 1] * out[:, 0] > 0
            found.append((pts[convex], prev[convex], nxt[convex]))
    return tuple(np.concatenate([f[i] for f in found]) for i in range(3))


def _tangent(nodes: np.ndarray, before: np.ndarray, after: np.ndarray,
             pairs: np.ndarray) -> np.ndarray:
    """Whether each pair's line touches both ends' outlines from outside (or ends at a free
    node): only such edges can be on a shortest path. Edges from start and goal (nodes 0 and 1)
    are all kept: either may lie a hair inside a grown outline, where no line is tangent."""
    tangent = np.ones(len(pairs), dtype=bool)
    for a, b in ((pairs[:, 0], pairs[:, 1]), (pairs[:, 1], pairs[:, 0])):
        s1 = _side(nodes[b], nodes[a], before[a])
        s2 = _side(nodes[b], nodes[a], after[a])
        tangent &= ~(s1 * s2 < 0)  # NaN neighbours (random samples) compare False
    return tangent | np.any(pairs < 2, axis=1)


def _side(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1])
                   - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))
