"""The metrics every controller shares, measured from its schedule alone.

Metrics come from integrating the schedule through the forward kinematics, so one piece of code
measures the decomposition, direct, MPC and optimal alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from planners.control.base import WheelSchedule, rollout, twist_displacement
from planners.geometry.footprint import core_geometry
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.motion_profile import rest_to_rest_time

DIRECTION_CHANGE_DEG = 5.0  # a turn of the travel direction larger than this counts as a change
SAMPLE_SPACING_M = 0.005  # spacing of the points at which deviation from the polyline is measured
# A turning motion's clearance is measured at poses between which no point of the body moves
# more than this; half of it is what can hide between two of them, so the certified bound is
# within 1 mm of the truth.
TURN_SAMPLE_M = 0.002


@dataclass(frozen=True)
class ScheduleMetrics:
    duration_s: float
    distance_m: float
    end_point: tuple[float, float]
    max_deviation_m: float
    wheel_rotation_rad: float
    direction_changes: int
    peak_wheel_speed: float  # rad/s, the largest |speed| of any wheel
    peak_wheel_accel: float  # rad/s^2, see wheel_accelerations
    wheel_reversals: int  # sign changes of the wheels' speeds, summed over the four wheels
    min_clearance_m: float | None = None  # body to obstacles along the motion; None: no world
    keeps_clearance: bool | None = None  # min_clearance_m >= the world's clearance
    time_ratio: float | None = None  # duration / least time to follow the path exactly
    time_bound_ratio: tuple[float | None, float | None] | None = None  # duration / (held, free)


@dataclass(frozen=True)
class TimeBounds:
    """Lower bounds on the duration of any motion from the start to the goal, obstacles
    ignored, at the robot's wheel limits (r w_max, r a_max).

    held: with the heading held the wheels bound |vx| + |vy| and |ax| + |ay| in the body frame
    (the diamond), so no motion beats one rest-to-rest profile over the body-frame L1
    displacement |dx| + |dy|. free: turning, |vx| + |vy| + k |wz| <= r w_max, so no motion
    beats one profile over |dp| + k |dtheta| (a relaxation, which may not be reachable;
    dtheta the motion's own net turn, wrapped to [-pi, pi], so the bound holds for it)."""

    held_s: float
    free_s: float


def time_bounds(robot: Robot, start, goal, heading: float,
                final_heading: float | None = None) -> TimeBounds:
    """The two bounds for a motion from `start` to `goal` starting at `heading` and ending at
    `final_heading` (None: the start heading)."""
    displacement = np.asarray(goal, dtype=float) - np.asarray(start, dtype=float)
    body = kinematics.rotation(-heading) @ displacement
    speed = robot.wheel_radius * robot.max_wheel_speed
    accel = robot.wheel_radius * robot.max_wheel_accel
    turn = 0.0 if final_heading is None else abs(math.remainder(final_heading - heading,
                                                                2 * math.pi))
    return TimeBounds(
        rest_to_rest_time(float(np.sum(np.abs(body))), speed, accel),
        rest_to_rest_time(float(np.linalg.norm(displacement)) + robot.k * turn, speed, accel))


def certified_clearance(world: World, schedule: WheelSchedule, robot: Robot) -> float:
    """A lower bound of the body's least distance to the obstacles along a motion that turns,
    at most TURN_SAMPLE_M / 2 below the truth; inf without obstacles.

    Within an interval the body twist is constant, so every point q of the outline moves at the
    constant speed |v + w x q| <= |v| + |w| reach: the poses are sampled so that no point moves
    more than TURN_SAMPLE_M between two, and as every point has covered the same share of its
    path at any instant, a pose in between is within TURN_SAMPLE_M / 2 of one of them for all
    points at once. The exact part-to-piece distances at the samples (a GEOS distance of each
    turned convex core, minus the radii), less that half, bound the clearance from below, and
    their least is at most TURN_SAMPLE_M / 2 above it.
    """
    if not len(world.pieces):
        return math.inf
    roll = rollout(schedule, robot)
    twist = kinematics.forward(robot, schedule.speeds)
    reach = world.footprint.reach
    travel = np.linalg.norm(twist[:, :2], axis=1) + np.abs(twist[:, 2]) * reach
    counts = np.maximum(1, np.ceil(travel * schedule.durations / TURN_SAMPLE_M)).astype(int)
    which = np.repeat(np.arange(len(counts)), counts)
    tau = (np.concatenate([np.arange(c) for c in counts]) / counts[which]) * schedule.durations[
        which]
    local = twist_displacement(twist[which], tau)
    theta = roll.headings[which]
    c, s = np.cos(theta), np.sin(theta)
    x = roll.positions[which] + np.column_stack([c * local[:, 0] - s * local[:, 1],
                                                 s * local[:, 0] + c * local[:, 1]])
    yaw = theta + twist[which, 2] * tau
    x, yaw = np.vstack([x, roll.positions[-1]]), np.append(yaw, roll.headings[-1])
    pieces = np.asarray([core_geometry(piece.core) for piece in world.pieces])
    piece_radii = np.array([piece.radius for piece in world.pieces])
    tree = shapely.STRtree(pieces)
    best = math.inf
    cy, sy = np.cos(yaw), np.sin(yaw)
    for part in world.footprint.parts:
        core = np.asarray(part.core, dtype=float)
        pts = np.stack([cy[:, None] * core[:, 0] - sy[:, None] * core[:, 1] + x[:, 0:1],
                        sy[:, None] * core[:, 0] + cy[:, None] * core[:, 1] + x[:, 1:2]], axis=2)
        if len(core) == 1:
            bodies = shapely.points(pts[:, 0])
        elif len(core) == 2:
            bodies = shapely.linestrings(pts)
        else:
            bodies = shapely.polygons(shapely.linearrings(pts))
        limit = world.clearance + part.radius + float(piece_radii.max()) + 1.0
        body, piece = tree.query(bodies, predicate="dwithin", distance=limit)
        if len(body):
            gaps = (shapely.distance(bodies[body], pieces[piece]) - part.radius
                    - piece_radii[piece])
            best = min(best, float(gaps.min()))
    return best - 0.5 * TURN_SAMPLE_M


def densify(positions: np.ndarray, spacing: float = SAMPLE_SPACING_M) -> np.ndarray:
    """Points along a piecewise-straight trajectory no further apart than spacing."""
    out = [positions[:1]]
    for a, b in zip(positions[:-1], positions[1:], strict=True):
        count = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out.append(a + np.linspace(0.0, 1.0, count + 1)[1:, None] * (b - a))
    return np.concatenate(out)


def count_direction_changes(velocities: np.ndarray) -> int:
    """How often the travel direction turns by more than DIRECTION_CHANGE_DEG between moves."""
    speed = np.linalg.norm(velocities, axis=1)
    moving = velocities[speed > 1e-9]
    if len(moving) < 2:
        return 0
    angles = np.arctan2(moving[:, 1], moving[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(angles))))
    return int(np.sum(turn > np.radians(DIRECTION_CHANGE_DEG)))


