"""The pydantic building blocks of every wire model: strict request parts, open answer parts.

They sit here, below the contract, because the controller plugins are the lowest layer that
writes wire models (each its request section and its metrics fields); service/contract/ builds
the whole request and answer from them and from the registry.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

COORDINATE_LIMIT_M = 1e4  # metres: the largest coordinate or length a request may name
STRICT = ConfigDict(extra="forbid", frozen=True, strict=True)
"""No coercion: "0" is not a number, 0 is not a bool, true is not an int (ints are floats)."""


class Strict(BaseModel):
    """A request part."""

    model_config = STRICT


def _open(schema: dict, _: type) -> None:
    """Clients must accept fields added later (API.md): no additionalProperties: false."""
    schema.pop("additionalProperties", None)


class Body(BaseModel):
    """A response value: frozen, and no field the model does not name (tests catch drift)."""

    model_config = ConfigDict(extra="forbid", frozen=True, json_schema_extra=_open)


def described(description: str, **kwargs):
    """A field with its description (the answers' units and meaning)."""
    return Field(description=description, **kwargs)


AnswerPoint = Annotated[tuple[float, float], described("[x, y], m")]
