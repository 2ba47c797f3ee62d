"""WheelSchedule, all the simulator sees of a controller, and the metrics every controller shares.

Metrics come from integrating the schedule through the forward kinematics, so one piece of code
measures the decomposition, direct and MPC alike.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from planners import kinematics
from planners.kinematics import WHEEL_ORDER, Robot
from planners.polyline import Polyline, frozen_array
from planners.world import World

MAX_ROWS = 300  # trajectories and rollouts in answers are downsampled to this many rows
DIRECTION_CHANGE_DEG = 5.0  # a turn of the travel direction larger than this counts as a change
SAMPLE_SPACING_M = 0.005  # spacing of the points at which deviation from the polyline is measured


@dataclass(frozen=True)
class WheelSchedule:
    """Piecewise-constant wheel speeds: interval i runs from times[i] to times[i+1] at speeds[i].

    `start` and `heading` are the pose the schedule was made for, so it can be integrated.
    """

    times: np.ndarray  # (M + 1,) seconds, strictly increasing, times[0] == 0
    speeds: np.ndarray  # (M, 4) rad/s in WHEEL_ORDER
    start: np.ndarray  # (2,) metres, world frame
    heading: float = 0.0
    wheel_order: tuple[str, ...] = WHEEL_ORDER

    def __post_init__(self) -> None:
        times, speeds = frozen_array(self.times), frozen_array(self.speeds)
        if speeds.ndim != 2 or speeds.shape[1] != 4 or times.shape != (len(speeds) + 1,):
            raise ValueError("a schedule needs M+1 times and M x 4 wheel speeds")
        if len(speeds) and np.any(np.diff(times) <= 0.0):
            raise ValueError("schedule intervals must have positive length")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "speeds", speeds)
        object.__setattr__(self, "start", frozen_array(self.start))

    @property
    def durations(self) -> np.ndarray:
        return np.diff(self.times)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    @staticmethod
    def concatenate(parts: list[WheelSchedule]) -> WheelSchedule:
        """Join schedules leg after leg into one continuous schedule."""
        durations = np.concatenate([p.durations for p in parts])
        return WheelSchedule(
            times=np.concatenate([[0.0], np.cumsum(durations)]),
            speeds=np.concatenate([p.speeds for p in parts]).reshape(-1, 4),
            start=parts[0].start,
            heading=parts[0].heading,
        )

    def intervals(self) -> list[dict]:
        """The payload form: one dict per interval."""
        return [
            {"t_start": float(a), "t_end": float(b), "wheel_speeds": [float(w) for w in s]}
            for a, b, s in zip(self.times[:-1], self.times[1:], self.speeds, strict=True)
        ]


class FeedbackPolicy(Protocol):
    """A controller run in closed loop (sim/closed_loop.py): every `period_s` it is given the
    measured chassis state and answers the wheel speeds to hold until its next call, or None
    once it is done (at the goal, or out of time)."""

    period_s: float

    def __call__(self, t: float, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray | None:
        """t: s since the motion started; pose (x, y, theta) and velocity (vx, vy, wz), world
        frame; returns wheel speeds (4,) in WHEEL_ORDER, rad/s."""


@dataclass(frozen=True)
class Motion:
    """What a controller hands the pipeline: its schedule, the waypoints that show its motion,
    its own statistics (merged into its metrics), for the staircase the legs' payload and, for
    a controller with feedback, a factory of fresh FeedbackPolicy runs (None: open loop only,
    the schedule is all there is to drive)."""

    schedule: WheelSchedule
    waypoints: np.ndarray
    stats: dict = field(default_factory=dict)
    legs: tuple[dict, ...] | None = None
    feedback: Callable[[], FeedbackPolicy] | None = None


def downsample(rows: np.ndarray, count: int = MAX_ROWS) -> np.ndarray:
    """At most `count` rows spread evenly, the first and last always kept."""
    if len(rows) <= count:
        return rows
    return rows[np.unique(np.linspace(0, len(rows) - 1, count).round().astype(int))]


@dataclass(frozen=True)
class Rollout:
    """The pose at every interval boundary, from integrating the schedule."""

    positions: np.ndarray  # (M + 1, 2)
    headings: np.ndarray  # (M + 1,)
    world_velocities: np.ndarray  # (M, 2) at each interval's start


def twist_displacement(twist: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """(..., 2) displacement in the body frame at the start, after holding each body twist
    (..., 3) as (vx, vy, wz) for tau (...,) seconds: exact, the arc of a constant twist."""
    vx, vy, wz = np.moveaxis(np.asarray(twist, dtype=float), -1, 0)
    tau = np.asarray(tau, dtype=float)
    turn = wz * tau
    straight = np.abs(turn) < 1e-12
    safe = np.where(straight, 1.0, wz)
    sin_w = np.where(straight, tau, np.sin(turn) / safe)
    cos_w = np.where(straight, 0.0, (1.0 - np.cos(turn)) / safe)
    return np.stack([sin_w * vx - cos_w * vy, cos_w * vx + sin_w * vy], axis=-1)


def rollout(schedule: WheelSchedule, robot: Robot) -> Rollout:
    """Integrate exactly: within an interval the body twist is constant."""
    body = kinematics.forward(robot, schedule.speeds)
    dt = schedule.durations
    moves = twist_displacement(body, dt)
    positions = [np.array(schedule.start, dtype=float)]
    headings = [float(schedule.heading)]
    velocities = []
    for (vx, vy, wz), step, local in zip(body, dt, moves, strict=True):
        theta = headings[-1]
        rot = kinematics.rotation(theta)
        velocities.append(rot @ np.array([vx, vy]))
        positions.append(positions[-1] + rot @ local)
        headings.append(theta + wz * step)
    return Rollout(
        positions=np.array(positions),
        headings=np.array(headings),
        world_velocities=np.array(velocities).reshape(-1, 2),
    )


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

    def payload(self) -> dict:
        clearance = self.min_clearance_m
        return {
            "duration_s": self.duration_s,
            "distance_m": self.distance_m,
            "end_point": list(self.end_point),
            "max_deviation_m": self.max_deviation_m,
            "wheel_rotation_rad": self.wheel_rotation_rad,
            "direction_changes": self.direction_changes,
            "peak_wheel_speed": self.peak_wheel_speed,
            "peak_wheel_accel": self.peak_wheel_accel,
            "wheel_reversals": self.wheel_reversals,
            "min_clearance_m": None if clearance is None or not np.isfinite(clearance)
            else clearance,  # None also when there are no obstacles
            "keeps_clearance": self.keeps_clearance,
            "time_ratio": self.time_ratio,
        }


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
            least_time_s: float | None = None) -> ScheduleMetrics:
    """The metrics every controller is compared on, from the schedule alone.

    With the heading held every interval is a straight move of the body, so the clearance along
    the motion is exact: the world's configuration-space distance of each move between
    consecutive interval boundaries.
    """
    roll = rollout(schedule, robot)
    steps = np.linalg.norm(np.diff(roll.positions, axis=0), axis=1)
    clearance = keeps = None
    # The world's pieces are for the held heading: a turning motion's clearance is its
    # controller's to state (planners/optimal.py bounds it), not measured here.
    if world is not None and np.max(np.abs(roll.headings - world.heading)) <= 1e-9:
        clearance = float(np.min(world.segments_clearance(roll.positions[:-1],
                                                          roll.positions[1:])))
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
    )
