"""What an operator sees: Prometheus metrics, a request id on every answer, one log line each.

`Metrics` owns a registry per app (tests run several apps in one process). `Observe` is the
outermost ASGI layer but compression (service/app.py): it gives each request its id, times it,
counts it by route and status, counts refusals by their problem code and writes the request's
log line; the API key guard sits inside it, so 401 and 429 are seen like any answer. Log lines
are text (`TextLines`, control characters escaped so that no client-sent text starts a line)
or JSON lines (`JsonLines`).
"""

from __future__ import annotations

import json
import logging
import re
import time
import uuid
from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

REQUEST_ID = re.compile(r"[A-Za-z0-9._:-]{1,64}")
# C0 and C1 controls, DEL, and Unicode's line and paragraph separators: any may end a line.
CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")
ESCAPES = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0)
log = logging.getLogger("mecaplan")


def request_id(given: bytes | None) -> str:
    """The client's X-Request-Id when it is a short token, else a fresh one."""
    text = given.decode("latin-1") if given else ""
    return text if REQUEST_ID.fullmatch(text) else uuid.uuid4().hex


def escaped(text: str) -> str:
    """`text` on one line: CR, LF and tab as \\r, \\n, \\t, every other control character as
    \\xNN or \\uNNNN (a request path may hold any of them, percent-encoded)."""
    return CONTROL.sub(lambda m: ESCAPES.get(m[0]) or (
        f"\\x{ord(m[0]):02x}" if ord(m[0]) < 0x100 else f"\\u{ord(m[0]):04x}"), text)


class Metrics:
    def __init__(self, busy: Callable[[], int], queued: Callable[[], int]):
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter("mecaplan_requests", "HTTP requests answered",
                                ["route", "method", "status"], registry=r)
        self.latency = Histogram("mecaplan_request_duration_seconds", "Time to answer",
                                 ["route", "method"], buckets=BUCKETS, registry=r)
        self.stages = Histogram("mecaplan_stage_duration_seconds",
                                "Time of a pipeline stage in a worker",
                                ["stage", "controller"], buckets=BUCKETS, registry=r)
        self.refusals = Counter("mecaplan_refusals", "problem+json answers by code", ["code"],
                                registry=r)
        self.restarts = Counter("mecaplan_worker_restarts",
                                "Workers replaced after a crash, a deadline, the CPU-time "
                                "limit or dying idle",
                                ["reason"], registry=r)
        Gauge("mecaplan_busy_workers", "Workers serving a request",
              registry=r).set_function(busy)
        Gauge("mecaplan_queue_depth", "Requests waiting for a worker",
              registry=r).set_function(queued)

    def observe_payload(self, payload: dict) -> None:
        """Stage times the pipeline reports: planning, each controller, each validation."""
        self.stages.labels("planning", "").observe(payload["path"]["planning_time_s"])
        for name, result in payload["controllers"].items():
            self.stages.labels("controller", name).observe(result["metrics"]["compute_time_s"])
            if result["validation"] is not None:
                self.stages.labels("validation", name).observe(
                    result["validation"]["wall_time_s"])


class Observe:
    """Request id, timing, counts and the log line of every HTTP request.

    Being outermost, it also answers an exception nothing else caught, through `refuse`
    (problem+json INTERNAL_ERROR), so that answer too has its request id and is counted.
    """

    def __init__(self, app: ASGIApp, metrics: Metrics, refuse: Callable[..., Response]):
        self.app, self.metrics, self.refuse = app, metrics, refuse

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        rid = request_id(dict(scope["headers"]).get(b"x-request-id"))
        state = scope.setdefault("state", {})
        state["request_id"] = rid
        method = state.get("method", scope["method"])  # HEAD, served as a GET (guard.py)
        began = time.perf_counter()
        status, problem_body = None, []  # None: the client left before an answer

        async def tagged(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                headers = list(message.get("headers", []))
                headers.append((b"x-request-id", rid.encode()))
                message = message | {"headers": headers}
                if (b"content-type", b"application/problem+json") in headers:
                    problem_body.append(b"")
            elif message["type"] == "http.response.body" and problem_body:
                problem_body.append(message.get("body", b""))
            await send(message)

        try:
            await self.app(scope, receive, tagged)
        except Exception:
            log.exception("unhandled error", extra={"request_id": rid})
            if status is not None:
                raise  # the answer has begun: nothing else can be said
            await self.refuse("INTERNAL_ERROR", "an internal error occurred; it is logged")(
                scope, receive, tagged)
        finally:
            elapsed = time.perf_counter() - began
            route = getattr(scope.get("route"), "path", "unmatched")
            label = "disconnected" if status is None else str(status)
            self.metrics.requests.labels(route, method, label).inc()
            self.metrics.latency.labels(route, method).observe(elapsed)
            code = _code(b"".join(problem_body)) if problem_body else None
            if code:
                self.metrics.refusals.labels(code).inc()
            log.info("%s %s %s %.1f ms", method, scope["path"], label,
                     1000 * elapsed, extra={"request_id": rid, "status": status,
                                            "method": method, "path": scope["path"],
                                            "duration_ms": round(1000 * elapsed, 2),
                                            "code": code})


def _code(body: bytes) -> str | None:
    try:
        return json.loads(body).get("code")
    except ValueError:
        return None


class JsonLines(logging.Formatter):
    """One JSON object per line: time, level, message and the fields a request logs."""

    FIELDS = ("request_id", "method", "path", "status", "duration_ms", "code", "client")

    def format(self, record: logging.LogRecord) -> str:
        line = {"time": self.formatTime(record, "%Y-%m-%dT%H:%M:%S%z"),
                "level": record.levelname, "logger": record.name,
                "message": record.getMessage()}
        line |= {k: getattr(record, k) for k in self.FIELDS if getattr(record, k, None)
                 is not None}
        if record.exc_info:
            line["exception"] = self.formatException(record.exc_info)
        return json.dumps(line, default=str)


class TextLines(logging.Formatter):
    """One line per record: the format's fields with the message's control characters escaped,
    then the request id when there is one; a traceback follows on lines of its own, each
    indented by four spaces (and escaped), so only a record starts a line at its first column."""

    def format(self, record: logging.LogRecord) -> str:
        record.message = escaped(record.getMessage())
        if self.usesTime():
            record.asctime = self.formatTime(record, self.datefmt)
        line = self.formatMessage(record)
        rid = getattr(record, "request_id", None)
        if rid:
            line += f" request_id={escaped(str(rid))}"
        if record.exc_info and not record.exc_text:
            record.exc_text = self.formatException(record.exc_info)
        for block in (record.exc_text, record.stack_info and self.formatStack(record.stack_info)):
            for text in (block or "").splitlines():
                line += "\n    " + escaped(text)
        return line


def configure_logging(fmt: str) -> None:
    """Log lines of the `mecaplan` logger and uvicorn's to stderr, as text or JSON lines."""
    handler = logging.StreamHandler()
    handler.setFormatter(JsonLines() if fmt == "json" else
                         TextLines("%(asctime)s %(levelname)s %(name)s %(message)s"))
    for name in ("mecaplan", "uvicorn", "uvicorn.error"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(logging.INFO)
        logger.propagate = False
