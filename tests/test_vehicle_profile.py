"""The simulated vehicle's speed profile on curves (service/vehicle/track.py, Chain.timed):
checked against circular arcs, whose curvature is known independently of how the chain
samples them, and against the wheel kinematics (the heading is held: a body acceleration a
needs |a_x| + |a_y| over the wheel radius of wheel acceleration)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from planners.robot import kinematics
from planners.robot.body import Robot
from service.vehicle.drive import GOAL_M, PERIOD_S, REST, Body, Driver
from service.vehicle.track import CUT_M, SHARP_RAD, Edge, chain, lateral
from sim.validate import TOLERANCES

ROBOT = Robot()


def arc(radius: float, start_deg: float, turn_deg: float, spacing: float,
        lead: float = 0.0) -> np.ndarray:
    """Points of a left turn of `radius` from tangent `start_deg` through `turn_deg`, `spacing`
    apart, after a straight `lead` along the first tangent and before one as long along the
    last; it starts at the origin."""
    a0, turn = math.radians(start_deg), math.radians(turn_deg)
    count = max(2, math.ceil(radius * turn / spacing))
    tangent = np.array([math.cos(a0), math.sin(a0)])
    start = lead * tangent
    center = start + radius * np.array([-math.sin(a0), math.cos(a0)])
    angles = a0 - math.pi / 2 + np.linspace(0.0, turn, count + 1)
    bend = center + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    after = np.array([math.cos(a0 + turn), math.sin(a0 + turn)])
    parts = [np.zeros((1, 2))] if lead else []
    parts += [bend] + ([bend[-1] + lead * after] if lead else [])
    return np.vstack(parts)


def route(points: np.ndarray):
    return chain(points[0], [Edge("e0", 1, "n1", 2, points, None, None)], ROBOT, heading=0.0)


def test_a_bend_is_passed_at_the_same_speed_however_finely_its_curve_is_sampled():
    """The turn of a curve happens at its samples; the steps cut between them do not turn.
    The bend's speed comes from the curvature over the samples' spacing, so a curve sampled
    every 3 cm (cut into 1 cm steps) is as fast as one sampled every centimetre."""
    slowest = []
    for spacing in (0.01, 0.03):
        chained = route(arc(0.25, 0.0, 60.0, spacing, lead=1.0))
        track = chained.timed(0.0, 0.0)
        inside = (track.s > 1.0 + 0.1) & (track.s < 1.0 + 0.25 * math.radians(60.0) - 0.1)
        slowest.append(float(np.min(track.speeds[inside])))
        assert slowest[-1] < float(np.max(track.speeds))  # the bend, not the cap, slows it
        # the turn's acceleration v^2 / R within the cap of the steps there
        assert slowest[-1] ** 2 / 0.25 <= float(np.max(chained.accel_cap)) * 1.02
    assert slowest[1] >= 0.97 * slowest[0], slowest


def wheel_accelerations(track, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Per step of a left arc: the wheel acceleration its speed change and its turn need
    (rad/s^2, the larger of the step's two ends' turn), and the turn's normal acceleration."""
    steps = np.diff(track.s)
    moving = steps > 1e-12
    v = track.speeds
    tangential = (v[1:] ** 2 - v[:-1] ** 2) / (2 * np.maximum(steps, 1e-12))
    normal = np.maximum(v[1:], v[:-1]) ** 2 / radius
    t = np.diff(track.points, axis=0) / np.maximum(steps, 1e-12)[:, None]
    n = np.column_stack([-t[:, 1], t[:, 0]])  # a left turn
    body = tangential[:, None] * t + normal[:, None] * n  # the heading is 0: world = body
    wheels = np.abs(body).sum(axis=1) / ROBOT.wheel_radius
    return wheels[moving], normal[moving]


def test_a_turn_across_the_wheel_axes_leaves_the_wheels_more_to_speed_up_with():
    """On a bend across the body's axes (tangent 25-65 degrees) the turn's and the speed
    change's wheel accelerations partly cancel: the profile uses the wheels' acceleration
    share exactly (never more, and all of it while it speeds up or brakes in the bend),
    where taking the turn's share off the cap (the bound exact along the axes) leaves some
    unused and takes longer."""
    chained = route(arc(0.5, 25.0, 40.0, 0.01))
    share = float(chained.accel_cap[0] * np.abs(chained.body[0]).sum()) / ROBOT.wheel_radius
    exact = chained.timed(0.0, 0.0)
    bound = replace(chained, body=None).timed(0.0, 0.0)
    for track in (exact, bound):
        wheels, _ = wheel_accelerations(track, 0.5)
        assert np.max(wheels) <= share * 1.02
    wheels, normal = wheel_accelerations(exact, 0.5)
    turning = normal > 0.2 * share * ROBOT.wheel_radius  # a turn of some weight
    assert np.max(wheels[turning]) >= 0.98 * share
    loose, normal = wheel_accelerations(bound, 0.5)
    assert np.max(loose[normal > 0.2 * share * ROBOT.wheel_radius]) < 0.97 * share
    assert exact.duration < bound.duration


