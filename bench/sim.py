"""Speed, direction accuracy and drive calibration of the MuJoCo roller model.

    .venv/bin/python -m bench.sim [--against REV] [--speed-only | --pieces]

Prints simulated seconds per wall second for a 10 s schedule, in the open, past obstacles
(where the body clearance is measured with MuJoCo's distance query) and past a comb of 996
pieces; with --against, the same for the simulator at git revision REV side by side: both run
in worker processes taking turns run by run (the least CPU and wall time of each), so their
ratio holds on a loaded machine. --pieces prints instead what an obstacle piece costs a physics
step and the compiler (service/planning/budget.py's constants per piece), also --against REV.
Then, for commanded directions 0, 30, 45 and 90 degrees the mean and max error of the achieved
direction over several roller phases (the wheel angle at the start decides which roller touches
the floor); and the drive calibration with 8 and 10 m straight and diagonal runs of the direct
controller, uncalibrated and calibrated; and on generated worlds (bench/worlds.py, paths
hugging obstacles at exactly the clearance) how much clearance the open-loop runs of direct and
MPC keep.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile

import numpy as np

from bench import sim_speed
from bench.common import ROOT, parser, unpacked
from bench.worlds import random_world
from planners.control.direct import DirectController
from planners.control.mpc import MpcController
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.paths.global_path import plan
from planners.robot.body import Robot
from sim.calibration import Calibration, calibration
from sim.model import ROLLERS
from sim.validate import validate

PHASES = 4
WORLDS = 12  # seeds 0.. of bench/worlds.py, start (0.5, 0.5), goal (9.5, 9.5)
HUG_CLEARANCE_M = 0.1
DISTANCE_M = 1.0
REPEATS = 7  # speed: the least CPU and wall time of this many runs (the machine is shared)


def speed(against: str | None) -> None:
    trees = {"this tree": ROOT}
    with tempfile.TemporaryDirectory() as scratch:
        if against:
            trees = {against: unpacked(against, scratch), **trees}
        # The tree's planners and sim first on the path; -P keeps bench/ (and its sim.py) off.
        workers = {name: subprocess.Popen(
            [sys.executable, "-P", sim_speed.__file__], text=True, stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(tree)})
            for name, tree in trees.items()}
        try:
            for worker in workers.values():
                assert worker.stdout.readline().strip() == "ready"
            runs = {name: [] for name in workers}
            for _ in range(REPEATS):  # taking turns, so both see the same load
                for name, worker in workers.items():
                    worker.stdin.write("run\n")
                    worker.stdin.flush()
                    runs[name].append(json.loads(worker.stdout.readline()))
        finally:
            for worker in workers.values():
                worker.stdin.close()
                worker.wait(timeout=60)
    least = {}
    for label, _ in sim_speed.SPEED_WORLDS:
        for name, rows in runs.items():
            cpu, wall = (min(r[label][key] for r in rows) for key in ("cpu", "wall"))
            simulated, clearance = rows[0][label]["sim"], rows[0][label]["clearance"]
            least[name, label] = cpu, wall
            print(f"{label:<17}{name:<11}{simulated:.1f} s simulated (schedule, settle and stop): "
                  f"CPU {cpu:.3f} s, {simulated / cpu:.1f}x; wall {wall:.3f} s, "
                  f"{simulated / wall:.1f}x real time; body clearance {clearance}")
        if against:
            (old_cpu, old_wall), (cpu, wall) = least[against, label], least["this tree", label]
            print(f"{label:<17}this tree / {against}: {old_cpu / cpu:.2f}x CPU, "
                  f"{old_wall / wall:.2f}x wall")


def directions(robot: Robot, world: World) -> None:
    print(f"\n{'commanded':>10}{'mean error':>12}{'max error':>11}{'travel / commanded':>20}")
    for degrees in (0, 30, 45, 90):
        goal = DISTANCE_M * np.array([math.cos(math.radians(degrees)),
                                      math.sin(math.radians(degrees))])
        leg = Polyline(np.array([(0.0, 0.0), goal]))
        sched = DirectController().schedule(leg, robot)
        errors, travel = [], []
        for k in range(PHASES):
            phase = 2 * math.pi / ROLLERS * k / PHASES
            result = validate(sched, world, robot, leg, wheel_phase_rad=phase)
            errors.append(abs(result.achieved_beta_deg[0] - degrees))
            travel.append(np.linalg.norm(result.trajectory[-1, 1:3]) / DISTANCE_M)
        print(f"{degrees:>9}°{np.mean(errors):>11.3f}°{np.max(errors):>10.3f}°"
              f"{np.mean(travel):>20.4f}")


def calibrated(robot: Robot, world: World) -> None:
    drive = calibration(robot)
    print(f"\ndrive calibration: gain {drive.gain:.5f}, loss {1000 * drive.loss:.3f} mm/s "
          f"(robot speed = gain x commanded - loss)")
    print(f"{'path':>12}{'drive':>12}{'travel / commanded':>20}{'final error':>13}  passed")
    for length in (8.0, 10.0):
        for degrees in (0, 45):
            goal = length * np.array([math.cos(math.radians(degrees)),
                                      math.sin(math.radians(degrees))])
            path = Polyline(np.array([(0.0, 0.0), goal]))
            schedule = DirectController().schedule(path, robot)
            for label, calib in (("none", Calibration(1.0, 0.0)), ("calibrated", drive)):
                result = validate(schedule, world, robot, path, drive=calib)
                travel = float(np.linalg.norm(result.trajectory[-1, 1:3])) / length
                print(f"{length:>5.0f} m {degrees:>2}°{label:>12}{travel:>20.4f}"
                      f"{100 * result.final_position_error_m:>11.2f}cm  {result.passed}")


def hugging(robot: Robot) -> None:
    losses = {"direct": [], "mpc": []}
    passes = {"direct": 0, "mpc": 0}
    failed = {"direct": {}, "mpc": {}}
    for seed in range(WORLDS):
        base = random_world(np.random.default_rng(seed))
        world = World(base.bounds_min, base.bounds_max, base.obstacles, robot.outline,
                      HUG_CLEARANCE_M)
        if not (world.is_free((0.5, 0.5)) and world.is_free((9.5, 9.5))):
            continue
        # 10 s, not 1: on a loaded machine the roadmap missed 1 s (the path is the same).
        path = plan(world, (0.5, 0.5), (9.5, 9.5), "auto", 10.0, 1).polyline
        schedules = {"direct": DirectController().schedule(path, robot),
                     "mpc": MpcController().run(path, robot, 0.0)[0]}
        for name, schedule in schedules.items():
            result = validate(schedule, world, robot, path)
            losses[name].append(HUG_CLEARANCE_M - result.min_clearance_m)
            passes[name] += result.passed
            for failure in result.failures:
                failed[name][failure.criterion] = failed[name].get(failure.criterion, 0) + 1
    print(f"\n{len(losses['direct'])} generated worlds, body footprint, clearance "
          f"{HUG_CLEARANCE_M} m requested (tolerance 5 mm):")
    print(f"{'controller':<12}{'passed':>8}{'loss med':>10}{'loss max':>10}  failures")
    for name, values in losses.items():
        print(f"{name:<12}{passes[name]:>5}/{len(values):<2}{1000 * np.median(values):>8.1f}mm"
              f"{1000 * np.max(values):>8.1f}mm  {failed[name] or '-'}")


def pieces(against: str | None, rounds: int = 2) -> None:
    """What an obstacle piece costs a physics step and the compiler (bench/sim_speed.py's
    `pieces`), each tree in a process of its own, taking turns round by round."""
    trees, rows = {"this tree": ROOT}, {}
    with tempfile.TemporaryDirectory() as scratch:
        if against:
            trees = {against: unpacked(against, scratch), **trees}
        for _ in range(rounds):
            for name, tree in trees.items():
                out = subprocess.run([sys.executable, "-P", sim_speed.__file__, "pieces"],
                                     check=True, text=True, stdout=subprocess.PIPE,
                                     env={**os.environ, "PYTHONPATH": str(tree)}).stdout
                rows.setdefault(name, []).append(json.loads(out))
    for name, runs in rows.items():
        for run in runs:
            open_us = run["steps"]["0"]
            print(f"{name:<11}a step {open_us:.0f} us in the open, a piece a step "
                  + ", ".join(f"{(us - open_us) / int(n):.2f} us ({n} pieces)"
                              for n, us in run["steps"].items() if n != "0")
                  + "; compiling " + ", ".join(f"{s:.3f} s ({n} pieces)"
                                               for n, s in run["compiles"].items()))


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--against", help="a git revision to measure the speed against")
    options.add_argument("--speed-only", action="store_true")
    options.add_argument("--pieces", action="store_true",
                         help="only what an obstacle piece costs a step and the compiler")
    args = options.parse_args()
    robot = Robot()
    world = World((-3.0, -3.0), (12.0, 12.0))
    if args.pieces:
        pieces(args.against)
        return
    speed(args.against)
    if args.speed_only:
        return
    directions(robot, world)
    calibrated(robot, world)
    hugging(robot)


if __name__ == "__main__":
    main()
