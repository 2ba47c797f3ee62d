"""Every response body as a pydantic model, so the OpenAPI document types each answer.

The plan models describe exactly the dicts service/planning/render.py builds from the domain's
values (each controller's own metrics fields come from its plugin, service/controllers/);
tests/test_responses.py validates real answers against them, so a field returned but not
listed here fails a test. Adding a field is one line in its model. The service answers
JSONResponse itself (the models are not run on the way out: a 3 MB plan would cost the event
loop a validation, docs/benchmarks.md), except Problem (service/contract/problems.py).

Units: lengths in metres, angles in radians unless the name ends in `_deg`, times in
seconds, wheel speeds in rad/s, wheel accelerations in rad/s^2. World frame: x, y in the
plane of the request's coordinates; the robot frame: x forward, y left of the body.
Published schemas leave `additionalProperties` open: fields may be added within v1.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import create_model

from service.contract.plan_request import DisturbanceIn, Obstacle
from service.controllers.registry import REGISTRY
from service.controllers.wire import AnswerPoint, Body, described

_f = described
Point = AnswerPoint
ControllerName = Literal[REGISTRY.names()]
WheelName = Literal["front_left", "front_right", "rear_left", "rear_right"]


# errors, health ------------------------------------------------------------------------------

class FieldError(Body):
    field: str = _f("the offending request field, dotted (\"obstacles.3.radius\"; "
                    "\"query.format\" for a query parameter; \"body\" for the whole body)")
    message: str


class Problem(Body):
    """RFC 9457 problem details, with the stable code and the offending fields."""

    type: str = _f("urn:mecaplan:problem:CODE", default="about:blank")
    title: str = _f("the code's fixed title")
    status: int = _f("the HTTP status")
    detail: str = _f("what went wrong in this request")
    code: str = _f("stable; every code is listed in docs/integration.md")
    errors: list[FieldError] = []
    reason: Literal["disconnected", "budget"] | None = _f(
        "NO_VALID_PATH only: \"disconnected\" when start and goal are proven to lie in "
        "different components of the free space of the body held at the start's heading "
        "(more iterations cannot help; a passage only a turned body fits is not searched), "
        "\"budget\" when a search ran out", default=None)


class Health(Body):
    status: Literal["ok", "degraded"] = _f("degraded while a dead worker is being replaced")
    workers: int = _f("worker processes configured (--workers)")
    alive: int = _f("worker processes alive now")
    busy: int = _f("workers serving a request now")
    queued: int = _f("requests waiting for a worker")
    restarts: int = _f("workers replaced since start (crash, deadline, death while idle)")


class Ready(Body):
    status: Literal["ready"] = _f("a request sent now would be taken")


# the plan ------------------------------------------------------------------------------------

class FootprintPart(Body):
    core: list[Point] = _f("robot frame, m: 1 point, 2 segment ends or >= 3 vertices of a "
                           "convex polygon")
    radius: float = _f("m: the core grown by this")


class PlanFootprint(Body):
    """The outline kept clear of obstacles: the union of the parts (exact)."""

    type: Literal["body", "circle", "polygon"] = _f("as the request named it")
    source: str | None = _f("where the outline came from: \"body\" (the chassis and wheels), "
                            "\"request\" (robot.footprint), or the factsheet's field, e.g. "
                            "its agvGeometry.envelopes2d set and why that set (absent in "
                            "plans stored before issue 23)", default=None)
    reach_m: float = _f("m: the farthest point of the outline from the robot's centre")
    covers_body: bool | None = _f(
        "whether the outline holds the chassis and wheels (to 0.1 mm) that the MuJoCo "
        "validation drives: when false, validation may fail on clearance however well the plan "
        "keeps it (absent in plans stored before it existed)", default=None)
    outline: list[Point] = _f("robot frame, m: the union as one polygon, arcs as chords "
                              "(for drawing); empty for a point robot")
    parts: list[FootprintPart]


class PathBounds(Body):
    min: Point = _f("world frame, m: the lower corner of the planning box")
    max: Point = _f("world frame, m: the upper corner")


class MarginRelaxed(Body):
    at: Literal["start", "goal"] = _f("which end keeps the clearance but not the clearance plus "
                                      "the execution margin")
    length_m: float = _f("m: the stretch from that end to the first point of the path that "
                         "keeps the clearance plus the margin")
    min_clearance_m: float = _f("m: the least clearance on that stretch: never below the "
                                "end's own, never below the requested clearance")


class PlannedPath(Body):
    waypoints: list[Point] = _f("world frame, m: the polyline of the robot's centre, start "
                                "first, goal last")
    vertex_count: int = _f("len(waypoints)")
    length: float = _f("m")
    min_clearance: float | None = _f("m: least distance between the footprint and any "
                                     "obstacle along the polyline; null without obstacles")
    planner: str = _f("the planner that found it, e.g. \"bitstar\" or \"auto:tangent\"")
    planning_time_s: float = _f("s of wall time")
    margin_relaxed: list[MarginRelaxed] = _f(
        "where the path keeps less than the clearance plus execution_margin: only next to a "
        "start or goal that does not keep it (empty when the whole path keeps it)",
        default_factory=list)
    optimum_length_m: float | None = _f(
        "m: the exact shortest path's length (the geodesic along bitangents and arcs) where "
        "auto computed it, never above `length`; null for the named planners and auto's grid "
        "route", default=None)
    bounds: PathBounds


class RobotFrameStep(Body):
    beta_deg: float = _f("deg: the leg's direction in the robot frame")
    b: float = _f("m: a step's y part in the robot frame, signed")
    c: float = _f("m: a step's x part in the robot frame, signed")


class Leg(Body):
    """A straight piece of the path; with the decomposition, its staircase (the paper's
    a, b, c and n)."""

    start: Point = _f("world frame, m")
    end: Point = _f("world frame, m")
    length: float = _f("m: the paper's d")
    beta_deg: float = _f("deg: atan2(dy, dx) in world axes")
    segments: int | None = _f("the staircase's n on this leg; null without the decomposition")
    a: float | None = _f("m: one step's length, d / n")
    b: float | None = _f("m: one step's y part in world axes, signed")
    c: float | None = _f("m: one step's x part in world axes, signed")
    move_orders: list[Literal["xy", "yx"]] | None = _f(
        "per step: x move first (\"xy\", the paper's) or y first; decomposition only",
        default=None)
    robot_frame: RobotFrameStep | None = _f("beta, b and c in the robot frame the staircase "
                                            "runs in; decomposition only", default=None)


class WheelInterval(Body):
    t_start: float = _f("s from the start of the motion")
    t_end: float = _f("s; the next interval's t_start")
    wheel_speeds: tuple[float, float, float, float] = _f(
        "rad/s in wheel_order, held from t_start to t_end; positive rolls the robot forward")


class WheelSchedule(Body):
    wheel_order: list[WheelName]
    intervals: list[WheelInterval] = _f("consecutive, from 0 s; the robot is at rest before "
                                        "the first and after the last")


class TimeBoundRatio(Body):
    """The duration over obstacle-free lower bounds at the wheel limits (r w_max, r a_max): what
    the robot can do at all, not only along the planned path (docs/integration.md)."""

    held: float | None = _f("over the least rest-to-rest time across the body-frame L1 "
                            "displacement |dx| + |dy| (heading held: the wheel diamond)")
    free: float | None = _f("over the least rest-to-rest time across |dp| + k |dtheta| (a "
                            "turning relaxation, maybe not reachable; k = half_length + "
                            "half_width, dtheta the motion's own net turn, 0 at a held heading)")


class MetricsBase(Body):
    """Measured from the schedule alone (integrated through the forward kinematics), the same
    code for every controller; the controller-specific statistics at the end are absent for
    the other controllers."""

    duration_s: float = _f("s: the schedule's length")
    distance_m: float = _f("m travelled by the centre")
    end_point: Point = _f("world frame, m: where the schedule ends when driven exactly")
    max_deviation_m: float = _f("m: the largest distance from the planned polyline")
    wheel_rotation_rad: float = _f("rad: summed over the four wheels")
    direction_changes: int = _f("turns of the travel direction by more than 5 deg")
    peak_wheel_speed: float = _f("rad/s: the largest |speed| of any wheel")
    peak_wheel_accel: float = _f("rad/s^2: the largest speed change per time at an interval "
                                 "boundary, from rest and back to rest")
    wheel_reversals: int = _f("sign changes of the wheels' speeds, summed over the wheels")
    min_clearance_m: float | None = _f("m: least distance between the footprint and any "
                                       "obstacle along the motion; null without obstacles (or "
                                       "when the body turns and the controller states none)")
    keeps_clearance: bool | None = _f("min_clearance_m >= the requested clearance")
    time_ratio: float | None = _f("duration over the least time to follow the path exactly "
                                  "(direct's)")
    time_bound_ratio: TimeBoundRatio | None = _f(
        "duration over the robot's physical lower bounds, held heading and turning (each null "
        "where its bound is zero, which only a start at the goal gives, and a plan request "
        "refuses that); absent from plans stored before it existed",
        default=None)
    compute_time_s: float = _f("s of wall time the controller took")


# Each controller's own fields follow the shared ones, from its plugin (registry order).
Metrics = create_model(
    "Metrics", __base__=MetricsBase, __module__=__name__, __doc__=MetricsBase.__doc__,
    **{name: spec for plugin in REGISTRY for name, spec in plugin.metrics_fields(REGISTRY).items()})


class ValidationFailure(Body):
    criterion: Literal["stability", "contact", "clearance", "final_error", "yaw_drift",
                       "neighbourhood"] = _f("neighbourhood: on a world of more than 64 pieces "
                                             "only those near the path are simulated, and the "
                                             "run strayed beyond them")
    measured: float | None = _f("in unit; null for stability")
    threshold: float | None = _f("in unit; null for stability")
    unit: str | None = _f("\"m\", \"rad\" or \"contacts\"")
    text: str


class DriveCalibration(Body):
    gain: float = _f("travelled over commanded speed at high speed (dimensionless)")
    loss_m_s: float = _f("m/s lost at any speed")
    # Added after v1 (issue 22): optional, so that a plan stored before still answers as its
    # schema says (always given now).
    turn_gain: float | None = _f("turned over commanded turn rate at a fast turn "
                                 "(dimensionless)", default=None)
    turn_loss_rad_s: float | None = _f("rad/s of turn rate lost at any rate", default=None)
    # Added in session 37 (outsider probe: a fast robot's identity calibration said nothing).
    fitted: bool | None = _f(
        "false: the runs straight ahead fitted no calibration (a gain outside 0.9-1.1: a robot "
        "far from the sizes the model was tuned for, e.g. much faster), so the raw model is "
        "driven and gain 1, loss 0 are no measurement; its validation may fail by far",
        default=None)
    turn_fitted: bool | None = _f("false: the turns in place fitted none, turns uncorrected "
                                  "(turn_gain 1, turn_loss 0)", default=None)


class ValidationTolerances(Body):
    clearance_m: float = _f("m below the requested clearance still passing")
    yaw_drift_rad: float = _f("rad")
    final_error_share: float = _f("of the path length")
    final_error_cap_m: float = _f("m: the end may miss the goal by min(share x length, cap), "
                                  "and always by 2 mm (the model's straight-ahead accuracy)")


TrajectoryRow = Annotated[tuple[float, float, float, float],
                          _f("[t s, x m, y m, theta rad] of the simulated chassis, world frame")]


class Validation(Body):
    """The motion run on the MuJoCo roller-wheel robot: its schedule replayed (open loop), or
    the controller's feedback on the simulated state (closed loop, mpc)."""

    simulator: Literal["mujoco"]
    mode: Literal["open_loop", "closed_loop"] = _f(
        "open_loop: wheel_schedule replayed; closed_loop: the MPC run at its rate on the "
        "measured chassis pose, its commands the wheel commands")
    disturbance: DisturbanceIn | None = _f("the disturbance applied, as requested; null: none")
    applied_commands: WheelSchedule | None = _f(
        "closed loop: the wheel commands actually sent (rad/s); null when open loop",
        default=None)
    passed: bool = _f("no contact, the clearance kept within tolerance, the goal reached, the "
                      "heading held, the physics stable")
    reason: str | None = _f("the first failure's text")
    failures: list[ValidationFailure] = _f("every criterion missed, in the order checked")
    final_position_error_m: float = _f("m from the goal at the end")
    max_deviation_m: float = _f("m: the largest distance of the chassis from the polyline")
    yaw_drift_rad: float = _f("rad: the largest heading error")
    min_clearance_m: float | None = _f("m between the simulated body and the obstacles (< 0: "
                                       "overlapping); null without obstacles")
    requested_clearance_m: float = _f("m")
    collisions: int = _f("contacts begun with obstacles")
    achieved_beta_deg: list[float] = _f("deg, per leg: the direction actually travelled")
    energy_j: float = _f("J: mechanical work of the wheel motors")
    trajectory: list[TrajectoryRow] = _f("at most 300 rows, evenly downsampled")
    sim_time_s: float = _f("s simulated, the stop at the end included")
    wall_time_s: float = _f("s of wall time")
    drive_calibration: DriveCalibration
    tolerances: ValidationTolerances


