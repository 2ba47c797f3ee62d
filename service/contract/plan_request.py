"""Request bodies of POST /v1/plans (contract: ../shared/API.md; answers: answers.py).

The controllers' names and sections come from service/controllers/registry.py.

Every limit that protects the service lives here, so a request the service cannot serve is
refused before any work starts, naming the offending field.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from planners.errors import MecaplanError
from planners.paths import global_path
from planners.paths.global_path import ALGORITHMS, DEFAULT_ITERATIONS, TIMED_IN_CPP
from service.controllers.registry import REGISTRY
from service.controllers.wire import COORDINATE_LIMIT_M, STRICT, Strict
from service.formats.factsheet import robot_from_factsheet, source_field

MAX_OBSTACLES = 1000
MAX_POLYGON_POINTS = 1000
MAX_ITERATIONS = 1_000_000

Coordinate = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-COORDINATE_LIMIT_M,
                                    le=COORDINATE_LIMIT_M)]
Length = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=COORDINATE_LIMIT_M)]
# JSON has no tuples: a point is an array of two numbers, each still strict.
Point = Annotated[tuple[Coordinate, Coordinate], Field(strict=False)]
class Pose(Strict):
    x: Coordinate
    y: Coordinate
    theta: Annotated[float, Field(allow_inf_nan=False, ge=-10.0, le=10.0)] = 0.0


class Position(Strict):
    x: Coordinate
    y: Coordinate
    theta: Annotated[float | None, Field(allow_inf_nan=False, ge=-10.0, le=10.0, description=(
        "rad: the final heading of a free-heading optimal motion; default the start heading"
    ))] = None


class SlipIn(Strict):
    kind: Literal["slip"]
    friction_scale: Annotated[float, Field(allow_inf_nan=False, ge=0.05, le=1.0, description=(
        "0.05-1: the sliding friction of the rollers and the floor is scaled by this (both: "
        "MuJoCo takes the larger friction of two geoms in contact); 1 is the nominal grip"))]


class PayloadIn(Strict):
    kind: Literal["payload"]
    mass_kg: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=40.0, description=(
        "kg, 0-40: carried on the chassis (20 kg itself), the drive calibrated without it"))]


class PushIn(Strict):
    kind: Literal["push"]
    impulse_ns: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=100.0, description=(
        "N s, 0-100: the push's impulse on the chassis, spread evenly over duration_s"))]
    at_s: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=600.0, description=(
        "s, 0-600 after the motion starts; counted in the 10 ms reads of the run"))]
    direction_deg: Annotated[float, Field(allow_inf_nan=False, ge=-360.0, le=360.0, description=(
        "degrees from the robot's forward axis at that moment; 90 (default) pushes to its "
        "left"))] = 90.0
    duration_s: Annotated[float, Field(allow_inf_nan=False, ge=0.01, le=1.0, description=(
        "s, 0.01-1: how long the force acts, in 10 ms"))] = 0.1


class WheelNoiseIn(Strict):
    kind: Literal["wheel_noise"]
    std_rad_s: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=5.0, description=(
        "rad/s, 0-5: standard deviation of each wheel's speed error, added to its command "
        "while the drive is commanded to move (at rest it holds still)"))]
    seed: Annotated[int, Field(ge=0, le=2**31 - 1, description=(
        "the errors' seed: the same seed, the same errors"))] = 1
    hold_s: Annotated[float, Field(allow_inf_nan=False, ge=0.01, le=1.0, description=(
        "s, 0.01-1: a new error is drawn this often"))] = 0.05


DisturbanceIn = Annotated[SlipIn | PayloadIn | PushIn | WheelNoiseIn,
                          Field(discriminator="kind")]


class ValidationIn(Strict):
    mode: Literal["open_loop", "closed_loop"] | None = Field(None, description=(
        "open_loop: the wheel schedule replayed; closed_loop: the controller's feedback runs "
        "on the simulated chassis state (only mpc has one: asking it of another controller is "
        "422 naming validation.mode); default each controller's own, closed_loop for mpc"))
    disturbance: DisturbanceIn | None = Field(None, description=(
        "one disturbance of the simulated run, by kind: slip, payload, push or wheel_noise"))


class CircleIn(Strict):
    type: Literal["circle"]
    center: Point
    radius: Length = 0.0


class PolygonIn(Strict):
    type: Literal["polygon"]
    points: Annotated[list[Point], Field(min_length=3, max_length=MAX_POLYGON_POINTS)]


class RectangleIn(Strict):
    type: Literal["rectangle"]
    min: Point
    max: Point


Obstacle = Annotated[CircleIn | PolygonIn | RectangleIn, Field(discriminator="type")]


class Bounds(Strict):
    min: Point
    max: Point


class BodyFootprintIn(Strict):
    type: Literal["body"]


class CircleFootprintIn(Strict):
    type: Literal["circle"]
    radius: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=100.0,
                                   description="metres; 0 is the paper's point robot")]


class PolygonFootprintIn(Strict):
    type: Literal["polygon"]
    points: Annotated[list[Point], Field(min_length=3, max_length=64, description=(
        "a simple polygon in the robot frame (x forward, y left), metres: planned as it is "
        "when convex, else split exactly into convex parts (never its hull)"))]
    source: Annotated[str | None, Field(max_length=200, description=(
        "where the polygon came from, echoed as the answer's footprint.source; a factsheet "
        "sets it (its envelopes2d set, or its length x width); default \"request\""))] = None


FootprintIn = Annotated[BodyFootprintIn | CircleFootprintIn | PolygonFootprintIn,
                        Field(discriminator="type")]


class RobotIn(Strict):
    """Physically meaningful ranges: a 0.1 mm wheel or a wheel that needs hours to spin up is not
    a robot, and their schedules would occupy a worker for minutes (issue 9)."""

    wheel_radius: Annotated[float, Field(allow_inf_nan=False, ge=0.01, le=1.0,
                                         description="m, 0.01-1")] = 0.05
    half_length: Annotated[float, Field(allow_inf_nan=False, ge=0.05, le=5.0,
                                        description="m, 0.05-5: half the wheelbase")] = 0.235
    half_width: Annotated[float, Field(allow_inf_nan=False, ge=0.05, le=5.0,
                                       description="m, 0.05-5: half the track")] = 0.15
    footprint: FootprintIn | None = Field(None, description=(
        "the outline kept clear of obstacles; default {\"type\": \"body\"}: the chassis with "
        "its wheels, as simulated"))
    footprint_radius: Annotated[float | None, Field(allow_inf_nan=False, ge=0.0, le=5.0,
                                                    description=(
        "m, 0-5: shorthand for {\"type\": \"circle\", \"radius\": R}; 0 is the paper's point "
        "robot; not together with footprint"))] = None
    max_wheel_speed: Annotated[float, Field(allow_inf_nan=False, ge=0.5, le=200.0,
                                            description="rad/s, 0.5-200")] = 16.0
    max_wheel_accel: Annotated[float, Field(allow_inf_nan=False, ge=0.1, le=1000.0,
                                            description="rad/s^2, 0.1-1000")] = 30.0
    factsheet: dict[str, Any] | None = Field(None, exclude=True, description=(
        "a VDA 5050 2.1 factsheet (factsheet.schema) instead of the fields above, alone: "
        "OMNI with four MECANUM wheels at the corners of a rectangle; the wheels give "
        "wheel_radius, half_length and half_width, physicalParameters speedMax / r "
        "max_wheel_speed, min(accelerationMax, decelerationMax) / r max_wheel_accel, and "
        "agvGeometry.envelopes2d the outline (see envelope_set), else length x width when "
        "larger than the body. 422 INVALID_FACTSHEET or UNSUPPORTED_KINEMATICS naming the "
        "factsheet field otherwise"))
    envelope_set: Annotated[str | None, Field(max_length=200, exclude=True, description=(
        "with factsheet only: the agvGeometry.envelopes2d set that is the outline; default "
        "the set covering all the others, else the union of all sets"))] = None

    @model_validator(mode="before")
    @classmethod
    def _from_factsheet(cls, data: Any) -> Any:
        """A factsheet becomes the explicit fields here, so that everything after validation
        (limits, the work budget, the stored request) sees one kind of robot."""
        if not isinstance(data, dict) or data.get("factsheet") is None:
            return data
        others = sorted(set(data) - {"factsheet", "envelope_set"})
        if others:
            raise _robot_error("INVALID_FACTSHEET", f"a factsheet stands alone; also given: "
                               f"{', '.join(others)}", others[0], data)
        factsheet, chosen = data["factsheet"], data.get("envelope_set")
        if chosen is not None and not isinstance(chosen, str):
            raise _robot_error("INVALID_FACTSHEET", f"envelope_set must be a set's name, got "
                               f"{chosen!r}", "envelope_set", data)
        try:
            # the robot's own ranges, named by their source: the wheels, then the outline
            robot = robot_from_factsheet(factsheet, cls.model_validate, chosen)
            cls.model_validate(robot)
        except MecaplanError as error:  # the Robot's own checks name its fields: map them
            field = error.field or "factsheet"
            if not field.startswith("factsheet"):
                field = source_field(factsheet, field)
            raise _robot_error(error.code, error.detail, field, data) from None
        except ValidationError as error:
            first = error.errors()[0]
            raise _robot_error("INVALID_FACTSHEET", f"gives {first['loc'][0]} "
                               f"{first['input']!r}: {first['msg']}",
                               source_field(factsheet, str(first["loc"][0])), data) from None
        return robot


def _robot_error(code: str, message: str, field: str, data: Any) -> ValidationError:
    """A validation error at `field` (dotted, within the robot) whose type is the problem
    code, which the app's handler answers with (service/app.py create_app)."""
    return ValidationError.from_exception_data("RobotIn", [InitErrorDetails(
        type=PydanticCustomError(code, "{message}", {"message": message}),
        loc=tuple(field.split(".")), input=data)])


