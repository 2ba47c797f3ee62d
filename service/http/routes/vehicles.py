"""The vehicles master control hears over MQTT, and the orders and instant actions sent to them.

GET /v1/vehicles and GET /v1/vehicles/{manufacturer}/{serial_number} show what each vehicle
last published (this replica's copy: every replica subscribes). POST .../orders checks a stored
plan (or one planned now from the vehicle's position) against the vehicle's last state and
factsheet, renders the order in the worker pool (the export job of service/http/routes/
exports.py) and stores the dispatch; master control (service/fleet/master.py) publishes it,
releases its base and follows it. POST .../replan replaces the horizon, or, when the base
must change, cancels the order and sends a new one from the vehicle's position.
POST .../instant-actions publishes one instant action.
A key sees only the vehicles the operator assigned to it (service/fleet/assignments.py).
Without --mqtt there are no vehicles: the list is empty and every vehicle is 404.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import math
import time
import uuid
from typing import Annotated

from fastapi import APIRouter, Path, Request
from fastapi.responses import JSONResponse, Response
from pydantic import ValidationError

from planners.errors import MecaplanError
from service.contract.plan_request import PlanRequest, Pose, Position, RobotIn
from service.contract.vehicles import (
    Dispatch,
    InstantActionRequest,
    InstantActionSent,
    OrderRequest,
    ReplanRequest,
    Vehicle,
    VehicleList,
)
from service.controllers.registry import REGISTRY
from service.fleet import dispatch as rules
from service.fleet import maps
from service.fleet.context import Fleet
from service.fleet.master import BrokerUnavailable, MasterControl
from service.fleet.master import Vehicle as Heard
from service.fleet.store import ACTIVE
from service.fleet.store import Dispatch as Stored
from service.formats.vda5050_mqtt import LEVEL_PATTERN
from service.http.deps import StrictJsonRoute, owner
from service.http.problems import AUTH_ERRORS, RETRY, documented, no_plan, problem
from service.http.routes.exports import render
from service.http.routes.plans import compute

router = APIRouter(route_class=StrictJsonRoute)
Name = Annotated[str, Path(min_length=1, max_length=100, pattern=LEVEL_PATTERN, description=(
    "a topic level: no '/', '+', '#' or spaces"))]
VEHICLE_ERRORS = ((404, "NOT_FOUND: no such vehicle for this API key (not assigned, not "
                        "heard of, or the service runs without --mqtt)"),
                  *AUTH_ERRORS)
SENDING_ERRORS = ((503, "BROKER_UNAVAILABLE: the MQTT broker cannot be reached now; "
                        "OVERLOADED: the worker pool is full"),)
ORDER_ERRORS = documented(
    *VEHICLE_ERRORS, *SENDING_ERRORS,
    (409, "VEHICLE_BUSY: the vehicle has a dispatch still sent or accepted"),
    (422, "START_NOT_AT_VEHICLE: the plan starts farther from the vehicle's agvPosition than "
          "node 0's allowedDeviationXY; ROBOT_MISMATCH: the plan's robot is not the one the "
          "vehicle's factsheet gives; MAP_MISMATCH: the vehicle's state.maps does not enable "
          "the plan's map version; the plan and export codes (goal: the plan request's)"),
    (504, "TIMEOUT: planning or rendering passed its deadline"))
ORDER_ERRORS[503]["headers"] = RETRY
CANCEL_POLL_S = 0.1  # how often a base-changing replan looks whether its cancel finished
ACTION_ERRORS = documented(*VEHICLE_ERRORS, *SENDING_ERRORS)
ACTION_ERRORS[503]["headers"] = RETRY


def _broker_away() -> Response:
    return problem("BROKER_UNAVAILABLE", "the MQTT broker cannot be reached; retry later")


def _vehicle_fields(message: str) -> list[dict]:
    """A vehicle's 404 names both path parameters: together they are its id."""
    return [{"field": f"path.{name}", "message": message}
            for name in ("manufacturer", "serial_number")]


