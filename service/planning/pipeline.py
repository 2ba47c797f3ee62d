"""One request, one direction: World -> path -> each controller's motion -> MuJoCo -> payload.

Runs inside a worker process (service/planning/pool.py); it knows the domain, not HTTP. Domain
errors come out as MecaplanError with a stable code and the request field that caused them. The work
of a request is estimated before planning, after planning and after each schedule
(service/planning/budget.py) and refused past the budget, so no request holds a worker for long.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from planners.control import metrics as schedule_metrics
from planners.control.decomposition import DecompositionController, beta_deg, least_steps
from planners.control.direct import DirectController, least_time
from planners.control.mpc import MpcController
from planners.control.optimal import OptimalController
from planners.errors import MecaplanError
from planners.geometry.world import World
from planners.paths.global_path import plan
from planners.robot.body import Robot
from planners.robot.kinematics import WHEEL_ORDER
from service.contract.plan_request import DecompositionIn, PlannerIn, PlanRequest, RobotIn
from service.planning import budget
from service.planning.budget import DEFAULT_WORK_BUDGET_S
from service.planning.convert import build_robot, build_world
from service.planning.map_data import MapData
from sim.closed_loop import validate_motion

# Domain parameter names -> the request fields they come from.
FIELDS = {"footprint.points": "robot.footprint.points", "n": "decomposition.segments",
          "max_step_m": "decomposition.max_step_m", "heading": "start.theta",
          "s": "decomposition.wheel_speed", "algorithm": "planner.algorithm",
          "start": "start", "goal": "goal"}


# The controllers a request may name, each built from the request and the robot: every one
# gives a planners.schedule.Motion from (polyline, robot, world); adding one is one line here.
CONTROLLERS: dict[str, Callable[[PlanRequest, Robot], object]] = {
    "decomposition": lambda request, robot: DecompositionController(
        request.decomposition.segments,
        request.decomposition.wheel_speed or robot.max_wheel_speed,
        request.decomposition.ramped, request.decomposition.max_step_m),
    "direct": lambda request, robot: DirectController(),
    "mpc": lambda request, robot: MpcController(reference=request.mpc.reference,
                                                speed_fraction=request.mpc.speed_fraction),
    "optimal": lambda request, robot: OptimalController(request.optimal.heading,
                                                        request.goal.theta),
}


def path_leg(a: np.ndarray, b: np.ndarray) -> dict:
    """A leg when no staircase was asked for: its geometry, and no step."""
    return {"start": a.tolist(), "end": b.tolist(), "length": float(np.linalg.norm(b - a)),
            "beta_deg": beta_deg(b - a), "segments": None, "a": None, "b": None, "c": None}


def work_of(request: PlanRequest, robot: Robot, world: World) -> budget.Work:
    """What the work estimate needs, before planning (straight line, one leg). With
    segments "auto" the staircase's n is not known yet: 1 (or what max_step_m forces) is its
    least, and the check after the schedule uses the real duration."""
    vertices = sum(1 if o.type == "circle" else 4 if o.type == "rectangle" else len(o.points)
                   for o in request.obstacles)
    distance = math.dist((request.start.x, request.start.y), (request.goal.x, request.goal.y))
    spec = request.decomposition
    return budget.Work(
        distance=distance, legs=1, pieces=len(world.pieces), vertices=vertices,
        algorithm=request.planner.algorithm, iterations=request.planner.iterations,
        wheel_radius=robot.wheel_radius, max_wheel_speed=robot.max_wheel_speed,
        max_wheel_accel=robot.max_wheel_accel,
        wheel_speed=spec.wheel_speed or robot.max_wheel_speed,
        segments=least_segments(spec, distance), ramped=spec.ramped,
        controllers=tuple(request.controllers), validate=request.validate_,
        mpc_reference=request.mpc.reference, mpc_speed_fraction=request.mpc.speed_fraction,
        obstacles_field="obstacles" if request.map is None else "map")


def least_segments(spec: DecompositionIn, distance: float) -> int:
    """The staircase's n when fixed, else the least "auto" can choose over `distance`."""
    if spec.segments != "auto":
        return spec.segments
    return least_steps(distance, spec.max_step_m)


