"""Which aisles: a grid search over the free space, for worlds too large for the tangent graph.

The configuration-space pieces grown by the clearance (roadmap.grown_union: drawn a hair
outside the true curve) are rasterised onto square cells, filled, outlined and dilated by one
cell, so a cell left free cannot touch them. Dijkstra over the free cells with 16 neighbours
(straight, diagonal and knight moves, each only across free cells, so every move is clear)
picks the route; a move's length is its true length, but a 16-neighbour grid path may be up to
2.7 % longer than the best line through the same cells, so between near-equal aisles the grid
may prefer the wrong one. So up to ROUTES routes are returned: the best, then the best through
a cell further than TUBE_M from the routes found so far and within ROUTE_SLACK of the best
(from the distance fields of start and goal); tightening each and keeping the shortest gives
the right aisles. The raster and the graph are
built once per World and clearance (World.memo), so a cached map's later requests only search.
A World made by World.with_obstacles rasterises only its added obstacles over its base's fill.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from PIL import Image, ImageDraw
from scipy import ndimage
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planners.geometry.world import World
from planners.paths.roadmap import grown_shapes, grown_union

MAX_CELLS = 400_000  # the cell grows with the world so that the grid stays this small
MIN_CELL_M = 0.05
ENTRY_CELLS = (3, 8)  # start and goal join free cells this many cells away (then further)
ROUTES, ROUTE_SLACK, TUBE_M = 3, 1.03, 3.0
# The 8 moves of one direction (the other 8 are their reverse); each lists the cells the move's
# segment crosses besides its two ends.
MOVES = (((1, 0), ()), ((0, 1), ()), ((1, 1), ()), ((1, -1), ()),
         ((2, 1), ((1, 0), (1, 1))), ((1, 2), ((0, 1), (1, 1))),
         ((2, -1), ((1, 0), (1, -1))), ((1, -2), ((0, -1), (1, -1))))


@dataclass(frozen=True)
class Grid:
    origin: np.ndarray  # the lower-left corner of cell (0, 0)
    cell: float
    free: np.ndarray  # (ny, nx) bool, row 0 at the lowest y
    graph: csr_matrix  # the moves between flat cell indices (both ways), by their length

    def centres(self, flat: np.ndarray) -> np.ndarray:
        rows, cols = np.divmod(flat, self.free.shape[1])
        return self.origin + (np.stack([cols, rows], axis=1) + 0.5) * self.cell


def cell_size(world: World) -> float:
    extent = np.subtract(world.bounds_max, world.bounds_min)
    return max(MIN_CELL_M, math.sqrt(float(extent[0] * extent[1]) / MAX_CELLS))


def cell_count(world: World) -> int:
    """How many cells the grid of this World's bounds has (at most about MAX_CELLS)."""
    extent = np.subtract(world.bounds_max, world.bounds_min)
    return int(np.prod(np.ceil(extent / cell_size(world))))


def _filled(world: World, cell: float) -> np.ndarray:
    """Cells that may touch a grown piece (memoised per clearance, bounds and cell)."""
    key = ("fill", world.clearance, world.bounds_min, world.bounds_max, cell)
    if key in world.memo:
        return world.memo[key]
    lo = np.asarray(world.bounds_min, dtype=float)
    shape = np.ceil((np.asarray(world.bounds_max) - lo) / cell).astype(int)  # nx, ny
    base = world.base
    if base is not None and (base.bounds_min, base.bounds_max) == (world.bounds_min,
                                                                   world.bounds_max):
        image = _filled(base.with_clearance(world.clearance), cell).copy()
        shapes = grown_shapes(world, slice(len(base.cores), None))
        image |= _raster(shapely.union_all(shapes) if shapes else None, lo, cell, shape)
    else:
        image = _raster(grown_union(world), lo, cell, shape)
    image = ndimage.binary_dilation(image, structure=np.ones((3, 3), dtype=bool))
    world.memo[key] = image
    return image


def _raster(union, lo: np.ndarray, cell: float, shape: np.ndarray) -> np.ndarray:
    """(ny, nx) bool: the union filled and outlined (PIL draws pixel centres at integers)."""
    image = Image.new("1", (int(shape[0]), int(shape[1])), 0)
    if union is None or union.is_empty:
        return np.zeros((shape[1], shape[0]), dtype=bool)
    draw = ImageDraw.Draw(image)

    def pixels(ring) -> list[tuple[float, float]]:
        xy = (np.asarray(ring.coords) - lo) / cell - 0.5
        return [tuple(p) for p in xy.tolist()]

    polygons = getattr(union, "geoms", [union])
    for polygon in polygons:
        draw.polygon(pixels(polygon.exterior), fill=1)
        for hole in polygon.interiors:
            draw.polygon(pixels(hole), fill=0)
    for polygon in polygons:
        for ring in [polygon.exterior, *polygon.interiors]:
            draw.line(pixels(ring), fill=1, width=1)
    return np.asarray(image, dtype=bool)


