"""Typed answers (service/contract/answers.py), the compact form, gzip, and the integrator's guide.

Real answers of a served app are checked twice: against the pydantic models (which forbid a
field they do not name, so a field added to the pipeline without its line in the model fails
here), and, as a generated client would, against openapi/openapi.json's component schemas
with jsonschema, there closed too (additionalProperties false wherever properties are listed).
"""

from __future__ import annotations

import ast
import gzip
import json
import re
from pathlib import Path

import httpx
import numpy as np
import pytest
from jsonschema import Draft202012Validator
from referencing import Registry
from referencing.jsonschema import DRAFT202012

from planners.control.base import WheelSchedule, rollout
from planners.robot.body import Robot
from service.contract.answers import CompactPlan, Health, Plan, Problem, Ready
from service.contract.plan_request import PLAN_EXAMPLE
from service.contract.problems import STATUS, TITLES
from service.fleet.settings import FleetSettings
from service.planning.render import INCLUDES
from tests.support.server import serve

ROOT = Path(__file__).resolve().parents[1]
OPENAPI = json.loads((ROOT / "openapi" / "openapi.json").read_text())
# No obstacle, two controllers not in the README example, no validation: the other branches
# of the payload (null clearances and validation, legs without a staircase, optimal's stats).
OTHER = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.2, "y": 0.7},
         "controllers": ["direct", "optimal"], "validate": False}
IDENTITY = {"Accept-Encoding": "identity"}
COMPACT_LIMIT_BYTES = 40_000


def closed(schema):
    """The schema with additionalProperties false beside every properties list."""
    if isinstance(schema, dict):
        out = {k: closed(v) for k, v in schema.items()}
        if "properties" in out and "additionalProperties" not in out:
            out["additionalProperties"] = False
        return out
    if isinstance(schema, list):
        return [closed(v) for v in schema]
    return schema


REGISTRY = Registry().with_resource("urn:mecaplan", DRAFT202012.create_resource(closed(OPENAPI)))


def check_openapi(component: str, body: dict) -> None:
    validator = Draft202012Validator({"$ref": f"urn:mecaplan#/components/schemas/{component}"},
                                     registry=REGISTRY)
    errors = sorted(validator.iter_errors(body), key=lambda e: list(e.absolute_path))
    assert not errors, [(list(e.absolute_path), e.message[:200]) for e in errors[:5]]


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    settings = FleetSettings(data_dir=str(tmp_path_factory.mktemp("data")))
    with serve(workers=2, queue_size=8, fleet_settings=settings) as (url, _):
        with httpx.Client(base_url=url, timeout=120) as client:
            yield client


@pytest.fixture(scope="module")
def plans(running):
    """The README example and OTHER, each as answered in the v1 form (identity encoding)."""
    out = {}
    for name, body in (("readme", PLAN_EXAMPLE), ("other", OTHER)):
        reply = running.post("/v1/plans", json=body, headers=IDENTITY)
        assert reply.status_code == 200, reply.text
        out[name] = reply
    return out


def test_every_json_answer_of_every_route_has_a_typed_schema():
    for path, methods in OPENAPI["paths"].items():
        for method, operation in methods.items():
            for status, response in operation["responses"].items():
                for media, content in response.get("content", {}).items():
                    assert content.get("schema"), (method, path, status, media)
                    if "json" in media:
                        # a named model, a union of them, or an inline object schema field by
                        # field (the vendored VDA 5050 order.schema)
                        assert set(content["schema"]) & {"$ref", "anyOf", "properties"}, (
                            method, path, status)
    for name in ("Plan", "CompactPlan", "Health", "Ready", "Problem", "JobResource"):
        assert name in OPENAPI["components"]["schemas"]
    metrics = OPENAPI["components"]["schemas"]["Metrics"]["properties"]
    assert "rad/s" in metrics["peak_wheel_speed"]["description"]


def test_real_answers_match_the_models_and_the_openapi_schemas(running, plans):
    for reply in plans.values():
        plan = reply.json()
        Plan.model_validate(plan)
        check_openapi("Plan", plan)
        assert running.get(f"/v1/plans/{plan['id']}", headers=IDENTITY).json() == plan
        for query in ("format=compact", "format=compact&include=trajectory"):
            packed = running.get(f"/v1/plans/{plan['id']}?{query}").json()
            CompactPlan.model_validate(packed)
            check_openapi("CompactPlan", packed)
    other = plans["other"].json()
    assert other["controllers"]["optimal"]["metrics"]["optimal"]["solver"]
    assert other["controllers"]["direct"]["validation"] is None
    assert other["path"]["min_clearance"] is None and other["legs"][0]["segments"] is None
    for route, model in (("/healthz", Health), ("/readyz", Ready)):
        body = running.get(route).json()
        model.model_validate(body)
        check_openapi(model.__name__, body)
    refused = running.get(f"/v1/plans/{other['id']}?format=xml")
    assert refused.headers["content-type"] == "application/problem+json"
    Problem.model_validate(refused.json())
    check_openapi("Problem", refused.json())


