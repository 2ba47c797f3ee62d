"""Path quality and planning time of every OMPL algorithm and of `auto`, against the exact optimum.

    .venv/bin/python -m bench.planning [--worlds 50] [--first-seed 0] [--kind suite|aisles]
        [--footprint disc|body] [--algorithms auto bitstar ...] [--iterations N]
        [--baseline REV] [--durations] [--walled] [--dense N] [--fit]

Planners stop on their iteration budget (each algorithm's default unless --iterations), so the
lengths do not depend on the machine's load; only the times do. Worlds: `suite` is
bench/worlds.py's generated worlds (5-20 mixed obstacles in 10 m x 10 m), `aisles` rows of
axis-aligned racks in 24 m x 14 m; the optimum is service/study/worlds.py's independent tangent
graph over polygonised offsets. No answer cache exists to serve a plan twice (every world is
built fresh).

`auto` runs in a child process per revision: this tree, and with --baseline REV the tree of git
revision REV (e.g. main) in the same invocation, one after the other on the same cases, so the
two are compared side by side. --durations adds each auto path's `direct` and `optimal`
durations (planners/control). --walled plans, per world, to a goal walled in by four
rectangles (no path: the refusal's time and reason). --dense N: auto and the named planners on
N worlds of 200 random circles (10 m x 10 m), auto's length against its own geodesic. --fit:
auto's CPU time against the obstacle pieces, fitted for service/planning/budget.py.

Prints, per algorithm: success rate, median and p95 of length / optimum, median and p95 planning
time, median vertex count, and the least clearance margin seen (never below -1e-6).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import shapely
from scipy.optimize import nnls

from bench.common import ROOT, parser, unpacked
from bench.worlds import CLEARANCE, FOOTPRINT, Case, shortest_path_length, suite
from planners.errors import PlanningError
from planners.geometry.footprint import Footprint
from planners.geometry.world import Circle, Rectangle, World
from planners.paths.global_path import ALGORITHMS, plan
from planners.paths.roadmap import obstacle_boxes
from planners.robot.body import Robot

# What a child process runs (this tree's or another revision's code on its PYTHONPATH): auto on
# every case read from stdin as JSON, one JSON line of figures per case.
CHILD = r"""
import json, sys, time
from planners.errors import PlanningError
from planners.geometry.footprint import Footprint, Part
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.paths.global_path import plan
from planners.robot.body import Robot
spec = json.load(sys.stdin)
robot = Robot()
footprint = Footprint(spec["kind"], tuple(Part(tuple(map(tuple, c)), r) for c, r in spec["parts"]))
for case in spec["cases"]:
    obstacles = tuple(Circle(tuple(o[1]), o[2]) if o[0] == "circle" else
                      Rectangle(tuple(o[1]), tuple(o[2])) if o[0] == "rectangle" else
                      PolygonObstacle(tuple(map(tuple, o[1]))) for o in case["obstacles"])
    world = World(tuple(case["lo"]), tuple(case["hi"]), obstacles, footprint, case["clearance"])
    began = time.perf_counter()
    try:
        path = plan(world, case["start"], case["goal"], "auto", seed=1)
    except PlanningError as error:
        print(json.dumps({"time": time.perf_counter() - began, "code": error.code,
                          "reason": getattr(error, "reason", None)}), flush=True)
        continue
    row = {"time": time.perf_counter() - began, "length": path.length,
           "vertices": len(path.polyline.points), "planner": path.planner,
           "margin": path.min_clearance - world.clearance,
           "optimum": getattr(path, "optimum_length", None)}
    if spec["durations"]:
        from planners.control.direct import DirectController
        from planners.control.optimal import OptimalController
        row["direct"] = float(DirectController().schedule(path.polyline, robot).times[-1])
        row["optimal"] = float(OptimalController().run(path.polyline, robot, 0.0, world)[1]
                               .duration_s)
    print(json.dumps(row), flush=True)
