"""One request, one direction: World -> path -> each controller's motion -> MuJoCo -> answer.

Runs inside a worker process (service/planning/pool.py); it knows the domain, not HTTP. Domain
errors come out as MecaplanError with a stable code and the request field that caused them.
The work of a request is estimated before planning, after planning and after each schedule
(service/planning/budget.py) and refused past the budget, so no request holds a worker for
long. Each controller comes from the registry (service/controllers/registry.py); the answer is
rendered by service/planning/render.py.
"""

from __future__ import annotations

import math
import time
import uuid
from dataclasses import asdict, replace

import numpy as np
import shapely

from planners.control.base import Goal
from planners.control.direct import least_time
from planners.control.metrics import measure
from planners.errors import MecaplanError
from planners.geometry import rings
from planners.geometry.world import World
from planners.paths import grid_route
from planners.paths.global_path import GRID_ABOVE_PIECES, Deadline
from planners.paths.margin import plan_keeping_margin
from planners.paths.roadmap import obstacle_boxes
from planners.paths.tangent_graph import prepared
from planners.robot.body import Robot, body_outline
from service.contract.plan_request import PlanRequest
from service.controllers.base import Work
from service.controllers.registry import REGISTRY
from service.planning import budget, graph_files, render, validation
from service.planning.budget import DEFAULT_WORK_BUDGET_S
from service.planning.convert import build_robot, build_world, map_world, obstacles_of
from service.planning.map_data import MapData
from sim import neighbourhood

# Domain parameter names -> the request fields they come from (each controller adds its own).
FIELDS = {"footprint.points": "robot.footprint.points", "heading": "start.theta",
          "algorithm": "planner.algorithm", "start": "start", "goal": "goal"} | {
    name: field for plugin in REGISTRY for name, field in plugin.request_fields.items()}


def _own_work(request, max_wheel_speed: float, distance: float) -> tuple:
    """Each controller's options as its work estimate needs them (every one with a section,
    as the defaults are: the driver compares them whichever run)."""
    return tuple((plugin.name, plugin.work_options(
        getattr(request, plugin.section), max_wheel_speed, distance))
        for plugin in REGISTRY if plugin.section is not None)


def _inline_pieces(request: PlanRequest) -> tuple[np.ndarray, np.ndarray]:
    """Per inline obstacle, the convex pieces the World cuts it into (planners/geometry/world.py:
    one for a circle, a rectangle or a convex polygon, else its n - 2 constrained Delaunay
    triangles; merging overlaps can only lower it) and its vertices, read off the request."""
    where = np.array([k for k, o in enumerate(request.obstacles) if o.type == "polygon"],
                     dtype=int)
    counts, convex = rings.convex_rings([request.obstacles[k].points for k in where])
    pieces = np.ones(len(request.obstacles), dtype=int)
    vertices = np.array([1 if o.type == "circle" else 4 for o in request.obstacles], dtype=int)
    pieces[where] = rings.pieces(counts, convex)
    vertices[where] = counts
    return pieces, vertices


def _near_inline(request: PlanRequest, robot: Robot, pieces: np.ndarray,
                 vertices: np.ndarray) -> tuple[int, int]:
    """The pieces (and vertices) of the inline obstacles whose box comes within the
    neighbourhood's reach of the straight line, as sim/neighbourhood.py would simulate them
    (all, in a world of up to SIMULATE_ALL_UP_TO pieces): before the World exists."""
    if int(pieces.sum()) <= neighbourhood.SIMULATE_ALL_UP_TO:
        return int(pieces.sum()), int(vertices.sum())
    boxes = obstacle_boxes(obstacles_of(request.obstacles))
    line = shapely.LineString([(request.start.x, request.start.y),
                               (request.goal.x, request.goal.y)])
    near = shapely.dwithin(shapely.box(*boxes.T), line,
                           neighbourhood.NEAR_M + robot.outline.reach + request.clearance)
    return int(pieces[near].sum()), int(vertices[near].sum())


def simulated(world: World, points) -> dict:
    """The pieces MuJoCo will hold for a path through `points` and their vertices: the
    Work fields near_pieces and near_vertices, counted as sim/neighbourhood.near picks them."""
    chosen = neighbourhood.near_pieces(world, points)
    pieces = world.pieces if chosen is None else [world.pieces[i] for i in chosen]
    polygons = [p.polygon for p in pieces if p.polygon is not None]
    vertices = int(shapely.get_num_coordinates(polygons).sum()) - len(polygons) if polygons \
        else 0
    return {"near_pieces": len(pieces), "near_vertices": vertices + len(pieces) - len(polygons)}