class ControllerResult(Body):
    waypoints: list[Point] = _f("world frame, m: corners of the motion (the staircase's) or "
                                "its rollout, downsampled")
    wheel_schedule: WheelSchedule
    metrics: Metrics
    validation: Validation | None = _f("null when the request says validate: false")


class MapUsed(Body):
    id: str = _f("the map's id, as in PUT /v1/maps/{id}")
    version: int = _f("the version planned on (the latest when the request named none)")


class Plan(Body):
    """The v1 answer of POST /v1/plans and GET /v1/plans/{id}."""

    id: str = _f("GET /v1/plans/{id} returns this plan")
    footprint: PlanFootprint
    path: PlannedPath
    legs: list[Leg]
    controllers: dict[ControllerName, ControllerResult] = _f(
        "one entry per requested controller, in the request's order")
    map: MapUsed | None = _f("the stored map version planned on; absent when the request named "
                             "no map", default=None)


# stored maps (service/fleet/maps.py) -------------------------------------------------------------

class MapGrid(Body):
    width: int = _f("pixels")
    height: int = _f("pixels")
    resolution: float = _f("m per pixel")
    origin: list[float] = _f("[x, y, yaw] of the lower-left pixel: m, m, rad")
    mode: str = _f("map_server mode: trinary, scale or raw")
    negate: bool = _f("map_server negate: true (1) when white is occupied")
    unknown_is_occupied: bool = _f("unknown cells were turned into obstacles")


