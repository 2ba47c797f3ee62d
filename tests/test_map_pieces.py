"""A ROS grid's conversion into few rectangles keeps exactly its occupied cells (issue 21)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from bench.warehouse import MAP_YAML, warehouse
from bench.warehouse import pgm as warehouse_pgm
from planners.geometry.footprint import POINT
from planners.geometry.obstacles import merge
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from service.formats import ros_map
from service.planning.map_upload import world_pieces

RESOLUTION = 0.1


def staircase(up: bool) -> np.ndarray:
    """A band along a diagonal, one cell further each row (up or down the columns)."""
    mask = np.zeros((40, 50), dtype=bool)
    for row in range(40):
        col = row if up else 45 - row
        mask[row, max(col - 3, 0):col + 4] = True
    return mask


def turned_box(angle: float) -> np.ndarray:
    """The cells whose centres lie in a 30 x 18 cell box turned by `angle`."""
    rows, cols = np.mgrid[0:60, 0:60] + 0.5
    u = (cols - 30) * math.cos(angle) + (rows - 30) * math.sin(angle)
    v = -(cols - 30) * math.sin(angle) + (rows - 30) * math.cos(angle)
    return (np.abs(u) <= 15) & (np.abs(v) <= 9)


def holes() -> np.ndarray:
    """A room with two free holes, one of them holding an island, and a ring of pinches."""
    mask = np.zeros((30, 40), dtype=bool)
    mask[2:28, 2:38] = True
    mask[5:12, 5:15] = False
    mask[7:9, 8:10] = True  # island in the first hole
    mask[15:25, 20:35] = False
    mask[0, ::2] = True  # cells touching only at corners
    mask[1, 1::2] = True
    return mask


def single_cells() -> np.ndarray:
    mask = np.zeros((9, 9), dtype=bool)
    mask[0, 0] = mask[4, 4] = mask[8, 8] = mask[3, 5] = True
    return mask


def noise() -> np.ndarray:
    return np.random.default_rng(7).random((50, 60)) < 0.45


def warehouse_mask() -> np.ndarray:
    return ros_map.blocked(ros_map.occupancy_map(MAP_YAML, warehouse_pgm(warehouse(0))))


MASKS = {"staircase up": lambda: staircase(True), "staircase down": lambda: staircase(False),
         "turned 30": lambda: turned_box(math.radians(30)),
         "turned 63": lambda: turned_box(math.radians(63)), "holes": holes,
         "single cells": single_cells, "noise": noise, "full": lambda: np.ones((5, 7), bool),
         "empty": lambda: np.zeros((5, 7), bool), "warehouse": warehouse_mask}


def grid_of(mask: np.ndarray, origin=(-1.0, -0.5, 0.0)) -> ros_map.OccupancyMap:
    meta = ros_map.MapMeta("m.pgm", RESOLUTION, origin)
    cells = np.where(mask, ros_map.OCCUPIED, ros_map.FREE)
    return ros_map.OccupancyMap(meta, cells)


def rasterised(obstacles, grid: ros_map.OccupancyMap) -> np.ndarray:
    """Which cells the obstacles' union holds, from the shapes alone: a cell's centre inside
    it, and the union's area that of those cells (so no piece takes part of a free cell)."""
    shapes = [shapely.box(*o.min, *o.max) if isinstance(o, Rectangle)
              else shapely.Polygon(o.points) for o in obstacles]
    union = shapely.union_all(shapes)
    h, w = grid.cells.shape
    rows, cols = np.mgrid[0:h, 0:w]
    centres = grid.to_map(np.stack([(cols + 0.5) * RESOLUTION, (rows + 0.5) * RESOLUTION],
                                   axis=-1).reshape(-1, 2))
    inside = shapely.contains_xy(union, centres[:, 0], centres[:, 1]).reshape(h, w)
    assert union.area == pytest.approx(np.count_nonzero(inside) * RESOLUTION**2, rel=1e-9,
                                       abs=1e-12)
    return inside


@pytest.mark.parametrize("name", MASKS)
def test_the_cover_holds_exactly_the_occupied_cells(name):
    mask = MASKS[name]()
    grid = grid_of(mask)
    obstacles = ros_map.obstacles_from_grid(grid)
    assert all(isinstance(o, Rectangle) for o in obstacles)
    assert np.array_equal(rasterised(obstacles, grid), mask)
    # never more pieces than the row runs, never fewer than the bound the refusal uses
    assert ros_map.least_pieces(mask) <= len(obstacles) <= len(ros_map.rectangles(mask))


