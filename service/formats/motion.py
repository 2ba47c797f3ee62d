"""One controller's motion read back from a plan payload, for the format writers.

The payload carries the points a robot should pass (the path's vertices, or a controller's own
waypoints, as the staircase corners of the decomposition) and the wheel schedule, but not the
robot, the held heading or which points those are: the caller passes them (from the plan's
request and the controller's plugin), and the schedule is integrated here once
(planners.schedule.rollout, i.e. kinematics.forward) so every format sees the same motion.

With the heading held and the wheel speeds piecewise constant, the motion is exactly the
polyline through the schedule's interval boundaries. An interval that turns (optimal with a
free heading, the MPC following it) moves along a circular arc while its heading turns by the
same angle: it is cut into equal steps (the same wheel speeds, so the same motion) that turn
at most TURN_STEP_RAD and whose chords stay within ARC_M of the arc, so the boundaries are the
motion to ARC_M and the heading is known at each. Each point to pass is matched to one
boundary (in order, least total distance): direct and the staircase pass their points exactly
(the point is kept), MPC and optimal round the corners, so their node is the boundary where
the motion comes closest to the vertex. Between two nodes the motion is that boundary range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from planners.control.base import Rollout, WheelSchedule, rollout
from planners.errors import MecaplanError
from planners.geometry.polyline import frozen_array
from planners.robot import kinematics
from planners.robot.body import Robot

PATH = "path"  # the planned polyline itself, no schedule
SAME_POINT_M = 1e-9  # consecutive points closer than this are one node
HELD_HEADING_RAD = 1e-9  # a step turning less than this holds its heading
TURN_STEP_RAD = math.radians(1.0)  # a turning interval is cut into steps turning at most this
ARC_M = 1e-6  # and whose chords are this close to their arcs
PASSED_M = 1e-5  # a point the motion passes this close is passed (payload points: 1 um)
MAX_MATCH_CELLS = 20_000_000  # points x moves the matching of a rounded motion may take


def wrap_angle(angle: float) -> float:
    """The angle in [-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))


@dataclass(frozen=True)
class Motion:
    """The points to pass, in order, and (except for PATH) the schedule that drives them."""

    controller: str
    points: np.ndarray  # (N, 2), no consecutive duplicates
    heading: float  # the start heading, wrapped to [-pi, pi]
    schedule: WheelSchedule | None  # the plan's
    roll: Rollout | None  # of the schedule's steps (its turning intervals cut, see above)
    body_velocities: np.ndarray | None  # (M, 3) vx, vy, wz per schedule interval
    node_at: np.ndarray | None = None  # (N,) the boundary (index into roll.positions) of
    # each point, strictly increasing, first 0 and last the end
    steps: np.ndarray | None = None  # (M', 3) the body twist of each step of `roll`

    def piece(self, first: int, last: int) -> np.ndarray:
        """The exact motion from point `first` to point `last`: (K, 2), starting and ending
        there (for PATH, the points between)."""
        if self.roll is None:
            return self.points[first:last + 1]
        a, b = self.node_at[first], self.node_at[last]
        return np.concatenate([self.points[first:first + 1], self.roll.positions[a + 1:b],
                               self.points[last:last + 1]])

    @property
    def speeds(self) -> np.ndarray:
        """Body speed (m/s) in each step of `roll`."""
        return np.hypot(self.steps[:, 0], self.steps[:, 1])

    @property
    def headings(self) -> np.ndarray:
        """(N,) the heading at each point (the start heading throughout for PATH)."""
        if self.roll is None:
            return np.full(len(self.points), self.heading)
        return self.roll.headings[self.node_at]


def _distinct(points: np.ndarray) -> np.ndarray:
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > SAME_POINT_M
    return points[keep]


def schedule_of(plan: dict, controller: str, heading: float) -> WheelSchedule:
    """The controller's wheel schedule from its payload intervals, from the path's start."""
    intervals = plan["controllers"][controller]["wheel_schedule"]["intervals"]
    times = [intervals[0]["t_start"], *(i["t_end"] for i in intervals)] if intervals else [0.0]
    speeds = np.array([i["wheel_speeds"] for i in intervals], dtype=float).reshape(-1, 4)
    return WheelSchedule(np.asarray(times) - times[0], speeds, plan["path"]["waypoints"][0],
                         heading)


