"""The obstacles a simulated run can meet. On a warehouse map MuJoCo would otherwise build and
step thousands of far pieces (a 6 m validated request on bench/warehouse.py's map took 19 s);
it gets those within NEAR_M of the planned path instead, and a run that strays farther from the
path than that fails (`neighbourhood`), so what it says of the clearance stays exact."""

from __future__ import annotations

import numpy as np
import shapely

from planners.geometry.world import World

NEAR_M = 2.0  # how far from the path the simulated robot may stray and still be judged
SIMULATE_ALL_UP_TO = 64  # pieces: small worlds are simulated whole, as before


def near_pieces(world: World, path_points: np.ndarray) -> np.ndarray | None:
    """The indices of the pieces the body could come within the clearance of while its centre
    stays within NEAR_M of the polyline `path_points`; None in a small world (all of them).
    What `near` simulates, and what the work budget counts (service/planning/pipeline.py)."""
    if len(world.pieces) <= SIMULATE_ALL_UP_TO:
        return None
    points = np.asarray(path_points, dtype=float)
    line = shapely.LineString(points) if len(points) > 1 else shapely.Point(points[0])
    # The tree holds the configuration-space cores (one per piece and body part); a core
    # within its radius plus the clearance of the centre's reach is one the body can meet.
    hits = world.tree.query(line, predicate="dwithin",
                            distance=NEAR_M + world.max_radius + world.clearance)
    return np.unique(hits // len(world.footprint.parts))


def near(world: World, path_points: np.ndarray) -> World:
    """`world` with only the pieces of `near_pieces` (all of them in a small world)."""
    chosen = near_pieces(world, path_points)
    return world if chosen is None else world.only(chosen)
