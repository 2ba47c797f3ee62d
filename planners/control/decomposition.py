"""The paper's triangle decomposition (Akansie et al. 2023, section 2.2 and Algorithm 1), and the
choice of the staircase that keeps the clearance on each leg.

Each straight leg of length d at angle beta is split into n equal steps of length a = d/n; each
step is driven as a pure x move of c = a cos(beta) and a pure y move of b = a sin(beta), both at
the one constant wheel speed s. b and c are signed, so every quadrant works.
The paper's eq. (9) divides where it should multiply; we use Algorithm 1's (correct) form,
see docs/paper-errata.md. The moves are along the robot's own axes (that is what a wheel PID
at constant speed can do), so with a heading other than 0 the staircase is turned with it.

The paper drives every step x first, so every corner lies on one side of the leg, up to
d |sin 2 beta| / (2n) off it: on a path that hugs an obstacle it cuts into the clearance.
Driving a step y first puts its corner on the other side. With `segments="auto"` each leg gets
the fewest steps, and each step the order, for which every move keeps the World's clearance
(checked exactly, `World.segments_clear`). A convex obstacle that does not cross a leg enters at
most one side of any step (a chord between its two sides would cross the leg), so the order per
step handles an obstacle on one side at any n; a leg squeezed from both sides needs steps short
enough that no step has both obstacles inside it, so n grows until none has.

The paper switches wheel speeds instantly. A real robot cannot: with `ramped` (the default for
the service) each move starts and ends at rest within the robot's wheel acceleration limit
and cruises at s, the stops between steps that the staircase costs on real wheels.
`ramped=False` gives the paper's ideal schedule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from planners.control.base import Goal, Motion, WheelSchedule
from planners.errors import InvalidParameter, MecaplanError, require_finite_positive
from planners.geometry.polyline import Polyline, frozen_array
from planners.geometry.world import World
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.motion_profile import rest_to_rest

PURE_X = np.array([1.0, 0.0, 0.0])
PURE_Y = np.array([0.0, 1.0, 0.0])

MoveOrder = Literal["xy", "yx"]
X_FIRST: MoveOrder = "xy"  # the paper's order
Y_FIRST: MoveOrder = "yx"
# "auto" tries n one by one over this many values from its least n (the usual answer is among
# them), then doubles, then bisects between the last failure and the first success.
EXACT_SCAN = 8
MAX_STEPS_PER_LEG = 1000  # the work budget's default; the service passes its own


@dataclass(frozen=True)
class AkansieParameters:
    """The paper's A = (beta, s, n, d): angle in degrees, wheel speed rad/s, steps, length m."""

    beta_deg: float
    s: float
    n: int
    d: float

    def __post_init__(self) -> None:
        require_steps(self.n, "n")
        beta = self.beta_deg
        if isinstance(beta, bool) or not isinstance(beta, int | float) or not math.isfinite(beta):
            raise InvalidParameter(f"beta must be a finite angle, got {beta!r}", "beta")
        require_finite_positive(self.s, "s")
        require_finite_positive(self.d, "d")