def _no_order(dispatch_id: str, manufacturer: str, serial_number: str) -> Response:
    return problem("NOT_FOUND", f"no order {dispatch_id} to {manufacturer}/{serial_number} for "
                                "this API key", [{"field": "path.dispatch_id",
                                                  "message": "not sent to this vehicle"}])


def _heard(http: Request, manufacturer: str, serial_number: str, sending: bool = False
           ) -> tuple[MasterControl, Heard | None] | Response:
    """Master control and what the vehicle last sent (None if nothing yet), if this key has
    the vehicle; else 404; 503 when `sending` and the broker is away."""
    fleet: Fleet = http.app.state.fleet
    if fleet.master is None or not fleet.vehicles.allows(owner(http), manufacturer,
                                                         serial_number):
        return problem("NOT_FOUND", f"no vehicle {manufacturer}/{serial_number} for this API "
                                    "key" + ("" if fleet.master else
                                             " (the service runs without --mqtt)"),
                       _vehicle_fields("not a vehicle of this API key"))
    if sending and not fleet.master.connected:
        return _broker_away()
    return fleet.master, fleet.master.vehicle(manufacturer, serial_number)


def _unheard(manufacturer: str, serial_number: str) -> Response:
    """404 for a vehicle of this key that has published nothing this replica heard: it may
    not exist (a misspelt serial number), so nothing is sent to it either."""
    return problem("NOT_FOUND", f"nothing heard from {manufacturer}/{serial_number} yet",
                   _vehicle_fields("nothing heard from this vehicle"))


def _vehicle(heard: Heard) -> Vehicle:
    reports = heard.reports
    return Vehicle(manufacturer=heard.manufacturer, serial_number=heard.serial_number,
                   connection=reports.get("connection"), state=reports.get("state"),
                   factsheet=reports.get("factsheet"),
                   received=dt.datetime.fromtimestamp(heard.received, dt.UTC))


def _dispatch(stored: Stored, replan: str | None = None, reason: str | None = None
              ) -> JSONResponse:
    body = Dispatch(
        id=stored.id, manufacturer=stored.manufacturer, serial_number=stored.serial_number,
        plan_id=stored.plan_id, controller=stored.controller, status=stored.status,
        order_update_id=stored.order_update_id, released_nodes=stored.released,
        nodes=len(stored.order["nodes"]), errors=stored.errors,
        created=dt.datetime.fromtimestamp(stored.created, dt.UTC),
        updated=dt.datetime.fromtimestamp(stored.updated, dt.UTC),
        replaces=stored.replaces, replaced_by=stored.replaced_by, replan=replan,
        replan_reason=reason)
    return JSONResponse(body.model_dump(mode="json"), headers={
        "Location": f"/v1/vehicles/{stored.manufacturer}/{stored.serial_number}/orders/"
                    f"{stored.id}"})


def _refused(refusal: rules.Refusal) -> Response:
    return problem(refusal.code, refusal.detail, [{"field": refusal.field,
                                                   "message": refusal.detail}])


@router.get("/v1/vehicles", response_model=VehicleList, responses=documented(*AUTH_ERRORS))
async def list_vehicles(http: Request):
    """Every vehicle of this API key that master control has heard from, with what it last
    published (connection, state, factsheet)."""
    fleet: Fleet = http.app.state.fleet
    who = owner(http)
    heard = [] if fleet.master is None else fleet.master.vehicles()
    return VehicleList(vehicles=[_vehicle(v) for v in heard
                                 if fleet.vehicles.allows(who, v.manufacturer,
                                                          v.serial_number)])


@router.get("/v1/vehicles/{manufacturer}/{serial_number}", response_model=Vehicle,
            responses=documented(*VEHICLE_ERRORS))
async def get_vehicle(manufacturer: Name, serial_number: Name, http: Request):
    """The vehicle's last connection, state and factsheet."""
    found = _heard(http, manufacturer, serial_number)
    if isinstance(found, Response):
        return found
    if found[1] is None:
        return _unheard(manufacturer, serial_number)
    return _vehicle(found[1])


@router.post("/v1/vehicles/{manufacturer}/{serial_number}/orders", status_code=202,
             response_model=Dispatch, responses=ORDER_ERRORS)
