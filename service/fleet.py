"""The fleet routes: stored plans, durable jobs, idempotency keys, callbacks, API keys.

`install` wires them into the app made by service.app.create_app, `start`/`stop` run in its
lifespan, and `create_plan` wraps POST /v1/plans so that every synchronous plan is stored and
its Idempotency-Key honoured. Idempotency: the same key (per API key) with the same body,
compared as canonical JSON, replays the first answer; another body is 409
IDEMPOTENCY_KEY_REUSED; a request whose key is held by one still being served is 409
IDEMPOTENCY_KEY_IN_USE (it does not wait). A request that failed releases its key.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Body, FastAPI, Request
from fastapi.responses import JSONResponse, Response

from service import maps
from service.app import (
    ANY_ROUTE,
    AUTH_ERRORS,
    IDEMPOTENCY_ERRORS,
    PLAN_200,
    TITLES,
    Answer,
    AnswerForm,
    StrictJsonRoute,
    declared,
    problem,
)
from service.auth import ApiKeyGuard, load_keys
from service.callbacks import Allowlist, NotAllowed, Webhooks, secret_bytes
from service.fleet_cli import FleetSettings
from service.fleet_schemas import BatchRequest, JobItem, JobRequest, JobResource, Progress
from service.jobs import JobRunner, RunnerSettings
from service.responses import Problem
from service.schemas import PLAN_EXAMPLE, PlanRequest, cross_field_errors
from service.store import Job, Store, database_url

log = logging.getLogger("mecaplan.fleet")
router = APIRouter(route_class=StrictJsonRoute)


def _documented(*pairs: tuple[int, str]) -> dict:
    """What any route can answer (400, 404, 405, 408, 413, 500, 503), a malformed id or body
    (422), and these."""
    return ANY_ROUTE | declared((422, "INVALID_REQUEST: a malformed id or body"), *pairs)


NOT_FOUND = ((404, "NOT_FOUND: no such resource for this API key (or it expired)"),)


@dataclass
class Fleet:
    """What the fleet routes share in one replica, made at startup."""

    store: Store
    webhooks: Webhooks | None
    runner: JobRunner | None = None

    async def deliver(self, job: Job) -> bool:
        """The job's callback: the job resource, signed; the same webhook-id on every try."""
        body = resource(job).model_dump_json().encode()
        return await self.webhooks.deliver(job.callback_url, f"job_{job.id}", body)


def install(app: FastAPI, settings: FleetSettings) -> None:
    """Routes and, with keys configured, the key guard (outermost: 401 before any body)."""
    app.state.fleet_settings = settings
    if settings.api_keys_file:
        keys = load_keys(settings.api_keys_file)
        if not keys:
            raise ValueError(f"{settings.api_keys_file} holds no API key: add one with "
                             f"`mecaplan keys add NAME --file {settings.api_keys_file}`")
        app.add_middleware(ApiKeyGuard, keys=keys, problem=problem)
    app.include_router(router)
    app.include_router(maps.router)


async def start(app: FastAPI) -> None:
    settings: FleetSettings = app.state.fleet_settings
    store = await asyncio.to_thread(Store, settings.database_url or database_url(
        settings.data_dir), settings.retention_days * 86400.0)
    webhooks = None if not settings.webhook_secret else Webhooks(
        secret_bytes(settings.webhook_secret), Allowlist.parse(settings.callback_allow))
    fleet = Fleet(store, webhooks)
    pool = app.state.pool
    fleet.runner = JobRunner(store, pool, RunnerSettings(settings.replica, settings.lease_s,
                                                         capacity=pool.size),
                             None if webhooks is None else fleet.deliver)
    await fleet.runner.start()
    app.state.fleet = fleet


async def stop(app: FastAPI) -> None:
    """Before the pool stops: the runner hands back its items and ends its deliveries."""
    fleet: Fleet = app.state.fleet
    await fleet.runner.stop()
    await asyncio.to_thread(fleet.store.close)


def _owner(http: Request) -> str:
    """The API key id, or "" when the service runs without keys (everything is shared)."""
    return getattr(http.state, "key_id", "")


def _canonical(body: bytes) -> bytes:
    return json.dumps(json.loads(body), sort_keys=True, separators=(",", ":"),
                      ensure_ascii=False).encode()


