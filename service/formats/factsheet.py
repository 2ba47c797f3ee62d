"""A mecaplan robot from a VDA 5050 2.1 factsheet, and the factsheet a Robot is described by.

Mapping (factsheet -> RobotIn):
- agvKinematic must be OMNI and the wheels four MECANUM wheels at (+-half_length,
  +-half_width) of one diameter, else UNSUPPORTED_KINEMATICS (or INVALID_FACTSHEET for a
  mecanum set that is not a rectangle).
- wheel_radius = diameter / 2.
- max_wheel_speed = speedMax / wheel_radius: under a per-wheel cap the body velocities form a
  diamond |vx| + |vy| <= r w_max whose vertex along x is the fastest straight speed, so speedMax
  is that vertex (Robot.max_speed).
- max_wheel_accel = min(accelerationMax, decelerationMax) / wheel_radius, the same vertex
  argument; the Robot has one cap for speeding up and slowing down, so the smaller one.
- physicalParameters length x width is the outline when it is larger than the body the wheels
  imply (a box around the reference point); when it is the body's own extent (to a millimetre)
  the exact body outline is kept. A box smaller than the body is refused.
"""

from __future__ import annotations

import math

import numpy as np

from planners.errors import MecaplanError
from planners.geometry.footprint import Footprint
from planners.robot.body import Robot, body_outline
from service.formats.vda5050_schema import VERSION, check

WHEELS = "factsheet.agvGeometry.wheelDefinitions"
PHYSICAL = "factsheet.physicalParameters"
SAME_EXTENT_M = 1e-3  # a declared length or width this close to the body's is the body
SYMMETRY_M = 1e-6  # how far the four wheels may sit from a rectangle about the centre
DIGITS = 12  # derived wheel limits are rounded to this many significant digits, so that
# speedMax 0.8 over radius 0.05 gives 16.0 and not 16.000000000000004


def _significant(value: float) -> float:
    return float(f"{value:.{DIGITS}g}")


def _invalid(detail: str, field: str) -> MecaplanError:
    return MecaplanError(detail, field, code="INVALID_FACTSHEET")


def _positive(section: dict, key: str, where: str) -> float:
    value = section.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value > 0):
        raise _invalid(f"{where}.{key} must be a positive number, got {value!r}",
                       f"{where}.{key}")
    return float(value)


def body_extent(footprint: Footprint) -> tuple[float, float]:
    """Length and width (m) of the outline's box about the reference point (twice the reach
    along each axis, so a box of that size centred on the robot holds the outline)."""
    xs, ys = [], []
    for part in footprint.parts:
        core = np.abs(np.asarray(part.core, dtype=float))
        xs.append(core[:, 0].max() + part.radius)
        ys.append(core[:, 1].max() + part.radius)
    return 2.0 * max(xs), 2.0 * max(ys)