@pytest.mark.parametrize("name", ["turned 30", "holes", "noise"])
def test_a_turned_map_keeps_its_cells(name):
    mask = MASKS[name]()
    grid = grid_of(mask, origin=(2.0, -3.0, 0.7))
    obstacles, beyond = ros_map.obstacles_from_grid(grid), ros_map.beyond_grid(grid)
    assert all(isinstance(o, PolygonObstacle) for o in obstacles)
    assert obstacles[len(obstacles) - len(beyond):] == beyond
    assert np.array_equal(rasterised(obstacles[:len(obstacles) - len(beyond)], grid), mask)


@pytest.mark.parametrize("yaw", [0.5, -2.0, math.pi / 2])
def test_the_box_round_a_turned_map_is_its_grid_and_obstacles_beyond_it(yaw):
    """A turned grid's default bounds are the box round it; outside the grid is unknown, so
    the rest of the box is obstacles (a plan across a wall spanning the grid went round its
    end, 0.25 m outside the grid: outsider probe). Unknown taken as free, it stays open."""
    grid = grid_of(np.zeros((4, 9), bool), origin=(2.0, -3.0, yaw))
    beyond = [shapely.Polygon(o.points) for o in ros_map.beyond_grid(grid)]
    inside = shapely.Polygon(grid.corners)
    (lo, hi) = grid.bounds
    box = shapely.box(*lo, *hi)
    assert shapely.union_all([inside, *beyond]).symmetric_difference(box).area < 1e-9
    assert all(piece.intersection(inside).area < 1e-12 for piece in beyond)
    assert ros_map.obstacles_from_grid(grid, unknown_is_occupied=False) == ()


def test_the_cover_is_fewer_pieces_where_edges_are_ragged():
    """Overlapping rectangles anchored at the outline's corners beat the row runs on the
    edges of turned boxes (the row runs take one rectangle per row of them)."""
    for name in ("turned 30", "turned 63", "warehouse"):
        mask = MASKS[name]()
        assert len(ros_map.cover(mask)) < len(ros_map.rectangles(mask))


def test_the_world_takes_each_rectangle_as_one_convex_piece():
    mask = turned_box(math.radians(30))
    grid = grid_of(mask)
    obstacles = ros_map.obstacles_from_grid(grid)
    world = World(*grid.bounds, obstacles, 0.1)
    assert len(world.pieces) == len(obstacles)
    # the body kept clear of the pieces is clear of every occupied cell's square
    lo, hi = grid.bounds
    for point in np.random.default_rng(3).uniform(lo, hi, size=(200, 2)):
        cells = grid.to_map(np.argwhere(mask)[:, ::-1] * RESOLUTION + RESOLUTION / 2)
        squares = shapely.buffer(shapely.points(cells), RESOLUTION / 2, cap_style="square")
        exact = float(np.min(shapely.distance(shapely.Point(point), squares))) - 0.1
        assert world.polyline_clearance(np.array([point, point])) == pytest.approx(exact,
                                                                                   abs=1e-9)


def test_a_map_past_the_cheap_bound_is_refused_before_the_cover(monkeypatch):
    mask = noise()
    monkeypatch.setattr(ros_map, "MAX_OBSTACLES", ros_map.least_pieces(mask) - 1)
    monkeypatch.setattr(ros_map, "cover", lambda _: pytest.fail("the cover was searched"))
    with pytest.raises(ros_map.MecaplanError) as error:
        ros_map.obstacles_from_grid(grid_of(mask))
    assert (error.value.code, error.value.field) == ("MAP_TOO_COMPLEX", "image")


def test_an_uploads_pieces_are_counted_as_the_world_cuts_them():
    """The map limit's count (map_upload.world_pieces, without a World) against the World's own
    pieces, on merged uploads of overlapping convex and concave polygons, boxes and circles."""

    rng = np.random.default_rng(5)
    for _ in range(3):
        given = []
        for centre in rng.uniform(0.0, 20.0, (150, 2)):
            count = int(rng.integers(3, 9))
            angles = (np.arange(count) + rng.uniform(0.0, 0.8, count)) * 2 * np.pi / count
            radius = rng.uniform(0.2, 1.0, count)  # a simple star: often concave
            given.append(PolygonObstacle(tuple(
                (float(centre[0] + r * np.cos(a)), float(centre[1] + r * np.sin(a)))
                for a, r in zip(angles, radius, strict=True))))
        for x, y in rng.uniform(0.0, 20.0, (40, 2)):
            given.append(Rectangle((float(x), float(y)), (float(x) + 0.7, float(y) + 0.3)))
            given.append(Circle((float(y), float(x)), 0.25))
        merged = merge(tuple(given)).obstacles
        assert any(not isinstance(o, Circle | Rectangle) and len(o.points) > 8 for o in merged)
        world = World((-2.0, -2.0), (23.0, 23.0), merged, POINT)
        assert world_pieces(merged) == len(world.pieces)
