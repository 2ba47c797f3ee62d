"""What a controller is and hands on: the Controller protocol, Motion, WheelSchedule.

A WheelSchedule is all the simulator sees of a controller; a Motion is what a controller hands
the pipeline (its schedule, the waypoints that show it, its own statistics and, for a
controller with feedback, a factory of FeedbackPolicy runs). The metrics every controller
shares are planners/control/metrics.py's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from planners.geometry.polyline import Polyline, frozen_array
from planners.geometry.world import World
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.kinematics import WHEEL_ORDER

MAX_ROWS = 300  # trajectories and rollouts in answers are downsampled to this many rows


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


class FeedbackPolicy(Protocol):
    """A controller run in closed loop (sim/closed_loop.py): every `period_s` it is given the
    measured chassis state and answers the wheel speeds to hold until its next call, or None
    once it is done (at the goal, or out of time)."""

    period_s: float

    def __call__(self, t: float, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray | None:
        """t: s since the motion started; pose (x, y, theta) and velocity (vx, vy, wz), world
        frame; returns wheel speeds (4,) in WHEEL_ORDER, rad/s."""


@dataclass(frozen=True)
class Goal:
    """Where a motion ends: the position, and the heading when one is asked for (None: the
    controller's own rule, the start heading for every controller today)."""

    x: float
    y: float
    theta: float | None = None


@dataclass(frozen=True)
class SolveNote:
    """What a controller's solve reports when another controller tracks its motion (the MPC
    tracking optimal's): whether it fell back, why, and the duration it reached."""

    fallback: bool
    reason: str | None
    duration_s: float


@dataclass(frozen=True)
class Motion:
    """What a controller hands the pipeline: its schedule, the waypoints that show its motion,
    its own statistics (a value its service plugin renders), the staircases for the
    decomposition and, for a controller with feedback, a factory of fresh FeedbackPolicy runs
    (None: open loop only, the schedule is all there is to drive). A controller whose motion
    turns states its clearance (`stated_clearance`: a lower bound in m, and whether it keeps
    the clearance of the World it was given): the metrics measure it exactly only at a held
    heading. `note` is what it tells a controller that tracks it."""

    schedule: WheelSchedule
    waypoints: np.ndarray
    stats: object | None = None
    legs: tuple | None = None
    feedback: Callable[[], FeedbackPolicy] | None = None
    stated_clearance: tuple[float, bool] | None = None
    note: SolveNote | None = None


class Controller(Protocol):
    """A controller, in the manner of nav2_core::Controller: a small interface, built by name
    (service/controllers/registry.py). From the planned polyline, the robot, the World (which
    answers for any heading: World.at_heading) and the goal, it makes a Motion."""

    name: str

    def motion(self, path: Polyline, robot: Robot, world: World,
               goal: Goal | None = None) -> Motion:
        """The controller's motion along `path`, starting at world.heading."""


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
    """Integrate exactly: within an interval the body twist is constant. All intervals at
    once, summed in order (accumulate), as a loop over them would."""
    body = kinematics.forward(robot, schedule.speeds)
    dt = schedule.durations
    moves = twist_displacement(body, dt)
    headings = np.add.accumulate(np.r_[float(schedule.heading), body[:, 2] * dt])
    c, s = np.cos(headings[:-1]), np.sin(headings[:-1])
    turn = np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=1)
    steps = (turn @ moves[:, :, None])[:, :, 0]
    return Rollout(
        positions=np.add.accumulate(np.vstack([np.asarray(schedule.start, float)[None], steps])),
        headings=headings,
        world_velocities=(turn @ body[:, :2, None])[:, :, 0].reshape(-1, 2),
    )