async def send_order(manufacturer: Name, serial_number: Name, body: OrderRequest,
                     http: Request):
    """Sends a stored plan (`plan_id`), or one planned now to `goal` from the vehicle's
    agvPosition, as a VDA 5050 order: a base of a few nodes released, the rest as horizon,
    the base extended by order updates as the vehicle's state shows progress. 202 with the
    dispatch; its status follows the vehicle's state."""
    found = _heard(http, manufacturer, serial_number, sending=True)
    if isinstance(found, Response):
        return found
    master, heard = found
    state = None if heard is None else heard.reports.get("state")
    if state is None:
        return problem("NOT_FOUND", f"no state from {manufacturer}/{serial_number} yet: its "
                                    "position and maps are needed",
                       _vehicle_fields("no state heard from this vehicle"))
    plan_id = body.plan_id
    if plan_id is None:
        planned = await _plan_from_vehicle(http, body, state, heard.reports.get("factsheet"))
        if isinstance(planned, Response):
            return planned
        plan_id = planned
    stored = await _send_plan(http, master, heard, plan_id, body.controller)
    if isinstance(stored, Response):
        return stored
    response = _dispatch(stored)
    response.status_code = 202
    return response


async def _send_plan(http: Request, master: MasterControl, heard: Heard, plan_id: str,
                     controller: str, replaces: str | None = None) -> Stored | Response:
    """The stored plan checked against the vehicle's last state and factsheet, rendered as a
    new order (a new orderId, orderUpdateId 0) and stored as a dispatch for master control to
    publish; or the problem."""
    fleet: Fleet = http.app.state.fleet
    who = owner(http)
    state, factsheet = heard.reports.get("state"), heard.reports.get("factsheet")
    manufacturer, serial_number = heard.manufacturer, heard.serial_number
    found = await asyncio.to_thread(fleet.store.get_plan_and_request, plan_id, who)
    if found is None:
        return no_plan(plan_id, "plan_id")
    refusal = await asyncio.to_thread(_plan_refusal, *found, state, factsheet)
    if refusal is not None:
        return _refused(refusal)
    rendered = await render(http, plan_id, {
        "kind": "order", "controller": controller, "manufacturer": manufacturer,
        "serial_number": serial_number, "order_id": str(uuid.uuid4()), "order_update_id": 0,
        "map_id": None, "timestamp": dt.datetime.now(dt.UTC).isoformat()}, on_map=True)
    if isinstance(rendered, Response):
        return rendered
    order = json.loads(rendered)
    refusal = rules.start_refusal(order, state)
    if refusal is not None:
        return _refused(refusal)
    stored = await asyncio.to_thread(
        fleet.store.create_dispatch, who, manufacturer, serial_number, plan_id, controller,
        order, rules.first_base(order, master.settings.base_ahead), replaces)
    if stored is None:
        return problem("VEHICLE_BUSY", f"{manufacturer}/{serial_number} has an order still "
                                       "running: cancel it (instant action cancelOrder) first")
    master.wake()
    return stored


def _plan_refusal(request: str, plan: str, state: dict, factsheet: dict | None
                  ) -> rules.Refusal | None:
    """MAP_MISMATCH or ROBOT_MISMATCH for the stored plan (its texts) on this vehicle."""
    refusal = rules.map_refusal(json.loads(plan).get("map"), state)
    if refusal is not None:
        return refusal
    robot = PlanRequest.model_validate_json(request).robot.model_dump()
    return rules.robot_refusal(robot, _factsheet_robot(factsheet))


def _factsheet_robot(factsheet: dict | None) -> dict | None:
    """The robot the vehicle's factsheet gives, as a plan request's robot; None without a
    usable factsheet."""
    if factsheet is None:
        return None
    try:
        return RobotIn.model_validate({"factsheet": factsheet}).model_dump()
    except ValidationError:
        return None


