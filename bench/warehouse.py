"""Planning on a warehouse-size ROS map: upload and conversion, then plans across the map.

    .venv/bin/python bench/warehouse.py [--plans 20] [--footprint body|disc] [--http]

Generates a 100 m x 60 m occupancy grid at 5 cm (2000 x 1200 pixels): outer walls, rows of
double racks with aisles and cross aisles, round columns, and clutter (turned pallets and
boxes, rasterised, so their ragged edges make thousands of obstacle pieces). Measures the
conversion of the PGM into obstacles (the map upload), then plan-only requests between random
free points far apart: planning time (first request, which builds the map's cached World, and
the rest), exact clearance (the body against the grid's own occupied cells), and, for a disc
footprint, length against a lower bound on the optimum (a visibility graph on the
configuration-space obstacles drawn *inside* their true outline, so no path is shorter).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

WIDTH_M, HEIGHT_M, RESOLUTION = 100.0, 60.0, 0.05
FREE_PX, OCCUPIED_PX = 254, 0  # map_server's own shades (negate 0: dark is occupied)


def _fill_box(grid: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> None:
    """Occupy the cells whose centres lie in the box (metres, y up)."""
    h = grid.shape[0]
    c0, c1 = int(round(x0 / RESOLUTION)), int(round(x1 / RESOLUTION))
    r0, r1 = int(round(y0 / RESOLUTION)), int(round(y1 / RESOLUTION))
    grid[h - r1:h - r0, max(c0, 0):c1] = OCCUPIED_PX


def _fill_turned(grid: np.ndarray, cx: float, cy: float, w: float, d: float, angle: float,
                 rows: np.ndarray, cols: np.ndarray) -> None:
    """Occupy the cells whose centres lie in a w x d box turned by `angle` about (cx, cy)."""
    h = grid.shape[0]
    reach = math.hypot(w, d) / 2 + RESOLUTION
    c0, c1 = int((cx - reach) / RESOLUTION), int((cx + reach) / RESOLUTION) + 1
    r0, r1 = int((cy - reach) / RESOLUTION), int((cy + reach) / RESOLUTION) + 1
    x = (cols[r0:r1, c0:c1] + 0.5) * RESOLUTION - cx
    y = (rows[r0:r1, c0:c1] + 0.5) * RESOLUTION - cy
    u = x * math.cos(angle) + y * math.sin(angle)
    v = -x * math.sin(angle) + y * math.cos(angle)
    inside = (np.abs(u) <= w / 2) & (np.abs(v) <= d / 2)
    block = grid[h - r1:h - r0, c0:c1]
    block[np.flipud(inside)] = OCCUPIED_PX


def warehouse(seed: int = 0) -> np.ndarray:
    """The grid as a PGM would hold it (top row first), uint8 shades."""
    rng = np.random.default_rng(seed)
    h, w = int(round(HEIGHT_M / RESOLUTION)), int(round(WIDTH_M / RESOLUTION))
    grid = np.full((h, w), FREE_PX, dtype=np.uint8)
    rows, cols = np.mgrid[0:h, 0:w]
    wall = 0.3
    for box in ((0, 0, WIDTH_M, wall), (0, HEIGHT_M - wall, WIDTH_M, HEIGHT_M),
                (0, 0, wall, HEIGHT_M), (WIDTH_M - wall, 0, WIDTH_M, HEIGHT_M)):
        _fill_box(grid, *box)
    # Double racks 2.2 m deep along x, 3.2 m aisles, broken by cross aisles every 12.5 m;
    # a staging area (x < 16 m) and a dock strip (y < 6 m) stay open.
    y = 7.0
    while y + 2.2 < HEIGHT_M - 3.0:
        x = 17.0
        while x < WIDTH_M - 3.0:
            length = min(10.0 + rng.uniform(-1.0, 1.0), WIDTH_M - 2.5 - x)
            _fill_box(grid, x, y, x + length, y + 2.2)
            x += length + 3.0
        y += 2.2 + 3.2
    for cx in np.arange(4.0, WIDTH_M, 12.0):  # round columns, 0.5 m, in the open areas
        for cy in (3.0, 30.0, 57.0):
            if cx < 16.0 or cy < 6.0:
                _fill_turned(grid, cx, cy, 0.5, 0.5, math.pi / 4, rows, cols)
    placed = 0
    while placed < 220:  # pallets and boxes, turned at random, in the open areas and aisles
        cx, cy = rng.uniform(1.0, WIDTH_M - 1.0), rng.uniform(1.0, HEIGHT_M - 1.0)
        size = (1.2, 0.8) if rng.random() < 0.6 else tuple(rng.uniform(0.3, 0.7, size=2))
        r0, c0 = int(cy / RESOLUTION), int(cx / RESOLUTION)
        k = int(2.0 / RESOLUTION)  # off the racks and other clutter: every aisle stays open
        if np.any(grid[h - r0 - k:h - r0 + k, c0 - k:c0 + k] != FREE_PX):
            continue
        _fill_turned(grid, cx, cy, *size, rng.uniform(0, math.pi), rows, cols)
        placed += 1
    return grid


def pgm(grid: np.ndarray) -> bytes:
    return f"P5\n{grid.shape[1]} {grid.shape[0]}\n255\n".encode() + grid.tobytes()


MAP_YAML = ("image: warehouse.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
            "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n")