def test_a_field_the_model_does_not_name_is_caught(plans):
    plan = plans["other"].json()
    plan["controllers"]["direct"]["metrics"]["undocumented_m"] = 1.0
    with pytest.raises(ValueError, match="undocumented_m"):
        Plan.model_validate(plan)
    with pytest.raises(AssertionError, match="undocumented_m"):
        check_openapi("Plan", plan)


def arrays_match_intervals(arrays: dict, v1: dict) -> tuple[np.ndarray, np.ndarray]:
    """The compact schedule's (times, speeds), checked against the v1 intervals to 5e-7."""
    times = np.array(arrays["times"])
    speeds = np.array([arrays["wheel_speeds"][w] for w in v1["wheel_order"]]).T
    exact_times = [v1["intervals"][0]["t_start"]] + [i["t_end"] for i in v1["intervals"]]
    exact_speeds = [i["wheel_speeds"] for i in v1["intervals"]]
    assert np.max(np.abs(times - exact_times)) <= 5e-7
    assert np.max(np.abs(speeds - exact_speeds)) <= 5e-7
    return times, speeds


def test_the_compact_form_is_the_same_plan_in_under_40_kb(running, plans):
    reply = plans["readme"]
    plan = reply.json()
    packed = running.post("/v1/plans?format=compact", json=PLAN_EXAMPLE, headers=IDENTITY)
    assert len(packed.content) <= COMPACT_LIMIT_BYTES < len(reply.content)
    stored = running.get(f"/v1/plans/{plan['id']}?format=compact", headers=IDENTITY).json()
    full = running.get(f"/v1/plans/{plan['id']}?format=compact&include=trajectory"
                       "&include=applied_commands").json()
    assert stored["format"] == "compact" and stored["id"] == plan["id"]
    assert {k: v for k, v in stored.items() if k not in ("format", "controllers")} == {
        k: v for k, v in plan.items() if k != "controllers"}
    robot = Robot()
    closed_loops = 0
    for name, result in plan["controllers"].items():
        short, v1 = stored["controllers"][name], result["wheel_schedule"]
        assert short["validation"]["trajectory"] is None
        assert short["validation"]["applied_commands"] is None
        everything, applied = full["controllers"][name]["validation"], result["validation"][
            "applied_commands"]
        assert {k: v for k, v in everything.items() if k != "applied_commands"} == {
            k: v for k, v in result["validation"].items() if k != "applied_commands"}
        if applied is None:
            assert everything["applied_commands"] is None
        else:
            closed_loops += 1
            arrays_match_intervals(everything["applied_commands"], applied)
        assert short["metrics"] == result["metrics"] and short["waypoints"] == result["waypoints"]
        times, speeds = arrays_match_intervals(short["wheel_schedule"], v1)
        # Driven exactly, the rounded schedule ends where the v1 one does, to a micrometre.
        start = np.array(plan["path"]["waypoints"][0])
        end = rollout(WheelSchedule(times, speeds, start), robot).positions[-1]
        assert np.linalg.norm(end - result["metrics"]["end_point"]) < 1e-6
    assert closed_loops == 1  # the README example's mpc runs closed loop


def test_gzip_for_clients_that_accept_it(running, plans):
    plan_id = plans["readme"].json()["id"]
    plain = running.get(f"/v1/plans/{plan_id}", headers=IDENTITY)
    packed = running.get(f"/v1/plans/{plan_id}", headers={"Accept-Encoding": "gzip"})
    assert "content-encoding" not in plain.headers
    assert packed.headers["content-encoding"] == "gzip" and "X-Request-Id" in packed.headers
    assert int(packed.headers["content-length"]) < len(plain.content) / 3
    assert packed.json() == plain.json()
    with httpx.stream("GET", f"{running.base_url}/v1/plans/{plan_id}",
                      headers={"Accept-Encoding": "gzip"}) as raw:
        wire = b"".join(raw.iter_raw())
    assert json.loads(gzip.decompress(wire)) == plain.json()