class PlannerIn(Strict):
    algorithm: Literal["auto", *ALGORITHMS] = "auto"
    iterations: Annotated[int | None, Field(ge=1, le=MAX_ITERATIONS, description=(
        "What stops the planner: termination checks (about one per sampling iteration), so the "
        "same request gives the same path under any load. Default per algorithm: "
        + ", ".join(f"{k} {v}" for k, v in DEFAULT_ITERATIONS.items() if k not in TIMED_IN_CPP)
        + " (auto: searches of its exact tangent graph). prmstar is the one exception: "
        "OMPL runs it on its own timer in a second thread, for "
        + ", ".join(f"{v:g} s" for v in TIMED_IN_CPP.values())
        + ", so its path depends on machine speed and it ignores this field. Large budgets may "
        "be refused as WORK_TOO_LARGE."))] = None
    time_limit: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10.0, description=(
        "s, at most 10: a deadline for planning, not a stopping rule; a request still planning "
        "when it passes fails with 504 TIMEOUT, never with another path."))] = (
        global_path.DEFAULT_TIME_LIMIT_S)
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 1


MAP_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"
MapId = Annotated[str, Field(pattern=MAP_ID_PATTERN, description=(
    "1-128 characters: letters, digits, '.', '_', '-', not starting with a punctuation mark"))]