def work_of(request: PlanRequest, robot: Robot, world: World | None = None) -> Work:
    """What the work estimate needs, before planning (straight line, one leg); without
    `world`, read off the request alone, before the World is built (its inline obstacles)."""
    start, goal = (request.start.x, request.start.y), (request.goal.x, request.goal.y)
    distance = math.dist(start, goal)
    pieces, vertices = _inline_pieces(request)
    if world is None:
        near_pieces, near_vertices = _near_inline(request, robot, pieces, vertices)
        counts = {"pieces": int(pieces.sum()), "near_pieces": near_pieces,
                  "near_vertices": near_vertices, "search": False}
    else:
        straight = request.planner.algorithm == "auto" and world.with_clearance(
            request.clearance + request.execution_margin).segment_clear(start, goal)
        grid = request.planner.algorithm == "auto" and len(world.pieces) > GRID_ABOVE_PIECES
        counts = {"pieces": len(world.pieces), "search": not straight,
                  "grid_cells": grid_route.cell_count(world) if grid else 0,
                  **simulated(world, [start, goal])}
    return Work(
        distance=distance, legs=1, vertices=int(vertices.sum()),
        algorithm=request.planner.algorithm, iterations=request.planner.iterations,
        wheel_radius=robot.wheel_radius, max_wheel_speed=robot.max_wheel_speed,
        max_wheel_accel=robot.max_wheel_accel,
        controllers=tuple(request.controllers), validate=request.validate_,
        own=_own_work(request, robot.max_wheel_speed, distance),
        obstacles_field="obstacles" if request.map is None else "map", **counts)


# Every field at the schema's default (the start and goal are not compared): built once.
DEFAULT_REQUEST = PlanRequest.model_validate({"start": {"x": 0.0, "y": 0.0},
                                              "goal": {"x": 0.0, "y": 0.0}})


def default_work(work: Work) -> Work:
    """`work` with every parameter at the schema's default: what WORK_TOO_LARGE compares with."""
    robot, planner = DEFAULT_REQUEST.robot, DEFAULT_REQUEST.planner
    return replace(work, iterations=planner.iterations, wheel_radius=robot.wheel_radius,
                   max_wheel_speed=robot.max_wheel_speed, max_wheel_accel=robot.max_wheel_accel,
                   own=_own_work(DEFAULT_REQUEST, robot.max_wheel_speed, work.distance))


# A map's planning graph is built only up to this many configuration-space pieces (map pieces
# x footprint parts): its build grows with their square, once per worker, map version,
# footprint, heading and clearance. bench/warehouse.py's map (2293 pieces): the disc's graph
# (2293) builds in 1.7-1.9 s of CPU, the body's (11465) in 4.4-4.8 s, on a loaded machine; the
# body's first plan there took 4.9 s against the grid route's 2.4 s, its warm plans 0.14 s
# against 0.90 s (docs/benchmarks.md, "graph-build"), so the body plans on the graph too.
MAP_GRAPH_MAX_CORES = 12_000


def map_graph(map_data: MapData, robot: Robot, request: PlanRequest) -> int | None:
    """The exact planning graph of a stored map (planners/paths/tangent_graph.py), built on a
    worker's first search on it, or read from the file another worker wrote
    (service/planning/graph_files.py), and cached with the map's World: key (map version uid,
    footprint, heading; a round body any heading) in convert.map_world's cache (MAP_WORLDS
    entries), then (clearance + execution margin, bounds) in that World's memo. auto then
    plans on it, a request's own obstacles extending it, instead of the grid route. What the
    work estimate needs (Work.map_graph): None when the map keeps the grid route, 0 when this
    worker keeps the graph or its file holds it, else the configuration-space pieces its
    build grows over."""
    world = graph_world(map_data, robot, request)
    if len(world.cores) > MAP_GRAPH_MAX_CORES:
        return None
    return 0 if prepared(world) or graph_files.stored(world) else len(world.cores)


def graph_world(map_data: MapData, robot: Robot, request: PlanRequest) -> World:
    """The stored map's World whose planning graph a request on the map searches: the map's
    obstacles and bounds, the request's body and heading, its clearance and margin."""
    return map_world(map_data, robot.outline, request.start.theta).with_clearance(
        request.clearance + request.execution_margin)


def planning_work(request: PlanRequest, robot: Robot, world: World,
                  map_data: MapData | None) -> Work:
    """The Work checked on the World before planning: work_of's, with the stored map's
    planning graph when auto will search on it (map_graph)."""
    work = work_of(request, robot, world)
    if map_data is not None and work.search and request.planner.algorithm == "auto":
        work = replace(work, map_graph=map_graph(map_data, robot, request))
    return work


