"""How often the paper's staircase breaks the body clearance, and what segments="auto" picks.

    .venv/bin/python -m bench.staircase [--worlds 50] [--heading 0.0]

Worlds as bench/worlds.py (10 m x 10 m, 5-20 mixed obstacles) with the robot's real body
(chassis and wheels) and clearance 0.1 m; paths by `auto`. Per leg: whether n = 5 x first (the
paper's README default) keeps the clearance, the n and y-first steps "auto" picks, the least
clearance margin of both, and the time "auto" takes per path.
"""

from __future__ import annotations

import math
import time
from collections import Counter

import numpy as np

from bench.common import parser
from bench.worlds import CLEARANCE, random_world
from planners import paper
from planners.control.decomposition import Y_FIRST, DecompositionController
from planners.errors import MecaplanError
from planners.geometry.world import Circle, World, bounding_box
from planners.paths.global_path import plan
from planners.robot.body import Robot


def body_world(seed: int, heading: float) -> World:
    rough = random_world(np.random.default_rng(seed))
    return World(rough.bounds_min, rough.bounds_max, rough.obstacles, Robot().outline, CLEARANCE,
                 heading)


def case_study() -> None:
    obstacles = (Circle(tuple(paper.CASE_OBSTACLE), 0.0),)
    for name, footprint in (("point", 0.0), ("body", Robot().outline)):
        reach = 0.0 if footprint == 0.0 else footprint.reach
        lo, hi = bounding_box([paper.CASE_START, paper.CASE_GOAL], obstacles,
                              1.0 + reach + paper.CLEARANCE)
        world = World(lo, hi, obstacles, footprint, paper.CLEARANCE)
        path = plan(world, paper.CASE_START, paper.CASE_GOAL, "auto", 1.0, 1).polyline
        least = {}
        for label, controller in (("n = 5 x first", DecompositionController(5)),
                                  ("auto", DecompositionController("auto"))):
            stairs = controller.staircases(path, 0.0, world)
            least[label] = min(world.polyline_clearance(s.corners) for s in stairs)
        print(f"case study, {name}: {len(path.legs)} legs, least clearance "
              + ", ".join(f"{k} {100 * v:.2f} cm" for k, v in least.items()))


def main() -> None:
    options = parser(__doc__, worlds=50)
    options.add_argument("--heading", type=float, default=0.0)
    options.add_argument("--max-step", type=float, default=None)
    args = options.parse_args()
    case_study()
    robot = Robot()
    fixed_n = DecompositionController(5)
    auto = DecompositionController("auto", max_step_m=args.max_step)
    legs = broken = flipped = steps = blocked = more = 0
    picked, times, paper_margins, auto_margins = Counter(), [], [], []
    drive_ratios, deviations = [], []
    seed = worlds = 0
    while worlds < args.worlds:
        seed += 1
        world = body_world(seed, args.heading)
        rng = np.random.default_rng(seed)
        start, goal = tuple(rng.uniform(0.4, 1.5, size=2)), tuple(rng.uniform(8.5, 9.6, size=2))
        if not (world.is_free(start) and world.is_free(goal)):
            continue
        try:
            path = plan(world, start, goal, "auto", 1.0, seed).polyline
        except MecaplanError:
            continue
        worlds += 1
        began = time.perf_counter()
        try:
            chosen = auto.staircases(path, args.heading, world)
        except MecaplanError as error:
            blocked += 1
            print(f"seed {seed}: {error.code} {error.detail}")
            continue
        times.append(time.perf_counter() - began)
        fixed_stairs = fixed_n.staircases(path, args.heading, world)
        drive_ratios.append(auto.schedule_of(chosen, robot).duration
                            / fixed_n.schedule_of(fixed_stairs, robot).duration)
        deviations.append((max(path.distance(s.corners).max() for s in chosen),
                           max(path.distance(s.corners).max() for s in fixed_stairs)))
        for stair, fixed in zip(chosen, fixed_stairs, strict=True):
            legs += 1
            margin = world.polyline_clearance(fixed.corners) - CLEARANCE
            paper_margins.append(margin)
            broken += margin < -1e-9
            auto_margins.append(world.polyline_clearance(stair.corners) - CLEARANCE)
            picked[stair.parameters.n] += 1
            least = 1 if args.max_step is None else math.ceil(
                stair.parameters.d / args.max_step * (1 - 1e-12))
            more += stair.parameters.n > least
            flipped += stair.orders.count(Y_FIRST)
            steps += stair.parameters.n
    print(f"{worlds} worlds, {legs} legs, body footprint, clearance {CLEARANCE} m, heading "
          f"{args.heading} rad, max_step_m {args.max_step}")
    print(f"n = 5 x first breaks the clearance on {broken}/{legs} legs "
          f"({100 * broken / legs:.1f} %), by up to {-min(paper_margins) * 100:.2f} cm")
    print(f"auto: blocked paths {blocked}, n picked {dict(sorted(picked.items()))}, "
          f"y-first steps {flipped}/{steps}, least margin {min(auto_margins):.2e} m")
    print(f"auto legs that needed more steps than the least allowed: {more}/{legs}")
    print(f"auto time per path: median {1e3 * np.median(times):.2f} ms, "
          f"p95 {1e3 * np.percentile(times, 95):.2f} ms, max {1e3 * max(times):.2f} ms")
    deviation = np.array(deviations)
    print(f"auto / n = 5, ramped drive time: median {np.median(drive_ratios):.3f}, range "
          f"{min(drive_ratios):.3f}-{max(drive_ratios):.3f}; largest corner distance from the "
          f"path, median per path: auto {100 * np.median(deviation[:, 0]):.1f} cm, n = 5 "
          f"{100 * np.median(deviation[:, 1]):.1f} cm")


if __name__ == "__main__":
    main()
