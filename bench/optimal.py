"""The optimal controller against direct on the benchmark worlds, per solver, and the compute
time on a 10-leg slalom.

    .venv/bin/python -m bench.optimal [cases]

Worlds: bench/worlds.py's suite (default 20 cases) with the robot's body as footprint and the
suite's clearance, paths by planners.global_path.plan(..., "auto"). Every returned motion is
measured with schedule.measure (exact body clearance) when the heading is held; with the heading
free the controller's own lower bound on the turned body is reported. Solve times are of the
second call on the same problem, so the solver comes from the cache (its build time is listed
apart).

The bound column is a lower bound of any rest-to-rest motion from start to goal with the heading
held, obstacles ignored: along c = the signs of the body-frame displacement d, |c . v| <= |v|_1
<= r w_max and |c . a| <= r alpha (the wheel diamond), so c . p covers |d|_1 no faster than a
1-D rest-to-rest profile at those two limits. "Free bound" is the same with the body turning
(|v|_2 <= |v_body|_1 <= r w_max, and the speed grows at most at r alpha), covering |d|_2.
"share" is the part of the gain the bound allows that optimal took: (direct - optimal) /
(direct - bound).
"""

from __future__ import annotations

import time

import numpy as np

from bench.common import parser
from bench.worlds import CLEARANCE, suite
from planners.control.metrics import measure
from planners.control.optimal import SOLVER_CHAINS, OptimalController
from planners.geometry.polyline import Polyline
from planners.geometry.world import Circle, World
from planners.paths.global_path import plan
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.motion_profile import rest_to_rest_time

INSIDE_M = 0.85


def slalom(robot: Robot) -> tuple[World, Polyline]:
    """Ten legs zigzagging around posts, each just inside a corner so it cannot be cut."""
    points = np.array([(1.2 * i, 1.0 + 1.2 * (i % 2)) for i in range(11)])
    posts = tuple(Circle((x, y + (-INSIDE_M if i % 2 else INSIDE_M)), 0.15)
                  for i, (x, y) in enumerate(points[1:-1], start=1))
    world = World((-1.0, -1.0), (13.5, 4.0), posts, robot.outline, CLEARANCE)
    return world, Polyline(points)


def lower_bounds(path: Polyline, robot: Robot, heading: float = 0.0) -> tuple[float, float]:
    """(held, free): the obstacle-free least times of the module docstring."""
    d = kinematics.rotation(-heading) @ (path.points[-1] - path.points[0])
    speed, accel = robot.max_speed, robot.wheel_radius * robot.max_wheel_accel
    return (rest_to_rest_time(float(np.sum(np.abs(d))), speed, accel),
            rest_to_rest_time(float(np.linalg.norm(d)), speed, accel))


def run(controller: OptimalController, path: Polyline, robot: Robot, world: World):
    """(schedule, stats) of the second of two calls, and the first call's build time."""
    _, first = controller.run(path, robot, 0.0, world)
    sched, stats = controller.run(path, robot, 0.0, world)
    return sched, stats, first.build_time_ms


BANDS = ((0.0, 15.0), (15.0, 30.0), (30.0, 45.01))  # start-goal bearing from the nearest axis