class MapRef(Strict):
    id: MapId
    version: Annotated[int | None, Field(ge=1, le=2**31 - 1, description=(
        "the stored version (PUT /v1/maps/{id} answers it); default the latest"))] = None


def _unique(names: list[str]) -> list[str]:
    if len(set(names)) != len(names):
        raise ValueError("each controller may be named once")
    return names


class PlanRequestBase(Strict):
    """The fields of a plan request that no controller owns."""

    start: Pose
    goal: Position
    obstacles: Annotated[list[Obstacle], Field(max_length=MAX_OBSTACLES)] = []
    map: MapRef | None = Field(None, description=(
        "a stored map (PUT /v1/maps/{id}) whose obstacles lie under `obstacles`; the answer's "
        "`map` names the version used. Default bounds: a grid map's extent"))
    bounds: Bounds | None = None
    clearance: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=100.0)] = 0.25
    execution_margin: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0, description=(
        "metres the path and the staircase keep beyond the clearance, for the drift of a robot "
        "driving its schedule open loop (the simulated one drifts up to about 1.4 cm over "
        "15 m); metrics and validation still check the clearance itself"))] = 0.02
    robot: RobotIn = RobotIn()
    planner: PlannerIn = PlannerIn()
    validate_: bool = Field(True, alias="validate")
    validation: ValidationIn = Field(ValidationIn(), description=(
        "how the MuJoCo validation runs; ignored when validate is false"))

    model_config = STRICT | ConfigDict(populate_by_name=True)


PLAN_REQUEST_DOC = (  # its line breaks are the published schema's description
    "A plan request. Beyond each field's own limits: decomposition.wheel_speed may not exceed\n"
    "robot.max_wheel_speed, bounds.min is below bounds.max on both axes, and a JSON object\n"
    "may not repeat a key.")


def _plan_request() -> type[PlanRequestBase]:
    """PlanRequest: the fields above, `controllers` naming the registry's, and each
    registered controller's own section under its key."""
    names = REGISTRY.names()
    sections = {}
    for plugin in REGISTRY:
        options = plugin.options(REGISTRY)
        if options is not None:
            sections[plugin.section] = (options, options())
    controllers = Annotated[
        list[Literal[names]], Field(min_length=1, max_length=len(names),
                                    json_schema_extra={"uniqueItems": True},
                                    description="each controller at most once; default "
                                                "the three of v1, optimal on request"),
        AfterValidator(_unique)]
    return create_model(
        "PlanRequest", __base__=PlanRequestBase, __module__=__name__,
        __doc__=PLAN_REQUEST_DOC, controllers=(controllers, list(REGISTRY.defaults())), **sections)


PlanRequest = _plan_request()


def cross_field_errors(request: PlanRequest) -> list[dict]:
    """Limits that tie two fields together, in the shape of the per-field errors."""
    errors = [error for plugin in REGISTRY for error in plugin.cross_field_errors(request)]
    if request.robot.footprint is not None and request.robot.footprint_radius is not None:
        errors.append({"field": "robot.footprint_radius",
                       "message": "give footprint or footprint_radius, not both"})
    if request.robot.envelope_set is not None:  # a factsheet's is consumed with it
        errors.append({"field": "robot.envelope_set",
                       "message": "envelope_set chooses among a factsheet's envelopes: give "
                                  "it with robot.factsheet"})
    if request.bounds is not None and not all(
            lo < hi for lo, hi in zip(request.bounds.min, request.bounds.max, strict=True)):
        errors.append({"field": "bounds", "message": "min must be below max on both axes"})
    return errors


PLAN_EXAMPLE = {
    "start": {"x": 0.0, "y": 0.0, "theta": 0.0},
    "goal": {"x": 1.5, "y": -0.5},
    "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
    "clearance": 0.25,
}
