import numpy as np
import pytest

from planners import kinematics, schedule
from planners.kinematics import Robot
from planners.mpc import MpcController, MpcSettings
from planners.polyline import Polyline

ROBOT = Robot()


def ell(degrees: float) -> Polyline:
    u = np.array([np.cos(np.radians(degrees)), np.sin(np.radians(degrees))])
    return Polyline(np.array([(0.0, 0.0), 2 * u, 2 * u + 2 * np.array([-u[1], u[0]])]))


@pytest.mark.parametrize("degrees", [0.0, 30.0, 45.0])
def test_tracks_an_ell_within_the_wheel_limits_and_stops_at_the_goal(degrees):
    path = ell(degrees)
    sched, stats = MpcController().run(path, ROBOT)
    metrics = schedule.measure(sched, ROBOT, path)
    assert np.linalg.norm(np.subtract(metrics.end_point, path.points[-1])) <= 0.005
    assert metrics.max_deviation_m <= 0.015
    # at rest at the end: the last step down to zero is within the acceleration limit
    assert np.all(np.abs(sched.speeds[-1]) <= ROBOT.max_wheel_accel * sched.durations[-1])
    assert np.max(np.abs(sched.speeds)) <= ROBOT.max_wheel_speed * (1 + 1e-6)
    rates = np.abs(np.diff(sched.speeds, axis=0)) / sched.durations[0]
    assert np.max(rates) <= ROBOT.max_wheel_accel * (1 + 1e-6)
    twists = kinematics.forward(ROBOT, sched.speeds)
    assert np.max(np.abs(twists[:, 2])) < 1e-9  # heading held
    assert stats.failures == 0 and len(stats.solve_times_ms) == len(sched.speeds)


def test_heading_other_than_zero_is_held_and_still_reaches_the_goal():
    path = ell(10.0)
    sched = MpcController().schedule(path, ROBOT, heading=0.7)
    end = schedule.rollout(sched, ROBOT)
    assert np.linalg.norm(end.positions[-1] - path.points[-1]) <= 0.005
    assert np.allclose(end.headings, 0.7)


def test_a_failing_solver_is_reported_not_raised():
    path = Polyline(np.array([(0.0, 0.0), (0.5, 0.2)]))
    controller = MpcController(MpcSettings(solver="osqp", max_iter=1))
    sched, stats = controller.run(path, ROBOT)
    assert stats.failures > 0
    assert stats.payload()["failed_solves"] == stats.failures
    assert sched.speeds.shape[1] == 4