"""


def aisle_world(seed: int, footprint) -> Case | None:
    """Rows of axis-aligned racks (2-5 m long, 0.8-1.2 m deep, gaps 0.9-1.6 m) in 24 m x 14 m,
    start at the lower left, goal at the upper right; None if not solvable."""
    rng = np.random.default_rng(10_000 + seed)
    racks, y = [], 2.0
    while y < 12.0:
        depth = float(rng.uniform(0.8, 1.2))
        x = float(rng.uniform(1.5, 3.0))
        while x < 22.0:
            length = float(rng.uniform(2.0, 5.0))
            racks.append(Rectangle((x, y), (min(x + length, 22.5), y + depth)))
            x += length + float(rng.uniform(0.9, 1.6))
        y += depth + float(rng.uniform(1.4, 2.2))
    world = World((0.0, 0.0), (24.0, 14.0), tuple(racks), footprint, CLEARANCE)
    start = tuple(rng.uniform([0.5, 0.5], [1.2, 1.5]))
    goal = tuple(rng.uniform([22.8, 12.5], [23.5, 13.5]))
    if not (world.is_free(start) and world.is_free(goal)) or world.segment_clear(start, goal):
        return None
    optimum = shortest_path_length(world, start, goal)
    return Case(seed, world, start, goal, optimum) if math.isfinite(optimum) else None


def walled(case: Case) -> Case:
    """The case's world with the obstacles near its centre removed and the centre walled in by
    four rectangles (inner half-size 0.9 m, 0.15 m thick): the goal there has no path."""
    world, centre = case.world, np.array([5.0, 5.0])
    keep = tuple(o for o, piece in zip(world.obstacles, _from_centre(world), strict=True)
                 if piece > 2.0)
    lo, hi, t = centre - 0.9, centre + 0.9, 0.15
    walls = (Rectangle((lo[0] - t, lo[1] - t), (hi[0] + t, lo[1])),
             Rectangle((lo[0] - t, hi[1]), (hi[0] + t, hi[1] + t)),
             Rectangle((lo[0] - t, lo[1]), (lo[0], hi[1])),
             Rectangle((hi[0], lo[1]), (hi[0] + t, hi[1])))
    boxed = World(world.bounds_min, world.bounds_max, keep + walls, world.footprint,
                  world.clearance)
    return Case(case.seed, boxed, case.start, tuple(centre), math.inf)


def _from_centre(world: World) -> np.ndarray:
    """Per obstacle, the distance of its box from the world's centre (5, 5)."""
    boxes = obstacle_boxes(world.obstacles)
    return shapely.distance(shapely.box(*boxes.T), shapely.points(5.0, 5.0))


def _obstacle(o) -> list:
    if isinstance(o, Circle):
        return ["circle", list(o.center), o.radius]
    if isinstance(o, Rectangle):
        return ["rectangle", list(o.min), list(o.max)]
    return ["polygon", [list(p) for p in o.points]]


def child_runs(cases: list[Case], tree, durations: bool) -> list[dict]:
    """auto on every case in a child process with `tree` on its PYTHONPATH."""
    footprint = cases[0].world.footprint
    spec = {"kind": footprint.kind, "parts": [[list(map(list, p.core)), p.radius]
                                              for p in footprint.parts],
            "durations": durations,
            "cases": [{"lo": list(c.world.bounds_min), "hi": list(c.world.bounds_max),
                       "obstacles": [_obstacle(o) for o in c.world.obstacles],
                       "clearance": c.world.clearance, "start": list(map(float, c.start)),
                       "goal": list(map(float, c.goal))} for c in cases]}
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", CHILD], input=json.dumps(spec), text=True,
                         capture_output=True, env=env, cwd=str(tree), check=True)
    return [json.loads(line) for line in out.stdout.splitlines()]


def row(name: str, cases: list[Case], results: list[dict]) -> None:
    ok = [(c, r) for c, r in zip(cases, results, strict=True) if "length" in r]
    ratio = np.array([r["length"] / c.optimum for c, r in ok])
    times = np.array([r["time"] for r in results])
    line = (f"{name:<16}{len(ok) / len(cases):>8.0%}{np.median(ratio):>11.4f}"
            f"{np.percentile(ratio, 95):>11.4f}{ratio.max():>11.4f}"
            f"{1000 * np.median(times):>8.1f}ms{1000 * np.percentile(times, 95):>8.1f}ms"
            f"{np.median([r['vertices'] for _, r in ok]):>7.0f}"
            f"{min(r['margin'] for _, r in ok):>12.1e}")
    optimum = [r["optimum"] / c.optimum for c, r in ok if r.get("optimum") is not None]
    if optimum:
        line += f"   optimum/ref {min(optimum):.6f}-{max(optimum):.6f}"
    if "direct" in ok[0][1]:
        line += (f"   direct med {np.median([r['direct'] for _, r in ok]):.3f} s, optimal med "
                 f"{np.median([r['optimal'] for _, r in ok]):.3f} s")
    print(line, flush=True)


