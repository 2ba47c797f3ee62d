"""The robot: a four-mecanum-wheel base, and the outline of its body.

The body is the geometry `sim/model.py` builds: the chassis box and, per wheel, the envelope
of its sphere rollers over a turn (a segment along x grown by the roller radius). Its outline
is not convex, so it is kept as the union of these five parts, not as their hull (the hull
would add up to 4.5 cm beside the chassis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planners.errors import InvalidParameter, require_finite_positive
from planners.geometry.footprint import Footprint, Part

# The wheel geometry sim/model.py builds (it imports these): sphere rollers on a ring.
ROLLERS = 16  # 12 reached 48x real time but up to 0.66 degrees off at 45; 16: 38x, 0.37
ROLLER_FRACTION = 0.5  # roller sphere radius / wheel radius; centres at the same distance
CHASSIS_SIDE_INSET_M = 0.02  # the chassis box is this much narrower than the wheel track


def roller_radius(robot: Robot) -> float:
    return ROLLER_FRACTION * robot.wheel_radius


def roller_ring(robot: Robot) -> float:
    """Distance of the roller centres from the axle.

    A roller touches the floor while its angle phi from the bottom is within half a pitch and
    the hub then rides at ring cos(phi) + rr; averaged over that window it is the wheel radius.
    """
    half_pitch = math.pi / ROLLERS
    return (robot.wheel_radius - roller_radius(robot)) / (math.sin(half_pitch) / half_pitch)


def chassis_half_width(robot: Robot) -> float:
    return max(robot.half_width - CHASSIS_SIDE_INSET_M, 0.01)


@dataclass(frozen=True)
class Robot:
    """A four-mecanum-wheel base; defaults sized like the KUKA youBot the paper simulates."""

    wheel_radius: float = 0.05
    half_length: float = 0.235
    half_width: float = 0.15
    max_wheel_speed: float = 16.0
    max_wheel_accel: float = 30.0
    footprint: Footprint | None = None  # None: the body itself (chassis and wheels)

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "half_length", "half_width", "max_wheel_speed",
                     "max_wheel_accel"):
            object.__setattr__(self, name, require_finite_positive(getattr(self, name), name))
        reach = roller_ring(self) + roller_radius(self)  # a wheel's rollers along x
        if reach >= self.half_length or roller_radius(self) >= self.half_width:
            raise InvalidParameter(
                f"wheel_radius {self.wheel_radius} m is too large for the base: each wheel's "
                f"rollers reach {reach:.4g} m fore and aft and {roller_radius(self):.4g} m to "
                f"the side of its axle, so the wheels at half_length {self.half_length} m and "
                f"half_width {self.half_width} m would overlap", "wheel_radius")

    @property
    def outline(self) -> Footprint:
        """What planning and every clearance check treat as the robot's extent."""
        return self.footprint if self.footprint is not None else body_outline(self)

    @property
    def k(self) -> float:
        """Lever arm of the wheels about the centre, half_length + half_width."""
        return self.half_length + self.half_width

    @property
    def max_speed(self) -> float:
        """Fastest straight-line body speed along x or y at the wheel cap (m/s)."""
        return self.wheel_radius * self.max_wheel_speed


def body_outline(robot: Robot) -> Footprint:
    """The chassis box and the four roller envelopes that sim/model.py builds."""
    lx, ly = robot.half_length, chassis_half_width(robot)
    parts = [Part(((-lx, -ly), (lx, -ly), (lx, ly), (-lx, ly)))]
    ring, rr = roller_ring(robot), roller_radius(robot)
    for sx in (1, -1):
        for sy in (1, -1):
            x, y = sx * robot.half_length, sy * robot.half_width
            parts.append(Part(((x - ring, y), (x + ring, y)), rr))
    return Footprint("body", tuple(parts), "body")
