"""Speed and direction accuracy of the MuJoCo roller model.

    .venv/bin/python bench/sim.py

Prints simulated seconds per wall second for a 10 s schedule, and for commanded directions
0, 30, 45 and 90 degrees the mean and max error of the achieved direction over several roller
phases (the wheel angle at the start decides which roller touches the floor).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from planners.direct import DirectController  # noqa: E402
from planners.kinematics import Robot  # noqa: E402
from planners.polyline import Polyline  # noqa: E402
from planners.world import World  # noqa: E402
from sim.model import ROLLERS  # noqa: E402
from sim.validate import validate  # noqa: E402

PHASES = 4
DISTANCE_M = 1.0


def main() -> None:
    robot = Robot()
    world = World((-3.0, -3.0), (8.0, 8.0))
    # speed: a 10 s schedule (a 6.3 m leg at the diamond limit, with ramps)
    path = Polyline(np.array([(0.0, 0.0), (6.0, 2.0)]))
    schedule = DirectController().schedule(path, robot)
    validate(schedule, world, robot, path)  # compile and warm up
    runs = [validate(schedule, world, robot, path) for _ in range(3)]
    wall = min(r.wall_time_s for r in runs)
    print(f"{schedule.duration:.1f} s schedule ({runs[0].sim_time_s:.1f} s simulated with settle "
          f"and stop): wall {wall:.3f} s, {runs[0].sim_time_s / wall:.1f}x real time")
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


if __name__ == "__main__":
    main()