def motion_of(plan: dict, controller: str, robot: Robot, heading: float,
              nodes_at_waypoints: bool) -> Motion:
    """The controller's motion; PATH is the planned polyline. The points to pass are the
    path's vertices, or the controller's own waypoints when `nodes_at_waypoints` (its plugin
    says so: the staircase corners, the paper's method node by node). Refuses a controller the
    plan did not run and a schedule that turns (every format here states one held heading)."""
    if controller != PATH and controller not in plan.get("controllers", {}):
        ran = ", ".join([PATH, *plan.get("controllers", {})])
        raise MecaplanError(f"controller {controller!r} is not in this plan (it has: {ran})",
                            "controller", code="UNKNOWN_CONTROLLER")
    if nodes_at_waypoints and controller != PATH:
        points = plan["controllers"][controller]["waypoints"]
    else:
        points = plan["path"]["waypoints"]
    points = frozen_array(_distinct(np.asarray(points, dtype=float)))
    if controller == PATH:
        return Motion(controller, points, wrap_angle(heading), None, None, None)
    schedule = schedule_of(plan, controller, heading)
    steps = cut(schedule, robot)
    twists = kinematics.forward(robot, steps.speeds)
    roll = rollout(steps, robot)
    turns = twists[:, 2] * steps.durations  # a held step's rounding (1e-18 rad) is no turn
    roll = Rollout(roll.positions, frozen_array(heading + np.r_[0.0, np.cumsum(
        np.where(np.abs(turns) > HELD_HEADING_RAD, turns, 0.0))]), roll.world_velocities)
    moving = np.flatnonzero(np.r_[True, np.linalg.norm(np.diff(roll.positions, axis=0),
                                                       axis=1) > 0.0])  # boundaries, no stops
    at = moving[_matched(points, roll.positions[moving])]
    at[-1] = len(roll.positions) - 1  # the stop at the end belongs to the last edge
    passed = np.linalg.norm(roll.positions[at] - points, axis=1) <= PASSED_M
    points = frozen_array(np.where(passed[:, None], points, roll.positions[at]))
    at.setflags(write=False)
    return Motion(controller, points, wrap_angle(heading), schedule, roll,
                  kinematics.forward(robot, schedule.speeds), at, frozen_array(twists))


def cut(schedule: WheelSchedule, robot: Robot) -> WheelSchedule:
    """The same motion with each turning interval cut into equal steps (see the module
    docstring): n steps of a turn phi along an arc of length L are within L phi / (8 n^2) of
    it, and turn phi / n each. A schedule that holds its heading is returned as it is."""
    twist = kinematics.forward(robot, schedule.speeds)
    turn = np.abs(twist[:, 2]) * schedule.durations
    if not np.any(turn > HELD_HEADING_RAD):
        return schedule
    length = np.hypot(twist[:, 0], twist[:, 1]) * schedule.durations
    counts = np.maximum(np.ceil(turn / TURN_STEP_RAD),
                        np.ceil(np.sqrt(length * turn / (8 * ARC_M)))).astype(int)
    counts = np.where(turn > HELD_HEADING_RAD, np.maximum(counts, 1), 1)
    which = np.repeat(np.arange(len(counts)), counts)
    share = np.concatenate([np.arange(1, c + 1) for c in counts]) / counts[which]
    times = np.r_[schedule.times[0], schedule.times[which] + share * schedule.durations[which]]
    times[np.cumsum(counts)] = schedule.times[1:]  # the interval ends exactly as they were
    return WheelSchedule(times, schedule.speeds[which], schedule.start, schedule.heading)


def _matched(targets: np.ndarray, boundaries: np.ndarray) -> np.ndarray:
    """Strictly increasing indices into `boundaries`, first 0 and last the end, one per
    target: the first boundary passing each target in turn when every one is passed, else
    the assignment of least total distance (dynamic programming, so a later pass near a
    vertex cannot take it out of order)."""
    n, m = len(targets), len(boundaries)
    if m < n:
        raise MecaplanError(f"the schedule has {m} moves for {n} points to pass", "controller")
    near = cKDTree(boundaries).query_ball_point(targets, PASSED_M)
    at, last = [], -1
    for candidates in near:
        later = [k for k in candidates if k > last]
        if not later:
            break
        last = min(later)
        at.append(last)
    if len(at) == n:
        return np.array(at)
    if n * m > MAX_MATCH_CELLS:
        raise MecaplanError(f"matching {n} points to {m} moves is too large", "controller",
                            code="ORDER_TOO_LARGE")
    total = np.linalg.norm(boundaries - targets[0], axis=1)
    total[1:] = np.inf  # the first point is the start
    best_before = np.zeros((n, m), dtype=int)
    index = np.arange(m)
    for i in range(1, n):
        running = np.minimum.accumulate(total)
        where = np.maximum.accumulate(np.where(total <= running, index, 0))
        total = np.r_[np.inf, running[:-1]] + np.linalg.norm(boundaries - targets[i], axis=1)
        best_before[i, 1:] = where[:-1]
    at = np.empty(n, dtype=int)
    at[-1] = m - 1
    for i in range(n - 1, 0, -1):
        at[i - 1] = best_before[i, at[i]]
    return at
