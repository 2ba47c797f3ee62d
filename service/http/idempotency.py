"""Idempotency-Key on POST /v1/plans and POST /v1/jobs.

The same key (per API key) with the same body, compared as canonical JSON, replays the first
answer; another body is 409 IDEMPOTENCY_KEY_REUSED; a request whose key is held by one still
being served is 409 IDEMPOTENCY_KEY_IN_USE (it does not wait). A request that failed releases
its key. The keys live in the store (service/fleet/store.py), so replicas share them.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
from collections.abc import Awaitable, Callable

from fastapi import Request
from fastapi.responses import Response

from service.http.deps import owner
from service.http.problems import problem


def _canonical(body: bytes) -> bytes:
    return json.dumps(json.loads(body), sort_keys=True, separators=(",", ":"),
                      ensure_ascii=False).encode()


async def once(http: Request, run: Callable[[], Awaitable[Response | tuple[str, Response]]],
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
    store, who = http.app.state.fleet.store, owner(http)
    fingerprint = hashlib.sha256(http.url.path.encode() + b"\n" + _canonical(
        await http.body())).hexdigest()
    held = await asyncio.to_thread(store.begin_idempotent, who, key, fingerprint,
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
        await asyncio.to_thread(store.forget_idempotent, who, key)
        raise
    if isinstance(outcome, Response):
        await asyncio.to_thread(store.forget_idempotent, who, key)
        return outcome
    await asyncio.to_thread(store.complete_idempotent, who, key, outcome[0])
    return outcome[1]
