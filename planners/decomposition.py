"""The paper's triangle decomposition (Akansie et al. 2023, section 2.2 and Algorithm 1).

Each straight leg of length d at angle beta is split into n equal steps of length a = d/n; each
step is driven as a pure x move of c = a cos(beta) and then a pure y move of b = a sin(beta),
both at the one constant wheel speed s. b and c are signed, so every quadrant works.
The paper's eq. (9) divides where it should multiply; we use Algorithm 1's (correct) form,
see docs/paper-errata.md. The moves are along the robot's own axes (that is what a wheel PID
at constant speed can do), so with a heading other than 0 the staircase is turned with it.

The paper switches wheel speeds instantly. A real robot cannot: with `ramped` (the default for
the service) each move starts and ends at rest within the robot's wheel acceleration limit
and cruises at s, the stops between steps that the staircase costs on real wheels.
`ramped=False` gives the paper's ideal schedule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners import kinematics
from planners.errors import InvalidParameter, require_finite_positive
from planners.kinematics import Robot
from planners.motion_profile import rest_to_rest
from planners.polyline import Polyline
from planners.schedule import WheelSchedule

PURE_X = np.array([1.0, 0.0, 0.0])
PURE_Y = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class AkansieParameters:
    """The paper's A = (beta, s, n, d): angle in degrees, wheel speed rad/s, steps, length m."""

    beta_deg: float
    s: float
    n: int
    d: float

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int | np.integer) or self.n < 1:
            raise InvalidParameter(f"n must be an integer >= 1, got {self.n!r}", "n")
        beta = self.beta_deg
        if isinstance(beta, bool) or not isinstance(beta, int | float) or not math.isfinite(beta):
            raise InvalidParameter(f"beta must be a finite angle, got {beta!r}", "beta")
        require_finite_positive(self.s, "s")
        require_finite_positive(self.d, "d")


@dataclass(frozen=True)
class Step:
    """One step of the staircase: a = sqrt(b^2 + c^2), c along x, b along y (signed)."""

    a: float
    b: float
    c: float


def step_of(displacement: np.ndarray, n: int) -> Step:
    """Split a displacement into n equal steps; components below 1e-12 of a snap to zero."""
    dx, dy = float(displacement[0]) / n, float(displacement[1]) / n
    a = math.hypot(dx, dy)
    tiny = 1e-12 * a
    return Step(a=a, b=0.0 if abs(dy) <= tiny else dy, c=0.0 if abs(dx) <= tiny else dx)


def beta_deg(displacement: np.ndarray) -> float:
    return math.degrees(math.atan2(float(displacement[1]), float(displacement[0])))


@dataclass(frozen=True)
class Staircase:
    """A decomposed leg: its parameters, its step and the corner points (world frame)."""

    start: np.ndarray
    end: np.ndarray
    parameters: AkansieParameters
    step: Step  # in the robot's frame
    corners: np.ndarray  # (K, 2), start first, end last
    heading: float = 0.0

    @classmethod
    def from_parameters(
        cls, params: AkansieParameters, start=(0.0, 0.0), heading: float = 0.0
    ) -> Staircase:
        """Algorithm 1 from (beta, s, n, d); beta is relative to the robot's x axis."""
        beta = math.radians(params.beta_deg)
        body = params.d * np.array([math.cos(beta), math.sin(beta)])
        start = np.asarray(start, dtype=float)
        return cls._build(start, start + kinematics.rotation(heading) @ body, params, heading)

    @classmethod
    def from_coordinates(
        cls, start, end, n: int, s: float, heading: float = 0.0
    ) -> Staircase:
        """Algorithm 1 from coordinates: d and beta follow from start and end."""
        start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        body = kinematics.rotation(-heading) @ (end - start)
        d = float(np.linalg.norm(body))
        if not math.isfinite(d) or d <= 0.0:
            raise InvalidParameter("start and end must be distinct finite points", "d")
        return cls._build(start, end, AkansieParameters(beta_deg(body), s, n, d), heading)

    @classmethod
    def _build(cls, start, end, params: AkansieParameters, heading: float) -> Staircase:
        rot = kinematics.rotation(heading)
        body = rot.T @ (end - start)
        step = step_of(body, params.n)
        moves = [m for m in (np.array([step.c, 0.0]), np.array([0.0, step.b])) if np.any(m)]
        corners = [start]
        for i in range(params.n):
            base = start + rot @ (body * i / params.n)
            for partial in np.cumsum(moves, axis=0):
                corners.append(base + rot @ partial)
        corners[-1] = np.array(end, dtype=float)
        return cls(start, np.asarray(end, dtype=float), params, step, np.array(corners), heading)

    def schedule(self, robot: Robot, ramped: bool = False) -> WheelSchedule:
        """Per step an x move of |c| then a y move of |b| at wheel speed s.

        Ideal: one interval of |c|/(r s) and one of |b|/(r s) seconds. Ramped: each move is a
        rest-to-rest profile within max_wheel_accel, cruising at s.
        """
        s = self.parameters.s
        if s > robot.max_wheel_speed:
            raise InvalidParameter(
                f"s = {s} rad/s exceeds the robot's max_wheel_speed {robot.max_wheel_speed}", "s"
            )
        r = robot.wheel_radius
        durations, speeds = [], []
        for length, axis in ((self.step.c, PURE_X), (self.step.b, PURE_Y)):
            if length == 0.0:
                continue
            wheels = kinematics.inverse(robot, math.copysign(1.0, length) * axis)  # per m/s
            if ramped:
                times, body = rest_to_rest(abs(length), r * s, r * robot.max_wheel_accel)
            else:
                times, body = np.array([abs(length) / (r * s)]), np.array([r * s])
            durations.append(times)
            speeds.append(np.outer(body, wheels))
        durations = np.tile(np.concatenate(durations), self.parameters.n)
        return WheelSchedule(
            times=np.concatenate([[0.0], np.cumsum(durations)]),
            speeds=np.tile(np.concatenate(speeds), (self.parameters.n, 1)),
            start=self.start,
            heading=self.heading,
        )


@dataclass(frozen=True)
class DecompositionController:
    """The paper's method on every leg of a polyline, leg after leg, one continuous schedule."""

    segments: int = 5
    wheel_speed: float = 10.0
    ramped: bool = True
    name = "decomposition"

    def staircases(self, path: Polyline, heading: float = 0.0) -> list[Staircase]:
        return [
            Staircase.from_coordinates(a, b, self.segments, self.wheel_speed, heading)
            for a, b in path.legs
        ]

    def schedule(self, path: Polyline, robot: Robot, heading: float = 0.0) -> WheelSchedule:
        return WheelSchedule.concatenate(
            [stair.schedule(robot, self.ramped) for stair in self.staircases(path, heading)]
        )

    def waypoints(self, path: Polyline, heading: float = 0.0) -> np.ndarray:
        """The staircase corners of the whole path, without repeated leg ends."""
        stairs = self.staircases(path, heading)
        return np.concatenate([stairs[0].corners[:1]] + [s.corners[1:] for s in stairs])
