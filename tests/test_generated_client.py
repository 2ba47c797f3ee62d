"""A client generated from openapi/openapi.json by openapi-python-client (pinned in
requirements.lock), offline, without a warning about the document, talks to the real server
with an API key: every JSON 200 is a typed model, the VDA 5050 order's and the nav_msgs
answers included, and Idempotency-Key is a declared parameter."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from service.fleet import keys as auth
from service.fleet.settings import FleetSettings
from tests.support.server import serve

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PACKAGE = "mecaplan_generated_client"
PLAN = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
        "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
        "clearance": 0.25, "controllers": ["decomposition", "direct"], "validate": False}


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """The generated package, imported; and what the generator printed."""
    out = tmp_path_factory.mktemp("client")
    run = subprocess.run(
        [str(BIN / "openapi-python-client"), "generate", "--path",
         str(ROOT / "openapi" / "openapi.json"), "--meta", "none", "--output-path",
         str(out / PACKAGE), "--fail-on-warning"],
        cwd=out, capture_output=True, text=True, timeout=300,
        env=os.environ | {"PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
                          "NO_COLOR": "1"})
    printed = run.stdout + run.stderr
    assert run.returncode == 0, printed
    sys.path.insert(0, str(out))
    try:
        yield importlib.import_module(PACKAGE), printed
    finally:
        sys.path.remove(str(out))
        for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
            del sys.modules[name]


@pytest.fixture(scope="module")
def keyed(tmp_path_factory):
    directory = tmp_path_factory.mktemp("generated-keyed")
    key = auth.add_key(directory / "api-keys", "generated", concurrency=4, rate_per_min=600)
    settings = FleetSettings(data_dir=str(directory), api_keys_file=str(directory / "api-keys"))
    with serve(workers=1, fleet_settings=settings) as (url, _):
        yield url, key


def test_the_generator_has_no_warning_about_the_document(generated):
    _, printed = generated
    for word in ("warning", "unable", "cannot", "could not", "error"):
        assert word not in printed.lower(), printed


def api(package, name: str):
    return importlib.import_module(f"{package.__name__}.api.default.{name}")


def test_the_generated_client_gets_typed_plans_orders_and_paths(generated, keyed):
    package, _ = generated
    models = importlib.import_module(f"{package.__name__}.models")
    url, key = keyed
    client = package.AuthenticatedClient(base_url=url, token=key, timeout=60)
    idempotency = f"generated-{uuid.uuid4().hex}"
    create = api(package, "create_plan_v1_plans_post")
    plan = create.sync(client=client, body=models.PlanRequest.from_dict(PLAN),
                       idempotency_key=idempotency)
    assert isinstance(plan, models.Plan), plan
    replayed = create.sync_detailed(client=client, body=models.PlanRequest.from_dict(PLAN),
                                    idempotency_key=idempotency)
    assert replayed.headers["idempotent-replayed"] == "true"
    assert replayed.parsed.id == plan.id

    fetched = api(package, "get_plan_v1_plans_plan_id_get").sync(plan.id, client=client)
    assert isinstance(fetched, models.Plan) and fetched.id == plan.id

    order_api = api(package, "vda5050_order_v1_plans_plan_id_vda5050_order_get")
    controllers = order_api.Vda5050OrderV1PlansPlanIdVda5050OrderGetController
    order = order_api.sync(plan.id, client=client, controller=controllers.DECOMPOSITION)
    assert type(order).__module__.startswith(f"{package.__name__}.models"), type(order)
    assert type(order).__name__ != "Problem" and order.order_id == plan.id
    node = order.nodes[0]
    assert type(node).__module__.startswith(f"{package.__name__}.models")
    assert isinstance(node.node_position.x, float)
    edge = order.edges[0]
    assert type(edge.corridor).__module__.startswith(f"{package.__name__}.models")

    path_api = api(package, "ros_path_v1_plans_plan_id_path_get")
    path = path_api.sync(plan.id, client=client,
                         controller=path_api.RosPathV1PlansPlanIdPathGetController.DIRECT)
    assert isinstance(path, models.NavPath), path
    assert isinstance(path.poses[0], models.PoseStamped)
    assert isinstance(path.poses[0].pose, models.RosPose)
    trajectory = path_api.sync(plan.id, client=client,
                               controller=path_api.RosPathV1PlansPlanIdPathGetController.DIRECT,
                               format_=path_api.RosPathV1PlansPlanIdPathGetFormat.TRAJECTORY)
    assert isinstance(trajectory, models.Trajectory), trajectory

    health = api(package, "healthz_healthz_get").sync(client=client)
    assert isinstance(health, models.Health)
    refused = api(package, "get_plan_v1_plans_plan_id_get").sync(
        plan.id, client=package.AuthenticatedClient(base_url=url, token="mk_unknown"))
    assert isinstance(refused, models.Problem) and refused.code == "UNAUTHORIZED"


def test_the_generated_client_gets_the_order_on_the_plans_own_map_id(generated, keyed):
    """Session 37's outsider probe: map_id had "default": "map" in the document, so the
    generated client always sent map_id=map and an order of a plan on map `site` said "map"."""
    package, _ = generated
    models = importlib.import_module(f"{package.__name__}.models")
    url, key = keyed
    client = package.AuthenticatedClient(base_url=url, token=key, timeout=60)
    stored = client.get_httpx_client().put("/v1/maps/site", json={
        "format": "obstacles", "obstacles": PLAN["obstacles"]})
    assert stored.status_code == 201, stored.text
    on_site = models.PlanRequest.from_dict(PLAN | {"obstacles": [], "map": {"id": "site"}})
    plan = api(package, "create_plan_v1_plans_post").sync(client=client, body=on_site)
    assert isinstance(plan, models.Plan), plan
    order = api(package, "vda5050_order_v1_plans_plan_id_vda5050_order_get").sync(
        plan.id, client=client)
    assert {node.node_position.map_id for node in order.nodes} == {"site"}
