"""Request and response bodies of the fleet routes: jobs, batches and their items."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag

from service.contract.answers import Problem
from service.contract.plan_request import PlanRequest

MAX_BATCH_ITEMS = 100
JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]


class BatchRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    items: Annotated[list[PlanRequest], Field(min_length=1, max_length=MAX_BATCH_ITEMS,
                                              description=f"at most {MAX_BATCH_ITEMS} plan "
                                                          "requests, run independently")]
    callback_url: Annotated[str | None, Field(max_length=2048, description=(
        "POSTed the job resource when the job finishes, signed as Standard Webhooks do; "
        "its host must be on the operator's allowlist (422 CALLBACK_NOT_ALLOWED)"))] = None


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
