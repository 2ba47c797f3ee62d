"""The textbook baseline: inverse kinematics straight along each leg, as fast as the wheels allow.

At the wheel cap the reachable body velocities (heading held) form the diamond
|vx| + |vy| <= r w_max, so along a unit direction u the top speed is r w_max / (|ux| + |uy|);
likewise for acceleration. Each leg is a trapezoidal (or triangular) speed profile from rest to
rest, the ramps cut into short constant-speed intervals whose midpoint speeds make the
distance exact (planners/motion_profile).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planners.control.base import Goal, Motion, WheelSchedule
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.motion_profile import RAMP_STEP_S, rest_to_rest, rest_to_rest_time


def diamond_limits(robot: Robot, unit: np.ndarray) -> tuple[float, float]:
    """Top body speed and acceleration along the body-frame unit direction, heading held."""
    diamond = abs(unit[0]) + abs(unit[1])
    return (robot.wheel_radius * robot.max_wheel_speed / diamond,
            robot.wheel_radius * robot.max_wheel_accel / diamond)


def least_time(path: Polyline, robot: Robot, heading: float = 0.0) -> float:
    """The least time in which the robot can follow `path` exactly under its wheel limits:
    each leg from rest to rest at the diamond limit (the time `DirectController` takes)."""
    total = 0.0
    for a, b in path.legs:
        body = kinematics.rotation(-heading) @ (b - a)
        length = float(np.linalg.norm(body))
        total += rest_to_rest_time(length, *diamond_limits(robot, body / length))
    return total


@dataclass(frozen=True)
class DirectController:
    """Constant direction per leg, fastest speed within the wheel speed and acceleration caps."""

    ramp_step: float = RAMP_STEP_S
    name = "direct"

    def motion(self, path: Polyline, robot: Robot, world: World,
               goal: Goal | None = None) -> Motion:
        """The controller protocol (planners/control/base.py): the legs as driven, heading
        held."""
        return Motion(self.schedule(path, robot, world.heading), path.points)

    def schedule(self, path: Polyline, robot: Robot, heading: float = 0.0) -> WheelSchedule:
        rot_back = kinematics.rotation(-heading)
        durations, speeds = [], []
        for a, b in path.legs:
            body = rot_back @ (b - a)
            length = float(np.linalg.norm(body))
            unit = body / length
            v_max, a_max = diamond_limits(robot, unit)
            leg_durations, leg_speeds = rest_to_rest(length, v_max, a_max, self.ramp_step)
            twists = np.outer(leg_speeds, [unit[0], unit[1], 0.0])
            durations.append(leg_durations)
            speeds.append(kinematics.inverse(robot, twists))
        return WheelSchedule(
            times=np.concatenate([[0.0], np.cumsum(np.concatenate(durations))]),
            speeds=np.concatenate(speeds),
            start=path.points[0],
            heading=heading,
        )