def grid(world: World) -> Grid:
    """The free cells and their moves for this World (memoised like the fill)."""
    cell = cell_size(world)
    key = ("grid", world.clearance, world.bounds_min, world.bounds_max, cell)
    if key in world.memo:
        return world.memo[key]
    free = ~_filled(world, cell)
    ny, nx = free.shape
    index = np.arange(nx * ny).reshape(ny, nx)
    sources, targets, lengths = [], [], []
    for (dx, dy), crossed in MOVES:
        ok = _shifted(free, 0, 0, dx, dy) & _shifted(free, dx, dy, dx, dy)
        for cx, cy in crossed:
            ok &= _shifted(free, cx, cy, dx, dy)
        src = _shifted(index, 0, 0, dx, dy)[ok]
        sources.append(src)
        targets.append(_shifted(index, dx, dy, dx, dy)[ok])
        lengths.append(np.full(len(src), math.hypot(dx, dy) * cell))
    sources, targets = np.concatenate(sources), np.concatenate(targets)
    graph = coo_matrix((np.tile(np.concatenate(lengths), 2),  # both ways: a directed search
                        (np.concatenate([sources, targets]), np.concatenate([targets, sources]))),
                       shape=(free.size, free.size)).tocsr()
    made = Grid(np.asarray(world.bounds_min, dtype=float), cell, free, graph)
    world.memo[key] = made
    return made


def _shifted(array: np.ndarray, ox: int, oy: int, dx: int, dy: int) -> np.ndarray:
    """array[y + oy, x + ox] for every origin (x, y) whose move by (dx, dy) stays inside."""
    ny, nx = array.shape
    x0, x1 = max(0, -dx), nx - max(0, dx)
    y0, y1 = max(0, -dy), ny - max(0, dy)
    return array[y0 + oy:y1 + oy, x0 + ox:x1 + ox]


def _entry(world: World, made: Grid, point: np.ndarray) -> int | None:
    """The nearest free cell joined to `point` by a clear segment (its route starts there)."""
    ny, nx = made.free.shape
    col, row = ((point - made.origin) / made.cell).astype(int)
    for reach in ENTRY_CELLS:
        rows, cols = np.mgrid[max(0, row - reach):min(ny, row + reach + 1),
                              max(0, col - reach):min(nx, col + reach + 1)]
        rows, cols = rows.ravel(), cols.ravel()
        keep = made.free[rows, cols]
        flat = rows[keep] * nx + cols[keep]
        if not len(flat):
            continue
        flat = flat[np.argsort(np.linalg.norm(made.centres(flat) - point, axis=1),
                               kind="stable")]
        clear = world.segments_clear(np.repeat(point[None], len(flat), axis=0),
                                     made.centres(flat))
        if np.any(clear):
            return int(flat[np.argmax(clear)])
    return None


def grid_routes(world: World, start, goal) -> list[np.ndarray]:
    """Clear polylines from start to goal along the best grid routes (module docstring),
    best first; empty when the grid joins them by none."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    made = grid(world)
    first, last = _entry(world, made, start), _entry(world, made, goal)
    if first is None or last is None:
        return []
    dist, previous = dijkstra(made.graph, indices=[first, last], return_predecessors=True)
    best = dist[0, last]
    if not np.isfinite(best):
        return []
    through = dist[0] + dist[1]
    near = np.flatnonzero(through <= ROUTE_SLACK * best)  # cells of near-best routes
    far = np.ones(len(near), dtype=bool)
    routes, via = [], last
    while len(routes) < ROUTES:
        chain = np.array(_chain(previous[0], via, first)[::-1] + _chain(previous[1], via,
                                                                        last)[1:])
        points = _turns(np.vstack([start, made.centres(chain), goal]))
        if np.all(world.segments_clear(points[:-1], points[1:])):  # a guard: moves are clear
            routes.append(points)
        gap, _ = cKDTree(made.centres(chain)).query(made.centres(near[far]),
                                                    distance_upper_bound=TUBE_M)
        far[np.flatnonzero(far)[np.isfinite(gap)]] = False
        if not np.any(far):
            break
        via = int(near[far][np.argmin(through[near[far]])])
    return routes


def _chain(previous: np.ndarray, node: int, root: int) -> list[int]:
    """Nodes from `node` back to `root` along a Dijkstra predecessor tree."""
    out = [node]
    while out[-1] != root:
        out.append(int(previous[out[-1]]))
    return out


def _turns(points: np.ndarray) -> np.ndarray:
    """The polyline without the vertices where it goes straight on."""
    step = np.diff(points, axis=0)
    cross = step[:-1, 0] * step[1:, 1] - step[:-1, 1] * step[1:, 0]
    dot = np.einsum("ij,ij->i", step[:-1], step[1:])
    keep = np.concatenate([[True], (np.abs(cross) > 1e-12) | (dot <= 0), [True]])
    return points[keep]
