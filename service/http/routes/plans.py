"""POST /v1/plans and GET /v1/plans/{id}: plan in a worker, store, answer in the form asked.

Every synchronous plan is stored (owned by the API key, kept for the retention) before it is
answered, and its Idempotency-Key honoured (service/http/idempotency.py). The request runs in
the worker pool (service/planning/pool.py); this module only dispatches and answers.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Body, Request
from fastapi.responses import Response

from planners.errors import MecaplanError
from service.contract.plan_request import PLAN_EXAMPLE, MapRef, PlanRequest, cross_field_errors
from service.contract.problems import DOMAIN_CODES
from service.fleet import maps
from service.fleet.context import Fleet
from service.http.deps import PLAN_200, Answer, AnswerForm, StrictJsonRoute, owner
from service.http.idempotency import IDEMPOTENCY_HEADER, once
from service.http.problems import (
    ANY_ROUTE,
    AUTH_ERRORS,
    IDEMPOTENCY_ERRORS,
    NOT_FOUND,
    POOL_ERRORS,
    RETRY,
    declared,
    documented,
    no_plan,
    pool_problem,
    problem,
)
from service.planning.pool import (
    DomainFailure,
)

router = APIRouter(route_class=StrictJsonRoute)

PLAN_RESPONSES = PLAN_200 | ANY_ROUTE | declared(*AUTH_ERRORS, *IDEMPOTENCY_ERRORS,
    (415, "UNSUPPORTED_MEDIA_TYPE: a Content-Type other than JSON, or a Content-Encoding on the "
          "body (send it as application/json, uncompressed)"),
    (422, "INVALID_REQUEST (with the offending fields; also malformed JSON, invalid UTF-8, "
          "nesting deeper than 32, a repeated key), or a request the domain refuses: "
          + ", ".join(DOMAIN_CODES)),
    (500, "WORKER_CRASHED: the worker died (native crash); the next request is served. "
          "INTERNAL_ERROR: a bug; it is logged with the request id"),
    (503, "OVERLOADED: the queue is full, or too many open connections"),
    (504, "TIMEOUT: the request passed its deadline"),
)
PLAN_RESPONSES[503]["headers"] = RETRY


@router.post("/v1/plans", responses=PLAN_RESPONSES, openapi_extra=IDEMPOTENCY_HEADER)
async def create_plan(http: Request, form: Answer, request: PlanRequest = Body(  # noqa: B008
        openapi_examples={"case study": {"summary": "The paper's case study",
                                         "value": PLAN_EXAMPLE}})):
    """Plan, store the answer, replay it for a repeated Idempotency-Key."""
    fleet: Fleet = http.app.state.fleet
    who = owner(http)

    async def run():
        try:
            map_data = await maps.resolve(fleet.store, who, request.map)
        except MecaplanError as error:
            return problem(error.code, error.detail, [{"field": error.field,
                                                       "message": error.detail}])
        result = await compute(http, request, map_data)
        if isinstance(result, Response):
            return result
        # Stored with the map version it ran on, so that its exports find it from the
        # request's few bytes, never parsing the payload here.
        stored = request if map_data is None else request.model_copy(
            update={"map": MapRef(id=map_data.id, version=map_data.version)})
        plan_id = await asyncio.to_thread(fleet.store.put_plan, who,
                                          stored.model_dump_json(by_alias=True), result)
        return plan_id, await form.answer(result)

    async def replay(plan_id: str) -> Response:
        return await _stored_plan(fleet, plan_id, who, form)

    return await once(http, run, replay)


async def compute(http: Request, request: PlanRequest, map_data=None) -> dict | Response:
    """The plan's payload from a worker, or the problem that answers it."""
    errors = cross_field_errors(request)
    if errors:
        return problem("INVALID_REQUEST", errors[0]["message"], errors)
    pool = http.app.state.pool
    try:
        result = await pool.run(request, map_data=map_data)
    except POOL_ERRORS as error:
        return pool_problem(error, http, pool, "pipeline")
    if isinstance(result, DomainFailure):
        return problem(result.code, result.detail, [{"field": result.field or "body",
                                                     "message": result.detail}],
                       reason=result.reason)
    http.app.state.metrics.observe_payload(result)
    return result


async def _stored_plan(fleet: Fleet, plan_id: str, who: str, form: AnswerForm) -> Response:
    plan = await asyncio.to_thread(fleet.store.get_plan, plan_id, who)
    if plan is None:
        return no_plan(plan_id)
    return await form.answer(plan)


@router.get("/v1/plans/{plan_id}",
            responses=PLAN_200 | documented(*NOT_FOUND, *AUTH_ERRORS))
async def get_plan(plan_id: str, http: Request, form: Answer):
    """A stored plan, as POST /v1/plans answered it (in the form asked for now)."""
    return await _stored_plan(http.app.state.fleet, plan_id, owner(http), form)
