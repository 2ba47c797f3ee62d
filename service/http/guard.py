"""Slow, oversized and unparsable peers, stopped before they cost the service anything; and
HTTP the routes do not speak by themselves.

uvicorn waits forever for a request that never completes and answers bad HTTP in plain
text, and FastAPI's routes answer HEAD with 405, so these layers sit in front of the app:

- `guarded_protocol`: a uvicorn HTTP protocol that caps open connections, gives every request
  a deadline to arrive whole (headers and body) and answers 408 when it does not, turns h11's
  refusals (a bad Content-Length, oversized headers) into problem+json, refuses a request with
  both Content-Length and Transfer-Encoding (400, and the connection closed: RFC 9112 6.3, a
  smuggling attempt) and a WebSocket upgrade (404 problem+json: no route speaks WebSocket),
  each with a request id and a log line, before the app sees it.
- `BodyLimit`: an ASGI layer that reads the body up to MAX_BODY_BYTES (ROUTE_LIMITS for the
  routes that take more: map uploads) and answers 413 beyond.
- `HeadAsGet`: HEAD on every route that serves GET, which FastAPI's routes do not.

The first two answer through the `Refuse` callable they are given, so problems are built in
one place.
"""

from __future__ import annotations

import asyncio
import logging
import uuid
from collections.abc import Callable
from http import HTTPStatus

import h11
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.protocols.http.h11_impl import H11Protocol

from service.http.observability import request_id as given_request_id

MAX_BODY_BYTES = 1 << 20
# A 100 m x 60 m grid at 5 cm is a 2.4 MB PGM, 3.2 MB in base64: map uploads may send 16 MiB.
MAX_MAP_BODY_BYTES = 16 << 20
ROUTE_LIMITS = (("PUT", "/v1/maps/", MAX_MAP_BODY_BYTES),)  # method, path prefix, bytes
LINGER_S = 1.0  # after a refusal, input is read and dropped this long so the answer is not lost
Refuse = Callable[..., Response]
"""problem(code, detail, errors=None, headers=None) -> the problem+json response."""
log = logging.getLogger("mecaplan")


def _raw(response: Response, request_id: str) -> bytes:
    """A complete HTTP/1.1 message that closes the connection, for use outside any cycle."""
    headers = [*response.raw_headers, (b"connection", b"close"),
               (b"x-request-id", request_id.encode())]
    head = [f"HTTP/1.1 {response.status_code} {HTTPStatus(response.status_code).phrase}".encode()]
    head += [name + b": " + value for name, value in headers]
    return b"\r\n".join(head) + b"\r\n\r\n" + response.body


