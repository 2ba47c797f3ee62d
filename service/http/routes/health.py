"""/healthz, /readyz and /metrics: what an operator and a load balancer ask."""

from __future__ import annotations

from fastapi import APIRouter, Request
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from starlette.responses import Response

from service.contract.answers import Health, Ready
from service.http.problems import ANY_ROUTE, RETRY, declared, problem

router = APIRouter()
READY_RESPONSES = ANY_ROUTE | declared(
    (503, "OVERLOADED or NOT_READY: a request sent now would be refused"))
HEALTH_RESPONSES = ANY_ROUTE | declared(
    (503, "NOT_READY: the workers are starting, or OVERLOADED: too many open connections"))
for responses in (READY_RESPONSES, HEALTH_RESPONSES):
    responses[503]["headers"] = RETRY


@router.get("/healthz", response_model=Health, responses=HEALTH_RESPONSES)
async def healthz(http: Request):
    """Liveness: 200 once started; `degraded` while a dead worker is being replaced."""
    pool = http.app.state.pool
    if not pool.ready:
        return problem("NOT_READY", "the workers are starting")
    health = pool.health()
    return Health(status="ok" if health.alive == health.size else "degraded",
                  workers=health.size, alive=health.alive, busy=health.busy,
                  queued=health.queued, restarts=health.restarts)


@router.get("/readyz", response_model=Ready, responses=READY_RESPONSES)
async def readyz(http: Request):
    """Readiness: 200 when a request sent now would be taken (a worker or queue room)."""
    pool = http.app.state.pool
    if not pool.ready:
        return problem("NOT_READY", "the workers are starting")
    if not pool.accepting:
        return problem("OVERLOADED", "every worker is busy and the queue is full")
    return Ready(status="ready")


@router.get("/metrics", response_class=Response, responses=ANY_ROUTE | {
    200: {"content": {CONTENT_TYPE_LATEST: {"schema": {"type": "string"}}},
          "description": "Prometheus text format"}})
async def prometheus_metrics(http: Request) -> Response:
    return Response(generate_latest(http.app.state.metrics.registry),
                    media_type=CONTENT_TYPE_LATEST)