async def _plan_from_vehicle(http: Request, body: OrderRequest, state: dict,
                             factsheet: dict | None) -> str | Response:
    """A plan to `body.goal` from the vehicle's agvPosition, its factsheet the robot, on the
    stored map its state enables, planned in the pool and stored: its id, or the problem."""
    position = state.get("agvPosition")
    if position is None or not position.get("positionInitialized", False):
        return _refused(rules.Refusal("START_NOT_AT_VEHICLE", "the vehicle reports no "
                                      "initialized agvPosition to plan from", "goal"))
    if _factsheet_robot(factsheet) is None:
        return _refused(rules.Refusal("ROBOT_MISMATCH", "the vehicle has published no usable "
                                      "factsheet to plan for", "goal"))
    enabled = [m for m in state.get("maps", []) if m.get("mapStatus") == "ENABLED"
               and m.get("mapVersion", "").isdigit()]
    if not enabled:
        return _refused(rules.Refusal("MAP_MISMATCH", "the vehicle's state.maps enables no "
                                      "stored map version to plan on", "goal"))
    turning = body.goal.theta is not None and abs(math.remainder(
        body.goal.theta - position["theta"], 2 * math.pi)) > 1e-9
    sections = REGISTRY.get(body.controller).turning_sections() if turning else {}
    if sections is None:
        turners = [n for n in REGISTRY.names() if REGISTRY.get(n).turning_sections()]
        return problem("INVALID_REQUEST", f"{body.controller} holds the vehicle's heading "
                       f"({position['theta']:.4g} rad): only {', '.join(turners)} turn to "
                       "goal.theta", [{"field": "goal.theta",
                                       "message": f"needs controller {' or '.join(turners)}"}])
    try:
        request = PlanRequest.model_validate({
            "start": {"x": position["x"], "y": position["y"], "theta": position["theta"]},
            "goal": body.goal.model_dump(exclude_none=True), "robot": {"factsheet": factsheet},
            "map": {"id": enabled[0]["mapId"], "version": int(enabled[0]["mapVersion"])},
            "controllers": [body.controller], "validate": False, **sections})
    except ValidationError as error:
        first = error.errors()[0]
        return problem("INVALID_REQUEST", f"the vehicle's report cannot be planned from: "
                       f"{first['msg']}", [{"field": "goal", "message": first["msg"]}])
    return await _plan_and_store(http, request)


@router.get("/v1/vehicles/{manufacturer}/{serial_number}/orders/{dispatch_id}",
            response_model=Dispatch, responses=documented(*VEHICLE_ERRORS))
async def get_order(manufacturer: Name, serial_number: Name, dispatch_id: str, http: Request):
    """The dispatch and its status, as the vehicle's state last showed it."""
    found = _heard(http, manufacturer, serial_number)
    if isinstance(found, Response):
        return found
    stored = await asyncio.to_thread(http.app.state.fleet.store.get_dispatch, dispatch_id,
                                     owner(http))
    if stored is None or (stored.manufacturer, stored.serial_number) != (manufacturer,
                                                                        serial_number):
        return _no_order(dispatch_id, manufacturer, serial_number)
    return _dispatch(stored)


@router.post("/v1/vehicles/{manufacturer}/{serial_number}/orders/{dispatch_id}/replan",
             status_code=202, response_model=Dispatch, responses=documented(
                 *VEHICLE_ERRORS, *SENDING_ERRORS,
                 (409, "VEHICLE_BUSY: the dispatch has ended, or its base grew meanwhile "
                       "(retry)"),
                 (422, "the plan request's codes, for the new goal; for a new plan_id, "
                       "ROBOT_MISMATCH and MAP_MISMATCH as for an order; after a base change, "
                       "the order codes (START_NOT_AT_VEHICLE, ...) for the new order"),
                 (504, "TIMEOUT: planning or rendering passed its deadline, or the vehicle "
                       "did not report the cancelOrder of a base change finished")))
