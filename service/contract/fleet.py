"""Request and response bodies of the fleet routes: jobs, batches and their items."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal
from urllib.parse import SplitResult, urlsplit

from pydantic import AfterValidator, BaseModel, ConfigDict, Discriminator, Field, Tag

from service.contract.answers import Problem
from service.contract.plan_request import PlanRequest

MAX_BATCH_ITEMS = 100
JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]


def callback_parts(url: str) -> SplitResult:
    """`url` split, or ValueError saying why it cannot be called back: a control character
    or a space, a malformed host (`[127.0.0.1]`), a port outside 1-65535, or userinfo
    (`user:pw@`), which a callback never sends. Whether the scheme and host are allowed is
    the operator's allowlist's to say (service/fleet/callbacks.py)."""
    if any(ord(c) <= 0x20 or 0x7F <= ord(c) <= 0x9F for c in url):
        raise ValueError("a URL has no spaces or control characters (percent-encode them)")
    try:
        parts = urlsplit(url)
        port = parts.port  # parsed on access: "99999", "-1" and "x" raise here
    except ValueError as error:
        raise ValueError(f"not a valid URL: {error}") from None
    if "@" in parts.netloc:
        raise ValueError("a callback URL has no userinfo (user:password@); authenticate "
                         "the callback by its webhook-signature")
    if port == 0:
        raise ValueError("port 0 cannot be connected to: use 1 to 65535")
    return parts


def _callable(url: str | None) -> str | None:
    if url is not None:
        callback_parts(url)
    return url


class BatchRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    items: Annotated[list[PlanRequest], Field(min_length=1, max_length=MAX_BATCH_ITEMS,
                                              description=f"at most {MAX_BATCH_ITEMS} plan "
                                                          "requests, run independently")]
    callback_url: Annotated[str | None, Field(max_length=2048, description=(
        "POSTed the job resource when the job finishes, signed as Standard Webhooks do; "
        "its host must be on the operator's allowlist (422 CALLBACK_NOT_ALLOWED)")),
        AfterValidator(_callable)] = None


def _shape(body) -> str:
    return "batch" if isinstance(body, dict) and "items" in body else "plan"


JobRequest = Annotated[Annotated[PlanRequest, Tag("plan")] | Annotated[BatchRequest,
                                                                       Tag("batch")],
                       Discriminator(_shape)]


class Progress(BaseModel):
    total: int
    queued: int
    running: int
    succeeded: int
    failed: int
    cancelled: int


class JobItem(BaseModel):
    index: int = Field(description="the item's position in the request's items (0 for one "
                                   "plan request)")
    status: JobStatus
    plan_id: str | None = Field(None, description="GET /v1/plans/{plan_id} once succeeded")
    problem: Problem | None = Field(None, description="why the item failed")
    attempts: int = Field(description="times the item was claimed by a replica (more than 1 "
                                      "after a replica died or shut down mid-item)")


class JobResource(BaseModel):
    id: str
    status: JobStatus = Field(description="succeeded when every item did; failed when every "
                                          "item finished and one failed")
    created: datetime
    updated: datetime
    callback_url: str | None = None
    progress: Progress
    items: list[JobItem]
