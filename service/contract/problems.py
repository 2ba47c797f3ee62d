"""The problem codes of the contract: each code's fixed title and HTTP status, and the body.

Every error of every layer is one of these codes (docs/integration.md lists them); the HTTP
edge answers it (service/http/problems.py), the job runner stores it and the job resource
shows it, all through `problem_body`, so a code's title and status are written once.
"""

from __future__ import annotations

from service.contract.answers import Problem

TITLES = {
    "BAD_REQUEST": "The request is not valid HTTP",
    "NOT_FOUND": "No such resource",
    "METHOD_NOT_ALLOWED": "The resource does not support this method",
    "REQUEST_TIMEOUT": "The request did not arrive in time",
    "INVALID_REQUEST": "The request is not valid",
    "START_OCCUPIED": "The start is too close to an obstacle",
    "GOAL_OCCUPIED": "The goal is too close to an obstacle",
    "START_OUTSIDE_BOUNDS": "The start is outside the bounds",
    "GOAL_OUTSIDE_BOUNDS": "The goal is outside the bounds",
    "NO_VALID_PATH": "No collision-free path was found",
    "WORK_TOO_LARGE": "The request needs more work than the service allows",
    "STAIRCASE_BLOCKED": "No staircase keeps the clearance on a leg",
    "PAYLOAD_TOO_LARGE": "The request body is too large",
    "OVERLOADED": "The service is at capacity",
    "NOT_READY": "The service cannot take requests yet",
    "TIMEOUT": "The request did not finish within its deadline",
    "WORKER_CRASHED": "The worker serving the request crashed",
    "INTERNAL_ERROR": "An internal error occurred",
    # the fleet API (service/http/routes/, service/fleet/): stored plans, jobs, idempotency,
    # callbacks, API keys
    "UNAUTHORIZED": "A valid API key is needed",
    "TOO_MANY_REQUESTS": "Over the API key's quota",
    "UNSUPPORTED_MEDIA_TYPE": "The request body's media type or encoding is not accepted",
    "IDEMPOTENCY_KEY_REUSED": "The Idempotency-Key was used with another body",
    "IDEMPOTENCY_KEY_IN_USE": "A request with this Idempotency-Key is still being served",
    "CALLBACK_NOT_ALLOWED": "The callback URL is not on the allowlist",
    "JOB_NOT_CANCELLABLE": "The job has finished",
    # fleet formats (service/planning/exports.py, service/formats/): factsheets, orders, paths
    "INVALID_FACTSHEET": "The VDA 5050 factsheet cannot give the robot",
    "UNSUPPORTED_KINEMATICS": "The vehicle is not an OMNI base on four mecanum wheels",
    "UNKNOWN_CONTROLLER": "The plan has no such controller",
    "NO_SCHEDULE": "The planned path has no timing",
    "ORDER_TOO_LARGE": "The order would have too many nodes",
    "TRAJECTORY_TOO_LONG": "The trajectory would have too many samples",
    # stored maps (service/fleet/maps.py)
    "INVALID_MAP": "The map cannot be read",
    "MAP_TOO_LARGE": "The map is over its size limit",
    "MAP_TOO_COMPLEX": "The map makes too many obstacle pieces",
    "MAP_NOT_FOUND": "The plan names a map or version that is not stored",
    # VDA 5050 master control (service/fleet/master.py, service/http/routes/vehicles.py)
    "START_NOT_AT_VEHICLE": "The plan does not start where the vehicle is",
    "ROBOT_MISMATCH": "The plan's robot is not the vehicle's",
    "MAP_MISMATCH": "The vehicle does not hold the plan's map version",
    "VEHICLE_BUSY": "The vehicle has an order still running",
    "BROKER_UNAVAILABLE": "The MQTT broker cannot be reached",
}
STATUS = {"BAD_REQUEST": 400, "UNAUTHORIZED": 401, "NOT_FOUND": 404, "METHOD_NOT_ALLOWED": 405,
          "REQUEST_TIMEOUT": 408, "IDEMPOTENCY_KEY_REUSED": 409, "IDEMPOTENCY_KEY_IN_USE": 409,
          "JOB_NOT_CANCELLABLE": 409, "PAYLOAD_TOO_LARGE": 413, "MAP_TOO_LARGE": 413,
          "UNSUPPORTED_MEDIA_TYPE": 415, "VEHICLE_BUSY": 409, "BROKER_UNAVAILABLE": 503,
          "TOO_MANY_REQUESTS": 429, "UNKNOWN_CONTROLLER": 404,
          "OVERLOADED": 503, "NOT_READY": 503, "TIMEOUT": 504, "WORKER_CRASHED": 500,
          "INTERNAL_ERROR": 500}
DOMAIN_CODES = ("START_OCCUPIED", "GOAL_OCCUPIED", "START_OUTSIDE_BOUNDS", "GOAL_OUTSIDE_BOUNDS",
                "NO_VALID_PATH", "WORK_TOO_LARGE", "STAIRCASE_BLOCKED")


def problem_body(code: str, detail: str, errors: list[dict] | None = None,
                 reason: str | None = None) -> Problem:
    """RFC 9457 problem details with a stable code; an unknown code is INVALID_REQUEST."""
    code = code if code in TITLES else "INVALID_REQUEST"
    return Problem(type=f"urn:mecaplan:problem:{code}", title=TITLES[code],
                   status=STATUS.get(code, 422), detail=detail, code=code, errors=errors or [],
                   reason=reason)


def field_of(error: dict) -> str:
    """A pydantic error location as a dotted request field ("obstacles.3.radius"). The tags
    pydantic adds for the members of a plain union ("constrained-int", "literal['auto']") are
    not fields and are left out; a discriminated union's tag ("circle") is kept, and a tag
    that names no member is blamed on the tag's own field ("validation.disturbance.kind")."""
    if error["type"] == "json_invalid":
        return "body"
    parts = [str(p) for p in error["loc"] if p != "body"]
    if error["type"] in ("union_tag_invalid", "union_tag_not_found"):
        parts.append(str(error.get("ctx", {}).get("discriminator", "")).strip("'\""))
    return ".".join(p for p in parts if p and not any(c in p for c in "-[(")) or "body"


def validation_errors(errors: list[dict]) -> tuple[str, str, list[dict]]:
    """pydantic's errors as a problem: its code (a validator may name one as the error type, as
    the factsheet's does), its detail and its fields."""
    fields = [{"field": field_of(e), "message": e["msg"]} for e in errors]
    code = next((e["type"] for e in errors if e["type"] in TITLES), "INVALID_REQUEST")
    return code, "; ".join(f"{e['field']}: {e['message']}" for e in fields), fields
