"""The HTTP face of mecaplan: FastAPI app, problem+json errors, limits, the worker pool.

This is the only module that knows HTTP. Planning and simulation run in worker processes
(service/workers.py), so the event loop only parses, dispatches and answers. Every error
of every layer, from the protocol (service/guard.py) to the domain, is built by `problem`.
"""

from __future__ import annotations

import asyncio
import logging
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Annotated, Literal

from fastapi import APIRouter, Body, Depends, FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from starlette.exceptions import HTTPException
from starlette.responses import Response
from starlette.routing import Match

from service import strictjson
from service.compact import INCLUDES, compact
from service.fleet_cli import FleetSettings
from service.guard import MAX_BODY_BYTES, BodyLimit
from service.observability import Metrics, Observe
from service.responses import CompactPlan, Health, Plan, Problem, Ready
from service.schemas import PLAN_EXAMPLE, PlanRequest, cross_field_errors
from service.viewer import mount_viewer
from service.workers import DomainFailure, Overloaded, Timeout, WorkerCrashed, WorkerPool

PROBLEM_JSON = "application/problem+json"
RETRY_AFTER_S = 2
GZIP_MIN_BYTES, GZIP_LEVEL = 1000, 6  # level 9 took 2.5x as long for 3 % less (benchmarks.md)
log = logging.getLogger("mecaplan")

TITLES = {
    "BAD_REQUEST": "The request is not valid HTTP",
    "NOT_FOUND": "No such resource",
    "METHOD_NOT_ALLOWED": "The resource does not support this method",
    "REQUEST_TIMEOUT": "The request did not arrive in time",
    "INVALID_REQUEST": "The request is not valid",
    "START_OCCUPIED": "The start is too close to an obstacle",
    "GOAL_OCCUPIED": "The goal is too close to an obstacle",
    "START_OUTSIDE_BOUNDS": "The start is outside the bounds",
    "GOAL_OUTSIDE_BOUNDS": "The goal is outside the bounds",
    "NO_VALID_PATH": "No collision-free path was found",
    "WORK_TOO_LARGE": "The request needs more work than the service allows",
    "STAIRCASE_BLOCKED": "No staircase keeps the clearance on a leg",
    "PAYLOAD_TOO_LARGE": "The request body is too large",
    "OVERLOADED": "The service is at capacity",
    "NOT_READY": "The service cannot take requests yet",
    "TIMEOUT": "The request did not finish within its deadline",
    "WORKER_CRASHED": "The worker serving the request crashed",
    "INTERNAL_ERROR": "An internal error occurred",
    # the fleet API (service/fleet.py): stored plans, jobs, idempotency, callbacks, API keys
    "UNAUTHORIZED": "A valid API key is needed",
    "TOO_MANY_REQUESTS": "Over the API key's quota",
    "UNSUPPORTED_MEDIA_TYPE": "The request body's encoding is not accepted",
    "IDEMPOTENCY_KEY_REUSED": "The Idempotency-Key was used with another body",
    "IDEMPOTENCY_KEY_IN_USE": "A request with this Idempotency-Key is still being served",
    "CALLBACK_NOT_ALLOWED": "The callback URL is not on the allowlist",
    "JOB_NOT_CANCELLABLE": "The job has finished",
    # fleet formats (service/exports.py, service/formats/): factsheets, orders, paths
    "INVALID_FACTSHEET": "The VDA 5050 factsheet cannot give the robot",
    "UNSUPPORTED_KINEMATICS": "The vehicle is not an OMNI base on four mecanum wheels",
    "UNKNOWN_CONTROLLER": "The plan has no such controller",
    "HEADING_NOT_HELD": "The motion turns the robot; only a held heading is exported",
    "NO_SCHEDULE": "The planned path has no timing",
    "ORDER_TOO_LARGE": "The order would have too many nodes",
    "TRAJECTORY_TOO_LONG": "The trajectory would have too many samples",
    # stored maps (service/maps.py)
    "INVALID_MAP": "The map cannot be read",
    "MAP_TOO_LARGE": "The map is over its size limit",
    "MAP_TOO_COMPLEX": "The map makes too many obstacle pieces",
    "MAP_NOT_FOUND": "The plan names a map or version that is not stored",
}
STATUS = {"BAD_REQUEST": 400, "UNAUTHORIZED": 401, "NOT_FOUND": 404, "METHOD_NOT_ALLOWED": 405,
          "REQUEST_TIMEOUT": 408, "IDEMPOTENCY_KEY_REUSED": 409, "IDEMPOTENCY_KEY_IN_USE": 409,
          "JOB_NOT_CANCELLABLE": 409, "PAYLOAD_TOO_LARGE": 413, "MAP_TOO_LARGE": 413,
          "UNSUPPORTED_MEDIA_TYPE": 415,
          "TOO_MANY_REQUESTS": 429, "UNKNOWN_CONTROLLER": 404,
          "OVERLOADED": 503, "NOT_READY": 503, "TIMEOUT": 504, "WORKER_CRASHED": 500,
          "INTERNAL_ERROR": 500}
