"""A controller's motion as ROS messages in JSON: nav_msgs/Path and the sampled Trajectory.

The Path is the motion's own polyline: the schedule integrated (kinematics.forward) with the
collinear interval boundaries of a held heading dropped, so the decomposition gives its
staircase corners, direct the path's vertices and MPC the track it actually drives; "path" is
the planned polyline. Each pose carries the motion's heading there (a quaternion about z):
where the motion turns, every step boundary of formats/motion.py is a pose (at most 1 degree
apart, on the arc to 1 um), so a follower interpolating between poses turns as it does.
The Trajectory has the shape of ROS 2 Rolling's Trajectory / TrajectoryPoint (header, points
with time_from_start, pose, velocity, acceleration); velocity and acceleration are in the
robot's body frame, like cmd_vel and nav_msgs/Odometry's twist. Velocity is the schedule's
twist in the interval holding the sample (zero at the end); acceleration is the slope of the
ramp the piecewise-constant schedule steps along (twist through interval midpoints, from rest
to rest), the same measure as the wheel accelerations in the plan's metrics.
"""

from __future__ import annotations

import math

import numpy as np

from planners.control.base import WheelSchedule, rollout
from planners.errors import MecaplanError
from planners.robot.body import Robot
from service.formats.motion import (
    HELD_HEADING_RAD,
    PATH,
    SAME_POINT_M,
    Motion,
    motion_of,
    wrap_angle,
)

MIN_RATE_HZ = 0.1
MAX_RATE_HZ = 1000.0
MAX_SAMPLES = 20_000  # about 8 MB of JSON


def _time(seconds: float) -> dict:
    """builtin_interfaces/Time or Duration."""
    nanoseconds = round(seconds * 1e9)
    return {"sec": nanoseconds // 1_000_000_000, "nanosec": nanoseconds % 1_000_000_000}


def _header(frame_id: str) -> dict:
    return {"stamp": _time(0.0), "frame_id": frame_id}  # the sender stamps it


def _pose(x: float, y: float, heading: float) -> dict:
    """geometry_msgs/Pose; the quaternion with w >= 0 (the heading wrapped first)."""
    heading = wrap_angle(heading)
    return {"position": {"x": float(x), "y": float(y), "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(heading / 2),
                            "w": math.cos(heading / 2)}}


def _vector(xyz) -> dict:
    return {"x": float(xyz[0]), "y": float(xyz[1]), "z": float(xyz[2])}


def corners(points: np.ndarray, headings: np.ndarray) -> list[int]:
    """The indices of the polyline's poses less the interior points of a straight run at one
    heading (such a run is one segment); a pose where the heading changes stays."""
    keep = [0]
    for i in range(1, len(points) - 1):
        before, after = points[i] - points[keep[-1]], points[i + 1] - points[i]
        turning = abs(headings[i + 1] - headings[keep[-1]]) > HELD_HEADING_RAD
        if np.linalg.norm(after) <= SAME_POINT_M and not turning:
            continue
        cross = before[0] * after[1] - before[1] * after[0]
        if turning or abs(cross) > SAME_POINT_M * np.linalg.norm(after) or before @ after < 0:
            keep.append(i)
    return [*keep, len(points) - 1]


def nav_msgs_path(plan: dict, controller: str, *, robot: Robot, heading: float,
                  nodes_at_waypoints: bool = False, frame_id: str = "map") -> dict:
    """nav_msgs/Path of the controller's motion (or of the planned polyline for "path")."""
    motion = motion_of(plan, controller, robot, heading, nodes_at_waypoints)
    if motion.roll is None:
        points, headings = motion.points, motion.headings
    else:
        keep = corners(motion.roll.positions, motion.roll.headings)
        points, headings = motion.roll.positions[keep], motion.roll.headings[keep]
    header = _header(frame_id)
    return {"header": header,
            "poses": [{"header": header, "pose": _pose(x, y, theta)}
                      for (x, y), theta in zip(points, headings, strict=True)]}


def sample_times(duration: float, rate_hz: float) -> np.ndarray:
    """0, 1/rate, ... and the end of the motion; refuses rates and counts out of bounds."""
    if not (isinstance(rate_hz, int | float) and MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ):
        raise MecaplanError(f"rate_hz must be in [{MIN_RATE_HZ}, {MAX_RATE_HZ}], "
                            f"got {rate_hz!r}", "rate_hz")
    count = math.floor(duration * rate_hz + 1e-9) + 1
    if count > MAX_SAMPLES:
        raise MecaplanError(f"{duration:.1f} s at {rate_hz} Hz is {count} samples, over "
                            f"{MAX_SAMPLES}: lower rate_hz", "rate_hz",
                            code="TRAJECTORY_TOO_LONG")
    times = np.arange(count) / rate_hz
    return times if duration - times[-1] <= 1e-9 else np.append(times, duration)


def _ramp_slopes(motion: Motion, times: np.ndarray) -> np.ndarray:
    """(len(times), 3) body accelerations: slope of the twist through interval midpoints."""
    schedule = motion.schedule
    knots = np.concatenate([[0.0], (schedule.times[:-1] + schedule.times[1:]) / 2,
                            [schedule.duration]])
    twists = np.vstack([np.zeros(3), motion.body_velocities, np.zeros(3)])
    slopes = np.diff(twists, axis=0) / np.diff(knots)[:, None]
    piece = np.clip(np.searchsorted(knots, times, side="right") - 1, 0, len(slopes) - 1)
    return slopes[piece]


def trajectory(plan: dict, controller: str, rate_hz: float, *, robot: Robot, heading: float,
               nodes_at_waypoints: bool = False, frame_id: str = "map") -> dict:
    """The controller's motion sampled at rate_hz from its wheel schedule."""
    if controller == PATH:
        raise MecaplanError("the planned path has no timing: name a controller",
                            "controller", code="NO_SCHEDULE")
    motion = motion_of(plan, controller, robot, heading, nodes_at_waypoints)
    schedule = motion.schedule
    times = sample_times(schedule.duration, rate_hz)
    # Integrate exactly to every sample: the schedule cut at the sample times, same speeds.
    cuts = np.union1d(schedule.times, times)
    interval = np.searchsorted(schedule.times, cuts[:-1], side="right") - 1
    fine = rollout(WheelSchedule(cuts, schedule.speeds[interval], schedule.start,
                                 schedule.heading), robot)
    at = np.searchsorted(cuts, times)
    held = np.searchsorted(schedule.times, times, side="right") - 1
    twists = np.vstack([motion.body_velocities, np.zeros(3)])[held]
    accelerations = _ramp_slopes(motion, times)
    header = _header(frame_id)
    return {"header": header, "points": [{
        "time_from_start": _time(float(t)),
        "pose": _pose(*fine.positions[k], fine.headings[k]),
        "velocity": {"linear": _vector((v[0], v[1], 0.0)), "angular": _vector((0, 0, v[2]))},
        "acceleration": {"linear": _vector((a[0], a[1], 0.0)),
                         "angular": _vector((0, 0, a[2]))},
    } for t, k, v, a in zip(times, at, twists, accelerations, strict=True)]}
