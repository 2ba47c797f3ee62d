"""Stored plans in the formats fleets speak: VDA 5050 2.1 orders, nav_msgs Path, Trajectory.

GET /v1/plans/{id}/vda5050/order and GET /v1/plans/{id}/path read a stored plan with the key
that created it (as GET /v1/plans/{id}) and hand it, with its request, to
service/planning/exports.py. The conversion runs in a thread, off the event loop (it rebuilds
the World and bisects corridors).
"""

from __future__ import annotations

import asyncio
import datetime as dt
import logging
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response

from planners.errors import MecaplanError
from service.contract.plan_request import PlanRequest
from service.contract.problems import TITLES
from service.contract.ros import NavPath, Trajectory
from service.controllers.registry import REGISTRY
from service.fleet.store import Store
from service.formats import nav_path
from service.formats.motion import PATH
from service.formats.vda5050_schema import openapi_schema
from service.http.deps import owner
from service.http.problems import AUTH_ERRORS, documented, problem
from service.planning import exports

log = logging.getLogger("mecaplan.exports")
router = APIRouter()

Controller = Literal[PATH, *REGISTRY.names()]
DEFAULT_CONTROLLER = REGISTRY.names()[0]
Name = Annotated[str, Query(min_length=1, max_length=100, pattern=r"^[\x21-\x7e]+$")]
EXPORT_ERRORS = (
    (404, "NOT_FOUND: no such plan for this API key; UNKNOWN_CONTROLLER: the plan did not "
          "run that controller"),
    (422, "INVALID_REQUEST: a malformed query; HEADING_NOT_HELD: the motion turns (optimal "
          "with a free heading); NO_SCHEDULE: a trajectory of the bare path; ORDER_TOO_LARGE, "
          "TRAJECTORY_TOO_LONG: too many nodes or samples (lower rate_hz)"),
)
RESPONSES = documented(*EXPORT_ERRORS, *AUTH_ERRORS)
CONTROLLER_HELP = ("whose motion: " + ", ".join(p.export_help for p in REGISTRY)
                   + ", or path (the planned polyline, no timing)")


def _stored(store: Store, plan_id: str, owner: str) -> tuple[PlanRequest, dict] | None:
    """The plan's request and payload."""
    found = store.get_plan_and_request(plan_id, owner)
    if found is None:
        return None
    request, payload = found
    return PlanRequest.model_validate_json(request), payload


async def _export(http: Request, plan_id: str, write) -> Response:
    """`write(plan, request)` on the stored plan, in a thread; problems as problems."""
    who = owner(http)

    def run():
        stored = _stored(http.app.state.fleet.store, plan_id, who)
        if stored is None:
            return None
        request, plan = stored
        return write(plan, request)

    try:
        body = await asyncio.to_thread(run)
    except MecaplanError as error:
        if error.code not in TITLES:  # e.g. INVALID_ORDER: the writer's bug, not the caller's
            log.error("export of plan %s failed: %s %s", plan_id, error.code, error.detail)
            return problem("INTERNAL_ERROR", "the export failed; the error is logged")
        return problem(error.code, error.detail, [{"field": error.field or "query",
                                                   "message": error.detail}])
    if body is None:
        return problem("NOT_FOUND", f"no plan {plan_id} for this API key (plans are kept for "
                                    f"the retention)")
    return JSONResponse(body)


@router.get("/v1/plans/{plan_id}/vda5050/order", responses=RESPONSES | {200: {
    "description": "A VDA 5050 2.1.0 order (the official order.schema)",
    "content": {"application/json": {"schema": openapi_schema("order")}}}})
async def vda5050_order(
        plan_id: str, http: Request,
        controller: Annotated[Controller, Query(description=CONTROLLER_HELP)] = DEFAULT_CONTROLLER,
        manufacturer: Name = "mecaplan", serial_number: Name = "0",
        order_id: Annotated[str | None, Query(min_length=1, max_length=100,
                                              pattern=r"^[\x21-\x7e]+$", description=(
            "default the plan id; node and edge ids are ORDER_ID-nI and ORDER_ID-eI"))] = None,
        order_update_id: Annotated[int, Query(ge=0, le=2**32 - 1)] = 0,
        map_id: Name = "map"):
    """The plan as a VDA 5050 2.1 order for one controller: nodes where its motion passes the
    path's vertices (the staircase corners for the decomposition), edges with the held
    heading (GLOBAL, rotation not allowed), maxSpeed, the corridor of free space beside the
    motion and its NURBS trajectory (see README, Fleet formats)."""
    when = dt.datetime.now(dt.UTC)
    return await _export(http, plan_id, lambda plan, request: exports.vda5050_order(
        plan, request, controller, manufacturer=manufacturer, serial_number=serial_number,
        order_id=order_id or plan_id, order_update_id=order_update_id, map_id=map_id,
        timestamp=when))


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
    return await _export(http, plan_id, lambda plan, request: exports.ros_path(
        plan, request, controller, format, rate_hz))