def default_work(work: budget.Work) -> budget.Work:
    """`work` with every parameter at the schema's default: what WORK_TOO_LARGE compares with."""
    robot, planner = RobotIn(), PlannerIn()
    return replace(work, iterations=planner.iterations, wheel_radius=robot.wheel_radius,
                   max_wheel_speed=robot.max_wheel_speed, max_wheel_accel=robot.max_wheel_accel,
                   wheel_speed=robot.max_wheel_speed,
                   segments=least_segments(DecompositionIn(), work.distance))


def run(request: PlanRequest, work_budget_s: float = DEFAULT_WORK_BUDGET_S,
        map_data: MapData | None = None) -> dict:
    """The whole pipeline for one validated request, on the map it names (resolved by the
    service: `map_data`); raises MecaplanError on bad input and WORK_TOO_LARGE when the
    estimated work (service/planning/budget.py) exceeds `work_budget_s`."""
    if request.map is not None and map_data is None:
        raise MecaplanError("the map is not available to this request (plans in jobs cannot "
                            "name a map yet)", "map", code="MAP_NOT_FOUND")
    try:
        return _run(request, work_budget_s, map_data)
    except MecaplanError as error:
        if error.field in FIELDS:
            error.field = FIELDS[error.field]
        raise


def _run(request: PlanRequest, work_budget_s: float, map_data: MapData | None) -> dict:
    robot = build_robot(request)
    world = build_world(request, robot, map_data)
    work = work_of(request, robot, world)
    defaults = default_work(work)
    budget.check(work, work_budget_s, "before planning", defaults)
    start = (request.start.x, request.start.y)
    goal = (request.goal.x, request.goal.y)
    # The path and the staircase keep the execution margin too; every measurement is against
    # the clearance asked for.
    planning = world.with_clearance(request.clearance + request.execution_margin)
    path = plan(planning, start, goal, request.planner.algorithm, request.planner.time_limit,
                request.planner.seed, request.planner.iterations)
    polyline = path.polyline
    work = replace(work, distance=polyline.length, legs=len(polyline.legs), planned=True)
    budget.check(work, work_budget_s, "after planning", defaults)
    fastest = least_time(polyline, robot, world.heading)
    durations: dict[str, float] = {}
    legs = [path_leg(a, b) for a, b in polyline.legs]
    out = {}
    for name in request.controllers:
        began = time.perf_counter()
        motion = CONTROLLERS[name](request, robot).motion(polyline, robot, planning)
        compute = time.perf_counter() - began
        sched = motion.schedule
        durations[name] = sched.duration
        budget.check(work, work_budget_s, f"after the {name} schedule", defaults, durations)
        legs = list(motion.legs) if motion.legs is not None else legs
        metrics = schedule_metrics.measure(sched, robot, polyline, world, fastest)
        check = request.validation
        result = None if not request.validate_ else validate_motion(
            motion, world, robot, polyline, check.mode,
            None if check.disturbance is None else check.disturbance.model_dump())
        out[name] = {
            "waypoints": np.asarray(motion.waypoints).round(6).tolist(),
            "wheel_schedule": {"wheel_order": list(WHEEL_ORDER), "intervals": sched.intervals()},
            "metrics": metrics.payload() | {"compute_time_s": compute} | motion.stats,
            "validation": None if result is None else result.payload(),
        }
    return {
        "id": str(uuid.uuid4()),
        **({} if map_data is None else {"map": map_data.ref}),
        "footprint": world.footprint.payload(),
        "path": {
            "waypoints": polyline.points.tolist(),
            "vertex_count": len(polyline.points),
            "length": polyline.length,
            "min_clearance": path.min_clearance if math.isfinite(path.min_clearance) else None,
            "planner": path.planner,
            "planning_time_s": path.planning_time_s,
            "bounds": {"min": list(world.bounds_min), "max": list(world.bounds_max)},
        },
        "legs": legs,
        "controllers": out,
    }


def warm_up() -> None:
    """Import and build the expensive parts once (the simulator's drive calibration too), so a
    worker's first request is not slow."""
    request = PlanRequest.model_validate(
        {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 0.3, "y": 0.1}, "validate": True})
    run(request)