async def _once(http: Request, run: Callable[[], Awaitable[Response | tuple[str, Response]]],
                replay: Callable[[str], Awaitable[Response]]) -> Response:
    """`run` once per Idempotency-Key: it answers a problem, or the new resource's id and the
    answer; a later request with the key gets `replay(id)`."""
    key = http.headers.get("idempotency-key")
    if key is None:
        outcome = await run()
        return outcome if isinstance(outcome, Response) else outcome[1]
    if not 1 <= len(key) <= 255:
        return problem("INVALID_REQUEST", "an Idempotency-Key is 1 to 255 characters",
                       [{"field": "Idempotency-Key", "message": "1 to 255 characters"}])
    store, owner = http.app.state.fleet.store, _owner(http)
    fingerprint = hashlib.sha256(http.url.path.encode() + b"\n" + _canonical(
        await http.body())).hexdigest()
    held = await asyncio.to_thread(store.begin_idempotent, owner, key, fingerprint,
                                   2 * http.app.state.pool.deadline_s)
    if held.state == "reused":
        return problem("IDEMPOTENCY_KEY_REUSED", "this Idempotency-Key was used with another "
                                                 "body; use a new key for a new request")
    if held.state == "in_use":
        return problem("IDEMPOTENCY_KEY_IN_USE", "the first request with this Idempotency-Key "
                                                 "is still being served; retry later")
    if held.state == "done":
        answer = await replay(held.resource)
        answer.headers["Idempotent-Replayed"] = "true"
        return answer
    try:
        outcome = await run()
    except BaseException:
        await asyncio.to_thread(store.forget_idempotent, owner, key)
        raise
    if isinstance(outcome, Response):
        await asyncio.to_thread(store.forget_idempotent, owner, key)
        return outcome
    await asyncio.to_thread(store.complete_idempotent, owner, key, outcome[0])
    return outcome[1]


async def create_plan(http: Request, request: PlanRequest,
                      compute: Callable[[PlanRequest, object], Awaitable[dict | Response]],
                      form: AnswerForm) -> Response:
    """POST /v1/plans around the app's own `compute`: the plan is stored (owned by the API
    key, kept for the retention) before it is answered, in the `form` asked for (a replay
    too)."""
    fleet: Fleet = http.app.state.fleet
    owner = _owner(http)

    async def run():
        map_data = await maps.resolve(http, request)
        if isinstance(map_data, Response):
            return map_data
        result = await compute(request, map_data)
        if isinstance(result, Response):
            return result
        plan_id = await asyncio.to_thread(fleet.store.put_plan, owner,
                                          request.model_dump_json(by_alias=True), result)
        return plan_id, await form.answer(result)

    async def replay(plan_id: str) -> Response:
        return await _stored_plan(fleet, plan_id, owner, form)

    return await _once(http, run, replay)


async def _stored_plan(fleet: Fleet, plan_id: str, owner: str, form: AnswerForm) -> Response:
    plan = await asyncio.to_thread(fleet.store.get_plan, plan_id, owner)
    if plan is None:
        return problem("NOT_FOUND", f"no plan {plan_id} for this API key (plans are kept for "
                                    f"the retention)")
    return await form.answer(plan)


@router.get("/v1/plans/{plan_id}",
            responses=PLAN_200 | _documented(*NOT_FOUND, *AUTH_ERRORS))
async def get_plan(plan_id: str, http: Request, form: Answer):
    """A stored plan, as POST /v1/plans answered it (in the form asked for now)."""
    return await _stored_plan(http.app.state.fleet, plan_id, _owner(http), form)


def _item_problem(facts: dict) -> Problem:
    code = facts["code"] if facts["code"] in TITLES else "INVALID_REQUEST"
    rendered = problem(code, facts["detail"], [{"field": facts["field"] or "body",
                                                "message": facts["detail"]}])
    return Problem.model_validate_json(rendered.body)


