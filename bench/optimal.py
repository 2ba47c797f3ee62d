"""The optimal controller against direct on the benchmark worlds, per solver, and the compute
time on a 10-leg slalom.

    .venv/bin/python -m bench.optimal [cases] [--first-seed N] [--turning-only | --held-only]
        [--worlds suite|bearings|aisles] [--against REVISION] [--freeze]

Worlds: bench/worlds.py's suite (default 20 cases; its starts and goals lie near 45 degrees),
`bearings` (the suite's random worlds crossed at a uniformly random bearing) or `aisles`
(axis-aligned shelf rows with a cross aisle, start and goal in two aisles), with the robot's
body as footprint and the suite's clearance. Paths by planners.global_path.plan(..., "auto")
are not reproducible run to run, so they are frozen in bench/frozen/optimal_polylines.json
(planned on main, commit f07057c): a case found there is solved on its stored polyline, one
that is not is planned (and stored with --freeze). --against REVISION solves the turning table
(or, --held-only, the held solves alone) also with planners/control/optimal.py as of that git
revision, on the same polylines, side by side. Every returned motion is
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

import importlib.util
import json
import math
import subprocess
import sys
import time

import numpy as np

from bench.common import ROOT, parser
from bench.worlds import CLEARANCE, random_world, suite
from planners.control.metrics import measure
from planners.control.optimal import SOLVER_CHAINS, OptimalController
from planners.errors import PlanningError
from planners.geometry.polyline import Polyline
from planners.geometry.world import Circle, Rectangle, World
from planners.paths.global_path import plan
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.motion_profile import rest_to_rest_time
from service.controllers.base import Work, legs_at_rest
from service.controllers.optimal import OptimalWork
from service.controllers.registry import REGISTRY

INSIDE_M = 0.85
FROZEN = ROOT / "bench" / "frozen" / "optimal_polylines.json"
WORLDS = ("suite", "bearings", "aisles")
CROSSING_M = 3.8  # bearings: start and goal this far either side of a point near the centre


def bearing_case(seed: int, robot: Robot):
    """(world, start, goal) of a suite world crossed at a uniformly random bearing, or None
    when an end is not free or the straight line is clear (nothing to plan around)."""
    rng = np.random.default_rng(seed)
    world = random_world(rng, robot.outline)
    angle, centre = rng.uniform(0.0, 2 * math.pi), rng.uniform(4.0, 6.0, size=2)
    along = CROSSING_M * np.array([math.cos(angle), math.sin(angle)])
    start, goal = tuple(centre - along), tuple(centre + along)
    if world.is_free(start) and world.is_free(goal) and not world.segment_clear(start, goal):
        return world, start, goal
    return None


def aisle_case(seed: int, robot: Robot):
    """(world, start, goal) of shelf rows along y (random widths and aisles, a cross aisle at a
    random height), start low in one aisle and goal high in another, or None when not free."""
    rng = np.random.default_rng(seed)
    shelves, x = [], 1.0
    cross = rng.uniform(3.5, 6.5)
    aisles = [0.5]
    while x < 8.5:
        width, gap = rng.uniform(0.5, 1.0), rng.uniform(1.3, 1.9)
        shelves += [Rectangle((x, 1.5), (x + width, cross - 0.7)),
                    Rectangle((x, cross + 0.7), (x + width, 8.5))]
        aisles.append(x + width + 0.5 * gap)
        x += width + gap
    world = World((0.0, 0.0), (10.0, 10.0), tuple(shelves), robot.outline, CLEARANCE)
    first, second = rng.choice(len(aisles) - 1, size=2, replace=False)
    start = (float(aisles[first]), float(rng.uniform(1.0, 3.0)))
    goal = (float(aisles[second]), float(rng.uniform(7.0, 9.0)))
    if world.is_free(start) and world.is_free(goal):
        return world, start, goal
    return None


def cases_of(kind: str, count: int, first_seed: int, robot: Robot, freeze: bool):
    """[(seed, world, path)]: `count` cases of `kind` from `first_seed` on, on the frozen
    polylines where stored (the suite's world regenerated from its seed), planned otherwise."""
    frozen = json.loads(FROZEN.read_text()) if FROZEN.exists() else {}
    stored = sorted(int(key.split(":")[1]) for key in frozen if key.startswith(f"{kind}:"))
    seeds = [seed for seed in stored if seed >= first_seed][:count]
    out = []
    if len(seeds) == count:
        for seed in seeds:
            entry = frozen[f"{kind}:{seed}"]
            world = (random_world(np.random.default_rng(seed), robot.outline) if kind == "suite"
                     else {"bearings": bearing_case, "aisles": aisle_case}[kind](seed, robot)[0])
            out.append((seed, world, Polyline(np.array(entry["points"]))))
        return out
    if kind == "suite":
        found = ((c.seed, c.world, c.start, c.goal) for c in suite(count, first_seed,
                                                                    robot.outline))
    else:
        make = {"bearings": bearing_case, "aisles": aisle_case}[kind]
        found = ((seed, *case) for seed in range(first_seed, first_seed + 100 * count)
                 if (case := make(seed, robot)) is not None)
    for seed, world, start, goal in found:
        try:
            path = plan(world, start, goal, "auto").polyline
        except PlanningError:
            continue
        out.append((seed, world, path))
        frozen[f"{kind}:{seed}"] = {"start": list(start), "goal": list(goal),
                                    "points": path.points.tolist()}
        if len(out) == count:
            break
    if freeze:
        FROZEN.parent.mkdir(exist_ok=True)
        FROZEN.write_text(json.dumps(frozen, indent=0, sort_keys=True) + "\n")
    return out


def controller_at(revision: str):
    """The OptimalController class of planners/control/optimal.py as of git `revision`."""
    source = subprocess.run(["git", "-C", str(ROOT), "show",
                             f"{revision}:planners/control/optimal.py"],
                            capture_output=True, text=True, check=True).stdout
    name = f"optimal_at_{revision}"
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    sys.modules[name] = module
    exec(compile(source, f"{revision}:planners/control/optimal.py", "exec"), module.__dict__)
    return module.OptimalController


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


def turning(cases, robot: Robot, against=None) -> None:
    """The turning optimum against direct and the held optimum, per bearing band; its
    fallbacks among the cases where the obstacle-free free bound is at least 2 % below the
    held duration, and the solve times (held alone, and held + turning). `against`: the
    controller class of another revision, solved beside on the same polylines."""
    print("\nHeading free (the held optimum kept, flagged, when turning fails or is not "
          "faster); per case:")
    extra = (f"{'then held':>10}{'then ms':>8}{'then free':>10}{'then total':>11}"
             if against else "")
    print(f"{'seed':>5}{'legs':>5}{'bearing':>8}{'held/dir':>9}{'free/dir':>9}{'free/held':>10}"
          f"{'used':>6}{'held ms':>9}{'total ms':>10}{'clear (m)':>11}{extra}  heading_reason")
    rows, then, cpus = [], [], []
    for seed, world, path in cases:
        _, free_bound = lower_bounds(path, robot, world.heading)
        began = time.process_time()
        _, held = OptimalController().run(path, robot, 0.0, world)
        held_cpu = time.process_time() - began
        _, free = OptimalController("free").run(path, robot, 0.0, world)
        cpus.append((path, held_cpu, time.process_time() - began - held_cpu))
        chord = path.points[-1] - path.points[0]
        bearing = abs((np.degrees(np.arctan2(chord[1], chord[0])) + 45.0) % 90.0 - 45.0)
        rows.append((bearing, held, free, free_bound))
        extra = ""
        if against:
            old_held, old_free = (against(*mode).run(path, robot, 0.0, world)[1]
                                  for mode in ((), ("free",)))
            then.append((old_held, old_free))
            extra = (f"{old_held.duration_s / old_held.direct_duration_s:>10.3f}"
                     f"{old_held.solve_time_ms:>8.0f}"
                     f"{old_free.duration_s / old_free.direct_duration_s:>10.3f}"
                     f"{old_free.solve_time_ms:>11.0f}")
        print(f"{seed:>5}{len(path.legs):>5}{bearing:>8.1f}"
              f"{held.duration_s / held.direct_duration_s:>9.3f}"
              f"{free.duration_s / free.direct_duration_s:>9.3f}"
              f"{free.duration_s / held.duration_s:>10.3f}{free.heading:>6}"
              f"{held.solve_time_ms:>9.0f}{free.solve_time_ms:>10.0f}"
              f"{free.min_clearance_m or np.inf:>11.4f}{extra}  {free.heading_reason or ''}",
              flush=True)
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
    runs = [("now", [r[1] for r in rows], [r[2] for r in rows])]
    if against:
        runs.append(("then", [t[0] for t in then], [t[1] for t in then]))
    for label, helds, frees in runs:
        held_ms, total_ms = [h.solve_time_ms for h in helds], [f.solve_time_ms for f in frees]
        print(f"{label}: free/direct median "
              f"{np.median([f.duration_s / f.direct_duration_s for f in frees]):.3f}; solve ms "
              f"held p50 {np.median(held_ms):.0f} p95 {np.percentile(held_ms, 95):.0f}, "
              f"held + turning p50 {np.median(total_ms):.0f} "
              f"p95 {np.percentile(total_ms, 95):.0f}; least certified clearance "
              f"{min(f.min_clearance_m or np.inf for f in frees):.4f} m")
    budget_fit(cpus, robot)
    if against:
        held_change = [h.duration_s / t[0].duration_s - 1 for h, t in zip(runs[0][1], then,
                                                                          strict=True)]
        free_change = [f.duration_s / t[1].duration_s - 1 for f, t in zip(runs[0][2], then,
                                                                          strict=True)]
        print(f"durations now / then - 1: held {100 * min(held_change):+.2f} to "
              f"{100 * max(held_change):+.2f} %, free {100 * min(free_change):+.2f} to "
              f"{100 * max(free_change):+.2f} %")


def held_only(cases, robot: Robot, against=None) -> None:
    """The default held solve per case (second call, solver cached), now and, `against`, as of
    another revision on the same polyline, alternating: solve ms, iterations, solver, duration;
    then p50 / p95 of each and the worst duration change."""
    print(f"\nHeading held, solver {OptimalController().solver}, per case:")
    print(f"{'seed':>5}{'legs':>5}{'solver':>8}{'it':>5}{'ms':>8}{'duration':>10}"
          + (f"{'then':>8}{'it':>5}{'ms':>8}{'duration':>10}{'change %':>10}" if against else ""))
    now_ms, then_ms, changes = [], [], []
    for seed, world, path in cases:
        now = run(OptimalController(), path, robot, world)[1]
        now_ms.append(now.solve_time_ms)
        line = (f"{seed:>5}{len(path.legs):>5}{now.solver:>8}{now.iterations or 0:>5}"
                f"{now.solve_time_ms:>8.0f}{now.duration_s:>10.4f}")
        if against:
            then = run(against(), path, robot, world)[1]
            then_ms.append(then.solve_time_ms)
            changes.append(now.duration_s / then.duration_s - 1)
            line += (f"{then.solver:>8}{then.iterations or 0:>5}{then.solve_time_ms:>8.0f}"
                     f"{then.duration_s:>10.4f}{100 * changes[-1]:>+10.4f}")
        print(line + (f"  {now.reason}" if now.fallback else ""), flush=True)
    for label, ms in (("now", now_ms), ("then", then_ms)):
        if ms:
            print(f"{label}: held solve ms p50 {np.median(ms):.0f} p95 {np.percentile(ms, 95):.0f}")
    if against:
        print(f"now / then: p50 {np.median(now_ms) / np.median(then_ms):.2f}, p95 "
              f"{np.percentile(now_ms, 95) / np.percentile(then_ms, 95):.2f}; worst duration "
              f"change {100 * max(changes, key=abs):+.4f} %")


def budget_fit(cpus, robot: Robot) -> None:
    """The optimal plugin's estimate (service/controllers/optimal.py) against the CPU time of
    each case's held run and of its free run (the held solve again, then turning; builds
    included, as a request with a new path pays them): the least-squares cost per leg of the
    held runs and per second of legs_at_rest of the turning part, and each case's measured /
    estimated."""
    plugin = REGISTRY.get(OptimalController.name)
    works = [Work(path.length, len(path.legs), 0, 0, "auto", None, robot.wheel_radius,
                  robot.max_wheel_speed, robot.max_wheel_accel, (plugin.name,), False,
                  ((plugin.name, OptimalWork("free")),), planned=True) for path, _, _ in cpus]
    legs = np.array([w.legs for w in works], dtype=float)
    rest = np.array([legs_at_rest(w) for w in works])
    held = np.array([c[1] for c in cpus])
    free = np.array([c[2] for c in cpus])
    per_leg = float(held @ legs / (legs @ legs))
    per_s = float((free - per_leg * legs) @ rest / (rest @ rest))
    ratio = free / np.array([plugin.reference_s(w) for w in works])
    print(f"budget fit (CPU s): held {per_leg:.3f} s per leg (max {np.max(held / legs):.3f}); "
          f"turning {per_s:.3f} s per s of legs_at_rest (max "
          f"{np.max((free - per_leg * legs) / rest):.3f}); free run / estimate median "
          f"{np.median(ratio):.2f}, max {np.max(ratio):.2f}")


def main() -> None:
    options = parser(__doc__)
    options.add_argument("cases", nargs="?", type=int, default=20)
    options.add_argument("--first-seed", type=int, default=0, help="the suite's first seed")
    options.add_argument("--turning-only", action="store_true",
                         help="only the heading-free table")
    options.add_argument("--held-only", action="store_true",
                         help="only the held solves (side by side with --against)")
    options.add_argument("--worlds", choices=WORLDS, default="suite")
    options.add_argument("--against", help="a git revision whose optimal.py is solved beside")
    options.add_argument("--freeze", action="store_true",
                         help="store the polylines planned for cases not yet frozen")
    args = options.parse_args()
    robot = Robot()
    began = time.perf_counter()
    cases = cases_of(args.worlds, args.cases, args.first_seed, robot, args.freeze)
    paths = [path for _, _, path in cases]
    print(f"{len(cases)} worlds ({args.worlds}, body footprint, clearance {CLEARANCE} m), "
          f"polylines frozen or by plan(auto), {time.perf_counter() - began:.0f} s to set up")
    print(f"legs per path: median {np.median([len(p.legs) for p in paths]):.0f}, "
          f"range {min(len(p.legs) for p in paths)}-{max(len(p.legs) for p in paths)}")
    bounds = [lower_bounds(path, robot, world.heading) for _, world, path in cases]
    against = controller_at(args.against) if args.against else None
    if args.turning_only:
        turning(cases, robot, against)
        return
    if args.held_only:
        held_only(cases, robot, against)
        return

    print("\nHeading held, per case (ratio = optimal / direct duration; clearance exact):")
    columns = "".join(f"{s + ' ratio':>14}{'ms':>7}{'it':>5}" for s in SOLVER_CHAINS)
    print(f"{'seed':>5}{'legs':>5}{'direct':>9}{'bound':>7}{columns}{'share':>7}{'clear (m)':>11}"
          "  fallback")
    table = {solver: [] for solver in SOLVER_CHAINS}
    for (seed, world, path), (bound, _) in zip(cases, bounds, strict=True):
        line = ""
        reasons, clearances = [], []
        for solver in SOLVER_CHAINS:
            sched, stats, built = run(OptimalController(solver=solver), path, robot, world)
            metrics = measure(sched, robot, path, world)
            table[solver].append((stats, metrics, built))
            line += (f"{stats.duration_s / stats.direct_duration_s:>14.3f}"
                     f"{stats.solve_time_ms:>7.0f}{stats.iterations or 0:>5}")
            clearances.append(metrics.min_clearance_m)
            if stats.fallback:
                reasons.append(f"{solver}: {stats.reason}")
        direct_s = table["ipopt"][-1][0].direct_duration_s
        share = (direct_s - table["auto"][-1][0].duration_s) / (direct_s - bound)
        print(f"{seed:>5}{len(path.legs):>5}{direct_s:>8.2f}s{bound / direct_s:>7.3f}{line}"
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

    turning(cases, robot, against)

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
