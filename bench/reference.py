"""A second, independent reference for the bench's optimum: fast marching on a fine grid.

    .venv/bin/python -m bench.reference [--worlds 5] [--first-seed 0] [--footprint disc|body]
        [--cell 0.01]
    .venv/bin/python -m bench.reference --warehouse [--plans 20] [--footprint disc|body]
        [--cell 0.01] [--seed 0] [--first-plan 0]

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

--warehouse marches bench/warehouse.py's map (its grid, ros_map conversion, World and queries,
imported, same seed) and compares with the planner's answer in process (the map's tangent
graph prepared first, as a worker does): its optimum_length and its polyline's length. The
whole map at 1 cm would be 60 M cells, so each query marches only inside the ellipse with foci
start and goal whose major axis is WINDOW_SLACK x the planner's polyline length, on a grid
along start -> goal. A point p on a path of length L has |p - start| + |p - goal| <= L, so
every path no longer than the planner's (the true shortest among them) lies in that ellipse:
the window drops no path that could be shorter than the planner's. Its free cells are a subset
of the map's, so the window can only lengthen the marched distance, never shorten it; a
marched distance below the planner's optimum is a shorter path, exactly as on the whole map.
The slack leaves the discrete front room along the ellipse's rim. It marches at 4x the cell
too: the drift, |extrapolation - the same extrapolation one level coarser|, shows how far the
extrapolation itself still moves; a coarser grid that closes a passage gives no extrapolation.
"""

from __future__ import annotations

import math
import time

import numpy as np
import shapely
import skfmm
from scipy.ndimage import map_coordinates

from bench import warehouse as bench_warehouse
from bench.common import parser
from bench.worlds import suite
from planners.paths import tangent_graph
from planners.paths.global_path import plan
from planners.robot.body import Robot
from service.formats import ros_map

OUTLINE_QUAD = 128
START_CELLS = 3
WINDOW_SLACK = 1.01
TARGET = 1.002