def wheel_accelerations(schedule: WheelSchedule) -> np.ndarray:
    """(M + 1, 4) wheel accelerations at the interval boundaries, from rest and back to rest:
    each speed change over the mean of the two intervals' lengths. For a ramp cut into pieces at
    their midpoint speeds this is the ramp's own slope; an instant switch shows as a large one."""
    speeds = np.vstack([np.zeros(4), schedule.speeds, np.zeros(4)])
    durations = np.concatenate([[0.0], schedule.durations, [0.0]])
    return np.diff(speeds, axis=0) / (0.5 * (durations[:-1] + durations[1:]))[:, None]


def wheel_reversals(speeds: np.ndarray) -> int:
    """How often a wheel's speed changes sign (stops in between do not count as a sign)."""
    count = 0
    for wheel in np.asarray(speeds).T:
        signs = np.sign(wheel[np.abs(wheel) > 1e-9])
        count += int(np.sum(signs[1:] != signs[:-1]))
    return count


def measure(schedule: WheelSchedule, robot: Robot, path: Polyline, world: World | None = None,
            least_time_s: float | None = None,
            stated_clearance: tuple[float, bool] | None = None,
            bounded: bool = False) -> ScheduleMetrics:
    """The metrics every controller is compared on, from the schedule alone; `bounded`: with
    the time_bound_ratio over the path's ends and this motion's own net turn (a heading-holding
    motion is not charged the turn to a goal heading it never makes).

    With the heading held every interval is a straight move of the body, so the clearance along
    the motion is exact: the world's configuration-space distance of each move between
    consecutive interval boundaries. A motion that turns is reported with its certified lower
    bound (certified_clearance), or with what its controller states it to be (the same bound,
    Motion.stated_clearance, so it is not computed twice).
    """
    roll = rollout(schedule, robot)
    steps = np.linalg.norm(np.diff(roll.positions, axis=0), axis=1)
    bounds = None if not bounded else time_bounds(robot, path.points[0], path.points[-1],
                                                  roll.headings[0], roll.headings[-1])
    clearance = keeps = None
    if stated_clearance is not None:
        clearance, keeps = stated_clearance
    elif world is not None:
        # The world's pieces are for the held heading: a turning motion gets its bound.
        if np.max(np.abs(roll.headings - world.heading)) <= 1e-9:
            clearance = float(np.min(world.segments_clearance(roll.positions[:-1],
                                                              roll.positions[1:])))
        else:
            clearance = certified_clearance(world, schedule, robot)
        keeps = bool(clearance >= world.clearance - 1e-9)
    return ScheduleMetrics(
        duration_s=schedule.duration,
        distance_m=float(np.sum(steps)),
        end_point=(float(roll.positions[-1, 0]), float(roll.positions[-1, 1])),
        max_deviation_m=float(np.max(path.distance(densify(roll.positions)))),
        wheel_rotation_rad=float(np.sum(np.abs(schedule.speeds) * schedule.durations[:, None])),
        direction_changes=count_direction_changes(roll.world_velocities),
        peak_wheel_speed=float(np.max(np.abs(schedule.speeds))),
        peak_wheel_accel=float(np.max(np.abs(wheel_accelerations(schedule)))),
        wheel_reversals=wheel_reversals(schedule.speeds),
        min_clearance_m=clearance,
        keeps_clearance=keeps,
        time_ratio=None if least_time_s is None else float(schedule.duration / least_time_s),
        time_bound_ratio=None if bounds is None else tuple(
            float(schedule.duration / b) if b > 0 else None for b in (bounds.held_s,
                                                                     bounds.free_s)),
    )