@pytest.mark.parametrize(("query", "field"), [
    ("format=xml", "query.format"),
    ("format=compact&include=everything", "query.include"),
    ("include=trajectory", "query.include"),  # include needs the compact form
])
def test_an_invalid_format_or_include_is_422_naming_the_parameter(running, plans, query, field):
    plan_id = plans["other"].json()["id"]
    for reply in (running.get(f"/v1/plans/{plan_id}?{query}"),
                  running.post(f"/v1/plans?{query}", json=OTHER)):
        assert reply.status_code == 422, reply.text
        problem = reply.json()
        assert problem["code"] == "INVALID_REQUEST" and problem["errors"]
        assert all(e["field"].startswith(field) for e in problem["errors"]), problem


def test_an_idempotent_replay_comes_in_the_form_asked_for(running):
    key = {"Idempotency-Key": "responses-replay-1"}
    first = running.post("/v1/plans", json=OTHER, headers=key)
    again = running.post("/v1/plans?format=compact", json=OTHER, headers=key)
    assert first.status_code == again.status_code == 200
    assert again.headers["idempotent-replayed"] == "true"
    assert again.json()["id"] == first.json()["id"] and again.json()["format"] == "compact"
    guide = (ROOT / "docs" / "integration.md").read_text()
    assert all(f"include={name}" in guide for name in INCLUDES)  # the guide names each one


# the integrator's guide ----------------------------------------------------------------------

ERROR_BUILDERS = {"MecaplanError", "PlanningError", "InvalidParameter", "problem", "_problem",
                  "refuse", "_answer", "check"}
CODE = re.compile(r"[A-Z][A-Z0-9]*(?:_[A-Z0-9]+)+|TIMEOUT|OVERLOADED|UNAUTHORIZED")
SUFFIX = re.compile(r"(?:_[A-Z0-9]+)+")


def raised_codes() -> tuple[set[str], set[str]]:
    """Codes the code base gives errors (string constants in calls of the error builders, a
    `code=` keyword or a `code = ...` attribute), and the suffixes of codes it builds with
    f-strings (f"{name.upper()}_OCCUPIED")."""
    codes, suffixes = set(), set()
    for path in [*ROOT.glob("planners/**/*.py"), *ROOT.glob("sim/**/*.py"),
                 *ROOT.glob("service/**/*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            values = []
            if isinstance(node, ast.Call):
                func = node.func
                name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
                values = [k.value for k in node.keywords if k.arg == "code"]
                if name in ERROR_BUILDERS:
                    values += node.args
            elif isinstance(node, ast.Assign) and any(
                    getattr(t, "id", None) == "code" for t in node.targets):
                values = [node.value]
            for value in values:
                if isinstance(value, ast.Constant) and isinstance(value.value, str) and (
                        CODE.fullmatch(value.value)):
                    codes.add(value.value)
                elif isinstance(value, ast.JoinedStr) and isinstance(
                        value.values[-1], ast.Constant) and SUFFIX.fullmatch(
                        value.values[-1].value):
                    suffixes.add(value.values[-1].value)
    return codes, suffixes


def documented_codes() -> dict[str, int]:
    """code -> HTTP status from the guide's error tables (rows `| CODE | status | ... |`)."""
    text = (ROOT / "docs" / "integration.md").read_text()
    return {code: int(status) for code, status in
            re.findall(r"^\| `([A-Z_]+)` \| (\d{3}) \|", text, flags=re.MULTILINE)}


def test_every_error_code_of_the_code_base_is_in_the_integration_guide():
    codes, suffixes = raised_codes()
    assert {"NO_VALID_PATH", "STAIRCASE_BLOCKED", "WORK_TOO_LARGE", "PAYLOAD_TOO_LARGE",
            "UNAUTHORIZED"} <= codes and "_OCCUPIED" in suffixes  # the scan sees them
    documented = documented_codes()
    missing = (codes | set(TITLES)) - set(documented)
    assert not missing, f"add these codes to docs/integration.md: {sorted(missing)}"
    for suffix in suffixes:
        assert any(code.endswith(suffix) for code in documented), suffix
    stale = set(documented) - codes - set(TITLES) - {
        c for c in documented if any(c.endswith(s) for s in suffixes)}
    assert not stale, f"docs/integration.md lists codes the code base has not: {sorted(stale)}"
    wrong = {c: s for c, s in documented.items() if s != STATUS.get(c, 422)}
    assert not wrong, ("docs/integration.md states other statuses than "
                       f"service/contract/problems.py: {wrong}")
    readme = (ROOT / "README.md").read_text()
    assert "docs/integration.md" in readme
