"""The generated benchmark suite and its exact optimum by an independent visibility graph.

Worlds: 10 m x 10 m, 5-20 mixed obstacles (circles, rectangles, convex and L-shaped polygons),
a disc robot or the rectangular body, fixed seeds. The optimum is the shortest path in a
visibility graph over the configuration-space obstacles, circles and rounded corners as fine
polygons drawn *outside* the true offset curve (so the reference path is feasible and at most
~1e-4 longer than the true optimum).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.robot.kinematics import rotation

FOOTPRINT, CLEARANCE = 0.2, 0.1
SEGMENTS_PER_QUARTER = 32


@dataclass(frozen=True)
class Case:
    seed: int
    world: World
    start: tuple[float, float]
    goal: tuple[float, float]
    optimum: float


def random_world(rng: np.random.Generator, footprint=FOOTPRINT) -> World:
    obstacles = []
    for _ in range(int(rng.integers(5, 21))):
        kind = rng.choice(["circle", "rectangle", "convex", "ell"])
        cx, cy = rng.uniform(1.0, 9.0, size=2)
        if kind == "circle":
            obstacles.append(Circle((cx, cy), float(rng.uniform(0.1, 0.8))))
        elif kind == "rectangle":
            w, h = rng.uniform(0.2, 1.6, size=2)
            obstacles.append(Rectangle((cx - w / 2, cy - h / 2), (cx + w / 2, cy + h / 2)))
        elif kind == "convex":
            pts = rng.uniform(-0.8, 0.8, size=(7, 2)) + (cx, cy)
            hull = shapely.MultiPoint(pts).convex_hull
            obstacles.append(PolygonObstacle(tuple(map(tuple, hull.exterior.coords[:-1]))))
        else:
            a, b = rng.uniform(0.6, 1.6, size=2)
            t = 0.3
            ell = [(0, 0), (a, 0), (a, t), (t, t), (t, b), (0, b)]
            angle = rng.uniform(0, 2 * math.pi)
            pts = np.array(ell) @ rotation(angle).T + (cx, cy)
            obstacles.append(PolygonObstacle(tuple(map(tuple, pts))))
    return World((0.0, 0.0), (10.0, 10.0), tuple(obstacles), footprint, CLEARANCE)


def free_region(world: World) -> Polygon:
    """Bounds minus the configuration-space obstacles (each obstacle piece plus each reflected
    body part) grown by their radius and the clearance, with arcs outside the true curve."""
    outside = 1.0 / math.cos(math.pi / (4 * SEGMENTS_PER_QUARTER))
    shapes = [core.buffer((radius + world.clearance) * outside, quad_segs=SEGMENTS_PER_QUARTER)
              for core, radius in zip(world.cores, world.radii, strict=True)]
    box = shapely.box(*world.bounds_min, *world.bounds_max)
    return box.difference(shapely.union_all(shapes))


def _convex_corners(region) -> np.ndarray:
    """Vertices where the free space is reflex (obstacle corners): the only ones a shortest
    path bends at."""
    corners = []
    region = shapely.orient_polygons(region)  # exterior ccw, holes cw: free space on the left
    polys = region.geoms if hasattr(region, "geoms") else [region]
    for poly in polys:
        for ring in [poly.exterior, *poly.interiors]:
            pts = np.array(ring.coords[:-1])
            prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
            into, out = pts - prev, nxt - pts
            cross = into[:, 0] * out[:, 1] - into[:, 1] * out[:, 0]
            reflex = cross < 0  # the boundary turns away from the free side: a path bends here
            corners.append(np.column_stack([pts[reflex], prev[reflex], nxt[reflex]]))
    return np.concatenate(corners) if corners else np.zeros((0, 6))


def shortest_path_length(world: World, start, goal) -> float:
    """Dijkstra over the tangent visibility graph; inf when start and goal are not connected."""
    region = free_region(world)
    inside = region.buffer(1e-7)
    shapely.prepare(inside)
    corners = _convex_corners(region)
    nodes = np.vstack([np.asarray(start), np.asarray(goal), corners[:, :2]])
    n = len(nodes)
    prev_pt = np.vstack([[np.nan, np.nan]] * 2 + [corners[:, 2:4]])
    next_pt = np.vstack([[np.nan, np.nan]] * 2 + [corners[:, 4:6]])

    def side(p, q, r):  # sign of cross((q - p), (r - p)) for arrays
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    i, j = np.triu_indices(n, k=1)
    keep = np.ones(len(i), dtype=bool)
    for a, b in ((i, j), (j, i)):  # tangent at both ends: neighbours of a on one side of ab
        has = a >= 2
        s1 = side(nodes[b[has]], nodes[a[has]], prev_pt[a[has]])
        s2 = side(nodes[b[has]], nodes[a[has]], next_pt[a[has]])
        keep[np.flatnonzero(has)[s1 * s2 < 0]] = False
    i, j = i[keep], j[keep]
    lines = shapely.linestrings(np.stack([nodes[i], nodes[j]], axis=1))
    visible = shapely.contains(inside, lines)
    i, j = i[visible], j[visible]
    weights = np.linalg.norm(nodes[i] - nodes[j], axis=1)
    graph: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for a, b, w in zip(i, j, weights, strict=True):
        graph[a].append((b, w))
        graph[b].append((a, w))
    dist = np.full(n, np.inf)
    dist[0] = 0.0
    heap = [(0.0, 0)]
    while heap:
        d, u = heapq.heappop(heap)
        if u == 1:
            return d
        if d > dist[u]:
            continue
        for v, w in graph[u]:
            if d + w < dist[v]:
                dist[v] = d + w
                heapq.heappush(heap, (d + w, v))
    return math.inf


def suite(count: int = 50, first_seed: int = 0, footprint=FOOTPRINT) -> list[Case]:
    """`count` solvable worlds with free start and goal in opposite corners, for a disc robot
    of radius `footprint` or any Footprint (planners/geometry/footprint.py), heading 0."""
    cases, seed = [], first_seed
    while len(cases) < count:
        rng = np.random.default_rng(seed)
        world = random_world(rng, footprint)
        start = tuple(rng.uniform(0.4, 1.5, size=2))
        goal = tuple(rng.uniform(8.5, 9.6, size=2))
        if world.is_free(start) and world.is_free(goal) and not world.segment_clear(start, goal):
            optimum = shortest_path_length(world, start, goal)
            if math.isfinite(optimum):
                cases.append(Case(seed, world, start, goal, optimum))
        seed += 1
    return cases
