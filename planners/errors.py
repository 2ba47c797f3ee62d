"""Typed errors of the domain, each with a stable code the service maps to problem+json."""

from __future__ import annotations


class MecaplanError(ValueError):
    """A request the domain cannot serve; `code` is stable, `field` names the culprit."""

    code = "INVALID_REQUEST"

    def __init__(self, detail: str, field: str | None = None, code: str | None = None,
                 errors: tuple[dict, ...] = (), reason: str | None = None):
        super().__init__(detail)
        self.detail = detail
        self.field = field
        self.errors = errors  # every {field, message} at fault when several checks failed
        # why, where a code has several causes a client acts on differently (NO_VALID_PATH:
        # "disconnected", proven, or "budget", a search that ran out)
        self.reason = reason
        if code is not None:
            self.code = code


class InvalidParameter(MecaplanError):
    """A parameter out of its domain (NaN, non-positive, wrong type)."""


class PlanningError(MecaplanError):
    """Planning could not produce a path; code is one of Nav2's planner outcomes."""


def require_finite_positive(value: object, field: str, allow_zero: bool = False) -> float:
    """Return value as float, or raise InvalidParameter naming the field."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidParameter(f"{field} must be a number, got {value!r}", field)
    number = float(value)
    if number != number or number in (float("inf"), float("-inf")):
        raise InvalidParameter(f"{field} must be finite, got {value!r}", field)
    if number < 0 or (number == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidParameter(f"{field} must be {bound}, got {value!r}", field)
    return number
