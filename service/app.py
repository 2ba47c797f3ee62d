"""The one wiring point of mecaplan's HTTP service: create_app.

It makes the worker pool, the fleet side (store, job runner) in the lifespan, the ASGI layers
(body limit, observability, API keys, gzip), the viewer and the routes of service/http/routes/.
Nothing imports this module but the front ends (service/server.py, service/cli.py); the routes
reach what they share through `app.state` (pool, metrics, fleet).
"""

from __future__ import annotations

from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from service.contract.problems import validation_errors
from service.fleet.context import close_fleet, open_fleet
from service.fleet.keys import load_keys
from service.fleet.settings import FleetSettings
from service.http.auth import ApiKeyGuard
from service.http.guard import BodyLimit, HeadAsGet
from service.http.observability import Metrics, Observe
from service.http.openapi import for_clients
from service.http.problems import HTTP_CODES, methods, problem
from service.http.routes import exports, health, jobs, maps, plans, vehicles
from service.http.viewer import mount_viewer
from service.planning.pool import WorkerPool

GZIP_MIN_BYTES, GZIP_LEVEL = 1000, 6  # level 9 took 2.5x as long for 3 % less (benchmarks.md)


def create_app(workers: int = 2, queue_size: int = 8, deadline_s: float = 60.0,
               work_budget_s: float = 15.0, fleet_settings: FleetSettings | None = None,
               work_cpu_limit_s: float | None = None) -> FastAPI:
    settings = fleet_settings or FleetSettings()
    pool = WorkerPool(workers, queue_size, deadline_s, work_budget_s, work_cpu_limit_s,
                      graph_dir=str(Path(settings.data_dir) / "graphs"))
    metrics = Metrics(busy=lambda: pool.busy, queued=lambda: pool.queued)
    pool.on_restart = lambda reason: metrics.restarts.labels(reason).inc()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await pool.start()
        app.state.fleet = await open_fleet(settings, pool)  # the store and the job runner
        yield
        await close_fleet(app.state.fleet)  # before the pool, so running items are handed back
        await pool.stop()

    app = FastAPI(title="mecaplan", version="1.0.0", lifespan=lifespan, docs_url=None,
                  description="Plans a collision-free path for a mecanum robot, turns it into "
                              "wheel schedules (triangle decomposition, inverse kinematics, "
                              "CasADi MPC) and validates each in MuJoCo. See API.md. Every "
                              "error is application/problem+json with a stable `code`; every "
                              "answer carries X-Request-Id.")
    for_clients(app)  # the security scheme, and arrays' items (service/http/openapi.py)
    app.state.pool = pool
    app.state.metrics = metrics
    app.state.fleet_settings = settings
    # Each layer added wraps those added before it.
    app.add_middleware(BodyLimit, refuse=problem)
    if settings.api_keys_file:  # outside the body limit: 401 before any body is read
        keys = load_keys(settings.api_keys_file)
        if not keys:
            raise ValueError(f"{settings.api_keys_file} holds no API key: add one with "
                             f"`mecaplan keys add NAME --file {settings.api_keys_file}`")
        app.add_middleware(ApiKeyGuard, keys=keys, problem=problem)
    # Outside the key guard, so 401 and 429 have a request id, a log line and their counts.
    app.add_middleware(Observe, metrics=metrics, refuse=problem)
    mount_viewer(app)
    for routes in (jobs, maps, exports, health, plans, vehicles):
        app.include_router(routes.router)
    app.include_router(maps.uploads)
    # Outside Observe, so every layer's answer may be compressed and Observe reads problem
    # bodies (their codes) uncompressed; HEAD outermost, so it has the GET's very headers.
    app.add_middleware(GZipMiddleware, minimum_size=GZIP_MIN_BYTES, compresslevel=GZIP_LEVEL)
    app.add_middleware(HeadAsGet)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, error: RequestValidationError) -> JSONResponse:
        return problem(*validation_errors(error.errors()))

    @app.exception_handler(HTTPException)
    async def http_error(request: Request, error: HTTPException) -> JSONResponse:
        code = HTTP_CODES.get(error.status_code, "BAD_REQUEST")
        headers = error.headers
        if error.status_code == 405:  # every method of every route on the path, not one's
            headers = {"Allow": ", ".join(methods(app, request.url.path))}
        return problem(code, str(error.detail), headers=headers)

    return app


app = create_app()