async def replan(manufacturer: Name, serial_number: Name, dispatch_id: str,
                 body: ReplanRequest, http: Request):
    """A new goal (planned from the base's last node), or a new stored plan, for the running
    dispatch. When the new whole order keeps the released base the vehicle holds, node for
    node and edge for edge, only its horizon changes: an order update (`replan`: horizon).
    When it would change the base (any node or edge of it, the whole order released, or the
    goal back along the base: service/fleet/dispatch.py base_change, base_difference),
    master control sends cancelOrder, waits for the vehicle's state to show it finished, and
    sends a new order planned from the vehicle's agvPosition to the goal (`replan`: base;
    the answer is the new dispatch, which `replaces` the old, and the old, cancelled, is
    `replaced_by` it)."""
    found = _heard(http, manufacturer, serial_number, sending=True)
    if isinstance(found, Response):
        return found
    master, heard = found
    fleet: Fleet = http.app.state.fleet
    who = owner(http)
    stored = await asyncio.to_thread(fleet.store.get_dispatch, dispatch_id, who)
    if stored is None or (stored.manufacturer, stored.serial_number) != (manufacturer,
                                                                        serial_number):
        return _no_order(dispatch_id, manufacturer, serial_number)
    if stored.status not in ACTIVE:
        return problem("VEHICLE_BUSY", f"order {dispatch_id} is {stored.status}: send a new "
                                       "order")
    plan_id = stored.plan_id if body.plan_id is None else body.plan_id
    texts = await asyncio.to_thread(fleet.store.get_plan_and_request, plan_id, who)
    if texts is None:
        return no_plan(plan_id, "plan_id" if body.plan_id else "goal")
    state = None if heard is None else heard.reports.get("state")
    goal = body.goal or PlanRequest.model_validate_json(texts[0]).goal
    reason = rules.base_change(stored, state, goal.model_dump())
    if reason is not None:
        return await _change_base(http, master, stored, texts, goal, reason)
    candidate = await _candidate(http, state or {}, None if heard is None else
                                 heard.reports.get("factsheet"), stored, texts, body)
    if isinstance(candidate, Response):
        return candidate
    new_plan, candidate = candidate
    reason = rules.base_difference(stored, state, candidate)
    if reason is not None:
        return await _change_base(http, master, stored, texts, goal, reason)
    if not await asyncio.to_thread(
            fleet.store.update_dispatch, stored, order=candidate, plan_id=new_plan,
            order_update_id=stored.order_update_id + 1, base_from=stored.released - 1,
            sent_at=None):
        return problem("VEHICLE_BUSY", f"order {dispatch_id} changed meanwhile (its base grew "
                                       "or it ended): retry")
    master.wake()
    response = _dispatch(await asyncio.to_thread(fleet.store.get_dispatch, stored.id),
                         "horizon")
    response.status_code = 202
    return response


async def _candidate(http: Request, state: dict, factsheet: dict | None, stored: Stored,
                     texts: tuple[str, str], body: ReplanRequest
                     ) -> tuple[str, dict] | Response:
    """The replan's plan and new whole order under the dispatch's orderId: for a goal, the
    base as sent and a horizon planned from its last node (dispatch.py replanned); for a plan,
    that plan's order (checked against the vehicle as a new order's plan is); or the problem.
    The plan becomes the dispatch's plan_id, so that a later GET (and a later replan, which
    plans with its request) shows the replan, not the order first sent."""
    if body.plan_id is None:
        stitch = stored.order["nodes"][stored.released - 1]["nodePosition"]
        plan_id = await _replan(http, texts, Pose(x=stitch["x"], y=stitch["y"],
                                                  theta=stitch["theta"]), body.goal)
        if isinstance(plan_id, Response):
            return plan_id
    else:
        plan_id = body.plan_id
        refusal = await asyncio.to_thread(_plan_refusal, *texts, state, factsheet)
        if refusal is not None:
            return _refused(refusal)
    rendered = await render(http, plan_id, {
        "kind": "order", "controller": stored.controller, "manufacturer": stored.manufacturer,
        "serial_number": stored.serial_number, "order_id": stored.id, "order_update_id": 0,
        "map_id": None, "timestamp": dt.datetime.now(dt.UTC).isoformat()}, on_map=True)
    if isinstance(rendered, Response):
        return rendered
    order = json.loads(rendered)
    return plan_id, rules.replanned(stored, order) if body.plan_id is None else order


