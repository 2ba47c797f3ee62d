"""Stored plans in the formats fleets speak: VDA 5050 2.1 orders, nav_msgs Path, Trajectory.

GET /v1/plans/{id}/vda5050/order and GET /v1/plans/{id}/path read a stored plan with the key
that created it (as GET /v1/plans/{id}) and send its stored texts, with the map version the
plan was made on, to a worker of the pool (service/planning/pool.py `export`, which runs
service/planning/exports.py): this process does no geometry, and an export is bounded by the
pool and its deadline as a plan is. The worker answers the JSON bytes sent on.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import logging
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response

from planners.errors import MecaplanError
from service.contract.plan_request import MapRef
from service.contract.problems import TITLES
from service.contract.ros import NavPath, Trajectory
from service.controllers.registry import REGISTRY
from service.fleet import maps
from service.formats import nav_path
from service.formats.motion import PATH
from service.formats.vda5050_mqtt import LEVEL_PATTERN, LEVEL_RULE
from service.formats.vda5050_schema import openapi_schema
from service.http.deps import owner
from service.http.problems import (
    AUTH_ERRORS,
    POOL_ERRORS,
    RETRY,
    documented,
    no_plan,
    pool_problem,
    problem,
)
from service.planning.pool import DomainFailure

log = logging.getLogger("mecaplan.exports")
router = APIRouter()

Controller = Literal[PATH, *REGISTRY.names()]
DEFAULT_CONTROLLER = REGISTRY.names()[0]
# The order's manufacturer and serialNumber are a vehicle's topic levels: the pattern of the
# vehicle routes' names (docs/vehicle.md), or the order names a vehicle no topic can reach.
Level = Annotated[str, Query(min_length=1, max_length=100, pattern=LEVEL_PATTERN,
                             description=f"a topic level: no {LEVEL_RULE}")]
EXPORT_ERRORS = (
    (404, "NOT_FOUND: no such plan for this API key; UNKNOWN_CONTROLLER: the plan did not "
          "run that controller"),
    (422, "INVALID_REQUEST: a malformed query; NO_SCHEDULE: a trajectory of the bare path; "
          "ORDER_TOO_LARGE, TRAJECTORY_TOO_LONG: too many nodes or samples (lower rate_hz); "
          "WORK_TOO_LARGE: the export's estimated work is over the worker's budget (its field: "
          "controller, or rate_hz)"),
    (500, "WORKER_CRASHED: the worker writing the export died (native crash); the next "
          "request is served. INTERNAL_ERROR: a bug; it is logged with the request id"),
    (503, "OVERLOADED: every worker is busy and the queue is full (the export runs in the "
          "worker pool), or too many open connections"),
    (504, "TIMEOUT: the export passed its deadline"),
)
RESPONSES = documented(*EXPORT_ERRORS, *AUTH_ERRORS)
RESPONSES[503]["headers"] = RETRY
CONTROLLER_HELP = ("whose motion: " + ", ".join(p.export_help for p in REGISTRY)
                   + ", or path (the planned polyline, no timing)")


def _plan_map(request: str, plan: str) -> MapRef | None:
    """The map version the plan was made on, if it names a map: from its stored request,
    which names the version (POST /v1/plans and jobs store it pinned); the payload, a larger
    text, is parsed only for a plan stored before requests were pinned."""
    ref = json.loads(request).get("map")
    if ref is None or ref.get("version") is not None:
        return None if ref is None else MapRef(id=ref["id"], version=ref["version"])
    ref = json.loads(plan).get("map")
    return None if ref is None else MapRef(id=ref["id"], version=ref["version"])


async def _export(http: Request, plan_id: str, job: dict, on_map: bool = False) -> Response:
    """The export's answer: its JSON as the worker wrote it, or the problem."""
    result = await render(http, plan_id, job, on_map)
    return result if isinstance(result, Response) else Response(result,
                                                                media_type="application/json")


