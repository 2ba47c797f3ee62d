"""Request and response bodies of the vehicle routes (VDA 5050 master control over MQTT)."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from service.contract.plan_request import Position
from service.controllers.registry import REGISTRY

DispatchStatus = Literal["sent", "accepted", "rejected", "failed", "finished", "cancelled"]
InstantActionType = Literal["cancelOrder", "startPause", "stopPause", "initPosition",
                            "stateRequest", "factsheetRequest"]
Controller = Literal[tuple(REGISTRY.names())]


class OrderRequest(BaseModel):
    """A stored plan (`plan_id`), or a goal planned from the vehicle's reported agvPosition on
    the stored map its state names; one of them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plan_id: Annotated[str | None, Field(min_length=1, max_length=36, description=(
        "a stored plan of this API key (POST /v1/plans)"))] = None
    goal: Position | None = Field(None, description=(
        "planned now from the vehicle's agvPosition, with its factsheet as the robot, on the "
        "stored map (id, version) of its state.maps; a goal.theta other than the vehicle's "
        "heading is planned with optimal.heading free for controller optimal, and refused "
        "(422 naming goal.theta) for the others, which hold the heading"))
    controller: Annotated[Controller, Field(description=(
        "whose motion the order carries; the plan must have run it"))]

    @model_validator(mode="after")
    def _one_of(self) -> OrderRequest:
        return _one_of(self, "plan_id", "goal")


class ReplanRequest(BaseModel):
    """A new goal for a running dispatch, planned from the last node of its base, or a new
    stored plan for it; one of them. What keeps the released base the vehicle holds is sent
    as a new horizon (an order update); what would change it, from the vehicle's position
    after a cancelOrder (a new order)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    goal: Position | None = Field(None, description=(
        "planned from the base's last node with the dispatch's plan's robot, map version and "
        "settings"))
    plan_id: Annotated[str | None, Field(min_length=1, max_length=36, description=(
        "a stored plan of this API key, to replace the whole order: its base must be the one "
        "the vehicle holds (node for node), or the base changes"))] = None

    @model_validator(mode="after")
    def _one_of(self) -> ReplanRequest:
        return _one_of(self, "goal", "plan_id")


def _one_of(body: BaseModel, first: str, second: str):
    """`body`, if it gives exactly one of the two fields."""
    if (getattr(body, first) is None) == (getattr(body, second) is None):
        raise ValueError(f"give {first} or {second}, one of them")
    return body


class Dispatch(BaseModel):
    """One order sent to one vehicle, its status driven by the vehicle's state: sent (not yet
    in its state), accepted, rejected (with the vehicle's errors), failed (the vehicle
    reported a FATAL error naming it: it will not go on), finished, cancelled."""

    id: str = Field(description="the orderId")
    manufacturer: str
    serial_number: str
    plan_id: str = Field(description=(
        "the stored plan whose order it carries: after a replan of its horizon, the replan's "
        "(planned from the base's last node, or the plan_id given)"))
    controller: str
    status: DispatchStatus
    order_update_id: int
    released_nodes: int = Field(description="nodes released so far (the base)")
    nodes: int = Field(description="nodes of the whole order")
    errors: list[dict[str, Any]] = Field(description=(
        "the vehicle's errors about it: those that rejected it, or, once it is accepted, those "
        "its state names the orderId in (a FATAL one failed it)"))
    created: datetime
    updated: datetime
    replaces: str | None = Field(None, description=(
        "the dispatch a replan cancelled to send this one (its base had to change)"))
    replaced_by: str | None = Field(None, description=(
        "the dispatch a replan sent after cancelling this one (its base had to change)"))
    replan: Literal["horizon", "base"] | None = Field(None, description=(
        "only in a replan's answer: horizon (this dispatch, its horizon replaced by an order "
        "update) or base (cancelOrder sent and finished; this is the new order from the "
        "vehicle's position, `replaces` names the old one)"))
    replan_reason: str | None = Field(None, description=(
        "only in a replan's answer of replan base: why the base had to change (the node or "
        "edge of the released base the new order would change, and which field)"))


class Vehicle(BaseModel):
    """What the vehicle last published, as it published it (VDA 5050 2.1.0)."""

    manufacturer: str
    serial_number: str
    connection: dict[str, Any] | None = None
    state: dict[str, Any] | None = None
    factsheet: dict[str, Any] | None = None
    received: datetime = Field(description="when its last message arrived here")


class VehicleList(BaseModel):
    vehicles: list[Vehicle]


def _finite(value: str | float | bool) -> str | float | bool:
    """A parameter value that JSON can carry: a number out of float range (1e400) or NaN
    would be published as an `Infinity` or `NaN` token, which is not JSON and no vehicle can
    read, so it is refused here, at the parameter's own field."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


# Checked after the union, so that the error is the parameter's, not one per member type.
ActionParameter = Annotated[str | float | bool, AfterValidator(_finite)]


class InstantActionRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    action_type: InstantActionType
    parameters: Annotated[dict[str, ActionParameter], Field(max_length=16, description=(
        "its actionParameters, as key: value (initPosition: x, y, theta, mapId, "
        "lastNodeId)"))] = {}


class InstantActionSent(BaseModel):
    action_id: str
    header_id: int
    message: dict[str, Any] = Field(description="the instantActions message as published")
