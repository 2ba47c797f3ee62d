import numpy as np
import pytest

from planners import kinematics, schedule
from planners.direct import DirectController
from planners.kinematics import Robot
from planners.polyline import Polyline

ROBOT = Robot()
PATH = Polyline(np.array([[0, 0], [1.0, 0.5], [1.5, -0.5], [-0.3, -0.2]]))


def test_direct_follows_the_legs_and_ends_at_the_goal():
    sched = DirectController().schedule(PATH, ROBOT)
    metrics = schedule.measure(sched, ROBOT, PATH)
    assert np.allclose(metrics.end_point, PATH.points[-1], atol=1e-9)
    assert metrics.max_deviation_m < 1e-9
    assert metrics.distance_m == pytest.approx(PATH.length, rel=1e-9)
    assert metrics.direction_changes == len(PATH.legs) - 1


def test_direct_respects_wheel_speed_and_acceleration_caps():
    sched = DirectController().schedule(PATH, ROBOT)
    assert np.max(np.abs(sched.speeds)) <= ROBOT.max_wheel_speed * (1 + 1e-9)
    rates = np.abs(np.diff(sched.speeds, axis=0, prepend=0, append=0))
    mid = 0.5 * (np.concatenate([[0], sched.durations]) + np.concatenate([sched.durations, [0]]))
    assert np.max(rates / mid[:, None]) <= ROBOT.max_wheel_accel * (1 + 1e-6)


def test_long_leg_reaches_the_diamond_limit():
    path = Polyline(np.array([[0, 0], [3.0, 1.0]]))
    sched = DirectController().schedule(path, ROBOT)
    top = kinematics.forward(ROBOT, sched.speeds)[:, :2]
    u = np.array([3.0, 1.0]) / np.hypot(3, 1)
    assert np.max(np.linalg.norm(top, axis=1)) == pytest.approx(ROBOT.max_speed / sum(abs(u)))
