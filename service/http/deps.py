"""What the routes share: the request's owner, the answer's form, strict JSON bodies.

`owner` is the API key id a request runs as (service/http/auth.py leaves it in the request's
state); `Answer` reads ?format and ?include into an AnswerForm, which shapes a plan the way
service/planning/render.py renders the compact form; `StrictJsonRoute` checks a body is strict
JSON (service/contract/strictjson.py) before pydantic sees it.
"""

from __future__ import annotations

import asyncio
import os
import re
import tempfile
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from fastapi import Depends, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.responses import Response

from service.contract import strictjson
from service.contract.answers import CompactPlan, Plan
from service.http.problems import problem
from service.planning.render import INCLUDES, compact


def owner(http: Request) -> str:
    """The API key id, or "" when the service runs without keys (everything is shared)."""
    return getattr(http.state, "key_id", "")


def media_problem(request: Request) -> Response | None:
    """415 for a body that is not sent as JSON (another Content-Type: curl -d sends a form) or
    is compressed: it is not read as if it were JSON. A body without a Content-Type is JSON."""
    media = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
    if media != "application/json" and not media.endswith("+json"):
        detail = (f"Content-Type {media!r} is not accepted: send the body as JSON with "
                  "Content-Type: application/json")
        return problem("UNSUPPORTED_MEDIA_TYPE", detail,
                       [{"field": "Content-Type", "message": detail}])
    encoding = request.headers.get("content-encoding", "identity").strip().lower()
    if encoding == "identity":
        return None
    detail = (f"Content-Encoding {encoding!r} is not accepted: send the JSON body "
              "uncompressed (answers are gzip-compressed on Accept-Encoding)")
    return problem("UNSUPPORTED_MEDIA_TYPE", detail,
                   [{"field": "Content-Encoding", "message": detail}])


class StrictJsonRoute(APIRoute):
    """A route whose body must be strict JSON (service/contract/strictjson.py) before it is
    validated."""

    def get_route_handler(self):
        handler = super().get_route_handler()
        if self.body_field is None:  # GET, DELETE: no body to check
            return handler

        async def checked(request: Request) -> Response:
            refused = media_problem(request)
            if refused is not None:
                return refused
            error = strictjson.check(await request.body())
            if error is not None:
                return problem("INVALID_REQUEST", error.message,
                               [{"field": error.field, "message": error.message}])
            return await handler(request)

        return checked


@dataclass(frozen=True)
class AnswerForm:
    """How a plan is answered (?format, ?include): v1, or compact (service/planning/render.py)."""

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


@asynccontextmanager
async def spooled_body(request: Request) -> AsyncIterator[Path]:
    """The request's body written to a file chunk by chunk as it arrives, so that this
    process never holds it whole (nor a pickled copy for the worker); removed afterwards."""
    handle, name = tempfile.mkstemp(prefix="mecaplan-body-")
    try:
        with os.fdopen(handle, "wb") as file:
            async for chunk in request.stream():
                file.write(chunk)
        yield Path(name)
    finally:
        Path(name).unlink(missing_ok=True)


class WorkerBodyRoute(APIRoute):
    """A route whose body is checked, validated and used in a worker, not here: the endpoint
    is called as endpoint(path parameter, request, path of the body's file), the body spooled
    to that file as it arrives (`spooled_body`). Its signature still declares the body's
    model, so the OpenAPI document shows it, and the path parameter is checked here against
    the pattern it declares, answered as FastAPI would ("path.NAME")."""

    def get_route_handler(self):
        (name, pattern), = ((p.name, p.field_info.metadata[0].pattern)
                            for p in self.dependant.path_params)

        async def handle(request: Request) -> Response:
            refused = media_problem(request)
            if refused is not None:
                return refused
            value = request.path_params[name]
            if not re.fullmatch(pattern, value):
                message = f"String should match pattern '{pattern}'"
                return problem("INVALID_REQUEST", f"path.{name}: {message}",
                               [{"field": f"path.{name}", "message": message}])
            async with spooled_body(request) as body:
                return await self.endpoint(value, request, body)

        return handle