def guarded_protocol(refuse: Refuse, read_timeout_s: float, max_connections: int,
                     counted: Callable[[str], None]) -> type[H11Protocol]:
    """An H11Protocol class with a per-request read deadline and a cap on open connections;
    `counted(code)` is told of every refusal it answers."""

    class GuardedProtocol(H11Protocol):
        _deadline: asyncio.TimerHandle | None = None
        _refused = False

        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            if len(self.connections) > max_connections:
                self._answer("OVERLOADED", f"more than {max_connections} open connections")
                return
            self._arm()

        def connection_lost(self, exc) -> None:
            self._disarm()
            super().connection_lost(exc)

        def data_received(self, data: bytes) -> None:
            if self._refused:
                return
            if self._deadline is None and self.conn.their_state is h11.IDLE:
                self._arm()  # the next request on a kept-alive connection has begun
            super().data_received(data)
            if self.conn.their_state in (h11.DONE, h11.MUST_CLOSE, h11.CLOSED):
                self._disarm()  # the request has arrived whole

        def send_400_response(self, msg: str) -> None:
            self._answer("BAD_REQUEST", f"not a valid HTTP/1.1 request: {msg}")

        def _should_upgrade(self) -> bool:
            """uvicorn asks this once a request's headers are read, before the app is run;
            True (the request answered here) makes it call handle_websocket_upgrade."""
            names = {name for name, _ in self.headers}
            if b"content-length" in names and b"transfer-encoding" in names:
                self._answer("BAD_REQUEST", "a request has Content-Length or Transfer-Encoding, "
                             "not both (RFC 9112 6.3); the connection is closed",
                             for_request=True, field="Transfer-Encoding")
                return True
            if self._get_upgrade() == b"websocket":
                self._answer("NOT_FOUND", "no route speaks WebSocket: mecaplan's API is plain "
                             "HTTP (poll GET /v1/jobs/{id}, or name a callback_url)",
                             for_request=True, field="Upgrade")
                return True
            return super()._should_upgrade()  # another upgrade: warned of, served as HTTP

        def handle_websocket_upgrade(self, event: h11.Request) -> None:
            """Nothing: _should_upgrade has answered the request."""

        def _arm(self) -> None:
            self._disarm()
            self._deadline = self.loop.call_later(read_timeout_s, self._timed_out)

        def _disarm(self) -> None:
            if self._deadline is not None:
                self._deadline.cancel()
                self._deadline = None

        def _timed_out(self) -> None:
            self._deadline = None
            if self.cycle is not None and self.cycle.response_started:
                self.transport.close()  # the app has begun answering: nothing else to say
                return
            self._answer("REQUEST_TIMEOUT", f"the request did not arrive whole within "
                                            f"{read_timeout_s:g} s")

        def _answer(self, code: str, detail: str, for_request: bool = False,
                    field: str | None = None) -> None:
            """Answer outside the request cycle and close; the app sees a disconnect.
            `for_request`: the request whose headers were just read (self.scope), which
            the app never saw: its X-Request-Id is used when it gives a valid one. `field`:
            the header to blame.

            The write side is shut first and the rest of the input dropped for LINGER_S:
            closing at once, with the client's bytes unread, would reset the connection
            and the client could lose the answer.
            """
            pending = self.cycle is not None and not self.cycle.response_complete
            request_id = self.scope["state"].get("request_id") if pending else None
            extra = {}
            if for_request:
                request_id = given_request_id(dict(self.headers).get(b"x-request-id"))
                extra = {"method": self.scope["method"], "path": self.scope["path"]}
            request_id = request_id or uuid.uuid4().hex
            response = refuse(code, detail, field and [{"field": field, "message": detail}])
            counted(code)
            where = f"{extra['method']} {extra['path']} " if extra else ""
            log.warning("%s%d %s: %s", where, response.status_code, code, detail,
                        extra={"request_id": request_id, "status": response.status_code,
                               "client": self.client, "code": code, **extra})
            if self._refused or self.transport.is_closing():
                return
            self._refused = True
            self._disarm()
            if self.cycle is not None:
                self.cycle.disconnected = True
                self.cycle.message_event.set()
            self.transport.write(_raw(response, request_id))
            self.transport.write_eof()
            self.loop.call_later(LINGER_S, self.transport.close)

    return GuardedProtocol


def body_limit(method: str, path: str) -> int:
    """The most bytes a request to this route may send."""
    for route_method, prefix, limit in ROUTE_LIMITS:
        if method == route_method and path.startswith(prefix):
            return limit
    return MAX_BODY_BYTES


class BodyLimit:
    """413 for a body over its route's limit (body_limit), by its Content-Length or as it
    streams in.

    The body is read here, up to the limit, and replayed to the app; a client that goes away
    before its body is complete never reaches the app.
    """

    def __init__(self, app: ASGIApp, refuse: Refuse):
        self.app, self.refuse = app, refuse

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = body_limit(scope.get("method", ""), scope.get("path", ""))
        length = dict(scope.get("headers", [])).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > limit:
            return await self._too_large(scope, receive, send, limit)
        chunks, seen, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return  # disconnected mid-body
            chunks.append(message.get("body", b""))
            seen += len(chunks[-1])
            more = message.get("more_body", False)
            if seen > limit:
                return await self._too_large(scope, receive, send, limit)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if replayed:
                return await receive()
            replayed = True
            return {"type": "http.request", "body": b"".join(chunks), "more_body": False}

        await self.app(scope, replay, send)

    async def _too_large(self, scope, receive, send, limit: int) -> None:
        response = self.refuse("PAYLOAD_TOO_LARGE", f"the body exceeds {limit} bytes",
                               [{"field": "body", "message": "too large"}],
                               {"connection": "close"})
        await response(scope, receive, send)


class HeadAsGet:
    """HEAD on every route that serves GET (RFC 9110 9.3.2): the app runs the GET, and its
    status and headers (Content-Length and Content-Encoding included) are answered without the
    body. The request's state says `method: HEAD`, so its log line and metrics say HEAD. The
    outermost layer, so the headers are those a GET would get, compression included."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            return await self.app(scope, receive, send)
        state = scope.setdefault("state", {})
        state["method"] = "HEAD"

        async def headers_only(message: Message) -> None:
            if message["type"] == "http.response.body":
                message = message | {"body": b""}
            await send(message)

        await self.app(scope | {"method": "GET", "state": state}, receive, headers_only)
