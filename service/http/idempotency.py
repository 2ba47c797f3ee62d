"""Idempotency-Key on POST /v1/plans and POST /v1/jobs.

The same key (per API key) with the same body, compared as the JSON value it parses to (key
order, whitespace, escapes and the spelling of numbers do not count: 0, 0.0 and 0e5 are one
number), replays the first answer; another body is 409 IDEMPOTENCY_KEY_REUSED; a request
whose key is held by one still being served is 409 IDEMPOTENCY_KEY_IN_USE (it does not wait).
A request that failed releases its key. The keys live in the store (service/fleet/store.py),
so replicas share them.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
from collections.abc import Awaitable, Callable
from decimal import Decimal

from fastapi import Request
from fastapi.responses import Response

from service.http.deps import owner
from service.http.problems import problem

MAX_KEY = 255
# The routes' OpenAPI declaration of the header (FastAPI's openapi_extra): they read it
# themselves, in `once`, so that a bad key is refused with the body's other checks done.
IDEMPOTENCY_HEADER = {"parameters": [{
    "name": "Idempotency-Key", "in": "header", "required": False,
    "schema": {"type": "string", "minLength": 1, "maxLength": MAX_KEY},
    "description": "Per API key: the same body (as parsed JSON) replays the first answer "
                   "(Idempotent-Replayed: true); another body is 409 IDEMPOTENCY_KEY_REUSED; "
                   "while the first is served, 409 IDEMPOTENCY_KEY_IN_USE"}]}


def _canonical(body: bytes) -> bytes:
    """The body's JSON value as one text: keys sorted, no whitespace, and each number exactly
    as its decimal value (no float rounding, so 0.1 and 0.10000000000000001 stay apart, as
    they would for an integer field)."""
    value = json.loads(body, parse_float=Decimal, parse_int=Decimal, parse_constant=Decimal)
    return _text(value).encode()


def _text(value) -> str:
    if isinstance(value, dict):
        return "{" + ",".join(json.dumps(k, ensure_ascii=False) + ":" + _text(v)
                              for k, v in sorted(value.items())) + "}"
    if isinstance(value, list):
        return "[" + ",".join(map(_text, value)) + "]"
    if isinstance(value, Decimal):
        if not value.is_finite():
            return str(value)  # NaN, Infinity, -Infinity (which the schema refuses)
        sign, digits, exponent = value.as_tuple()
        text = "".join(map(str, digits)).lstrip("0")
        if not text:
            return "0"  # 0, -0, 0.0 and 0e9 alike
        stripped = text.rstrip("0")  # 1.50 and 150e-2 are 15e-1, exactly
        return f"{'-' if sign else ''}{stripped}e{exponent + len(text) - len(stripped)}"
    return json.dumps(value, ensure_ascii=False)  # strings, true, false, null


async def once(http: Request, run: Callable[[], Awaitable[Response | tuple[str, Response]]],
               replay: Callable[[str], Awaitable[Response]]) -> Response:
    """`run` once per Idempotency-Key: it answers a problem, or the new resource's id and the
    answer; a later request with the key gets `replay(id)`."""
    key = http.headers.get("idempotency-key")
    if key is None:
        outcome = await run()
        return outcome if isinstance(outcome, Response) else outcome[1]
    if not 1 <= len(key) <= MAX_KEY:
        return problem("INVALID_REQUEST", f"an Idempotency-Key is 1 to {MAX_KEY} characters",
                       [{"field": "Idempotency-Key", "message": f"1 to {MAX_KEY} characters"}])
    store, who = http.app.state.fleet.store, owner(http)
    fingerprint = hashlib.sha256(http.url.path.encode() + b"\n" + _canonical(
        await http.body())).hexdigest()
    held = await asyncio.to_thread(store.begin_idempotent, who, key, fingerprint,
                                   2 * http.app.state.pool.deadline_s)
    if held.state == "reused":
        return problem("IDEMPOTENCY_KEY_REUSED", "this Idempotency-Key was used with another "
                                                 "body; use a new key for a new request",
                       [{"field": "Idempotency-Key", "message": "used with another body"}])
    if held.state == "in_use":
        return problem("IDEMPOTENCY_KEY_IN_USE", "the first request with this Idempotency-Key "
                                                 "is still being served; retry later",
                       [{"field": "Idempotency-Key", "message": "its first request is served"}])
    if held.state == "done":
        answer = await replay(held.resource)
        answer.headers["Idempotent-Replayed"] = "true"
        return answer
    try:
        outcome = await run()
    except BaseException:
        await asyncio.to_thread(store.forget_idempotent, who, key)
        raise
    if isinstance(outcome, Response):
        await asyncio.to_thread(store.forget_idempotent, who, key)
        return outcome
    await asyncio.to_thread(store.complete_idempotent, who, key, outcome[0])
    return outcome[1]
