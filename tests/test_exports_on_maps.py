"""Exports run in the worker pool, over the plan's own map version (issue 20, items 1 and 4),
through a real uvicorn: a VDA 5050 order of a plan on a stored map has the corridors and node
margins of the same obstacles sent inline; `nodePosition.mapId` defaults to the plan's map id;
the API process does no geometry for an export (its workers do)."""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import numpy as np
import pytest

from bench.turning_export import BODY as TURNING
from service.fleet.settings import FleetSettings
from tests.support.server import cpu_seconds, serve

WALLS = [{"type": "rectangle", "min": [0.5, 0.6], "max": [3.5, 1.0]},
         {"type": "rectangle", "min": [0.5, -1.0], "max": [3.5, -0.6]},
         {"type": "circle", "center": [2.0, 0.35], "radius": 0.05}]
BOUNDS = {"min": [-1.0, -2.0], "max": [5.0, 2.0]}
BASE = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 0.1}, "clearance": 0.1,
        "bounds": BOUNDS, "validate": False, "controllers": ["decomposition", "direct"],
        "robot": {"footprint": {"type": "circle", "radius": 0.15}},
        "planner": {"algorithm": "rrtconnect", "seed": 2}}


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    settings = FleetSettings(data_dir=str(tmp_path_factory.mktemp("exports")))
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (url, app):
        yield url, app


def plan(url: str, body: dict) -> dict:
    answer = httpx.post(f"{url}/v1/plans", json=body, timeout=120)
    assert answer.status_code == 200, answer.text
    return answer.json()


def order(url: str, plan_id: str, controller: str, **params) -> dict:
    """The order, sent as the worker wrote it (no gzip in the API process)."""
    answer = httpx.get(f"{url}/v1/plans/{plan_id}/vda5050/order", timeout=120,
                       params={"controller": controller} | params,
                       headers={"accept-encoding": "identity"})
    assert answer.status_code == 200, answer.text
    return answer.json()