DOMAIN_CODES = ("START_OCCUPIED", "GOAL_OCCUPIED", "START_OUTSIDE_BOUNDS", "GOAL_OUTSIDE_BOUNDS",
                "NO_VALID_PATH", "WORK_TOO_LARGE", "STAIRCASE_BLOCKED")
HTTP_CODES = {400: "BAD_REQUEST", 404: "NOT_FOUND", 405: "METHOD_NOT_ALLOWED"}


def problem(code: str, detail: str, errors: list[dict] | None = None,
            headers: dict[str, str] | None = None) -> JSONResponse:
    """The one builder of error answers: RFC 9457 problem+json with a stable code."""
    status = STATUS.get(code, 422)
    body = Problem(type=f"urn:mecaplan:problem:{code}",
                   title=TITLES[code], status=status, detail=detail, code=code,
                   errors=errors or [])
    headers = dict(headers or {})
    if status == 503:
        headers["Retry-After"] = str(RETRY_AFTER_S)
    return JSONResponse(body.model_dump(), status_code=status, media_type=PROBLEM_JSON,
                        headers=headers)


def _field(error: dict) -> str:
    """A pydantic error location as a dotted request field ("obstacles.3.radius"). The tags
    pydantic adds for the members of a plain union ("constrained-int", "literal['auto']") are
    not fields and are left out; a discriminated union's tag ("circle") is kept, and a tag
    that names no member is blamed on the tag's own field ("validation.disturbance.kind")."""
    if error["type"] == "json_invalid":
        return "body"
    parts = [str(p) for p in error["loc"] if p != "body"]
    if error["type"] in ("union_tag_invalid", "union_tag_not_found"):
        parts.append(str(error.get("ctx", {}).get("discriminator", "")).strip("'\""))
    return ".".join(p for p in parts if p and not any(c in p for c in "-[(")) or "body"


def _methods(app: FastAPI, path: str) -> list[str]:
    """The methods some route of `app` serves at `path` (for a 405's Allow header)."""
    return [method for method in ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")
            if any(route.matches({"type": "http", "path": path, "method": method,
                                  "root_path": ""})[0] == Match.FULL
                   for route in app.router.routes)]


class StrictJsonRoute(APIRoute):
    """A route whose body must be strict JSON (service/strictjson.py) before it is validated."""

    def get_route_handler(self):
        handler = super().get_route_handler()
        if self.body_field is None:  # GET, DELETE: no body to check
            return handler

        async def checked(request: Request) -> Response:
            encoding = request.headers.get("content-encoding", "identity").strip().lower()
            if encoding != "identity":  # a compressed body is not read as if it were JSON
                detail = (f"Content-Encoding {encoding!r} is not accepted: send the JSON body "
                          "uncompressed (answers are gzip-compressed on Accept-Encoding)")
                return problem("UNSUPPORTED_MEDIA_TYPE", detail,
                               [{"field": "Content-Encoding", "message": detail}])
            error = strictjson.check(await request.body())
            if error is not None:
                return problem("INVALID_REQUEST", error.message,
                               [{"field": error.field, "message": error.message}])
            return await handler(request)

        return checked


@dataclass(frozen=True)
class AnswerForm:
    """How a plan is answered (?format, ?include): v1, or compact (service/compact.py)."""

    compact: bool = False
    include: tuple[str, ...] = ()

    def body(self, plan: dict) -> dict:
        return compact(plan, self.include) if self.compact else plan

    async def answer(self, plan: dict) -> JSONResponse:
        """The plan as JSON, shaped and encoded off the event loop (a 3 MB plan takes about
        80 ms to encode). Not validated against the model on the way out (it would add 40 %,
        docs/benchmarks.md): tests/test_responses.py validates real answers."""
        return await asyncio.to_thread(lambda: JSONResponse(self.body(plan)))