async def _replan(http: Request, texts: tuple[str, str], start: Pose, goal: Position
                  ) -> str | Response:
    """The plan request of `texts` (its robot, map version and settings: a stored request
    names the map version it ran on) from `start` to `goal`, planned in the pool and
    stored: its id, or the problem."""
    request = PlanRequest.model_validate_json(texts[0]).model_copy(update={
        "start": start, "goal": goal, "validate_": False})
    return await _plan_and_store(http, request)


async def _change_base(http: Request, master: MasterControl, stored: Stored,
                       texts: tuple[str, str], goal: Position, reason: str) -> Response:
    """cancelOrder, the vehicle's state showing it finished (or the order ended otherwise),
    then a new order from where the vehicle stopped to `goal` (planned as `texts` was); the
    old dispatch points to it."""
    fleet: Fleet = http.app.state.fleet
    vehicle = (stored.manufacturer, stored.serial_number)
    try:
        sent = await asyncio.to_thread(master.instant_action, *vehicle, "cancelOrder", {})
    except BrokerUnavailable:
        return _broker_away()
    deadline = time.monotonic() + master.settings.cancel_wait_s
    ended = stored
    while ended.status in ACTIVE:
        if time.monotonic() > deadline:
            return problem("TIMEOUT", f"the replan changes the base of order {stored.id} "
                           f"({reason}): cancelOrder {sent['actions'][0]['actionId']} was "
                           "sent, but the vehicle has not reported it finished within "
                           f"{master.settings.cancel_wait_s:g} s; the order becomes cancelled "
                           "when it does, then send a new order")
        await asyncio.sleep(CANCEL_POLL_S)
        ended = await asyncio.to_thread(fleet.store.get_dispatch, stored.id)
    heard = master.vehicle(*vehicle)
    position = heard.reports["state"].get("agvPosition")
    if position is None or not position.get("positionInitialized", False):
        return _refused(rules.Refusal("START_NOT_AT_VEHICLE", "the order was cancelled, but "
                                      "the vehicle reports no initialized agvPosition to "
                                      "plan from", "goal"))
    plan_id = await _replan(http, texts, Pose(x=position["x"], y=position["y"],
                                              theta=position["theta"]), goal)
    if isinstance(plan_id, Response):
        return plan_id
    new = await _send_plan(http, master, heard, plan_id, stored.controller, stored.id)
    if isinstance(new, Response):
        return new
    await asyncio.to_thread(fleet.store.update_dispatch, ended, replaced_by=new.id)
    response = _dispatch(new, "base", reason)
    response.status_code = 202
    return response


@router.post("/v1/vehicles/{manufacturer}/{serial_number}/instant-actions", status_code=202,
             response_model=InstantActionSent,
             responses=ACTION_ERRORS)
async def send_instant_action(manufacturer: Name, serial_number: Name,
                              body: InstantActionRequest, http: Request):
    """Publishes one instant action (cancelOrder, startPause, stopPause, initPosition,
    stateRequest, factsheetRequest) to a vehicle master control has heard from (404 as for
    GET otherwise). A cancelOrder cancels the vehicle's running dispatch once its state
    reports the action finished."""
    found = _heard(http, manufacturer, serial_number)
    if isinstance(found, Response):
        return found
    if found[1] is None:
        return _unheard(manufacturer, serial_number)
    try:
        message = await asyncio.to_thread(found[0].instant_action, manufacturer,
                                          serial_number, body.action_type, body.parameters)
    except BrokerUnavailable:
        return _broker_away()
    return InstantActionSent(action_id=message["actions"][0]["actionId"],
                             header_id=message["headerId"], message=message)


async def _plan_and_store(http: Request, request: PlanRequest) -> str | Response:
    """Plan `request` (a goal for a vehicle, from where it stands) in the pool on the map it
    names and store it: its plan id, or the problem (a map problem blamed on `goal`)."""
    fleet: Fleet = http.app.state.fleet
    try:
        map_data = await maps.resolve(fleet.store, owner(http), request.map)
    except MecaplanError as error:
        return problem(error.code, error.detail, [{"field": "goal", "message": error.detail}])
    result = await compute(http, request, map_data)
    if isinstance(result, Response):
        return result
    return await asyncio.to_thread(fleet.store.put_plan, owner(http),
                                   request.model_dump_json(by_alias=True), result)
