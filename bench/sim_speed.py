"""The speed cases of bench/sim.py and the worker that times them. It imports planners and sim
alone, so that bench/sim.py can run it as a file with the tree under measure (this one, or
another revision's, unpacked) first on the path: `python -P bench/sim_speed.py`, PYTHONPATH
that tree."""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from planners.control.direct import DirectController
from planners.geometry.polyline import Polyline
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.robot.body import Robot
from sim.validate import validate

# Obstacles beside the 10 s leg, the nearest 0.16 m from the body (0.1 m requested).
BESIDE = (Rectangle((1.0, 1.1), (2.0, 1.5)), Rectangle((3.0, -0.6), (3.6, 0.4)),
          Circle((4.5, 2.4), 0.3), Circle((2.0, 0.0), 0.0), Rectangle((5.0, 0.6), (5.5, 1.0)),
          Circle((0.5, -0.5), 0.15))

TOOTH_DEPTH_M, SPINE_M = 0.3, 0.1


def comb_points(x0: float, y0: float, width: float = 4.0, teeth: int = 249,
                down: bool = True) -> list[tuple[float, float]]:
    """A comb: a spine `width` long at y0 with `teeth` teeth of TOOTH_DEPTH_M towards -y
    (`down`) or +y, 4 teeth + 4 = 1000 vertices at the default, 996 triangles in the World:
    many pieces in one place, which is what a physics engine's broad phase finds hardest."""
    pitch, s = width / teeth, -1.0 if down else 1.0
    tip = y0 + s * TOOTH_DEPTH_M
    points = [(x0, y0 - s * SPINE_M)]
    for i in range(teeth):
        a = x0 + i * pitch
        points += [(a, tip), (a + pitch / 2, tip), (a + pitch / 2, y0), (a + pitch, y0)]
    points[-1] = (x0 + width, tip)
    points.append((x0 + width, y0 - s * SPINE_M))
    return points if down else points[::-1]


SPEED_PATH = ((0.0, 0.0), (6.0, 2.0))
SPEED_WORLDS = (("open", ()), ("past 6 obstacles", BESIDE),
                ("past a comb", (PolygonObstacle(tuple(comb_points(1.0, -0.5))),)))


def _speed_cases(robot: Robot):
    path = Polyline(np.array(SPEED_PATH))
    schedule = DirectController().schedule(path, robot)
    for label, obstacles in SPEED_WORLDS:
        yield label, schedule, World((-3.0, -3.0), (8.0, 8.0), obstacles, robot.outline, 0.1), path


def _timed(schedule, world, robot, path) -> dict:
    began = time.process_time()
    result = validate(schedule, world, robot, path)
    return {"cpu": time.process_time() - began, "wall": result.wall_time_s,
            "sim": result.sim_time_s,
            "clearance": result.min_clearance_m if math.isfinite(result.min_clearance_m) else None}


PIECE_STEP_COMBS, PIECE_COMPILE_COMBS = (0, 1, 2), (1, 3, 6)


def corridor_combs(count: int) -> list[list[tuple[float, float]]]:
    """`count` combs in pairs on both sides of a straight corridor along y = 0 (its teeth tips
    0.65 m off the line), teeth towards it, 4.2 m apart along it."""
    return [comb_points(k // 2 * 4.2, 0.95 if k % 2 == 0 else -0.95, down=k % 2 == 0)
            for k in range(count)]


def comb_corridor(count: int, robot: Robot) -> World:
    """The World of `corridor_combs` (996 pieces a comb) for `robot`, clearance 0.1 m."""
    obstacles = tuple(PolygonObstacle(tuple(points)) for points in corridor_combs(count))
    return World((-3.0, -3.0), (20.0, 3.0), obstacles, robot.outline, 0.1)


def pieces() -> dict:
    """What a piece costs: CPU microseconds a physics step of direct's validated run along the
    corridor of 0, 1 and 2 combs (sim/neighbourhood.py's World, as a request's), and seconds of
    compiling the model of 1, 3 and 6 combs; the least of two runs each."""
    from sim import model, neighbourhood
    robot, path = Robot(), Polyline(np.array([(-0.8, 0.0), (4.8, 0.0)]))
    schedule = DirectController().schedule(path, robot)
    steps, compiles = {}, {}
    for count in PIECE_STEP_COMBS:
        world = comb_corridor(count, robot)
        near = neighbourhood.near(world, path.points)
        validate(schedule, near, robot, path)  # compile and calibrate
        runs = []
        for _ in range(2):
            began = time.process_time()
            result = validate(schedule, near, robot, path)
            runs.append(time.process_time() - began)
        steps[len(world.pieces)] = min(runs) / (result.sim_time_s / model.TIMESTEP) * 1e6
    for count in PIECE_COMPILE_COMBS:
        world, runs = comb_corridor(count, robot), []
        for _ in range(2):
            model.compiled.cache_clear()
            began = time.process_time()
            model.compiled(robot, world)
            runs.append(time.process_time() - began)
        compiles[len(world.pieces)] = min(runs)
    return {"steps": steps, "compiles": compiles}


def main() -> None:
    """One run of each speed case per line read, answered as a JSON line; with the argument
    `pieces`, `pieces()` once."""
    if sys.argv[1:] == ["pieces"]:
        print(json.dumps(pieces()))
        return
    robot = Robot()
    cases = list(_speed_cases(robot))
    for _, schedule, world, path in cases:
        validate(schedule, world, robot, path)  # compile, calibrate and warm up
    print("ready", flush=True)
    for _ in sys.stdin:
        print(json.dumps({label: _timed(schedule, world, robot, path)
                          for label, schedule, world, path in cases}), flush=True)


if __name__ == "__main__":
    main()