def named(algorithm: str, cases: list[Case], iterations: int | None) -> list[dict]:
    results = []
    for case in cases:
        began = time.perf_counter()
        try:
            path = plan(case.world, case.start, case.goal, algorithm, seed=1,
                        iterations=iterations)
        except PlanningError as error:
            results.append({"time": time.perf_counter() - began, "code": error.code})
            continue
        results.append({"time": time.perf_counter() - began, "length": path.length,
                        "vertices": len(path.polyline.points),
                        "margin": path.min_clearance - case.world.clearance})
    return results


def dense_world(seed: int, count: int = 200) -> World:
    """`count` random circles in 10 m x 10 m, corners kept free for start and goal."""
    rng = np.random.default_rng(seed)
    circles = []
    while len(circles) < count:
        c = rng.uniform(0.0, 10.0, size=2)
        if min(np.linalg.norm(c - DENSE_START), np.linalg.norm(c - DENSE_GOAL)) > 1.0:
            circles.append(Circle((float(c[0]), float(c[1])), float(rng.uniform(0.05, 0.2))))
    return World((0.0, 0.0), (10.0, 10.0), tuple(circles), 0.1, 0.05)


DENSE_START, DENSE_GOAL = np.array([0.3, 0.3]), np.array([9.7, 9.7])


def dense(args) -> None:
    """auto against its own geodesic and the named planners on dense worlds (the independent
    reference cannot run there: 200 circles polygonised make about 25000 corners)."""
    names = [a for a in args.algorithms if a != "auto"]
    print(f"{args.dense} dense worlds, 200 circles in 10 m x 10 m, from seed {args.first_seed}")
    over, times, against = [], [], []
    for seed in range(args.first_seed, args.first_seed + args.dense):
        world = dense_world(seed)
        began = time.perf_counter()
        path = plan(world, DENSE_START, DENSE_GOAL, "auto", seed=1)
        times.append(time.perf_counter() - began)
        over.append(path.length / path.optimum_length)
        lengths = {}
        for algorithm in names:
            try:
                lengths[algorithm] = plan(world, DENSE_START, DENSE_GOAL, algorithm, seed=1,
                                          iterations=args.iterations).length
            except PlanningError:
                continue
        best = min(lengths, key=lengths.get) if lengths else None
        if best is not None:
            against.append(path.length / lengths[best])
        print(f"seed {seed}: auto {path.length:.4f} m ({over[-1]:.5f} x its geodesic, "
              f"{1000 * times[-1]:.0f} ms)"
              + (f", best named {best} {lengths[best]:.4f} m" if best else ""), flush=True)
    print(f"auto / geodesic median {np.median(over):.5f}, p95 {np.percentile(over, 95):.5f}; "
          f"auto time median {1000 * np.median(times):.0f} ms"
          + (f"; auto / best named median {np.median(against):.4f}" if against else ""))


