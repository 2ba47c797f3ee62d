"""Path quality and planning time of every OMPL algorithm and of `auto`, against the exact optimum.

    .venv/bin/python -m bench.planning [--worlds 50] [--iterations N] [--dense]

Planners stop on their iteration budget (each algorithm's default unless --iterations), so the
figures do not depend on the machine's load; only the times do. --dense adds a 10 m x 10 m
world of 200 random circles per case, to compare auto with the named planners where the
homotopy is hard to choose.

Prints, per algorithm: success rate, median and p95 of length / optimum, median and p95 planning
time, and the least clearance margin seen (clearance - footprint - C; never below -1e-6).
"""

from __future__ import annotations

import math
import time

import numpy as np

from bench.common import parser
from bench.worlds import FOOTPRINT, suite
from planners.errors import PlanningError
from planners.geometry.world import Circle, World
from planners.paths.global_path import ALGORITHMS, plan
from planners.robot.body import Robot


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
    """auto against the best named planner, each with its iteration budget, on dense worlds."""
    names = [a for a in args.algorithms if a != "auto"]
    print(f"{args.dense} dense worlds, 200 circles in 10 m x 10 m; ratio = auto / best of "
          f"{', '.join(names)}")
    ratios, times = [], []
    for seed in range(args.dense):
        world = dense_world(seed)
        lengths = {}
        for algorithm in names:
            try:
                lengths[algorithm] = plan(world, DENSE_START, DENSE_GOAL, algorithm,
                                          seed=1, iterations=args.iterations).length
            except PlanningError:
                continue
        began = time.perf_counter()
        try:
            auto = plan(world, DENSE_START, DENSE_GOAL, "auto", seed=1,
                        iterations=args.iterations).length
        except PlanningError:
            auto = math.inf
        times.append(time.perf_counter() - began)
        if not lengths:
            print(f"seed {seed}: no named planner found a path; auto {auto:.4f} m")
            continue
        best = min(lengths, key=lengths.get)
        ratios.append(auto / lengths[best])
        print(f"seed {seed}: auto {auto:.4f} m, best {best} {lengths[best]:.4f} m, "
              f"ratio {ratios[-1]:.4f}, auto {1000 * times[-1]:.0f} ms", flush=True)
    print(f"ratio median {np.median(ratios):.4f}, max {max(ratios):.4f}; auto time median "
          f"{1000 * np.median(times):.0f} ms")


def main() -> None:
    options = parser(__doc__, worlds=50)
    options.add_argument("--iterations", type=int, default=None,
                         help="one budget for every planner (default: each one's own)")
    options.add_argument("--dense", type=int, default=0, help="dense worlds to compare on")
    options.add_argument("--algorithms", nargs="*", default=["auto", *ALGORITHMS])
    options.add_argument("--footprint", choices=("disc", "body"), default="disc",
                         help="a 0.2 m disc, or the default robot's body (0.57 m x 0.35 m)")
    args = options.parse_args()
    if args.dense:
        dense(args)
        return
    footprint = Robot().outline if args.footprint == "body" else FOOTPRINT
    cases = suite(args.worlds, footprint=footprint)
    obstacles = [len(c.world.obstacles) for c in cases]
    budget = "default" if args.iterations is None else str(args.iterations)
    print(f"{len(cases)} worlds, 10 m x 10 m, {min(obstacles)}-{max(obstacles)} obstacles, "
          f"footprint {args.footprint} + clearance 0.1 m, iterations: {budget}")
    print(f"{'algorithm':<16}{'success':>8}{'ratio med':>11}{'ratio p95':>11}{'ratio max':>11}"
          f"{'time med':>10}{'time p95':>10}{'min margin':>12}")
    for algorithm in args.algorithms:
        ratios, times, margins = [], [], []
        for case in cases:
            began = time.perf_counter()
            try:
                path = plan(case.world, case.start, case.goal, algorithm, seed=1,
                            iterations=args.iterations)
            except PlanningError:
                continue
            times.append(time.perf_counter() - began)
            ratios.append(path.length / case.optimum)
            margins.append(path.min_clearance - case.world.clearance)
        ok = len(ratios) / len(cases)
        r, t = np.array(ratios), np.array(times)
        print(f"{algorithm:<16}{ok:>8.0%}{np.median(r):>11.4f}{np.percentile(r, 95):>11.4f}"
              f"{r.max():>11.4f}{1000 * np.median(t):>8.1f}ms{1000 * np.percentile(t, 95):>8.1f}ms"
              f"{min(margins):>12.1e}", flush=True)


if __name__ == "__main__":
    main()
