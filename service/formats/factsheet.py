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
- agvGeometry.envelopes2d, when given, is the outline (robot.envelope_set names the set; by
  default the set that covers all the others, else the union of all sets; the polygons of one
  set are united). A non-convex outline is split exactly into convex parts, never its hull; a
  hole in a union is filled (the robot is planned as covering it). It must cover the body the
  wheels imply, and its footprint's `source` names the set.
- else physicalParameters length x width is the outline when it is larger than the body the
  wheels imply (a box around the reference point); when it is the body's own extent (to a
  millimetre) the exact body outline is kept. A box smaller than the body is refused.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from planners.errors import MecaplanError
from planners.geometry.footprint import Footprint
from planners.robot.body import Robot, body_outline
from service.formats.vda5050_schema import VERSION, check

WHEELS = "factsheet.agvGeometry.wheelDefinitions"
ENVELOPES = "factsheet.agvGeometry.envelopes2d"
ENVELOPE_SET = "envelope_set"  # the RobotIn field that chooses the set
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


def robot_from_factsheet(factsheet: dict, check_limits=None,
                         envelope_set: str | None = None) -> dict:
    """A RobotIn-shaped dict; MecaplanError INVALID_FACTSHEET / UNSUPPORTED_KINEMATICS naming
    the field (as "factsheet.physicalParameters.speedMax") otherwise. `check_limits(robot)`,
    if given, sees the wheels and limits before the outline is derived from them (so a wheel
    out of the robot's range is named as such, not as the outline it would imply).
    `envelope_set` chooses the envelopes2d set that is the outline."""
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
    off = _wheel_off_the_rectangle(xy)
    if off is not None:
        raise _invalid(f"wheel {off} at ({xy[off][0]:g}, {xy[off][1]:g}) is off the rectangle "
                       "the others make: the wheels must sit at the four corners (+-x, +-y) "
                       "of a rectangle centred on the reference point", f"{WHEELS}.{off}.position")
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
    body = body_outline(Robot(**robot))
    body_length, body_width = body_extent(body)
    for name, declared, extent in (("length", length, body_length),
                                   ("width", width, body_width)):
        if declared < extent - SAME_EXTENT_M:
            raise _invalid(f"{name} {declared} m is smaller than the body the wheels imply "
                           f"({extent:.4f} m)", f"{PHYSICAL}.{name}")
    envelopes = factsheet.get("agvGeometry", {}).get("envelopes2d")
    if envelopes:
        robot["footprint"] = envelope_footprint(envelopes, envelope_set, body.shape())
    elif envelope_set is not None:
        raise _invalid("the factsheet has no agvGeometry.envelopes2d to choose from",
                       ENVELOPE_SET)
    elif length > body_length + SAME_EXTENT_M or width > body_width + SAME_EXTENT_M:
        lx, ly = length / 2, width / 2
        robot["footprint"] = {"type": "polygon",
                              "points": [[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]],
                              "source": f"{PHYSICAL} length x width"}
    return robot


def _wheel_off_the_rectangle(xy: np.ndarray) -> int | None:
    """The index of the wheel that is not at a corner of the rectangle the other three make
    (the one whose removal leaves the rest most regular), or None when all four are."""
    def spread(rows: np.ndarray) -> float:
        return float(np.max(np.abs(np.abs(rows) - np.abs(rows).mean(axis=0))))

    corners = [(int(np.sign(x)), int(np.sign(y))) for x, y in xy]
    if (set(corners) == {(1, 1), (1, -1), (-1, 1), (-1, -1)} and spread(xy) <= SYMMETRY_M):
        return None
    for i, corner in enumerate(corners):  # a wheel on an axis or in a taken corner
        if 0 in corner or corner in corners[:i]:
            return i
    return min(range(len(xy)), key=lambda i: spread(np.delete(xy, i, axis=0)))


def envelope_footprint(envelopes: list[dict], chosen: str | None,
                       body: shapely.Polygon) -> dict:
    """The RobotIn footprint of the envelopes2d (see the module docstring)."""
    sets: dict[str, list[shapely.Polygon]] = {}
    for i, envelope in enumerate(envelopes):
        ring = [(p["x"], p["y"]) for p in envelope["polygonPoints"]]
        polygon = shapely.Polygon(ring) if len(ring) >= 3 else shapely.Polygon()
        if polygon.is_empty or not polygon.is_valid or polygon.area <= 1e-12:
            raise _invalid("an envelope must be a simple polygon with an area (at least three "
                           "points, no self-crossing)", f"{ENVELOPES}.{i}.polygonPoints")
        sets.setdefault(envelope["set"], []).append(polygon)
    outlines = {name: shapely.union_all(polygons) for name, polygons in sets.items()}
    if chosen is not None:
        if chosen not in outlines:
            raise _invalid(f"no envelope set {chosen!r} in the factsheet (it has: "
                           f"{', '.join(map(repr, outlines))})", ENVELOPE_SET)
        outline, source = outlines[chosen], f"{ENVELOPES} set {chosen!r} (robot.envelope_set)"
    else:
        covering = [name for name, shape in outlines.items()
                    if all(shape.covers(other) for other in outlines.values())]
        if covering:
            outline = outlines[covering[0]]
            source = f"{ENVELOPES} set {covering[0]!r} (it covers the others)"
        else:
            outline = shapely.union_all(list(outlines.values()))
            source = f"{ENVELOPES} union of sets {', '.join(map(repr, outlines))}"
    if outline.geom_type != "Polygon":
        raise _invalid("the envelopes make no single outline (they do not overlap): choose "
                       "one set with robot.envelope_set", ENVELOPES)
    if not outline.buffer(SAME_EXTENT_M).covers(body):
        raise _invalid("the envelope does not cover the body the wheels imply (chassis and "
                       "wheels)", ENVELOPES)
    ring = shapely.Polygon(outline.exterior).normalize().simplify(0.0)
    return {"type": "polygon", "points": np.asarray(ring.exterior.coords[:-1]).tolist(),
            "source": source}


def source_field(factsheet: dict, robot_field: str) -> str:
    """The factsheet field a RobotIn field was derived from, to name it when the derived
    value is out of the robot's range."""
    physical = factsheet.get("physicalParameters", {})
    slower = ("decelerationMax" if physical.get("decelerationMax", math.inf)
              < physical.get("accelerationMax", math.inf) else "accelerationMax")
    outline = ENVELOPES if factsheet.get("agvGeometry", {}).get("envelopes2d") else (
        f"{PHYSICAL}.length")
    return {"wheel_radius": f"{WHEELS}.diameter", "half_length": f"{WHEELS}.position",
            "half_width": f"{WHEELS}.position", "max_wheel_speed": f"{PHYSICAL}.speedMax",
            "max_wheel_accel": f"{PHYSICAL}.{slower}",
            ENVELOPE_SET: ENVELOPE_SET}.get(robot_field, outline)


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