def marched(world, start, goal, cell: float, within: float | None = None) -> float:
    """The travel distance from start to goal on a grid of `cell` by fast marching: over the
    world's bounds, or (`within` a length) inside the ellipse of the points whose distances to
    start and goal sum to at most `within`, on a grid along start -> goal."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    lo, hi = np.asarray(world.bounds_min), np.asarray(world.bounds_max)
    cores, radii = world.cores, world.radii
    if within is None:
        origin, u, v = lo, np.array([1.0, 0.0]), np.array([0.0, 1.0])
        size = hi - lo
    else:
        focal = np.linalg.norm(goal - start)
        u = (goal - start) / focal
        v = np.array([-u[1], u[0]])
        half = np.array([within / 2, np.sqrt((within / 2) ** 2 - (focal / 2) ** 2)])
        origin = (start + goal) / 2 - half[0] * u - half[1] * v
        size = 2 * half
        box = shapely.Polygon([origin, origin + size[0] * u, origin + size @ [u, v],
                               origin + size[1] * v])
        near = world.tree.query(box, predicate="dwithin",
                                distance=world.max_radius + world.clearance)
        cores, radii = cores[near], radii[near]
    nx, ny = np.ceil(size / cell).astype(int)
    grid_i, grid_j = np.meshgrid((np.arange(nx) + 0.5) * cell, (np.arange(ny) + 0.5) * cell)
    grid_x = origin[0] + grid_i * u[0] + grid_j * v[0]
    grid_y = origin[1] + grid_i * u[1] + grid_j * v[1]
    del grid_i, grid_j
    union = shapely.union_all(shapely.buffer(cores, radii + world.clearance,
                                             quad_segs=OUTLINE_QUAD))
    shapely.prepare(union)
    blocked = shapely.contains_xy(union, grid_x, grid_y)
    if within is not None:
        blocked |= (np.hypot(grid_x - start[0], grid_y - start[1])
                    + np.hypot(grid_x - goal[0], grid_y - goal[1]) > within)
        blocked |= ((grid_x < lo[0]) | (grid_x > hi[0]) | (grid_y < lo[1]) | (grid_y > hi[1]))
    radius = START_CELLS * cell
    phi = np.hypot(grid_x - start[0], grid_y - start[1]) - radius
    del grid_x, grid_y
    travel = skfmm.distance(np.ma.MaskedArray(phi, blocked), dx=cell, order=2)
    field = np.ma.filled(travel, np.inf)
    where = [[(goal - origin) @ v / cell - 0.5], [(goal - origin) @ u / cell - 0.5]]
    return float(map_coordinates(field, where, order=1)[0]) + radius


def on_warehouse(args) -> None:
    """bench/warehouse.py's queries, planned in process and marched inside their ellipse."""
    obstacles = ros_map.obstacles_from_map_server(bench_warehouse.MAP_YAML, bench_warehouse.pgm(
        bench_warehouse.warehouse(args.seed)))
    world = bench_warehouse.planning_world(obstacles,
                                           bench_warehouse.footprint_of(args.footprint)[1])
    tangent_graph.prepare(world)
    pairs = bench_warehouse.queries(world, args.plans, args.seed + 1)
    print(f"warehouse seed {args.seed}, {len(world.cores)} configuration-space pieces, "
          f"footprint {args.footprint}, {len(pairs)} queries; fast marching at {args.cell:g} m "
          f"and {2 * args.cell:g} m cells inside the ellipse of {WINDOW_SLACK:g} x the "
          f"planner's length")
    print(f"{'plan':>4}{'optimum':>10}{'length':>10}{'fmm':>10}{'fmm 2x':>10}{'fmm/opt':>9}"
          f"{'error est':>10}{'extrap/opt':>11}{'drift':>9}{'len/extrap':>11}{'Mcells':>7}"
          f"{'fmm s':>7}  planner", flush=True)
    rows = []
    for k, (a, b) in enumerate(pairs[args.first_plan:], args.first_plan):
        path = plan(world, a, b)
        optimum = path.optimum_length if path.optimum_length is not None else math.nan
        within = WINDOW_SLACK * path.length
        began = time.perf_counter()
        fine = marched(world, a, b, args.cell, within)
        seconds = time.perf_counter() - began
        coarse = marched(world, a, b, 2 * args.cell, within)
        coarser = marched(world, a, b, 4 * args.cell, within)
        error, extrap = abs(fine - coarse), 2 * fine - coarse
        drift = abs(extrap - (2 * coarse - coarser))
        # A coarser grid can close a passage the body just fits: no extrapolation then.
        error, extrap, drift = (x if math.isfinite(x) else math.nan for x in (error, extrap, drift))
        focal = np.linalg.norm(b - a)
        cells = within * np.sqrt(within ** 2 - focal ** 2) / args.cell ** 2 / 1e6
        rows.append((path.length, optimum, extrap, error, drift))
        print(f"{k:>4}{optimum:>10.4f}{path.length:>10.4f}{fine:>10.4f}{coarse:>10.4f}"
              f"{fine / optimum:>9.5f}{error / optimum:>10.1e}{extrap / optimum:>11.5f}"
              f"{drift / optimum:>9.1e}{path.length / extrap:>11.5f}{cells:>7.1f}"
              f"{seconds:>7.1f}  {path.planner}", flush=True)
    numbered = list(enumerate(rows, args.first_plan))
    print(f"closed at 2x the cell (no extrapolation): "
          f"{[k for k, r in numbered if math.isnan(r[2])]}; at 4x only (no drift): "
          f"{[k for k, r in numbered if math.isnan(r[4]) and not math.isnan(r[2])]}; "
          "each left out where it lacks the figure")
    for name, slack in (("extrapolated", 0), ("extrapolated - drift", 4),
                        ("extrapolated - error estimate", 3)):
        kept = [r for r in rows if math.isfinite(r[2] - r[slack] if slack else r[2])]
        within = sum(r[0] <= TARGET * (r[2] - (r[slack] if slack else 0.0)) for r in kept)
        print(f"planner length <= {TARGET:g} x ({name}): {within}/{len(kept)}")
    for name, slack in (("error estimate", 3), ("drift", 4)):
        kept = [(k, r) for k, r in numbered if math.isfinite(r[2] - r[slack])]
        apart = [k for k, r in kept if not abs(r[1] - r[2]) <= r[slack]]
        shorter = [k for k, r in kept if r[2] + r[slack] < r[1]]
        print(f"planner optimum outside extrapolated +- {name}: {len(apart)}/{len(kept)} {apart}; "
              f"the reference shorter than the optimum (a shorter path?): {shorter}")


def main() -> None:
    options = parser(__doc__, worlds=5)
    options.add_argument("--first-seed", type=int, default=0)
    options.add_argument("--footprint", choices=("disc", "body"), default="disc")
    options.add_argument("--cell", type=float, default=0.01)
    options.add_argument("--warehouse", action="store_true",
                         help="bench/warehouse.py's map and queries instead of the suite")
    options.add_argument("--plans", type=int, default=20, help="--warehouse: how many queries")
    options.add_argument("--seed", type=int, default=0, help="--warehouse: the map's seed")
    options.add_argument("--first-plan", type=int, default=0,
                         help="--warehouse: start at this query (the earlier ones skipped)")
    args = options.parse_args()
    if args.warehouse:
        on_warehouse(args)
        return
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
