"""POST /v1/jobs, GET and DELETE /v1/jobs/{id}: durable jobs of plan requests.

A job is committed to the store before it is answered, so it runs even if this replica dies;
the job runner (service/fleet/jobs.py) runs its items on the worker pool. An item naming a map
is pinned to a version at submission (the latest, unless it names one): a map the key does not
have is 422 MAP_NOT_FOUND naming the item's map.id or map.version.
"""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Body, Request
from fastapi.responses import JSONResponse, Response

from planners.errors import MecaplanError
from service.contract.fleet import BatchRequest, JobRequest, JobResource
from service.contract.plan_request import PLAN_EXAMPLE, cross_field_errors
from service.fleet import maps
from service.fleet.callbacks import NotAllowed
from service.fleet.context import Fleet, job_resource
from service.fleet.store import Job
from service.http.deps import StrictJsonRoute, owner
from service.http.idempotency import IDEMPOTENCY_HEADER, once
from service.http.problems import AUTH_ERRORS, IDEMPOTENCY_ERRORS, NOT_FOUND, documented, problem

router = APIRouter(route_class=StrictJsonRoute)


def _job_response(job: Job, status_code: int = 200) -> JSONResponse:
    return JSONResponse(job_resource(job).model_dump(mode="json"), status_code=status_code,
                        headers={"Location": f"/v1/jobs/{job.id}"})


def _item_field(batch: bool, i: int, name: str) -> str:
    """An item's field as the body's schema errors name it (the body is a tagged union):
    plan.NAME for one request, batch.items.I.NAME in a batch (docs/integration.md, Errors)."""
    return f"batch.items.{i}.{name}" if batch else f"plan.{name}"


@router.post("/v1/jobs", status_code=202, response_model=JobResource,
             responses=documented((422, "INVALID_REQUEST, CALLBACK_NOT_ALLOWED, MAP_NOT_FOUND "
                                         "(an item's map.id or map.version)"),
                                  *IDEMPOTENCY_ERRORS, *AUTH_ERRORS),
             openapi_extra=IDEMPOTENCY_HEADER)
async def submit_job(http: Request, body: Annotated[JobRequest, Body(openapi_examples={
        "one plan": {"summary": "One plan request", "value": PLAN_EXAMPLE},
        "batch": {"summary": "A batch", "value": {"items": [PLAN_EXAMPLE, PLAN_EXAMPLE]}}})]):
    """Queues a plan request, or a batch of them, and answers 202 once the job is committed
    to the database: it is run even if this replica dies (another, or this one restarted,
    takes it up). Poll the `Location`, or name a `callback_url`."""
    fleet: Fleet = http.app.state.fleet
    who = owner(http)
    batch = isinstance(body, BatchRequest)
    items = list(body.items) if batch else [body]
    errors = [{"field": _item_field(batch, i, e["field"]),
               "message": e["message"]}
              for i, item in enumerate(items) for e in cross_field_errors(item)]
    if errors:
        return problem("INVALID_REQUEST", errors[0]["message"], errors)
    for i, item in enumerate(items):  # a map named is pinned now: the latest, if no version
        if item.map is None:
            continue
        try:
            items[i] = item.model_copy(update={"map": await maps.pin(fleet.store, who,
                                                                     item.map)})
        except MecaplanError as error:
            field = _item_field(batch, i, error.field)
            return problem(error.code, error.detail, [{"field": field,
                                                       "message": error.detail}])
    callback_url = body.callback_url if batch else None

    async def run():
        if callback_url is not None:
            try:
                if fleet.webhooks is None:
                    raise NotAllowed("this deployment sends no callbacks (no allowlist)")
                await fleet.webhooks.allowlist.resolve(callback_url)
            except NotAllowed as refused:
                return problem("CALLBACK_NOT_ALLOWED", str(refused),
                               [{"field": "batch.callback_url", "message": str(refused)}])
        job_id = await asyncio.to_thread(
            fleet.store.create_job, who, [i.model_dump_json(by_alias=True) for i in items],
            callback_url)
        fleet.runner.wake()
        return job_id, await replay(job_id)

    async def replay(job_id: str) -> Response:
        job = await asyncio.to_thread(fleet.store.get_job, job_id, who)
        return _job_response(job, 202) if job is not None else _no_job(job_id)

    return await once(http, run, replay)


def _no_job(job_id: str) -> Response:
    return problem("NOT_FOUND", f"no job {job_id} for this API key", [{
        "field": "path.job_id", "message": "not stored (jobs are kept for the retention)"}])


@router.get("/v1/jobs/{job_id}", response_model=JobResource,
            responses=documented(*NOT_FOUND, *AUTH_ERRORS))
async def get_job(job_id: str, http: Request):
    """The job's status, progress and, per item, its plan id or problem."""
    job = await asyncio.to_thread(http.app.state.fleet.store.get_job, job_id, owner(http))
    return _no_job(job_id) if job is None else _job_response(job)


@router.delete("/v1/jobs/{job_id}", response_model=JobResource,
               responses=documented(*NOT_FOUND, (409, "JOB_NOT_CANCELLABLE: it has finished"),
                                    *AUTH_ERRORS))
async def cancel_job(job_id: str, http: Request):
    """Cancels the job's items not yet finished; a running item's worker is stopped (at once
    on this replica, within a third of the lease by another one running it)."""
    fleet: Fleet = http.app.state.fleet
    job, cancelled = await asyncio.to_thread(fleet.store.cancel_job, job_id, owner(http))
    if job is None:
        return _no_job(job_id)
    if not cancelled:
        return problem("JOB_NOT_CANCELLABLE", f"the job has finished: {job.status}", [{
            "field": "path.job_id", "message": f"finished: {job.status}"}])
    fleet.runner.stop_job(job_id)
    fleet.runner.wake()  # its callback, if any, is due
    return _job_response(job)