def fit() -> None:
    """auto's CPU time against the obstacle pieces, for service/planning/budget.py: random
    circles and squares in 20 m x 20 m with the body, corner to corner, fitted by
    A + B x pieces + C x pieces squared (non-negative least squares, then scaled to cover every
    measurement)."""
    body, rows = Robot().outline, []
    for count in (10, 25, 50, 100, 200, 300, 400, 500):
        for seed in range(2):
            rng = np.random.default_rng(seed)
            obstacles = []
            for _ in range(count):
                c, r = rng.uniform(1.5, 18.5, size=2), float(rng.uniform(0.1, 0.4))
                obstacles.append(Circle(tuple(c), r) if rng.random() < 0.5 else
                                 Rectangle(tuple(c - r), tuple(c + r)))
            world = World((0.0, 0.0), (20.0, 20.0), tuple(obstacles), body, CLEARANCE)
            began = time.process_time()
            try:
                path = plan(world, (0.6, 0.6), (19.4, 19.4))
                name = path.planner
            except PlanningError as error:
                name = f"{error.code}/{error.reason}"
            rows.append((len(world.pieces), time.process_time() - began))
            print(f"{len(world.pieces):>5} pieces: {1000 * rows[-1][1]:8.1f} ms CPU  {name}",
                  flush=True)
    pieces, seconds = np.array(rows).T
    design = np.stack([np.ones_like(pieces), pieces, pieces ** 2], axis=1)
    coefficients, _ = nnls(design, seconds)
    cover = float(np.max(seconds / np.maximum(design @ coefficients, 1e-9)))
    a, b, c = coefficients * cover
    print(f"fit x {cover:.2f} (covers every run): A = {a:.3g} s, B = {b:.3g} s a piece, "
          f"C = {c:.3g} s a piece squared")


def main() -> None:
    options = parser(__doc__, worlds=50)
    options.add_argument("--iterations", type=int, default=None,
                         help="one budget for every named planner (default: each one's own)")
    options.add_argument("--first-seed", type=int, default=0)
    options.add_argument("--kind", choices=("suite", "aisles"), default="suite")
    options.add_argument("--dense", type=int, default=0, help="dense worlds to compare on")
    options.add_argument("--algorithms", nargs="*", default=["auto", *ALGORITHMS])
    options.add_argument("--footprint", choices=("disc", "body"), default="disc",
                         help="a 0.2 m disc, or the default robot's body (0.57 m x 0.35 m)")
    options.add_argument("--baseline", default=None,
                         help="a git revision whose auto runs beside this tree's (e.g. main)")
    options.add_argument("--durations", action="store_true",
                         help="direct and optimal durations of each auto path")
    options.add_argument("--walled", action="store_true",
                         help="time the refusal of a walled-in goal on every world")
    options.add_argument("--fit", action="store_true",
                         help="auto's CPU time against the pieces, for the work budget")
    args = options.parse_args()
    if args.fit:
        fit()
        return
    if args.dense:
        dense(args)
        return
    footprint = Robot().outline if args.footprint == "body" else Footprint.circle(FOOTPRINT)
    if args.kind == "suite":
        cases = suite(args.worlds, first_seed=args.first_seed, footprint=footprint)
    else:
        cases, seed = [], args.first_seed
        while len(cases) < args.worlds:
            found = aisle_world(seed, footprint)
            seed += 1
            if found is not None:
                cases.append(found)
    obstacles = [len(c.world.obstacles) for c in cases]
    budget = "default" if args.iterations is None else str(args.iterations)
    print(f"{len(cases)} {args.kind} worlds from seed {args.first_seed}, {min(obstacles)}-"
          f"{max(obstacles)} obstacles, footprint {args.footprint} + clearance {CLEARANCE} m, "
          f"iterations: {budget}")
    if args.walled:
        boxed = [walled(c) for c in cases]
        results = child_runs(boxed, ROOT, False)
        times = np.array([r["time"] for r in results])
        reasons = sorted({f"{r.get('code')}/{r.get('reason')}" for r in results})
        print(f"walled-in goal: refused in {1000 * np.median(times):.1f} ms median, "
              f"{1000 * times.max():.1f} ms max; answers {reasons}")
        return
    print(f"{'algorithm':<16}{'success':>8}{'ratio med':>11}{'ratio p95':>11}{'ratio max':>11}"
          f"{'time med':>10}{'time p95':>10}{'verts':>7}{'min margin':>12}")
    if "auto" in args.algorithms and args.baseline:
        with tempfile.TemporaryDirectory() as scratch:
            row(f"auto@{args.baseline}", cases,
                child_runs(cases, unpacked(args.baseline, scratch), args.durations))
    for algorithm in args.algorithms:
        if algorithm == "auto":
            row("auto", cases, child_runs(cases, ROOT, args.durations))
        else:
            row(algorithm, cases, named(algorithm, cases, args.iterations))


if __name__ == "__main__":
    main()