def resource(job: Job) -> JobResource:
    counts = {status: 0 for status in ("queued", "running", "succeeded", "failed", "cancelled")}
    for item in job.items:
        counts[item.status] += 1
    return JobResource(
        id=job.id, status=job.status, callback_url=job.callback_url,
        created=datetime.fromtimestamp(job.created, UTC),
        updated=datetime.fromtimestamp(job.updated, UTC),
        progress=Progress(total=len(job.items), **counts),
        items=[JobItem(index=i.index, status=i.status, plan_id=i.plan_id, attempts=i.attempts,
                       problem=None if i.problem is None else _item_problem(i.problem))
               for i in job.items])


def _job_response(job: Job, status_code: int = 200) -> JSONResponse:
    return JSONResponse(resource(job).model_dump(mode="json"), status_code=status_code,
                        headers={"Location": f"/v1/jobs/{job.id}"})


@router.post("/v1/jobs", status_code=202, response_model=JobResource,
             responses=_documented((422, "INVALID_REQUEST, CALLBACK_NOT_ALLOWED"),
                                   *IDEMPOTENCY_ERRORS, *AUTH_ERRORS))
async def submit_job(http: Request, body: Annotated[JobRequest, Body(openapi_examples={
        "one plan": {"summary": "One plan request", "value": PLAN_EXAMPLE},
        "batch": {"summary": "A batch", "value": {"items": [PLAN_EXAMPLE, PLAN_EXAMPLE]}}})]):
    """Queues a plan request, or a batch of them, and answers 202 once the job is committed
    to the database: it is run even if this replica dies (another, or this one restarted,
    takes it up). Poll the `Location`, or name a `callback_url`."""
    fleet: Fleet = http.app.state.fleet
    owner = _owner(http)
    batch = isinstance(body, BatchRequest)
    items = body.items if batch else [body]
    errors = [{"field": f"items.{i}.{e['field']}" if batch else e["field"],
               "message": e["message"]}
              for i, item in enumerate(items) for e in cross_field_errors(item) + (
                  [] if item.map is None else [{"field": "map", "message": "a job cannot name "
                                                "a map yet; POST /v1/plans can"}])]
    if errors:
        return problem("INVALID_REQUEST", errors[0]["message"], errors)
    callback_url = body.callback_url if batch else None

    async def run():
        if callback_url is not None:
            try:
                if fleet.webhooks is None:
                    raise NotAllowed("this deployment sends no callbacks (no allowlist)")
                await fleet.webhooks.allowlist.resolve(callback_url)
            except NotAllowed as refused:
                return problem("CALLBACK_NOT_ALLOWED", str(refused),
                               [{"field": "callback_url", "message": str(refused)}])
        job_id = await asyncio.to_thread(
            fleet.store.create_job, owner, [i.model_dump_json(by_alias=True) for i in items],
            callback_url)
        fleet.runner.wake()
        return job_id, await replay(job_id)

    async def replay(job_id: str) -> Response:
        job = await asyncio.to_thread(fleet.store.get_job, job_id, owner)
        return _job_response(job, 202) if job is not None else _no_job(job_id)

    return await _once(http, run, replay)


def _no_job(job_id: str) -> Response:
    return problem("NOT_FOUND", f"no job {job_id} for this API key (jobs are kept for the "
                                f"retention)")


@router.get("/v1/jobs/{job_id}", response_model=JobResource,
            responses=_documented(*NOT_FOUND, *AUTH_ERRORS))
async def get_job(job_id: str, http: Request):
    """The job's status, progress and, per item, its plan id or problem."""
    job = await asyncio.to_thread(http.app.state.fleet.store.get_job, job_id, _owner(http))
    return _no_job(job_id) if job is None else _job_response(job)


@router.delete("/v1/jobs/{job_id}", response_model=JobResource,
               responses=_documented(*NOT_FOUND, (409, "JOB_NOT_CANCELLABLE: it has finished"),
                                     *AUTH_ERRORS))
async def cancel_job(job_id: str, http: Request):
    """Cancels the job's items not yet finished; a running item's worker is stopped (within a
    third of the lease, by the replica running it)."""
    fleet: Fleet = http.app.state.fleet
    job, cancelled = await asyncio.to_thread(fleet.store.cancel_job, job_id, _owner(http))
    if job is None:
        return _no_job(job_id)
    if not cancelled:
        return problem("JOB_NOT_CANCELLABLE", f"the job has finished: {job.status}")
    fleet.runner.wake()  # its callback, if any, is due
    return _job_response(job)
