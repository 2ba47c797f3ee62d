import math

import numpy as np
import pytest

from planners.control.direct import DirectController, least_time
from planners.control.metrics import measure, time_bounds
from planners.geometry.polyline import Polyline
from planners.geometry.world import Rectangle, World
from planners.robot import kinematics
from planners.robot.body import Robot
from service.contract.plan_request import PlanRequest
from service.planning.pipeline import run

ROBOT = Robot()
PATH = Polyline(np.array([[0, 0], [1.0, 0.5], [1.5, -0.5], [-0.3, -0.2]]))


def test_direct_follows_the_legs_and_ends_at_the_goal():
    sched = DirectController().schedule(PATH, ROBOT)
    metrics = measure(sched, ROBOT, PATH)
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


def test_direct_takes_the_least_time_and_slower_schedules_show_it():
    fastest = least_time(PATH, ROBOT)
    metrics = measure(DirectController().schedule(PATH, ROBOT), ROBOT, PATH,
                               least_time_s=fastest)
    assert metrics.time_ratio == pytest.approx(1.0, rel=1e-9)
    slow = Robot(max_wheel_speed=8.0)
    slowed = measure(DirectController().schedule(PATH, slow), ROBOT, PATH,
                              least_time_s=fastest)
    assert slowed.time_ratio > 1.2 and slowed.peak_wheel_speed == pytest.approx(8.0)


def test_motion_clearance_is_measured_with_the_body_along_every_move():
    path = Polyline(np.array([[0.0, 0.0], [2.0, 0.0]]))
    wall = (Rectangle((0.8, 0.3), (1.2, 0.6)),)
    world = World((-1, -1), (3, 1), wall, ROBOT.outline, 0.05)
    metrics = measure(DirectController().schedule(path, ROBOT), ROBOT, path, world)
    gap = 0.3 - ROBOT.outline.shape().bounds[3]  # the body's side passes under the box
    assert metrics.min_clearance_m == pytest.approx(gap) and metrics.keeps_clearance
    tight = World((-1, -1), (3, 1), wall, ROBOT.outline, gap + 0.01)
    assert not measure(DirectController().schedule(path, ROBOT), ROBOT, path,
                                tight).keeps_clearance


def test_reversals_and_accelerations_count_what_the_wheels_do():
    sched = DirectController().schedule(Polyline(np.array([[0, 0], [1.0, 0], [0.0, 0.0]])), ROBOT)
    metrics = measure(sched, ROBOT, PATH)
    assert metrics.wheel_reversals == 4  # forward, then back: every wheel changes sign once
    assert metrics.peak_wheel_accel == pytest.approx(ROBOT.max_wheel_accel, rel=1e-6)


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 45.0, 90.0])
def test_time_bound_ratio_on_a_straight_leg_is_the_closed_form(angle_deg):
    """direct on one straight leg is the held bound exactly (rest to rest at the diamond limit
    over the leg is the 1-D profile over the L1 displacement); the free bound is the profile
    over the leg's length, so its ratio is the closed form of the two."""
    length, theta = 2.0, math.radians(angle_deg)
    path = Polyline(np.array([(0.0, 0.0), (length * math.cos(theta), length * math.sin(theta))]))
    schedule = DirectController().schedule(path, ROBOT)
    bounds = time_bounds(ROBOT, path.points[0], path.points[-1], 0.0)
    ratio = measure(schedule, ROBOT, path, bounded=True).time_bound_ratio
    v, a = ROBOT.wheel_radius * ROBOT.max_wheel_speed, ROBOT.wheel_radius * ROBOT.max_wheel_accel
    l1 = length * (abs(math.cos(theta)) + abs(math.sin(theta)))
    held = l1 / v + v / a if l1 * a >= v * v else 2 * math.sqrt(l1 / a)
    free = length / v + v / a if length * a >= v * v else 2 * math.sqrt(length / a)
    assert bounds.held_s == pytest.approx(held) and bounds.free_s == pytest.approx(free)
    assert ratio[0] == pytest.approx(1.0, abs=1e-9)
    assert ratio[1] == pytest.approx(held / free)
    turned = time_bounds(ROBOT, path.points[0], path.points[-1], 0.0, math.pi / 2)
    along = length + ROBOT.k * math.pi / 2  # the turn costs k |dtheta| of travel
    assert turned.free_s == pytest.approx(along / v + v / a)


def test_the_free_bound_charges_each_motion_its_own_turn_not_the_goals():
    """Session 37's outsider probe: with goal.theta 9 and start.theta -9 the free bound charged
    direct (which holds its heading) the turn to the goal heading, and its ratio read 0.9952,
    below the bound it claims. Each controller's free bound is over its own net turn now."""
    request = PlanRequest.model_validate({
        "start": {"x": 0.0, "y": 0.0, "theta": -9.0}, "goal": {"x": 3.0, "y": 1.0, "theta": 9.0},
        "controllers": ["direct", "optimal"], "optimal": {"heading": "free"},
        "validate": False})
    answer = run(request, math.inf)["controllers"]
    v, a = ROBOT.wheel_radius * ROBOT.max_wheel_speed, ROBOT.wheel_radius * ROBOT.max_wheel_accel
    held_free = math.hypot(3.0, 1.0) / v + v / a  # no turn: direct's own
    direct = answer["direct"]["metrics"]
    assert direct["time_bound_ratio"]["free"] == pytest.approx(direct["duration_s"] / held_free)
    for name in ("direct", "optimal"):
        assert answer[name]["metrics"]["time_bound_ratio"]["free"] >= 1.0, name
