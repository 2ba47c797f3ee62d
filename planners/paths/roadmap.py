"""The configuration-space pieces grown by the clearance, as polygons, and obstacles' boxes.

What the grid route (planners/paths/grid_route.py) rasterises and the pipeline's focus boxes
use. (The seeded corner roadmap that lived here was auto's homotopy search until issue 21:
planners/paths/tangent_graph.py finds the exact path instead.)
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from planners.geometry.world import World, bounding_box

QUAD_SEGMENTS = 8  # per quarter circle of a grown outline: at most 1.1 % further out


def obstacle_boxes(obstacles) -> np.ndarray:
    """(K, 4) rows min x, min y, max x, max y of each obstacle."""
    rows = [bounding_box([], (o,), 0.0) for o in obstacles]
    return np.array([[*lo, *hi] for lo, hi in rows], dtype=float).reshape(-1, 4)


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