def robot_from_factsheet(factsheet: dict, check_limits=None) -> dict:
    """A RobotIn-shaped dict; MecaplanError INVALID_FACTSHEET / UNSUPPORTED_KINEMATICS naming
    the field (as "factsheet.physicalParameters.speedMax") otherwise. `check_limits(robot)`,
    if given, sees the wheels and limits before the outline is derived from them (so a wheel
    out of the robot's range is named as such, not as the outline it would imply)."""
    check(factsheet, "factsheet", "INVALID_FACTSHEET", "factsheet")
    kinematic = factsheet["typeSpecification"]["agvKinematic"]
    if kinematic != "OMNI":
        raise MecaplanError(f"a {kinematic} vehicle cannot drive the mecanum schedules; "
                            "mecaplan plans for OMNI mecanum bases",
                            "factsheet.typeSpecification.agvKinematic",
                            code="UNSUPPORTED_KINEMATICS")
    wheels = factsheet.get("agvGeometry", {}).get("wheelDefinitions")
    if not wheels:
        raise _invalid("the wheel definitions are needed for the wheel radius and track", WHEELS)
    if len(wheels) != 4 or any(w["type"] != "MECANUM" for w in wheels):
        kinds = [w["type"] for w in wheels]
        raise MecaplanError(f"mecaplan needs four MECANUM wheels, the factsheet has {kinds}",
                            WHEELS, code="UNSUPPORTED_KINEMATICS")
    diameters = {float(w["diameter"]) for w in wheels}
    if len(diameters) != 1 or not min(diameters) > 0:
        raise _invalid(f"the four wheels need one positive diameter, got {sorted(diameters)}",
                       f"{WHEELS}.diameter")
    radius = diameters.pop() / 2
    xy = np.array([[w["position"]["x"], w["position"]["y"]] for w in wheels], dtype=float)
    half_length, half_width = np.abs(xy).mean(axis=0)
    corners = {(int(np.sign(x)), int(np.sign(y))) for x, y in xy}
    if (corners != {(1, 1), (1, -1), (-1, 1), (-1, -1)}
            or np.max(np.abs(np.abs(xy) - (half_length, half_width))) > SYMMETRY_M):
        raise _invalid("the wheels must sit at the four corners (+-x, +-y) of a rectangle "
                       "centred on the reference point", f"{WHEELS}.position")
    physical = factsheet["physicalParameters"]
    speed = _positive(physical, "speedMax", PHYSICAL)
    accel = min(_positive(physical, "accelerationMax", PHYSICAL),
                _positive(physical, "decelerationMax", PHYSICAL))
    robot = {"wheel_radius": radius, "half_length": float(half_length),
             "half_width": float(half_width), "max_wheel_speed": _significant(speed / radius),
             "max_wheel_accel": _significant(accel / radius)}
    if check_limits is not None:
        check_limits(robot)
    length = _positive(physical, "length", PHYSICAL)
    width = _positive(physical, "width", PHYSICAL)
    body_length, body_width = body_extent(body_outline(Robot(**robot)))
    for name, declared, body in (("length", length, body_length), ("width", width, body_width)):
        if declared < body - SAME_EXTENT_M:
            raise _invalid(f"{name} {declared} m is smaller than the body the wheels imply "
                           f"({body:.4f} m)", f"{PHYSICAL}.{name}")
    if length > body_length + SAME_EXTENT_M or width > body_width + SAME_EXTENT_M:
        lx, ly = length / 2, width / 2
        robot["footprint"] = {"type": "polygon",
                              "points": [[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]]}
    return robot


def source_field(factsheet: dict, robot_field: str) -> str:
    """The factsheet field a RobotIn field was derived from, to name it when the derived
    value is out of the robot's range."""
    physical = factsheet.get("physicalParameters", {})
    slower = ("decelerationMax" if physical.get("decelerationMax", math.inf)
              < physical.get("accelerationMax", math.inf) else "accelerationMax")
    return {"wheel_radius": f"{WHEELS}.diameter", "half_length": f"{WHEELS}.position",
            "half_width": f"{WHEELS}.position", "max_wheel_speed": f"{PHYSICAL}.speedMax",
            "max_wheel_accel": f"{PHYSICAL}.{slower}"}.get(robot_field, f"{PHYSICAL}.length")


def factsheet_from_robot(robot: Robot, *, manufacturer: str = "mecaplan",
                         serial_number: str = "0", series_name: str = "mecanum") -> dict:
    """The smallest valid 2.1 factsheet that describes `robot` (its outline as the box of
    length x width); robot_from_factsheet reads it back to the same Robot for the body."""
    r = robot.wheel_radius
    length, width = body_extent(robot.outline)
    wheels = [{"type": "MECANUM", "isActiveDriven": True, "isActiveSteered": False,
               "position": {"x": sx * robot.half_length, "y": sy * robot.half_width,
                            "theta": 0.0},
               "diameter": 2 * r, "width": r} for sx in (1, -1) for sy in (1, -1)]
    return {
        "headerId": 0, "version": VERSION, "manufacturer": manufacturer,
        "serialNumber": serial_number,
        "typeSpecification": {"seriesName": series_name, "agvKinematic": "OMNI",
                              "agvClass": "CARRIER", "maxLoadMass": 0.0,
                              "localizationTypes": ["NATURAL"],
                              "navigationTypes": ["AUTONOMOUS"]},
        "physicalParameters": {"speedMin": 0.0, "speedMax": robot.max_speed,
                               "accelerationMax": r * robot.max_wheel_accel,
                               "decelerationMax": r * robot.max_wheel_accel,
                               "heightMax": 0.0, "width": width, "length": length},
        "protocolLimits": {"maxStringLens": {}, "maxArrayLens": {},
                           "timing": {"minOrderInterval": 0.0, "minStateInterval": 0.0}},
        "protocolFeatures": {"optionalParameters": [], "agvActions": []},
        "agvGeometry": {"wheelDefinitions": wheels},
        "loadSpecification": {},
    }