class MapVersionInfo(Body):
    """One stored version, without its obstacles (PUT's 201 answer, one row of the list)."""

    id: str = _f("the map's id")
    version: int = _f("1 for the first upload, one more for each")
    format: Literal["ros", "geojson", "obstacles"] = _f("what was uploaded")
    created: str = _f("ISO 8601, UTC")
    bounds: list[Point] | None = _f("[[xmin, ymin], [xmax, ymax]], m: a ROS grid's extent, "
                                    "the default bounds of a plan on it; null for other formats")
    grid: MapGrid | None = _f("the ROS grid read; absent for other formats", default=None)
    obstacles: int = _f("obstacles after conversion (merged cells, polygons)")
    extent: list[Point] | None = _f("[[xmin, ymin], [xmax, ymax]] of the obstacles, m; null "
                                    "when there are none")


class MapVersions(Body):
    id: str = _f("the map's id")
    latest: int = _f("the version a plan naming no version uses")
    versions: list[MapVersionInfo] = _f("oldest first")


class MapVersionObstacles(MapVersionInfo):
    """GET /v1/maps/{id}/versions/{v}: the row with the obstacles themselves."""

    obstacles: list[Obstacle] = _f("as a plan request's obstacles would give them; m")


# the compact form (?format=compact, service/planning/render.py) -----------------------------

