import numpy as np
import pytest

from planners.control import base as schedule
from planners.control.direct import DirectController
from planners.control.metrics import measure
from planners.control.mpc import MpcController, MpcSettings
from planners.errors import InvalidParameter
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot import kinematics
from planners.robot.body import Robot
from service.controllers.mpc import MpcPlugin, solve_metrics

ROBOT = Robot()
OPEN = World((-1.0, -1.0), (3.0, 4.0))


def ell(degrees: float) -> Polyline:
    u = np.array([np.cos(np.radians(degrees)), np.sin(np.radians(degrees))])
    return Polyline(np.array([(0.0, 0.0), 2 * u, 2 * u + 2 * np.array([-u[1], u[0]])]))


@pytest.mark.parametrize("degrees", [0.0, 30.0, 45.0])
def test_tracks_an_ell_within_the_wheel_limits_and_stops_at_the_goal(degrees):
    path = ell(degrees)
    sched, stats = MpcController().run(path, ROBOT)
    metrics = measure(sched, ROBOT, path)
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
    assert solve_metrics(stats)["failed_solves"] == stats.failures
    assert sched.speeds.shape[1] == 4


def test_the_speed_fraction_slows_the_reference_and_is_reported():
    path = ell(30.0)
    direct = DirectController().schedule(path, ROBOT).duration
    for fraction in (0.6, 0.95):
        motion = MpcController(speed_fraction=fraction).motion(path, ROBOT, OPEN)
        reported = MpcPlugin().metrics(motion)["mpc"]
        assert reported["speed_fraction"] == fraction and reported["reference"] == "direct"
        assert reported["reference_duration_s"] == pytest.approx(direct / fraction)
        assert motion.schedule.duration >= direct / fraction
        # the tracking lag it catches up takes a little of the headroom, not all of it
        peak = np.max(np.abs(motion.schedule.speeds))
        assert fraction * ROBOT.max_wheel_speed * 0.98 <= peak <= (
            fraction * ROBOT.max_wheel_speed * 1.02)


def test_at_the_full_limits_the_wheel_constraints_are_active_and_counted():
    path = ell(30.0)
    _, full = MpcController(speed_fraction=1.0).run(path, ROBOT)
    _, slowed = MpcController(speed_fraction=0.8).run(path, ROBOT)
    active = solve_metrics(full)["wheel_limit_active_steps"]
    assert active["speed"] > 0 and active["any"] >= max(active["speed"], active["acceleration"])
    assert solve_metrics(slowed)["wheel_limit_active_steps"]["speed"] == 0


def test_a_turned_body_is_turned_back():
    path = ell(0.0)
    controller = MpcController()
    tracker = controller.policy(ROBOT, controller.tracked(path, ROBOT, 0.0))
    pose, twist = np.array([0.0, 0.0, 0.15]), np.zeros(3)  # knocked 8.6 degrees off
    dt, headings = tracker.period_s, []
    for step in range(60):
        mid, end = tracker.step(step * dt, pose, twist)
        rot = kinematics.rotation(pose[2])
        pose = pose + np.concatenate([rot @ schedule.twist_displacement(mid, dt), [dt * mid[2]]])
        twist = np.concatenate([rot @ end[:2], [end[2]]])
        headings.append(pose[2])
    assert abs(pose[2]) < 0.005 and min(headings) > -0.02  # back in 3 s, overshooting little
    assert headings[10] < 0.05


def test_tracking_the_optimal_motion_is_faster_than_tracking_direct():
    world = World((-1.0, -1.0), (3.0, 4.0))
    path = ell(30.0)
    direct = MpcController().motion(path, ROBOT, world)
    optimal = MpcController(reference="optimal").motion(path, ROBOT, world)
    reported = MpcPlugin().metrics(optimal)["mpc"]
    assert reported["reference"] == "optimal"
    assert reported["reference_solve"]["fallback"] is False
    assert optimal.schedule.duration < direct.schedule.duration
    metrics = measure(optimal.schedule, ROBOT, path, world)
    assert np.linalg.norm(np.subtract(metrics.end_point, path.points[-1])) <= 0.005


def test_an_unknown_reference_or_fraction_is_refused_naming_the_field():
    with pytest.raises(InvalidParameter) as error:
        MpcController(reference="paper")
    assert error.value.field == "mpc.reference"
    with pytest.raises(InvalidParameter) as error:
        MpcController(speed_fraction=1.2)
    assert error.value.field == "mpc.speed_fraction"


@pytest.mark.parametrize(("bearing", "heading"), [(0.0, 0.0), (np.pi / 2, 0.0), (0.5, 0.5)])
def test_a_lateral_weight_keeps_a_body_moving_sideways_nearer_its_path(bearing, heading):
    """Out of a corner the body still moves sideways while the reference speeds up along the
    next leg, along a body axis, at the MPC's acceleration share: with equal weights the MPC
    spends the wheels on catching up along the path; a weight across it brings the body back
    to the path first. (The leg along the body's x or y axis, the body turned or not.)"""
    u = np.array([np.cos(bearing), np.sin(bearing)])
    path = Polyline(np.array([(0.0, 0.0), 3 * u]))
    widest = {}
    for weight in (0.0, 60000.0):
        controller = MpcController(MpcSettings(position_weight=20000.0, lateral_weight=weight))
        tracker = controller.policy(ROBOT, controller.tracked(path, ROBOT, heading))
        normal = np.array([-u[1], u[0]])
        pose = np.r_[0.0, 0.0, heading]
        twist = np.r_[-0.15 * normal, 0.0]  # leaving a corner sideways
        dt, offsets = tracker.period_s, []
        for step in range(30):
            mid, end = tracker.step(step * dt, pose, twist)
            rot = kinematics.rotation(pose[2])
            pose = pose + np.concatenate([rot @ schedule.twist_displacement(mid, dt),
                                          [dt * mid[2]]])
            twist = np.concatenate([rot @ end[:2], [end[2]]])
            offsets.append(abs(float(pose[:2] @ normal)))
        widest[weight] = max(offsets)
    assert widest[60000.0] < 0.8 * widest[0.0]
