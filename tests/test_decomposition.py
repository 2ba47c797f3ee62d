import math

import numpy as np
import pytest

from planners import schedule
from planners.decomposition import AkansieParameters, DecompositionController, Staircase
from planners.errors import InvalidParameter
from planners.kinematics import Robot
from planners.polyline import Polyline

ROBOT = Robot()


def end_of(sched):
    return schedule.rollout(sched, ROBOT).positions[-1]


@pytest.mark.parametrize("goal", [(0.6, 0.2), (-0.6, 0.2), (-0.6, -0.2), (0.6, -0.2)])
def test_every_quadrant_reaches_its_goal(goal):
    stair = Staircase.from_coordinates((0.1, -0.3), np.add((0.1, -0.3), goal), 5, 10.0)
    assert math.copysign(1, stair.step.c) == math.copysign(1, goal[0])
    assert math.copysign(1, stair.step.b) == math.copysign(1, goal[1])
    sched = stair.schedule(ROBOT)
    assert len(sched.speeds) == 10
    assert np.allclose(end_of(sched), stair.end, atol=1e-9)


def test_step_times_follow_c_and_b_at_constant_speed():
    stair = Staircase.from_coordinates((0, 0), (0.6, 0.2), 5, 8.0)
    dt = stair.schedule(ROBOT).durations
    r = ROBOT.wheel_radius
    assert np.allclose(dt[0::2], 0.12 / (r * 8.0)) and np.allclose(dt[1::2], 0.04 / (r * 8.0))
    assert np.allclose(np.abs(stair.schedule(ROBOT).speeds), 8.0)


@pytest.mark.parametrize("beta", [0.0, 90.0, -90.0, 180.0])
def test_axis_aligned_legs_have_one_interval_per_step(beta):
    stair = Staircase.from_parameters(AkansieParameters(beta, 10.0, 4, 1.0))
    sched = stair.schedule(ROBOT)
    assert len(sched.speeds) == 4 and np.all(sched.durations > 0)
    expected = [math.cos(math.radians(beta)), math.sin(math.radians(beta))]
    assert np.allclose(end_of(sched), expected, atol=1e-9)


def test_parameter_mode_equals_coordinate_mode():
    by_coords = Staircase.from_coordinates((0, 0), (0.2, 0.4), 5, 10.0)
    p = by_coords.parameters
    by_params = Staircase.from_parameters(AkansieParameters(p.beta_deg, p.s, p.n, p.d))
    assert np.allclose(by_params.corners, by_coords.corners, atol=1e-12)


def test_very_short_leg():
    stair = Staircase.from_coordinates((0, 0), (1e-6, 2e-6), 3, 10.0)
    assert np.allclose(end_of(stair.schedule(ROBOT)), (1e-6, 2e-6), atol=1e-12)


def test_heading_turns_the_staircase_with_the_robot():
    stair = Staircase.from_coordinates((0, 0), (1.0, 1.0), 4, 10.0, heading=math.pi / 4)
    assert stair.step.b == 0.0  # along the robot's own x axis: a single move per step
    assert np.allclose(end_of(stair.schedule(ROBOT)), (1.0, 1.0), atol=1e-9)


@pytest.mark.parametrize("kwargs,field", [
    (dict(beta_deg=10.0, s=10.0, n=0, d=1.0), "n"),
    (dict(beta_deg=10.0, s=10.0, n=2.5, d=1.0), "n"),
    (dict(beta_deg=10.0, s=10.0, n=True, d=1.0), "n"),
    (dict(beta_deg=10.0, s=0.0, n=2, d=1.0), "s"),
    (dict(beta_deg=10.0, s=10.0, n=2, d=-1.0), "d"),
    (dict(beta_deg=math.nan, s=10.0, n=2, d=1.0), "beta"),
    (dict(beta_deg=10.0, s=math.inf, n=2, d=1.0), "s"),
    (dict(beta_deg=10.0, s=10.0, n=2, d=math.nan), "d"),
])
def test_bad_parameters_name_the_parameter(kwargs, field):
    with pytest.raises(InvalidParameter) as info:
        AkansieParameters(**kwargs)
    assert info.value.field == field


def test_wheel_speed_above_the_robot_cap_is_rejected():
    stair = Staircase.from_coordinates((0, 0), (1, 1), 2, ROBOT.max_wheel_speed + 1)
    with pytest.raises(InvalidParameter) as info:
        stair.schedule(ROBOT)
    assert info.value.field == "s"


def test_polyline_becomes_one_continuous_schedule():
    path = Polyline(np.array([[0, 0], [1.0, 0.5], [1.5, -0.5], [0.2, -0.1]]))
    controller = DecompositionController(segments=3, wheel_speed=12.0, ramped=False)
    sched = controller.schedule(path, ROBOT)
    roll = schedule.rollout(sched, ROBOT)
    assert np.allclose(roll.positions[-1], path.points[-1], atol=1e-9)
    corners = controller.waypoints(path)
    assert np.allclose(roll.positions, corners, atol=1e-9)
    metrics = schedule.measure(sched, ROBOT, path)
    # the staircase's corners are d sin(2 beta) / (2n) off each leg; the worst leg sets the max
    worst = max(
        abs(math.sin(2 * math.atan2(b[1] - a[1], b[0] - a[0]))) * np.linalg.norm(b - a) / 6
        for a, b in path.legs
    )
    assert metrics.max_deviation_m == pytest.approx(worst, rel=1e-6)
    assert metrics.direction_changes == 3 * 2 * 3 - 1


def test_ramped_staircase_keeps_the_corners_and_the_acceleration_limit():
    path = Polyline(np.array([[0, 0], [0.6, 0.2], [0.1, 0.7]]))
    ideal = DecompositionController(5, 12.0, ramped=False)
    ramped = DecompositionController(5, 12.0, ramped=True)
    sched = ramped.schedule(path, ROBOT)
    roll = schedule.rollout(sched, ROBOT)
    assert np.allclose(roll.positions[-1], path.points[-1], atol=1e-9)
    # every corner of the ideal staircase is passed through, and it takes longer
    corners = ideal.waypoints(path)
    assert np.all(np.min(np.linalg.norm(roll.positions[None] - corners[:, None], axis=2),
                         axis=1) < 1e-9)
    assert sched.duration > ideal.schedule(path, ROBOT).duration
    assert np.max(np.abs(sched.speeds)) <= 12.0 + 1e-9
    steps = np.abs(np.diff(sched.speeds, axis=0, prepend=0, append=0))
    halves = 0.5 * (np.concatenate([[0], sched.durations]) + np.concatenate([sched.durations, [0]]))
    assert np.max(steps / halves[:, None]) <= ROBOT.max_wheel_accel * (1 + 1e-6)
