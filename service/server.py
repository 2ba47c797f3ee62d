"""uvicorn, configured the one way the service runs: guarded protocol, graceful shutdown.

Used by `mecaplan serve` and by the tests, so both run the same server.
"""

from __future__ import annotations

import signal
from dataclasses import dataclass

import uvicorn

from service.app import create_app
from service.http.guard import guarded_protocol
from service.http.problems import problem


@dataclass(frozen=True)
class ServerSettings:
    host: str = "127.0.0.1"
    port: int = 8000
    read_timeout_s: float = 10.0  # headers and body of one request must arrive within this
    max_connections: int = 256
    grace_period_s: float = 30.0  # after SIGTERM, in-flight requests may finish within this
    keep_alive_s: float = 5.0


def build(settings: ServerSettings, **app_settings) -> uvicorn.Server:
    """A uvicorn Server for create_app(**app_settings) with the protocol guard in front."""
    app = create_app(**app_settings)
    refusals = app.state.metrics.refusals
    config = uvicorn.Config(
        app, host=settings.host, port=settings.port,
        http=guarded_protocol(problem, settings.read_timeout_s, settings.max_connections,
                              counted=lambda code: refusals.labels(code).inc()),
        timeout_graceful_shutdown=settings.grace_period_s,
        timeout_keep_alive=settings.keep_alive_s,
        access_log=False, log_config=None, server_header=False)
    return uvicorn.Server(config)


def serve(settings: ServerSettings, **app_settings) -> None:
    """Run until SIGTERM or SIGINT, drain, and return (so the process exits 0).

    uvicorn re-raises the signal it caught once it has drained; SIGTERM's default action
    would then end the process with 143, so its handler here ends it cleanly instead.
    """
    signal.signal(signal.SIGTERM, _exit_cleanly)
    build(settings, **app_settings).run()


def _exit_cleanly(signum, frame) -> None:
    raise SystemExit(0)