def answer_form(
        include: Annotated[list[Literal[tuple(INCLUDES)]], Query(
            default_factory=list, description="with format=compact: arrays to include "
                                              "(repeat the parameter for several)")],
        form: Annotated[Literal["v1", "compact"], Query(alias="format", description=(
            "v1 (the default): the answer as API.md states it. compact: each wheel schedule "
            "as parallel arrays (times, and per wheel its speeds, rounded to 1e-6), and the "
            "MuJoCo trajectories only when `include` names them"))] = "v1") -> AnswerForm:
    if include and form != "compact":
        raise RequestValidationError([{
            "type": "value_error", "loc": ("query", "include"), "input": include,
            "msg": "include needs format=compact: the v1 form has every array"}])
    return AnswerForm(form == "compact", tuple(include))


Answer = Annotated[AnswerForm, Depends(answer_form)]
PLAN_200 = {200: {"model": Plan | CompactPlan, "description": (
    "The plan: Plan, or CompactPlan with format=compact; gzip-encoded when the request "
    "accepts it (Accept-Encoding: gzip)")}}


def declared(*pairs: tuple[int, str]) -> dict:
    """OpenAPI responses: each status with its codes' description and the Problem body."""
    return {status: {"model": Problem, "description": description,
                     "content": {PROBLEM_JSON: {"schema": {"$ref":
                                                           "#/components/schemas/Problem"}}}}
            for status, description in pairs}


RETRY = {"Retry-After": {"description": "seconds to wait before retrying",
                         "schema": {"type": "integer"}}}
ANY_ROUTE = declared(
    (400, "BAD_REQUEST: not valid HTTP (e.g. a Content-Length that is not a number)"),
    (404, "NOT_FOUND"),
    (405, "METHOD_NOT_ALLOWED"),
    (408, "REQUEST_TIMEOUT: headers and body did not arrive within the read timeout"),
    (413, f"PAYLOAD_TOO_LARGE: body over {MAX_BODY_BYTES} bytes"),
    (500, "INTERNAL_ERROR: a bug; it is logged with the request id"),
    (503, "OVERLOADED: too many open connections"),
)
# The fleet layer's answers (service/fleet.py), on every /v1 route it guards.
AUTH_ERRORS = ((401, "UNAUTHORIZED: no API key, or an unknown one (when keys are configured)"),
               (429, "TOO_MANY_REQUESTS: over the key's concurrency or rate (Retry-After)"))
IDEMPOTENCY_ERRORS = ((409, "IDEMPOTENCY_KEY_REUSED: the key was used with another body; "
                            "IDEMPOTENCY_KEY_IN_USE: the first request with it is still "
                            "being served"),)
PLAN_RESPONSES = PLAN_200 | ANY_ROUTE | declared(*AUTH_ERRORS, *IDEMPOTENCY_ERRORS,
    (415, "UNSUPPORTED_MEDIA_TYPE: a Content-Encoding on the body (send it uncompressed)"),
    (422, "INVALID_REQUEST (with the offending fields; also malformed JSON, invalid UTF-8, "
          "nesting deeper than 32, a repeated key), or a request the domain refuses: "
          + ", ".join(DOMAIN_CODES)),
    (500, "WORKER_CRASHED: the worker died (native crash); the next request is served. "
          "INTERNAL_ERROR: a bug; it is logged with the request id"),
    (503, "OVERLOADED: the queue is full, or too many open connections"),
    (504, "TIMEOUT: the request passed its deadline"),
)
READY_RESPONSES = ANY_ROUTE | declared(
    (503, "OVERLOADED or NOT_READY: a request sent now would be refused"))
HEALTH_RESPONSES = ANY_ROUTE | declared(
    (503, "NOT_READY: the workers are starting, or OVERLOADED: too many open connections"))
for responses in (ANY_ROUTE, PLAN_RESPONSES, READY_RESPONSES, HEALTH_RESPONSES):
    responses[503]["headers"] = RETRY


