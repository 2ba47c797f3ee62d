"""Which aisles: a grid search over the free space, for worlds too large for the corner roadmap.

The configuration-space pieces grown by the clearance (roadmap.grown_union: drawn a hair
outside the true curve) are rasterised onto square cells, filled, outlined and dilated by one
cell, so a cell left free cannot touch them. Dijkstra over the free cells with 16 neighbours
(straight, diagonal and knight moves, each only across free cells, so every move is clear)
picks the route; a move's length is its true length, and a 16-neighbour grid path is at most
2.7 % longer than the best line through the same cells, so the route takes the right aisles
except between near-equal ones. Tightening then pulls it taut. The raster and the graph are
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
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from planners.roadmap import grown_shapes, grown_union
from planners.world import World

MAX_CELLS = 400_000  # the cell grows with the world so that the grid stays this small
MIN_CELL_M = 0.05
ENTRY_CELLS = (3, 8)  # start and goal join free cells this many cells away (then further)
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
    edges: tuple[np.ndarray, np.ndarray, np.ndarray]  # from, to (flat cell index), length

    def centres(self, flat: np.ndarray) -> np.ndarray:
        rows, cols = np.divmod(flat, self.free.shape[1])
        return self.origin + (np.stack([cols, rows], axis=1) + 0.5) * self.cell


def cell_size(world: World) -> float:
    extent = np.subtract(world.bounds_max, world.bounds_min)
    return max(MIN_CELL_M, math.sqrt(float(extent[0] * extent[1]) / MAX_CELLS))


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
    made = Grid(np.asarray(world.bounds_min, dtype=float), cell, free,
                tuple(np.concatenate(a) for a in (sources, targets, lengths)))
    world.memo[key] = made
    return made


def _shifted(array: np.ndarray, ox: int, oy: int, dx: int, dy: int) -> np.ndarray:
    """array[y + oy, x + ox] for every origin (x, y) whose move by (dx, dy) stays inside."""
    ny, nx = array.shape
    x0, x1 = max(0, -dx), nx - max(0, dx)
    y0, y1 = max(0, -dy), ny - max(0, dy)
    return array[y0 + oy:y1 + oy, x0 + ox:x1 + ox]


def _entries(world: World, made: Grid, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free cells near `point` joined to it by a clear segment, and those segments' lengths."""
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
        centres = made.centres(flat)
        clear = world.segments_clear(np.repeat(point[None], len(flat), axis=0), centres)
        if np.any(clear):
            return flat[clear], np.linalg.norm(centres[clear] - point, axis=1)
    return np.zeros(0, dtype=int), np.zeros(0)


def grid_route(world: World, start, goal) -> np.ndarray | None:
    """A clear polyline from start to goal along the shortest grid route, or None."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    made = grid(world)
    cells = made.free.size
    first, first_len = _entries(world, made, start)
    last, last_len = _entries(world, made, goal)
    if not len(first) or not len(last):
        return None
    a, b, w = made.edges
    rows = np.concatenate([a, np.full(len(first), cells), last])
    cols = np.concatenate([b, first, np.full(len(last), cells + 1)])
    graph = coo_matrix((np.concatenate([w, first_len, last_len]), (rows, cols)),
                       shape=(cells + 2, cells + 2)).tocsr()
    dist, previous = dijkstra(graph, directed=False, indices=cells, return_predecessors=True)
    if not np.isfinite(dist[cells + 1]):
        return None
    order = [int(previous[cells + 1])]
    while order[-1] != cells:
        order.append(int(previous[order[-1]]))
    points = np.vstack([start, made.centres(np.array(order[-2::-1])), goal])
    points = _turns(points)
    if not np.all(world.segments_clear(points[:-1], points[1:])):  # a guard: moves are clear
        return None
    return points


def _turns(points: np.ndarray) -> np.ndarray:
    """The polyline without the vertices where it goes straight on."""
    step = np.diff(points, axis=0)
    cross = step[:-1, 0] * step[1:, 1] - step[:-1, 1] * step[1:, 0]
    dot = np.einsum("ij,ij->i", step[:-1], step[1:])
    keep = np.concatenate([[True], (np.abs(cross) > 1e-12) | (dot <= 0), [True]])
    return points[keep]
