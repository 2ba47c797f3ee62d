"""A second, independent reference for the bench's optimum: fast marching on a fine grid.

    .venv/bin/python -m bench.reference [--worlds 5] [--first-seed 0] [--footprint disc|body]
        [--cell 0.01]

For each of bench/worlds.py's worlds the free cells are those whose centre lies outside every
configuration-space piece (each piece's core buffered by its radius and the clearance, with
128 chords per quarter circle, so the outline is off by at most 3e-5 x the radius, far below a
cell). scikit-fmm's second-order fast marching gives the travel distance from a disc of radius
3 cells round the start (its radius added back), read at the goal by bilinear interpolation.
It shares nothing with service/study/worlds.py (no visibility graph, no corners) nor with the
planner's tangent graph. Its error: the free space's outline is resolved to a cell, so a path
that wraps k obstacles may cut or lose about a cell at each; the run at the cell and at twice
the cell shows the convergence (about first order), their difference is printed as the error
estimate, and 2 x fine - coarse (Richardson's extrapolation for a first-order error) beside it.
"""

from __future__ import annotations

import time

import numpy as np
import shapely
import skfmm
from scipy.ndimage import map_coordinates

from bench.common import parser
from bench.worlds import suite
from planners.paths.global_path import plan
from planners.robot.body import Robot

OUTLINE_QUAD = 128
START_CELLS = 3


def marched(world, start, goal, cell: float) -> float:
    """The travel distance from start to goal on a grid of `cell` by fast marching."""
    lo, hi = np.asarray(world.bounds_min), np.asarray(world.bounds_max)
    nx, ny = np.ceil((hi - lo) / cell).astype(int)
    xs, ys = lo[0] + (np.arange(nx) + 0.5) * cell, lo[1] + (np.arange(ny) + 0.5) * cell
    grid_x, grid_y = np.meshgrid(xs, ys)
    union = shapely.union_all(shapely.buffer(world.cores, world.radii + world.clearance,
                                             quad_segs=OUTLINE_QUAD))
    shapely.prepare(union)
    blocked = shapely.contains_xy(union, grid_x, grid_y)
    radius = START_CELLS * cell
    phi = np.hypot(grid_x - start[0], grid_y - start[1]) - radius
    travel = skfmm.distance(np.ma.MaskedArray(phi, blocked), dx=cell, order=2)
    field = np.ma.filled(travel, np.inf)
    where = [[(goal[1] - ys[0]) / cell], [(goal[0] - xs[0]) / cell]]
    return float(map_coordinates(field, where, order=1)[0]) + radius


def main() -> None:
    options = parser(__doc__, worlds=5)
    options.add_argument("--first-seed", type=int, default=0)
    options.add_argument("--footprint", choices=("disc", "body"), default="disc")
    options.add_argument("--cell", type=float, default=0.01)
    args = options.parse_args()
    footprint = Robot().outline if args.footprint == "body" else 0.2
    cases = suite(args.worlds, first_seed=args.first_seed, footprint=footprint)
    print(f"{len(cases)} suite worlds from seed {args.first_seed}, footprint {args.footprint}; "
          f"fast marching at {args.cell:g} m and {2 * args.cell:g} m cells")
    print(f"{'seed':>5}{'reference':>11}{'planner opt':>13}{'fmm':>10}{'fmm 2x':>10}"
          f"{'fmm/ref':>10}{'error est':>11}{'extrap/ref':>12}{'fmm s':>7}")
    for case in cases:
        began = time.perf_counter()
        fine = marched(case.world, case.start, case.goal, args.cell)
        seconds = time.perf_counter() - began
        coarse = marched(case.world, case.start, case.goal, 2 * args.cell)
        optimum = plan(case.world, case.start, case.goal).optimum_length
        print(f"{case.seed:>5}{case.optimum:>11.4f}{optimum:>13.4f}{fine:>10.4f}{coarse:>10.4f}"
              f"{fine / case.optimum:>10.5f}{abs(fine - coarse) / case.optimum:>11.1e}"
              f"{(2 * fine - coarse) / case.optimum:>12.5f}{seconds:>7.1f}", flush=True)


if __name__ == "__main__":
    main()
