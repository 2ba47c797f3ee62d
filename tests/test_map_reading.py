"""A stored map is read and parsed in the worker, never in the API process (issue 20, item 1):
the API checks that the version exists and sends a StoredMap of a few hundred bytes whatever
the map's size; the worker reads the obstacles from the store, once per version."""

from __future__ import annotations

import asyncio
import json
import pickle
import time

import httpx
import pytest

from service.contract.plan_request import MapRef
from service.fleet import maps
from service.fleet.settings import FleetSettings
from service.fleet.store import Store
from service.planning import map_data as map_values
from service.planning.map_data import MapData, StoredMap
from tests.support.server import cpu_seconds, serve

FAST = {"controllers": ["direct"], "validate": False, "clearance": 0.05,
        "robot": {"footprint": {"type": "circle", "radius": 0.15}}}


def circles(count: int) -> list[dict]:
    """`count` small circles in rows from y = 5 m upwards, clear of a path along y = 0."""
    return [{"type": "circle", "center": [0.5 * (k % 100), 5.0 + 0.5 * (k // 100)],
             "radius": 0.1} for k in range(count)]


@pytest.fixture()
def store(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'mecaplan.db'}", retention_s=86400)
    yield store
    store.close()


def test_what_the_api_sends_for_a_map_does_not_grow_with_the_map(store):
    texts = {count: json.dumps(circles(count)) for count in (1, 4000)}
    for count, text in texts.items():
        store.put_map("key", f"m{count}", "obstacles", {"obstacles": count, "bounds": None,
                                                        "extent": [[0, 5], [50, 25]]}, text)
    sent = {count: asyncio.run(maps.resolve(store, "key", MapRef(id=f"m{count}")))
            for count in texts}
    assert all(isinstance(value, StoredMap) for value in sent.values())
    sizes = {count: len(pickle.dumps(value)) for count, value in sent.items()}
    assert abs(sizes[4000] - sizes[1]) < 16, sizes  # the names differ by 3 characters
    assert sizes[4000] < len(texts[4000]) / 100, sizes


def test_the_worker_reads_a_version_once_and_keeps_it(store):
    text = json.dumps(circles(30))
    store.put_map("key", "hall", "obstacles", {"obstacles": 30, "bounds": None,
                                               "extent": [[0, 5], [15, 5.5]]}, text)
    stored = asyncio.run(maps.resolve(store, "key", MapRef(id="hall", version=1)))
    again = pickle.loads(pickle.dumps(stored))  # as the worker receives it
    first = map_values.load(again)
    assert isinstance(first, MapData) and first.pieces == 30
    assert (first.id, first.version, first.uid) == ("hall", 1, stored.uid)
    assert map_values.load(pickle.loads(pickle.dumps(stored))) is first  # from the LRU


def test_a_plan_on_a_large_stored_map_costs_the_worker_not_the_api(tmp_path):
    """Structure, not timing: the map's reading, parsing and World cost the worker's CPU; the
    API process (uvicorn in a thread of this one) only checks the version's head."""
    settings = FleetSettings(data_dir=str(tmp_path))
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (url, app):
        stored = httpx.put(f"{url}/v1/maps/big", json={"format": "obstacles",
                                                       "obstacles": circles(3000)}, timeout=120)
        assert stored.status_code == 201, stored.text
        workers = app.state.pool.pids()
        with httpx.Client(timeout=120) as http:  # made before: its TLS setup is not the API's
            worker_before = sum(cpu_seconds(pid) for pid in workers)
            api_before = time.process_time()
            answer = http.post(f"{url}/v1/plans", json=FAST | {
                "start": {"x": 0.0, "y": 0.0}, "goal": {"x": 3.0, "y": 0.0},
                "map": {"id": "big"}})
        worker = sum(cpu_seconds(pid) for pid in workers) - worker_before
        api = time.process_time() - api_before
        assert answer.status_code == 200, answer.text
        assert answer.json()["map"] == {"id": "big", "version": 1}
        assert app.state.pool.pids() == workers
        assert api < worker / 4, (api, worker)