def measures(document: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per node allowedDeviationXY; per edge left and right corridor widths."""
    return (np.array([n["nodePosition"]["allowedDeviationXY"] for n in document["nodes"]]),
            np.array([[e["corridor"]["leftWidth"], e["corridor"]["rightWidth"]]
                      for e in document["edges"]]))


def test_an_order_on_a_stored_map_measures_the_map_as_the_same_obstacles_inline(running):
    url, _ = running
    stored = httpx.put(f"{url}/v1/maps/aisle", json={"format": "obstacles",
                                                     "obstacles": WALLS}, timeout=30)
    assert stored.status_code == 201, stored.text
    converted = httpx.get(f"{url}/v1/maps/aisle/versions/1", timeout=30).json()["obstacles"]
    on_map = plan(url, BASE | {"map": {"id": "aisle"}})
    inline = plan(url, BASE | {"obstacles": converted})
    assert on_map["map"] == {"id": "aisle", "version": 1}
    np.testing.assert_allclose(on_map["path"]["waypoints"], inline["path"]["waypoints"],
                               atol=1e-9)
    empty = plan(url, BASE)
    for controller in ("path", "decomposition", "direct"):
        mapped = order(url, on_map["id"], controller)
        sent = order(url, inline["id"], controller)
        nodes, corridors = measures(mapped)
        inline_nodes, inline_corridors = measures(sent)
        assert nodes.shape == inline_nodes.shape and corridors.shape == inline_corridors.shape
        np.testing.assert_allclose(nodes, inline_nodes, atol=1e-3)
        np.testing.assert_allclose(corridors, inline_corridors, atol=1e-3)
        # and not the empty world's: the walls narrow the corridors by decimetres
        _, open_corridors = measures(order(url, empty["id"], controller))
        assert corridors.min() < 0.4 and open_corridors.min() > 0.9
        assert {n["nodePosition"]["mapId"] for n in mapped["nodes"]} == {"aisle"}
        assert {n["nodePosition"]["mapId"] for n in sent["nodes"]} == {"map"}
    named = order(url, on_map["id"], "direct", map_id="hall-3")
    assert {n["nodePosition"]["mapId"] for n in named["nodes"]} == {"hall-3"}


def test_an_order_keeps_the_map_version_it_was_planned_on(running):
    url, _ = running
    httpx.put(f"{url}/v1/maps/moving", json={"format": "obstacles", "obstacles": WALLS},
              timeout=30)
    first = plan(url, BASE | {"map": {"id": "moving"}})
    before = measures(order(url, first["id"], "direct"))
    moved = [{"type": "rectangle", "min": [0.5, 0.3], "max": [3.5, 1.0]}, *WALLS[1:2]]
    assert httpx.put(f"{url}/v1/maps/moving", json={"format": "obstacles",
                                                    "obstacles": moved},
                     timeout=30).json()["version"] == 2
    after = measures(order(url, first["id"], "direct"))
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_export_runs_in_a_worker_not_in_the_api_process(running):
    """Structure, not timing: the orders' geometry costs the worker's CPU, while this process
    (the API's: uvicorn runs in a thread here) stays nearly idle. The order of a motion that
    turns: few nodes and bytes, much geometry (its corridors are measured for the body swept
    over each edge's headings; a long staircase's order, now measured in closed form, costs
    the worker little more than its bytes cost the API to pass on). Asked again until the
    workers have spent a second: one order now costs them about 0.1 s, and three of them
    (CI: 0.30 s in 10 ms clock ticks) were too few to tell the work from the ticks."""
    url, app = running
    turning = TURNING | {"goal": TURNING["goal"] | {"theta": 0.9}, "controllers": ["optimal"]}
    made = plan(url, turning)
    workers = app.state.pool.pids()
    http = httpx.Client(timeout=120)  # made before: its TLS setup is not the API's work
    worker_before = sum(cpu_seconds(pid) for pid in workers)
    api_before, began = time.process_time(), time.monotonic()
    bodies, worker = [], 0.0
    while worker < 1.0 and len(bodies) < 40:  # enough work that clock ticks do not decide
        # the bytes only: parsing them is this test's work, not the API's
        answer = http.get(f"{url}/v1/plans/{made['id']}/vda5050/order",
                          params={"controller": "optimal"},
                          headers={"accept-encoding": "identity"})
        assert answer.status_code == 200, answer.text
        bodies.append(answer.content)
        worker = sum(cpu_seconds(pid) for pid in workers) - worker_before
    http.close()
    api = time.process_time() - api_before
    edges = [json.loads(body)["edges"] for body in bodies]
    assert all(any(e["rotationAllowed"] for e in order) for order in edges)  # it turns
    assert app.state.pool.pids() == workers  # the same workers served them
    assert worker >= 1.0, (worker, len(bodies), time.monotonic() - began)
    assert api < worker / 4, (api, worker, len(bodies))


def test_a_map_upload_is_converted_in_a_worker_not_in_the_api_process(running):
    """Structure, not timing: converting many overlapping polygons (merged by exact union)
    costs a worker's CPU; this process (the API's) only reads and stores the body."""
    url, app = running
    rng = np.random.default_rng(7)
    polygons = []
    for centre in rng.uniform(0.0, 40.0, (3000, 2)):
        angles = np.sort(rng.uniform(0.0, 2 * np.pi, 6))
        radius = rng.uniform(0.2, 0.6)
        polygons.append({"type": "polygon", "points": [
            [float(centre[0] + radius * np.cos(a)), float(centre[1] + radius * np.sin(a))]
            for a in angles]})
    body = json.dumps({"format": "obstacles", "obstacles": polygons}).encode()
    workers = app.state.pool.pids()
    http = httpx.Client(timeout=120)  # made, and the body encoded, before: not the API's work
    worker_before = sum(cpu_seconds(pid) for pid in workers)
    api_before = time.process_time()
    stored = http.put(f"{url}/v1/maps/many-polygons", content=body,
                      headers={"content-type": "application/json"})
    http.close()
    worker = sum(cpu_seconds(pid) for pid in workers) - worker_before
    api = time.process_time() - api_before
    assert stored.status_code == 201, stored.text
    assert app.state.pool.pids() == workers
    assert worker > api, (api, worker)


def test_healthz_answers_while_refused_uploads_are_read_in_workers(running):
    """The edge stays responsive: two 4.5 MB uploads (50 000 triangles, over the pieces a map
    may have) are checked, validated and refused in the workers, and /healthz answers within
    1 s all the while (bench/isolation.py measures the latency)."""
    url, _ = running
    corners = np.random.default_rng(3).uniform(0.0, 200.0, (50_000, 2)).round(3).tolist()
    body = json.dumps({"format": "obstacles", "obstacles": [
        {"type": "polygon", "points": [[x, y], [x + 0.1, y], [x, y + 0.1]]}
        for x, y in corners]}).encode()

    async def load():
        async with httpx.AsyncClient(timeout=300) as client:
            uploads = [asyncio.create_task(client.put(
                f"{url}/v1/maps/too-many-{i}", content=body,
                headers={"content-type": "application/json"})) for i in range(2)]
            waits = []
            while not all(u.done() for u in uploads):
                began = time.monotonic()
                assert (await client.get(f"{url}/healthz", timeout=5)).status_code == 200
                waits.append(time.monotonic() - began)
                await asyncio.sleep(0.05)
            return [u.result() for u in uploads], waits

    answers, waits = asyncio.run(load())
    assert [a.json()["code"] for a in answers] == ["MAP_TOO_COMPLEX"] * 2
    assert waits and max(waits) < 1.0, max(waits)