def run(request: PlanRequest, work_budget_s: float = DEFAULT_WORK_BUDGET_S,
        map_data: MapData | None = None) -> dict:
    """The whole pipeline for one validated request, on the map it names (resolved by the
    service: `map_data`); raises MecaplanError on bad input and WORK_TOO_LARGE when the
    estimated work (service/planning/budget.py) exceeds `work_budget_s`."""
    if request.map is not None and map_data is None:
        raise MecaplanError("the map is not available to this request (the service resolves "
                            "it: POST /v1/plans, POST /v1/jobs)", "map", code="MAP_NOT_FOUND")
    try:
        return _run(request, work_budget_s, map_data)
    except MecaplanError as error:
        if error.field in FIELDS:
            error.field = FIELDS[error.field]
        raise


def _run(request: PlanRequest, work_budget_s: float, map_data: MapData | None) -> dict:
    robot = build_robot(request)
    # Twice before planning: from the request alone, so that building a World of many pieces
    # is refused before it starts, and on the World. A request on a map is checked on the
    # World only: the map's pieces (a World each worker keeps) are not in the request.
    if request.map is None:
        early = work_of(request, robot)
        budget.check(early, work_budget_s, "before planning", default_work(early))
    world = build_world(request, robot, map_data)
    work = planning_work(request, robot, world, map_data)
    defaults = default_work(work)
    budget.check(work, work_budget_s, "before planning", defaults)
    if work.map_graph is not None:  # the build is planning too: planner.time_limit stops it
        graph_files.prepare(graph_world(map_data, robot, request),
                            Deadline(request.planner.time_limit).check)
    start = (request.start.x, request.start.y)
    goal = Goal(request.goal.x, request.goal.y, request.goal.theta)
    # The path and the staircase keep the execution margin too, except on the stretches that
    # leave a start or reach a goal too near an obstacle for it (planners/paths/margin.py): the
    # controllers keep the least clearance the path itself keeps. Every measurement is against
    # the clearance asked for.
    planned = plan_keeping_margin(world, request.execution_margin, start, (goal.x, goal.y),
                                  request.planner.algorithm, request.planner.time_limit,
                                  request.planner.seed, request.planner.iterations)
    path, relaxed = planned.path, planned.relaxed
    planning = world.with_clearance(min([request.clearance + request.execution_margin,
                                         *(r.min_clearance_m for r in relaxed)]))
    polyline = path.polyline
    work = replace(work, distance=polyline.length, legs=len(polyline.legs), planned=True,
                   **simulated(world, polyline.points))
    budget.check(work, work_budget_s, "after planning", defaults)
    fastest = least_time(polyline, robot, world.heading)
    durations: dict[str, float] = {}
    legs = [render.path_leg(a, b) for a, b in polyline.legs]
    built = []
    for name in request.controllers:
        plugin = REGISTRY.get(name)
        began = time.perf_counter()
        motion = plugin.build(request, robot, REGISTRY).motion(polyline, robot, planning, goal)
        compute = time.perf_counter() - began
        sched = motion.schedule
        durations[name] = sched.duration
        budget.check(work, work_budget_s, f"after the {name} schedule", defaults, durations)
        own_legs = plugin.legs(motion)
        legs = legs if own_legs is None else own_legs
        measured = measure(sched, robot, polyline, world, fastest, motion.stated_clearance,
                           bounded=True)
        built.append((name, plugin, motion, compute, measured))
    check = request.validation
    # Every schedule is built (and its budget checked) before the first validation starts:
    # validation.py runs them, two at a time while another worker is idle.
    results = [None] * len(built) if not request.validate_ else validation.validate_all([
        validation.Check(motion, world, robot, polyline, check.mode,
                         None if check.disturbance is None else check.disturbance.model_dump())
        for _, _, motion, _, _ in built])
    out = {}
    for (name, plugin, motion, compute, measured), result in zip(built, results, strict=True):
        out[name] = render.controller_result(
            motion.waypoints, motion.schedule,
            render.metrics(measured) | {"compute_time_s": compute}, plugin.metrics(motion),
            result)
    return {
        "id": str(uuid.uuid4()),
        **({} if map_data is None else {"map": map_data.ref}),
        "footprint": render.footprint(world.footprint, body_outline(robot)),
        "path": {
            "waypoints": polyline.points.tolist(),
            "vertex_count": len(polyline.points),
            "length": polyline.length,
            "min_clearance": path.min_clearance if math.isfinite(path.min_clearance) else None,
            "planner": path.planner,
            "planning_time_s": path.planning_time_s,
            "margin_relaxed": [asdict(r) for r in relaxed],
            "optimum_length_m": path.optimum_length,
            "bounds": {"min": list(world.bounds_min), "max": list(world.bounds_max)},
        },
        "legs": legs,
        "controllers": out,
    }


def warm_up() -> None:
    """Import and build the expensive parts once (the simulator's drive calibration too), so a
    worker's first request is not slow; unbounded, whatever the machine's scales."""
    request = PlanRequest.model_validate(
        {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 0.3, "y": 0.1}, "validate": True})
    run(request, math.inf)
