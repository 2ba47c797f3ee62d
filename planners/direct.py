"""The textbook baseline: inverse kinematics straight along each leg, as fast as the wheels allow.

At the wheel cap the reachable body velocities (heading held) form the diamond
|vx| + |vy| <= r w_max, so along a unit direction u the top speed is r w_max / (|ux| + |uy|);
likewise for acceleration. Each leg is a trapezoidal (or triangular) speed profile from rest to
rest, the ramps cut into short constant-speed intervals whose midpoint speeds make the
distance exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners import kinematics
from planners.kinematics import Robot
from planners.polyline import Polyline
from planners.schedule import WheelSchedule


def speed_profile(length: float, v_max: float, a_max: float, ramp_step: float):
    """(durations, speeds) of a rest-to-rest profile covering `length` exactly."""
    v_peak = min(v_max, math.sqrt(length * a_max))
    t_ramp = v_peak / a_max
    count = max(1, math.ceil(t_ramp / ramp_step))
    dt = t_ramp / count
    ramp = (np.arange(count) + 0.5) * dt * a_max  # midpoint speeds: exact area under the ramp
    cruise = length - v_peak * t_ramp
    durations = [dt] * count
    speeds = list(ramp)
    if cruise > 1e-12:
        durations.append(cruise / v_peak)
        speeds.append(v_peak)
    return np.array(durations + [dt] * count), np.array(speeds + list(ramp[::-1]))


@dataclass(frozen=True)
class DirectController:
    """Constant direction per leg, fastest speed within the wheel speed and acceleration caps."""

    ramp_step: float = 0.02
    name = "direct"

    def schedule(self, path: Polyline, robot: Robot, heading: float = 0.0) -> WheelSchedule:
        rot_back = kinematics.rotation(-heading)
        durations, speeds = [], []
        for a, b in path.legs:
            body = rot_back @ (b - a)
            length = float(np.linalg.norm(body))
            unit = body / length
            diamond = abs(unit[0]) + abs(unit[1])
            v_max = robot.wheel_radius * robot.max_wheel_speed / diamond
            a_max = robot.wheel_radius * robot.max_wheel_accel / diamond
            leg_durations, leg_speeds = speed_profile(length, v_max, a_max, self.ramp_step)
            twists = np.outer(leg_speeds, [unit[0], unit[1], 0.0])
            durations.append(leg_durations)
            speeds.append(kinematics.inverse(robot, twists))
        return WheelSchedule(
            times=np.concatenate([[0.0], np.cumsum(np.concatenate(durations))]),
            speeds=np.concatenate(speeds),
            start=path.points[0],
            heading=heading,
        )