async def render(http: Request, plan_id: str, job: dict, on_map: bool = False
                 ) -> bytes | Response:
    """`job` (service/planning/exports.py `run_export`) on the stored plan, in a worker over
    the plan's own map version when `on_map`: its JSON bytes, or the problem that answers
    it. `job["map_id"]`, when None, is the plan's map id ("map" for a plan without one).
    Also what renders the orders master control sends (service/http/routes/vehicles.py)."""
    who = owner(http)
    fleet, pool = http.app.state.fleet, http.app.state.pool
    found = await asyncio.to_thread(fleet.store.get_plan_and_request, plan_id, who)
    if found is None:
        return no_plan(plan_id)
    request, plan = found
    map_data = None
    if on_map:
        ref = await asyncio.to_thread(_plan_map, request, plan)
        try:
            map_data = await maps.resolve(fleet.store, who, ref)
        except MecaplanError as error:
            return problem(error.code, error.detail, [{"field": error.field,
                                                       "message": error.detail}])
    if "map_id" in job and job["map_id"] is None:
        job["map_id"] = "map" if map_data is None else map_data.id
    try:
        result = await pool.export(job | {"request": request, "plan": plan},
                                   map_data=map_data)
    except POOL_ERRORS as error:
        return pool_problem(error, http, pool, f"export of plan {plan_id}")
    if isinstance(result, DomainFailure):
        if result.code not in TITLES:  # e.g. INVALID_ORDER: the writer's bug, not the caller's
            log.error("export of plan %s failed: %s %s", plan_id, result.code, result.detail)
            return problem("INTERNAL_ERROR", "the export failed; the error is logged")
        return problem(result.code, result.detail, [{"field": result.field or "query",
                                                     "message": result.detail}])
    return result


@router.get("/v1/plans/{plan_id}/vda5050/order", responses=RESPONSES | {200: {
    "description": "A VDA 5050 2.1.0 order (the official order.schema)",
    "content": {"application/json": {"schema": openapi_schema("order")}}}})
async def vda5050_order(
        plan_id: str, http: Request,
        controller: Annotated[Controller, Query(description=CONTROLLER_HELP)] = DEFAULT_CONTROLLER,
        manufacturer: Level = "mecaplan", serial_number: Level = "0",
        order_id: Annotated[str | None, Query(min_length=1, max_length=100,
                                              pattern=r"^[\x21-\x7e]+$", description=(
            "default the plan id; node and edge ids are ORDER_ID-nI and ORDER_ID-eI"))] = None,
        order_update_id: Annotated[int, Query(ge=0, le=2**32 - 1)] = 0,
        # None, no default in the schema (a generated client would send it), while the type
        # stays the v1 contract's str
        map_id: Annotated[str, Query(min_length=1, max_length=100, pattern=r"^[\x21-\x7e]+$",
                                     description=(
            "nodePosition.mapId; default the id of the stored map the plan was made on, else "
            "\"map\""))] = None):
    """The plan as a VDA 5050 2.1 order for one controller: nodes where its motion passes the
    path's vertices (the staircase corners for the decomposition; more where the motion turns,
    so no edge turns more than 15 degrees), edges with the heading at their end (GLOBAL;
    rotation allowed, with maxRotationSpeed, where the motion turns), maxSpeed, the corridor of
    free space beside the motion for the body at every heading of the edge and its NURBS
    trajectory (see README, Fleet formats)."""
    when = dt.datetime.now(dt.UTC)
    return await _export(http, plan_id, {
        "kind": "order", "controller": controller, "manufacturer": manufacturer,
        "serial_number": serial_number, "order_id": order_id or plan_id,
        "order_update_id": order_update_id, "map_id": map_id,
        "timestamp": when.isoformat()}, on_map=True)


@router.get("/v1/plans/{plan_id}/path", response_model=NavPath | Trajectory,
            responses=RESPONSES)
async def ros_path(
        plan_id: str, http: Request,
        controller: Annotated[Controller, Query(description=CONTROLLER_HELP)] = DEFAULT_CONTROLLER,
        format: Annotated[Literal["nav_msgs_path", "trajectory"], Query(description=(  # noqa: A002
            "nav_msgs_path: the motion's corners as poses in frame map; trajectory: the "
            "motion sampled at rate_hz from its wheel schedule"))] = "nav_msgs_path",
        rate_hz: Annotated[float, Query(ge=nav_path.MIN_RATE_HZ, le=nav_path.MAX_RATE_HZ,
                                        description=(
            f"samples per second of a trajectory; at most {nav_path.MAX_SAMPLES} samples "
            "(rate_hz x duration), else 422 TRAJECTORY_TOO_LONG"))] = 10.0):
    """The plan's motion for one controller as ROS JSON: nav_msgs/Path, or the
    time-stamped pose, twist and acceleration of ROS 2 Rolling's nav_msgs/Trajectory."""
    return await _export(http, plan_id, {"kind": "path", "controller": controller,
                                         "format": format, "rate_hz": rate_hz})
