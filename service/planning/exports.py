"""A stored plan in the formats fleets speak, from its payload and its request.

Runs in a worker of the pool (service/planning/pool.py, `run_export`), as planning does: the
API process reads the plan's texts from the store and hands them over with the plan's own map
version; no geometry is done at the edge. The payload carries neither the robot nor the
obstacles, so the plan's stored request is read beside it and the Robot and World rebuilt from
it (service/planning/convert.py), over the map version the plan was made on: the export
measures corridors against the very World that was planned in. The writers themselves are the
pure functions of service/formats/.
"""

from __future__ import annotations

import datetime as dt
import gc
import json
import math

import numpy as np
import orjson

from planners.geometry.world import World
from planners.robot.body import Robot
from service.contract.plan_request import PlanRequest
from service.controllers.registry import REGISTRY
from service.formats.motion import HELD_HEADING_RAD, PATH
from service.formats.nav_path import MAX_SAMPLES, nav_msgs_path, trajectory
from service.formats.vda5050 import (
    OrderRoute,
    kept_nodes,
    order_from_route,
    sweep_steps,
    turned_pieces,
)
from service.planning import budget
from service.planning.budget import DEFAULT_WORK_BUDGET_S
from service.planning.convert import build_robot, build_world
from service.planning.map_data import MapData


def nodes_at_waypoints(controller: str) -> bool:
    """Whether the controller's own waypoints are the points its exports pass (its plugin
    says); the path's vertices otherwise, and for the path itself."""
    return controller != PATH and controller in REGISTRY.names() and REGISTRY.get(
        controller).nodes_are_waypoints


def order_route(plan: dict, controller: str, robot: Robot, world: World) -> OrderRoute:
    """The controller's motion cut into the order's edges (formats/vda5050.py `OrderRoute`),
    once for both the estimate and the order; ORDER_TOO_LARGE beyond the node limit."""
    return OrderRoute.of(plan, controller, robot, world.heading, nodes_at_waypoints(controller))


def order_s(route: OrderRoute, request: PlanRequest, world: World) -> float:
    """The order's estimate (service/planning/budget.py export_s) from its route's nodes and
    the bands of its edges' tracks, before any corridor is measured; a turning edge's tests
    meet as many times the pieces as its swept body has steps (vda5050.sweep_steps), and the
    Worlds of the edges at other headings are built (vda5050.turned_pieces)."""
    vertices = sum(1 if o.type == "circle" else 4 if o.type == "rectangle" else len(o.points)
                   for o in request.obstacles)
    sweeps = np.array([sweep_steps(world, lo, hi) if hi - lo > HELD_HEADING_RAD else 1
                       for lo, hi in route.spans])
    ends = route.motion.points[route.kept[1:]]
    return budget.export_s("order", len(route.kept), len(route.bands.owner),
                           budget.corridor_reach(world, route.bands, ends, sweeps), vertices,
                           turned_pieces(world, route.spans))


def ros_path(plan: dict, request: PlanRequest, controller: str, form: str,
             rate_hz: float) -> dict:
    """nav_msgs/Path of the motion's corners, or its Trajectory sampled at `rate_hz`."""
    robot = build_robot(request)
    if form == "trajectory":
        return trajectory(plan, controller, rate_hz, robot=robot, heading=request.start.theta,
                          nodes_at_waypoints=nodes_at_waypoints(controller))
    return nav_msgs_path(plan, controller, robot=robot, heading=request.start.theta,
                         nodes_at_waypoints=nodes_at_waypoints(controller))


def poses_of(plan: dict, controller: str, form: str, rate_hz: float = 0.0) -> int:
    """How many nodes or poses the export writes, read off the plan before any is built: the
    controller's own waypoints or the path's vertices, or a trajectory's samples."""
    if form == "trajectory" and controller in plan["controllers"]:
        duration = plan["controllers"][controller]["metrics"]["duration_s"]
        return min(math.ceil(duration * rate_hz) + 1, MAX_SAMPLES)
    own = nodes_at_waypoints(controller) and controller in plan["controllers"]
    points = plan["controllers"][controller]["waypoints"] if own else plan["path"]["waypoints"]
    return len(kept_nodes(np.asarray(points))) if form == "order" else len(points)


def run_export(job: dict, map_data: MapData | None = None,
               work_budget_s: float = DEFAULT_WORK_BUDGET_S) -> bytes:
    """One export job as the pool sends it (`kind` "order" or "path", the plan's stored
    request and payload as JSON text, the query's values): the answer's JSON bytes (compact,
    UTF-8: `_encoded`), so the API process only passes them on. Refused with
    WORK_TOO_LARGE when its estimate (service/planning/budget.py `export_s`) exceeds the
    worker's budget: a path's before any geometry, an order's before any corridor is
    measured (from its tracks' bands, `order_s`, on the route the order is then written
    from).

    The cyclic garbage collector is off meanwhile: an order allocates hundreds of thousands
    of small objects that reference counting frees, and each collection would walk the
    worker's whole heap (its kept maps too) for nothing: 0.03-0.45 s of a 1.4 s order,
    measured with a bench-sized heap."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        return _export(job, map_data, work_budget_s)
    finally:
        if enabled:
            gc.enable()


def _export(job: dict, map_data: MapData | None, work_budget_s: float) -> bytes:
    request = PlanRequest.model_validate_json(job["request"])
    plan = orjson.loads(job["plan"])
    form = "order" if job["kind"] == "order" else job["format"]
    poses = poses_of(plan, job["controller"], form, job.get("rate_hz", 0.0))
    if job["kind"] == "order":
        robot = build_robot(request)
        world = build_world(request, robot, map_data)
        route = order_route(plan, job["controller"], robot, world)
        budget.check_export(order_s(route, request, world), poses, "order", work_budget_s,
                            "controller")
        body = order_from_route(
            route, world=world, manufacturer=job["manufacturer"],
            serial_number=job["serial_number"], order_id=job["order_id"],
            order_update_id=job["order_update_id"], map_id=job["map_id"], header_id=None,
            timestamp=dt.datetime.fromisoformat(job["timestamp"]))
    else:
        budget.check_export(budget.export_s("path", poses), poses, "path", work_budget_s,
                            "rate_hz" if form == "trajectory" else "controller")
        body = ros_path(plan, request, job["controller"], job["format"], job["rate_hz"])
    return _encoded(body)


def _encoded(body: dict) -> bytes:
    """The JSON bytes of an export, compact and UTF-8 like the edge's JSONResponse, by
    orjson (ten times quicker on a long order; its exponents have no leading zero). orjson
    writes NaN as null, and no export holds a null, so where one appears (or orjson refuses
    a type) the standard encoder writes it again: a NaN, a bug, still fails loudly."""
    try:
        out = orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY)
    except TypeError:
        out = b"null"
    if b"null" in out:
        return json.dumps(body, ensure_ascii=False, allow_nan=False, indent=None,
                          separators=(",", ":")).encode("utf-8")
    return out
