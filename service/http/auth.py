"""The API key guard of `/v1/*`: 401 without a known key, 429 past its quotas.

Keys come from the key file (service/fleet/keys.py). Quotas are counted in this process, so
with several replicas a key may use up to its quota on each.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from service.fleet.keys import ApiKey, digest

if TYPE_CHECKING:
    from starlette.responses import Response
    from starlette.types import ASGIApp, Receive, Scope, Send

GUARDED_PREFIX = "/v1/"


class Quotas:
    """Requests in flight and a token bucket (a minute's worth of requests) per key id."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        self._in_flight: dict[str, int] = {}
        self._buckets: dict[str, tuple[float, float]] = {}

    def acquire(self, key: ApiKey) -> tuple[str, float] | None:
        """None when the request may go on (release it after), else the refusal and the
        seconds after which a retry may succeed."""
        if self._in_flight.get(key.id, 0) >= key.concurrency:
            return f"{key.concurrency} requests already in flight for this key", 1.0
        now = self._clock()
        tokens, then = self._buckets.get(key.id, (float(key.rate_per_min), now))
        tokens = min(float(key.rate_per_min), tokens + (now - then) * key.rate_per_min / 60.0)
        if tokens < 1.0:
            self._buckets[key.id] = (tokens, now)
            return (f"over {key.rate_per_min} requests per minute for this key",
                    (1.0 - tokens) * 60.0 / key.rate_per_min)
        self._buckets[key.id] = (tokens - 1.0, now)
        self._in_flight[key.id] = self._in_flight.get(key.id, 0) + 1
        return None

    def release(self, key: ApiKey) -> None:
        self._in_flight[key.id] -= 1


class ApiKeyGuard:
    """ASGI middleware: `/v1/*` needs a known key within its quotas; the key id is left in
    the request's state as `key_id`. Other paths (/healthz, /readyz, /docs) stay open."""

    def __init__(self, app: ASGIApp, keys: dict[str, ApiKey],
                 problem: Callable[..., Response]):
        self.app, self.keys, self.problem = app, keys, problem
        self.quotas = Quotas()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith(GUARDED_PREFIX):
            return await self.app(scope, receive, send)
        header = dict(scope.get("headers", [])).get(b"authorization", b"").decode("latin-1")
        scheme, _, token = header.partition(" ")
        key = self.keys.get(digest(token.strip())) if scheme.lower() == "bearer" else None
        if key is None:
            response = self.problem("UNAUTHORIZED", "an API key is needed: Authorization: "
                                                    "Bearer KEY" if not header
                                    else "the API key is not known")
            response.headers["WWW-Authenticate"] = 'Bearer realm="mecaplan"'
            return await response(scope, receive, send)
        refused = self.quotas.acquire(key)
        if refused is not None:
            reason, retry_after = refused
            response = self.problem("TOO_MANY_REQUESTS", f"{reason} (quotas are per replica)")
            response.headers["Retry-After"] = str(max(1, math.ceil(retry_after)))
            return await response(scope, receive, send)
        scope.setdefault("state", {})["key_id"] = key.id
        try:
            await self.app(scope, receive, send)
        finally:
            self.quotas.release(key)