def bend(turn_deg: float, leg: float = 1.0) -> list[Edge]:
    """Two straight edges of `leg` m meeting at a bend of `turn_deg` (a node there)."""
    corner = np.array([leg, 0.0])
    turn = math.radians(turn_deg)
    end = corner + leg * np.array([math.cos(turn), math.sin(turn)])
    return [Edge("e0", 1, "n1", 2, np.array([[0.0, 0.0], corner]), None, None),
            Edge("e1", 3, "n2", 4, np.array([corner, end]), None, None)]


def drive(route, limit_s: float = 20.0):
    """The chain driven by the MPC on the MuJoCo body to the end: per period the measured pose,
    velocity and the wheel speeds of that velocity, and the Driver."""
    body = Body(ROBOT, np.array([0.0, 0.0, 0.0]))
    driver = Driver(ROBOT, route)
    poses, velocities = [], []
    while not driver.done and len(poses) * PERIOD_S < limit_s:
        pose, velocity = body.state()
        poses.append(pose)
        velocities.append(velocity)
        body.step(driver.wheels(pose, velocity))
    pose, velocity = body.state()
    return np.array(poses + [pose]), np.array(velocities + [velocity]), driver


def test_a_20_degree_bend_is_driven_at_speed_within_the_wheel_limits():
    """A bend of 20 degrees between two straight edges is no corner to stop at: the reference
    passes it at the speed at which a circle rounding it within CUT_M turns the velocity
    with the acceleration cap (the widest such circle has R (1 - cos(turn / 2)) = CUT_M), and
    the body driven in MuJoCo keeps moving through it, inside the wheel limits and near the
    path, to rest at the goal."""
    route = chain(np.zeros(2), bend(20.0), ROBOT, heading=0.0)
    track = route.timed(0.0, 0.0)
    at_bend = float(np.interp(1.0, track.s, track.speeds))
    widest = CUT_M / (1 - math.cos(math.radians(10.0)))
    assert 0.2 * float(np.max(track.speeds)) < at_bend <= math.sqrt(
        float(np.max(route.accel_cap)) * widest) * 1.001
    poses, velocities, driver = drive(route)
    assert driver.done
    speed = np.linalg.norm(velocities[:, :2], axis=1)
    near = np.linalg.norm(poses[:, :2] - [1.0, 0.0], axis=1) < 0.05
    assert np.min(speed[near]) > 0.5 * at_bend  # it does not stop there
    twists = np.column_stack([np.einsum("ij,ij->i", velocities[:, :2], np.column_stack(
        [np.cos(poses[:, 2]), np.sin(poses[:, 2])])), np.einsum("ij,ij->i", velocities[:, :2],
        np.column_stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])])), velocities[:, 2]])
    wheels = kinematics.inverse(ROBOT, twists)
    assert np.max(np.abs(wheels)) <= ROBOT.max_wheel_speed
    # near the path: within the rounding allowed plus the simulator's 5 mm tolerance
    off = [abs(lateral(route, p[:2], 0, len(route.points))[1]) for p in poses]
    assert max(off) <= CUT_M + TOLERANCES.clearance_m
    goal = route.points[-1]
    assert np.linalg.norm(poses[-1, :2] - goal) <= GOAL_M
    assert np.max(np.abs(wheels[-1])) <= REST


def test_a_right_angle_is_rounded_slowly_and_a_sharper_corner_passed_at_rest():
    """A staircase's right angle is rounded within CUT_M (slower than a 20 degree bend); a
    corner sharper than SHARP_RAD (towards a reversal) is stopped at."""
    def at_bend(turn_deg: float) -> float:
        track = chain(np.zeros(2), bend(turn_deg), ROBOT, heading=0.0).timed(0.0, 0.0)
        return float(np.interp(1.0, track.s, track.speeds))

    assert 0.0 < at_bend(90.0) < at_bend(20.0)
    assert at_bend(math.degrees(SHARP_RAD) + 10.0) == 0.0