class WheelColumns(Body):
    front_left: list[float] = _f("rad/s, one per interval")
    front_right: list[float] = _f("rad/s, one per interval")
    rear_left: list[float] = _f("rad/s, one per interval")
    rear_right: list[float] = _f("rad/s, one per interval")


class CompactWheelSchedule(Body):
    """Interval i runs from times[i] to times[i+1] with wheel_speeds.W[i] on each wheel W."""

    times: list[float] = _f("s, M + 1 boundaries, rounded to 1 us")
    wheel_speeds: WheelColumns = _f("rad/s, rounded to 1e-6")


class CompactValidation(Validation):
    trajectory: list[TrajectoryRow] | None = _f("only with include=trajectory; else null")
    applied_commands: CompactWheelSchedule | None = _f(
        "closed loop, only with include=applied_commands; else null", default=None)


class CompactControllerResult(ControllerResult):
    wheel_schedule: CompactWheelSchedule
    validation: CompactValidation | None = _f("null when the request says validate: false")


class CompactPlan(Plan):
    """?format=compact: the v1 answer with each schedule as parallel arrays and the bulky
    arrays named in `include` only when asked for."""

    format: Literal["compact"]
    controllers: dict[ControllerName, CompactControllerResult] = _f(
        "one entry per requested controller, in the request's order")