def create_app(workers: int = 2, queue_size: int = 8, deadline_s: float = 60.0,
               work_budget_s: float = 15.0, fleet_settings: FleetSettings | None = None
               ) -> FastAPI:
    from service import exports, fleet  # they import this module (problem), so not at the top

    pool = WorkerPool(workers, queue_size, deadline_s, work_budget_s)
    metrics = Metrics(busy=lambda: pool.busy, queued=lambda: pool.queued)
    pool.on_restart = lambda reason: metrics.restarts.labels(reason).inc()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await pool.start()
        await fleet.start(app)  # the store and the job runner
        yield
        await fleet.stop(app)  # before the pool, so running items are handed back
        await pool.stop()

    app = FastAPI(title="mecaplan", version="1.0.0", lifespan=lifespan, docs_url=None,
                  description="Plans a collision-free path for a mecanum robot, turns it into "
                              "wheel schedules (triangle decomposition, inverse kinematics, "
                              "CasADi MPC) and validates each in MuJoCo. See API.md. Every "
                              "error is application/problem+json with a stable `code`; every "
                              "answer carries X-Request-Id.")
    app.state.pool = pool
    app.state.metrics = metrics
    app.add_middleware(BodyLimit, refuse=problem)
    app.add_middleware(Observe, metrics=metrics, refuse=problem)
    mount_viewer(app)
    fleet.install(app, fleet_settings or FleetSettings())  # routes, API keys
    app.include_router(exports.router)  # stored plans as VDA 5050 orders and ROS paths
    # Outermost, so every layer's answer may be compressed and Observe reads problem bodies
    # (their codes) uncompressed.
    app.add_middleware(GZipMiddleware, minimum_size=GZIP_MIN_BYTES, compresslevel=GZIP_LEVEL)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, error: RequestValidationError) -> JSONResponse:
        errors = [{"field": _field(e), "message": e["msg"]} for e in error.errors()]
        # a schema validator may name its own problem code as the error type (a factsheet's)
        code = next((e["type"] for e in error.errors() if e["type"] in TITLES),
                    "INVALID_REQUEST")
        return problem(code, "; ".join(f"{e['field']}: {e['message']}"
                                                    for e in errors), errors)

    @app.exception_handler(HTTPException)
    async def http_error(request: Request, error: HTTPException) -> JSONResponse:
        code = HTTP_CODES.get(error.status_code, "BAD_REQUEST")
        headers = error.headers
        if error.status_code == 405:  # every method of every route on the path, not one's
            headers = {"Allow": ", ".join(_methods(app, request.url.path))}
        return problem(code, str(error.detail), headers=headers)

    @app.get("/healthz", response_model=Health, responses=HEALTH_RESPONSES)
    async def healthz():
        """Liveness: 200 once started; `degraded` while a dead worker is being replaced."""
        if not pool.ready:
            return problem("NOT_READY", "the workers are starting")
        health = pool.health()
        return Health(status="ok" if health.alive == health.size else "degraded",
                      workers=health.size, alive=health.alive, busy=health.busy,
                      queued=health.queued, restarts=health.restarts)

    @app.get("/readyz", response_model=Ready, responses=READY_RESPONSES)
    async def readyz():
        """Readiness: 200 when a request sent now would be taken (a worker or queue room)."""
        if not pool.ready:
            return problem("NOT_READY", "the workers are starting")
        if not pool.accepting:
            return problem("OVERLOADED", "every worker is busy and the queue is full")
        return Ready(status="ready")

    @app.get("/metrics", response_class=Response, responses=ANY_ROUTE | {
        200: {"content": {CONTENT_TYPE_LATEST: {"schema": {"type": "string"}}},
              "description": "Prometheus text format"}})
    async def prometheus_metrics() -> Response:
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    plans = APIRouter(route_class=StrictJsonRoute)

    @plans.post("/v1/plans", responses=PLAN_RESPONSES)
    async def create_plan(http: Request, form: Answer, request: PlanRequest = Body(  # noqa: B008
            openapi_examples={"case study": {"summary": "The paper's case study",
                                             "value": PLAN_EXAMPLE}})):
        """Plan, store the answer, replay it for a repeated Idempotency-Key (service/fleet.py)."""
        return await fleet.create_plan(http, request, compute_plan, form)

    async def compute_plan(request: PlanRequest, map_data=None):
        errors = cross_field_errors(request)
        if errors:
            return problem("INVALID_REQUEST", errors[0]["message"], errors)
        try:
            result = await pool.run(request, map_data=map_data)
        except Overloaded:
            return problem("OVERLOADED", "too many requests in flight; retry later")
        except Timeout:
            return problem("TIMEOUT", f"not done within {pool.deadline_s:g} s")
        except WorkerCrashed:
            return problem("WORKER_CRASHED", "the worker process died while serving this "
                                             "request; it has been replaced")
        except RuntimeError as error:
            log.error("pipeline failed: %s", error)
            return problem("INTERNAL_ERROR", "the pipeline failed; the error is logged")
        if isinstance(result, DomainFailure):
            code = result.code if result.code in TITLES else "INVALID_REQUEST"
            return problem(code, result.detail, [{"field": result.field or "body",
                                                  "message": result.detail}])
        metrics.observe_payload(result)
        return result

    app.include_router(plans)
    return app


app = create_app()