def turning(cases, paths, robot: Robot, bounds) -> None:
    """The turning optimum against direct and the held optimum, per bearing band; its
    fallbacks among the cases where the obstacle-free free bound is at least 2 % below the
    held duration, and the solve times (held alone, and held + turning)."""
    print("\nHeading free (the held optimum kept, flagged, when turning fails or is not "
          "faster); per case:")
    print(f"{'seed':>5}{'legs':>5}{'bearing':>8}{'held/dir':>9}{'free/dir':>9}{'free/held':>10}"
          f"{'used':>6}{'held ms':>9}{'total ms':>10}{'clear (m)':>11}  heading_reason")
    rows = []
    for case, path, (_, free_bound) in zip(cases, paths, bounds, strict=True):
        held_sched, held = OptimalController().run(path, robot, 0.0, case.world)
        _, free = OptimalController("free").run(path, robot, 0.0, case.world)
        chord = path.points[-1] - path.points[0]
        bearing = abs((np.degrees(np.arctan2(chord[1], chord[0])) + 45.0) % 90.0 - 45.0)
        rows.append((bearing, held, free, free_bound))
        print(f"{case.seed:>5}{len(path.legs):>5}{bearing:>8.1f}"
              f"{held.duration_s / held.direct_duration_s:>9.3f}"
              f"{free.duration_s / free.direct_duration_s:>9.3f}"
              f"{free.duration_s / held.duration_s:>10.3f}{free.heading:>6}"
              f"{held.solve_time_ms:>9.0f}{free.solve_time_ms:>10.0f}"
              f"{free.min_clearance_m or np.inf:>11.4f}  {free.heading_reason or ''}")
    print(f"\n{'bearing band':<14}{'cases':>6}{'free/dir median':>16}{'slower than held':>18}"
          f"{'eligible':>9}{'fallbacks':>10}")
    for low, high in BANDS:
        band = [r for r in rows if low <= r[0] < high]
        if not band:
            continue
        eligible = [r for r in band if r[3] <= 0.98 * r[1].duration_s]
        print(f"{f'{low:.0f}-{min(high, 45):.0f} deg':<14}{len(band):>6}"
              f"{np.median([r[2].duration_s / r[2].direct_duration_s for r in band]):>16.3f}"
              f"{sum(r[2].duration_s > r[1].duration_s * (1 + 1e-9) for r in band):>18}"
              f"{len(eligible):>9}{sum(r[2].heading == 'held' for r in eligible):>10}")
    held_ms = [r[1].solve_time_ms for r in rows]
    total_ms = [r[2].solve_time_ms for r in rows]
    ratios = [r[2].duration_s / r[2].direct_duration_s for r in rows]
    print(f"all: free/direct median {np.median(ratios):.3f}; "
          f"solve ms held p50 {np.median(held_ms):.0f} p95 {np.percentile(held_ms, 95):.0f}, "
          f"held + turning p50 {np.median(total_ms):.0f} p95 {np.percentile(total_ms, 95):.0f}; "
          f"least certified clearance {min(r[2].min_clearance_m or np.inf for r in rows):.4f} m")