def require_steps(value: object, field: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InvalidParameter(f"{field} must be an integer >= 1, got {value!r}", field)
    return int(value)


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
class StepPoints:
    """Where n steps of a leg start and end (bases, n + 1) and each step's corner when driven
    x first or y first (n each), world frame. Both the choice and the Staircase use these, so
    the corners that were checked are the corners that are driven."""

    step: Step
    bases: np.ndarray
    x_corners: np.ndarray
    y_corners: np.ndarray


def step_points(start: np.ndarray, end: np.ndarray, n: int, heading: float) -> StepPoints:
    rot = kinematics.rotation(heading)
    body = rot.T @ (end - start)
    step = step_of(body, n)
    bases = start + (np.arange(n + 1)[:, None] / n * body) @ rot.T
    bases[-1] = end
    x_corners = bases[:-1] + rot @ np.array([step.c, 0.0])
    y_corners = bases[:-1] + rot @ np.array([0.0, step.b])
    return StepPoints(step, bases, x_corners, y_corners)


def x_first(n: int) -> tuple[MoveOrder, ...]:
    return (X_FIRST,) * n


@dataclass(frozen=True)
class Staircase:
    """A decomposed leg: its parameters, its step, each step's move order and the corner points
    (world frame)."""

    start: np.ndarray
    end: np.ndarray
    parameters: AkansieParameters
    step: Step  # in the robot's frame
    orders: tuple[MoveOrder, ...]  # per step
    corners: np.ndarray  # (K, 2), start first, end last
    heading: float = 0.0

    @classmethod
    def from_parameters(
        cls, params: AkansieParameters, start=(0.0, 0.0), heading: float = 0.0,
        orders: tuple[MoveOrder, ...] | None = None,
    ) -> Staircase:
        """Algorithm 1 from (beta, s, n, d); beta is relative to the robot's x axis."""
        beta = math.radians(params.beta_deg)
        body = params.d * np.array([math.cos(beta), math.sin(beta)])
        start = np.asarray(start, dtype=float)
        end = start + kinematics.rotation(heading) @ body
        return cls._build(start, end, params, heading, orders)

    @classmethod
    def from_coordinates(
        cls, start, end, n: int, s: float, heading: float = 0.0,
        orders: tuple[MoveOrder, ...] | None = None,
    ) -> Staircase:
        """Algorithm 1 from coordinates: d and beta follow from start and end."""
        start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        body = kinematics.rotation(-heading) @ (end - start)
        d = float(np.linalg.norm(body))
        if not math.isfinite(d) or d <= 0.0:
            raise InvalidParameter("start and end must be distinct finite points", "d")
        return cls._build(start, end, AkansieParameters(beta_deg(body), s, n, d), heading, orders)

    @classmethod
    def _build(cls, start, end, params: AkansieParameters, heading: float,
               orders: tuple[MoveOrder, ...] | None) -> Staircase:
        n = params.n
        orders = x_first(n) if orders is None else tuple(orders)
        if len(orders) != n or not set(orders) <= {X_FIRST, Y_FIRST}:
            raise InvalidParameter(f"orders must be {n} of 'xy' or 'yx', got {orders!r}",
                                   "orders")
        points = step_points(start, end, n, heading)
        if points.step.b == 0.0 or points.step.c == 0.0:  # one move per step: no corner
            corners = points.bases
        else:
            y_first = np.array([o == Y_FIRST for o in orders])[:, None]
            chosen = np.where(y_first, points.y_corners, points.x_corners)
            corners = np.empty((2 * n + 1, 2))
            corners[0], corners[1::2], corners[2::2] = start, chosen, points.bases[1:]
        return cls(frozen_array(start), frozen_array(end), params, points.step, orders,
                   frozen_array(corners), heading)

    def schedule(self, robot: Robot, ramped: bool = False) -> WheelSchedule:
        """Per step a move of |c| along x and one of |b| along y at wheel speed s, in the
        step's order.

        Ideal: one interval of |c|/(r s) and one of |b|/(r s) seconds. Ramped: each move is a
        rest-to-rest profile within max_wheel_accel, cruising at s.
        """
        s = self.parameters.s
        if s > robot.max_wheel_speed:
            raise InvalidParameter(
                f"s = {s} rad/s exceeds the robot's max_wheel_speed {robot.max_wheel_speed}", "s"
            )
        r = robot.wheel_radius
        moves = {}  # axis letter -> (durations, wheel speeds) of one move
        for letter, length, axis in (("x", self.step.c, PURE_X), ("y", self.step.b, PURE_Y)):
            if length == 0.0:
                continue
            wheels = kinematics.inverse(robot, math.copysign(1.0, length) * axis)  # per m/s
            if ramped:
                times, body = rest_to_rest(abs(length), r * s, r * robot.max_wheel_accel)
            else:
                times, body = np.array([abs(length) / (r * s)]), np.array([r * s])
            moves[letter] = (times, np.outer(body, wheels))
        steps = {order: [moves[letter] for letter in order if letter in moves]
                 for order in (X_FIRST, Y_FIRST)}
        pieces = [piece for order in self.orders for piece in steps[order]]
        durations = np.concatenate([times for times, _ in pieces])
        return WheelSchedule(
            times=np.concatenate([[0.0], np.cumsum(durations)]),
            speeds=np.concatenate([speeds for _, speeds in pieces]),
            start=self.start,
            heading=self.heading,
        )


def clear_staircase(start, end, s: float, world: World, least: int = 1,
                    most: int = MAX_STEPS_PER_LEG) -> Staircase | None:
    """The staircase of the leg start -> end with the fewest steps n in [least, most] whose
    every move keeps world.clearance and whose corners stay in the world's bounds; each step
    x first where that is clear, else y first. None if the search finds none.

    n is tried one by one for EXACT_SCAN values, then doubled, then bisected below the first
    success. The corners come closer to the leg as 1/n, but passing is not monotone in n (in a
    squeeze it depends on where the step ends fall), so beyond the scan n is the fewest the
    search met, not always the fewest there is; whatever n it has, the staircase was checked.
    """
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    lo, hi = np.asarray(world.bounds_min), np.asarray(world.bounds_max)

    def attempt(n: int) -> Staircase | None:
        p = step_points(start, end, n, world.heading)
        tails, heads = p.bases[:-1], p.bases[1:]
        clear = world.segments_clear(np.concatenate([tails, p.x_corners, tails, p.y_corners]),
                                     np.concatenate([p.x_corners, heads, p.y_corners, heads]))
        clear = clear.reshape(4, n)
        x_ok = clear[0] & clear[1] & np.all((p.x_corners >= lo) & (p.x_corners <= hi), axis=1)
        y_ok = clear[2] & clear[3] & np.all((p.y_corners >= lo) & (p.y_corners <= hi), axis=1)
        if not np.all(x_ok | y_ok):
            return None
        orders = tuple(X_FIRST if ok else Y_FIRST for ok in x_ok)
        return Staircase.from_coordinates(start, end, n, s, world.heading, orders)

    return _fewest(attempt, least, most)


def _fewest(attempt, least: int, most: int):
    """attempt(n) for the n of the search sequence: least, least + 1, ... (EXACT_SCAN values),
    then doubling, then bisection below the first success. The first success's result."""
    failed = least - 1
    for n in range(least, min(most, least + EXACT_SCAN - 1) + 1):
        if (found := attempt(n)) is not None:
            return found
        failed = n
    best = None
    while best is None and failed < most:
        n = min(2 * failed, most)
        if (best := attempt(n)) is None:
            failed = n
    if best is None:
        return None
    passed = best.parameters.n
    while passed - failed > 1:
        middle = (failed + passed) // 2
        if (found := attempt(middle)) is None:
            failed = middle
        else:
            best, passed = found, middle
    return best


@dataclass(frozen=True)
class DecompositionController:
    """The paper's method on every leg of a polyline, leg after leg, one continuous schedule.

    `segments`: the paper's n on every leg, each step x first (the paper's method, which may
    break the clearance; the pipeline measures it), or "auto", each leg's fewest steps and
    their orders that keep the World's clearance (`clear_staircase`). `max_step_m` caps the
    step in both modes (n >= ceil(d / max_step_m)); `max_steps_per_leg` is the work budget:
    a leg that needs more steps raises STAIRCASE_BLOCKED naming it.
    """

    segments: int | Literal["auto"] = "auto"
    wheel_speed: float = 10.0
    ramped: bool = True
    max_step_m: float | None = None
    max_steps_per_leg: int = MAX_STEPS_PER_LEG
    name = "decomposition"

    def __post_init__(self) -> None:
        require_steps(self.max_steps_per_leg, "max_steps_per_leg")
        if self.segments != "auto":
            if require_steps(self.segments, "n") > self.max_steps_per_leg:
                raise InvalidParameter(f"n = {self.segments} exceeds the work budget of "
                                       f"{self.max_steps_per_leg} steps per leg", "n")
        if self.max_step_m is not None:
            require_finite_positive(self.max_step_m, "max_step_m")

    def staircases(self, path: Polyline, heading: float = 0.0,
                   world: World | None = None) -> tuple[Staircase, ...]:
        """Each leg's staircase, chosen once: the schedule, the corners and the legs' payload
        all come from these."""
        if self.segments == "auto" and world is None:
            raise InvalidParameter("segments='auto' chooses each staircase against the world; "
                                   "none was given", "n")
        if world is not None and not math.isclose(world.heading, heading, abs_tol=1e-12):
            raise InvalidParameter(f"heading {heading} differs from the world's "
                                   f"{world.heading}, whose body the clearance is for", "heading")
        stairs = []
        for index, (a, b) in enumerate(path.legs):
            least = least_steps(float(np.linalg.norm(b - a)), self.max_step_m)
            if self.segments != "auto":
                least = max(least, self.segments)
            if least > self.max_steps_per_leg:
                raise blocked(index, f"max_step_m = {self.max_step_m} needs {least} steps, over "
                                     f"the budget of {self.max_steps_per_leg}")
            if self.segments == "auto":
                stair = clear_staircase(a, b, self.wheel_speed, world, least,
                                        self.max_steps_per_leg)
                if stair is None:
                    raise blocked(index, f"no staircase the search tried ({least} to "
                                         f"{self.max_steps_per_leg} steps) keeps the clearance "
                                         f"{world.clearance} m")
            else:
                stair = Staircase.from_coordinates(a, b, least, self.wheel_speed, heading)
            stairs.append(stair)
        return tuple(stairs)

    def schedule_of(self, stairs: tuple[Staircase, ...], robot: Robot) -> WheelSchedule:
        return WheelSchedule.concatenate([stair.schedule(robot, self.ramped) for stair in stairs])

    def motion(self, path: Polyline, robot: Robot, world: World,
               goal: Goal | None = None) -> Motion:
        """The controller protocol: the staircases chosen once give the schedule, the corners
        and the legs (the Staircases themselves)."""
        stairs = self.staircases(path, world.heading, world)
        return Motion(self.schedule_of(stairs, robot), corners_of(stairs), legs=tuple(stairs))

    def schedule(self, path: Polyline, robot: Robot, heading: float = 0.0,
                 world: World | None = None) -> WheelSchedule:
        return self.schedule_of(self.staircases(path, heading, world), robot)

    def waypoints(self, path: Polyline, heading: float = 0.0,
                  world: World | None = None) -> np.ndarray:
        return corners_of(self.staircases(path, heading, world))


def least_steps(length: float, max_step_m: float | None) -> int:
    """The fewest steps of a leg of `length` whose step is at most `max_step_m` (None: 1)."""
    if max_step_m is None:
        return 1
    return max(1, math.ceil(length / max_step_m * (1 - 1e-12)))  # d/n may exceed it by 1 ulp


def blocked(index: int, why: str) -> MecaplanError:
    return MecaplanError(f"leg {index}: {why}", field=f"legs.{index}", code="STAIRCASE_BLOCKED")


def corners_of(stairs: tuple[Staircase, ...]) -> np.ndarray:
    """The staircase corners of the whole path, without repeated leg ends."""
    return np.concatenate([stairs[0].corners[:1]] + [s.corners[1:] for s in stairs])
