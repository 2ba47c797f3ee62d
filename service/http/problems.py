"""Errors as HTTP answers: the one builder of problem+json responses, and their OpenAPI text.

Every error of every layer, from the protocol (service/http/guard.py) to the domain, is
answered by `problem`; the codes, titles and statuses are the contract's
(service/contract/problems.py). `pool_problem` turns the worker pool's failures into codes once,
for the plan routes and the job runner alike.
"""

from __future__ import annotations

import logging

from fastapi import Request
from fastapi.responses import JSONResponse
from starlette.routing import Match

from service.contract.answers import Problem
from service.contract.problems import problem_body
from service.http.guard import MAX_BODY_BYTES
from service.planning.pool import (
    Overloaded,
    Timeout,
    WorkerCrashed,
    WorkerPool,
    pool_failure,
)

PROBLEM_JSON = "application/problem+json"
RETRY_AFTER_S = 2
log = logging.getLogger("mecaplan")
HTTP_CODES = {400: "BAD_REQUEST", 404: "NOT_FOUND", 405: "METHOD_NOT_ALLOWED"}


def problem(code: str, detail: str, errors: list[dict] | None = None,
            headers: dict[str, str] | None = None, reason: str | None = None) -> JSONResponse:
    """The one builder of error answers: RFC 9457 problem+json with a stable code (and a
    reason where the code has one)."""
    body = problem_body(code, detail, errors, reason)
    headers = dict(headers or {})
    if body.status == 503:
        headers["Retry-After"] = str(RETRY_AFTER_S)
    return JSONResponse(body.model_dump(exclude_none=True), status_code=body.status,
                        media_type=PROBLEM_JSON, headers=headers)


def no_plan(plan_id: str, field: str = "path.plan_id") -> JSONResponse:
    """404 for a plan this key did not store (or whose retention passed), naming the field
    that gave its id."""
    return problem("NOT_FOUND", f"no plan {plan_id} for this API key", [{
        "field": field, "message": "not stored (plans are kept for the retention)"}])


def methods(app, path: str) -> list[str]:
    """The methods some route of `app` serves at `path` (for a 405's Allow header); HEAD
    wherever GET is (service/http/guard.py HeadAsGet)."""
    served = [method for method in ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")
              if any(route.matches({"type": "http", "path": path, "method": method,
                                    "root_path": ""})[0] == Match.FULL
                     for route in app.router.routes)]
    if "GET" in served and "HEAD" not in served:
        served.insert(1, "HEAD")
    return served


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
ANY_ROUTE[503]["headers"] = RETRY
# The fleet layer's answers, on every /v1 route it guards.
AUTH_ERRORS = ((401, "UNAUTHORIZED: no API key, or an unknown one (when keys are configured)"),
               (429, "TOO_MANY_REQUESTS: over the key's concurrency or rate (Retry-After)"))
IDEMPOTENCY_ERRORS = ((409, "IDEMPOTENCY_KEY_REUSED: the key was used with another body; "
                            "IDEMPOTENCY_KEY_IN_USE: the first request with it is still "
                            "being served"),)
NOT_FOUND = ((404, "NOT_FOUND: no such resource for this API key (or it expired)"),)


def documented(*pairs: tuple[int, str]) -> dict:
    """What any route can answer (400, 404, 405, 408, 413, 500, 503), a malformed id or body
    (422), and these."""
    return ANY_ROUTE | declared((422, "INVALID_REQUEST: a malformed id or body"), *pairs)


POOL_ERRORS = (Overloaded, Timeout, WorkerCrashed, RuntimeError)


def pool_problem(error: Exception, http: Request, pool: WorkerPool, what: str) -> JSONResponse:
    """The answer to one of the pool's failures (POOL_ERRORS), for every route that runs work in
    it; a bug (RuntimeError: its text is the worker's traceback) is logged under the request's
    id, naming `what` failed."""
    if isinstance(error, Overloaded):
        return problem("OVERLOADED", "too many requests in flight; retry later")
    if isinstance(error, RuntimeError):
        log.error("%s failed in a worker", what, exc_info=(RuntimeError, error, None),
                  extra={"request_id": getattr(http.state, "request_id", None)})
    return problem(*pool_failure(error, pool.deadline_s))