def main() -> None:
    options = parser(__doc__)
    options.add_argument("cases", nargs="?", type=int, default=20)
    options.add_argument("--first-seed", type=int, default=0, help="the suite's first seed")
    options.add_argument("--turning-only", action="store_true",
                         help="only the heading-free table")
    args = options.parse_args()
    robot = Robot()
    began = time.perf_counter()
    cases = suite(args.cases, first_seed=args.first_seed, footprint=robot.outline)
    paths = [plan(case.world, case.start, case.goal, "auto").polyline for case in cases]
    print(f"{len(cases)} worlds (suite, body footprint, clearance {CLEARANCE} m), paths by "
          f"plan(auto), {time.perf_counter() - began:.0f} s to set up")
    print(f"legs per path: median {np.median([len(p.legs) for p in paths]):.0f}, "
          f"range {min(len(p.legs) for p in paths)}-{max(len(p.legs) for p in paths)}")
    bounds = [lower_bounds(path, robot, case.world.heading) for case, path in zip(cases, paths,
                                                                                 strict=True)]
    if args.turning_only:
        turning(cases, paths, robot, bounds)
        return

    print("\nHeading held, per case (ratio = optimal / direct duration; clearance exact):")
    columns = "".join(f"{s + ' ratio':>14}{'ms':>7}{'it':>5}" for s in SOLVER_CHAINS)
    print(f"{'seed':>5}{'legs':>5}{'direct':>9}{'bound':>7}{columns}{'share':>7}{'clear (m)':>11}"
          "  fallback")
    table = {solver: [] for solver in SOLVER_CHAINS}
    for case, path, (bound, _) in zip(cases, paths, bounds, strict=True):
        line = ""
        reasons, clearances = [], []
        for solver in SOLVER_CHAINS:
            sched, stats, built = run(OptimalController(solver=solver), path, robot, case.world)
            metrics = measure(sched, robot, path, case.world)
            table[solver].append((stats, metrics, built))
            line += (f"{stats.duration_s / stats.direct_duration_s:>14.3f}"
                     f"{stats.solve_time_ms:>7.0f}{stats.iterations or 0:>5}")
            clearances.append(metrics.min_clearance_m)
            if stats.fallback:
                reasons.append(f"{solver}: {stats.reason}")
        direct_s = table["ipopt"][-1][0].direct_duration_s
        share = (direct_s - table["auto"][-1][0].duration_s) / (direct_s - bound)
        print(f"{case.seed:>5}{len(path.legs):>5}{direct_s:>8.2f}s{bound / direct_s:>7.3f}{line}"
              f"{share:>7.2f}{min(clearances):>11.4f}  {'; '.join(reasons)}")
    held_ratio = [b[0] / r[0].direct_duration_s for b, r in zip(bounds, table["auto"],
                                                                strict=True)]
    free_ratio = [b[1] / r[0].direct_duration_s for b, r in zip(bounds, table["auto"],
                                                                strict=True)]
    print(f"\nObstacle-free lower bound / direct: held median {np.median(held_ratio):.3f} "
          f"(range {min(held_ratio):.3f}-{max(held_ratio):.3f}, <= 0.90 on "
          f"{sum(r <= 0.90 for r in held_ratio)}/{len(cases)}); free heading median "
          f"{np.median(free_ratio):.3f}")

    print("\nSolver table, heading held:")
    print(f"{'solver':<8}{'solved':>8}{'median ratio':>14}{'ratio solved':>14}{'share':>7}"
          f"{'solve ms':>10}{'build ms':>10}{'iters':>7}{'clearance kept':>16}")
    for solver, rows in table.items():
        solved = [r for r in rows if not r[0].fallback]
        ratios = [r[0].duration_s / r[0].direct_duration_s for r in rows]
        solved_ratios = [r[0].duration_s / r[0].direct_duration_s for r in solved] or [np.nan]
        kept = sum(bool(r[1].keeps_clearance) for r in rows)
        shares = [(r[0].direct_duration_s - r[0].duration_s) / (r[0].direct_duration_s - b[0])
                  for r, b in zip(rows, bounds, strict=True)]
        print(f"{solver:<8}{len(solved):>5}/{len(rows):<2}{np.median(ratios):>14.3f}"
              f"{np.median(solved_ratios):>14.3f}{np.median(shares):>7.2f}"
              f"{np.median([r[0].solve_time_ms for r in rows]):>10.0f}"
              f"{np.median([r[2] for r in rows]):>10.0f}"
              f"{np.median([r[0].iterations or 0 for r in rows]):>7.0f}{kept:>13}/{len(rows)}")

    turning(cases, paths, robot, bounds)

    world, path = slalom(robot)
    print(f"\n10-leg slalom ({path.length:.1f} m, a post inside each corner), 5 solves each:")
    for solver in SOLVER_CHAINS:
        controller = OptimalController(solver=solver)
        controller.run(path, robot, 0.0, world)
        runs = [controller.run(path, robot, 0.0, world)[1] for _ in range(5)]
        stats = runs[-1]
        ratio = stats.duration_s / stats.direct_duration_s
        print(f"{solver:<8}solve median {np.median([r.solve_time_ms for r in runs]):.0f} ms, "
              f"{stats.iterations} iterations, ratio {ratio:.3f}, fallback: {stats.reason}")


    diagonal = Polyline(np.array([(0.0, 0.0), (2.0 ** 0.5, 2.0 ** 0.5)]))
    held = OptimalController().run(diagonal, robot)[1]
    free = OptimalController("free").run(diagonal, robot)[1]
    print(f"\n2 m leg at 45 degrees, open floor: direct {held.direct_duration_s:.2f} s, "
          f"held {held.duration_s:.2f} s, free {free.duration_s:.2f} s (turning and back "
          f"included; {free.solve_time_ms:.0f} ms, {free.solver})")


if __name__ == "__main__":
    main()
