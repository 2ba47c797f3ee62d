"""The job runner's promises (issue 20, item 6 and 4), through real servers: an item whose
worker died is run once more, and fails only if it dies again; an item may name a map and is
run on the version that was the latest when the job was sent; at SIGTERM a replica hands its
items back at once, while the server still drains its requests."""

from __future__ import annotations

import os
import signal
import threading
import time

import httpx
import pytest
import sqlalchemy as sa

from service.fleet.settings import FleetSettings
from tests.support.server import serve
from tests.test_fleet import FAST, finished, poll, server, slow

ON_MAP = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 0.0}, "controllers": ["direct"],
          "validate": False, "clearance": 0.1,
          "robot": {"footprint": {"type": "circle", "radius": 0.15}}}
WALL = {"type": "rectangle", "min": [1.5, -0.5], "max": [2.5, 0.5]}
FAR = {"type": "circle", "center": [2.0, 5.0], "radius": 0.2}


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    settings = FleetSettings(data_dir=str(tmp_path_factory.mktemp("runner")), lease_s=3.0)
    with serve(workers=1, queue_size=4, fleet_settings=settings) as running:
        yield running


def kill_busy_worker(app, url: str, job_id: str, attempts: int) -> None:
    """SIGKILL the one worker once the item runs its `attempts`-th time."""
    job = poll(url, job_id, lambda j: j["items"][0]["status"] == "running"
               and j["items"][0]["attempts"] == attempts, timeout=60)
    assert job["items"][0]["attempts"] == attempts
    deadline = time.monotonic() + 30
    while app.state.pool.busy == 0:  # claimed, and now given to the worker
        assert time.monotonic() < deadline
        time.sleep(0.02)
    time.sleep(0.3)
    os.kill(app.state.pool.pids()[0], signal.SIGKILL)


def test_an_item_whose_worker_died_is_run_again_once(one_worker):
    url, app = one_worker
    job_id = httpx.post(f"{url}/v1/jobs", json=slow(3.0), timeout=30).json()["id"]
    kill_busy_worker(app, url, job_id, 1)
    job = poll(url, job_id, finished, timeout=90)
    assert job["status"] == "succeeded", job
    assert job["items"][0]["attempts"] == 2 and job["items"][0]["plan_id"] is not None


def test_an_item_whose_worker_dies_twice_fails_as_crashed(one_worker):
    url, app = one_worker
    job_id = httpx.post(f"{url}/v1/jobs", json=slow(3.0), timeout=30).json()["id"]
    kill_busy_worker(app, url, job_id, 1)
    kill_busy_worker(app, url, job_id, 2)
    job = poll(url, job_id, finished, timeout=90)
    assert job["status"] == "failed"
    item = job["items"][0]
    assert (item["attempts"], item["problem"]["code"]) == (2, "WORKER_CRASHED")


def test_a_job_item_naming_a_map_runs_on_the_latest_version_at_submission(one_worker):
    url, _ = one_worker
    assert httpx.put(f"{url}/v1/maps/yard", json={"format": "obstacles", "obstacles": [WALL]},
                     timeout=30).status_code == 201
    # the first item holds the only worker while version 2 is stored
    job_id = httpx.post(f"{url}/v1/jobs", timeout=30, json={"items": [
        slow(1.5), ON_MAP | {"map": {"id": "yard"}},
        ON_MAP | {"map": {"id": "yard", "version": 1}}]}).json()["id"]
    assert httpx.put(f"{url}/v1/maps/yard", json={"format": "obstacles", "obstacles": [FAR]},
                     timeout=30).json()["version"] == 2
    job = poll(url, job_id, finished, timeout=90)
    assert job["status"] == "succeeded", job
    for item in job["items"][1:]:
        plan = httpx.get(f"{url}/v1/plans/{item['plan_id']}", timeout=30).json()
        assert plan["map"] == {"id": "yard", "version": 1}
        assert plan["path"]["length"] > 4.0 + 0.1  # around the wall of version 1
    latest = httpx.post(f"{url}/v1/jobs", json=ON_MAP | {"map": {"id": "yard"}},
                        timeout=30).json()["id"]
    plan_id = poll(url, latest, finished)["items"][0]["plan_id"]
    assert httpx.get(f"{url}/v1/plans/{plan_id}", timeout=30).json()["map"]["version"] == 2


@pytest.mark.parametrize(("body", "code", "field"), [
    (ON_MAP | {"map": {"id": "nowhere"}}, "MAP_NOT_FOUND", "plan.map.id"),
    ({"items": [FAST, ON_MAP | {"map": {"id": "nowhere"}}]}, "MAP_NOT_FOUND",
     "batch.items.1.map.id"),
    ({"items": [ON_MAP | {"map": {"id": "yard", "version": 9}}]}, "MAP_NOT_FOUND",
     "batch.items.0.map.version"),
    ({"items": [FAST, FAST | {"bounds": {"min": [0, 0], "max": [-1, 5]}}]}, "INVALID_REQUEST",
     "batch.items.1.bounds"),
])
def test_a_refused_job_names_the_item_as_its_schema_errors_do(one_worker, body, code, field):
    """Named as the schema's own errors name them (plan.X, batch.items.I.X; they were items.I.X
    and X before session 37's outsider probe), a limit tying two fields together too."""
    url, _ = one_worker
    httpx.put(f"{url}/v1/maps/yard", json={"format": "obstacles", "obstacles": [FAR]}, timeout=30)
    answer = httpx.post(f"{url}/v1/jobs", json=body, timeout=30)
    assert answer.status_code == 422, answer.text
    assert (answer.json()["code"], answer.json()["errors"][0]["field"]) == (code, field)


def test_sigterm_hands_the_items_back_at_once_while_the_server_drains(tmp_path):
    options = ("--data-dir", str(tmp_path), "--job-lease-s", "30", "--grace-period", "60")
    engine = sa.create_engine(f"sqlite:///{tmp_path / 'mecaplan.db'}")
    with server(*options) as (url, process):
        answers = []
        draining = threading.Thread(target=lambda: answers.append(httpx.post(
            f"{url}/v1/plans", json=slow(5.0), timeout=120)))
        draining.start()  # a synchronous plan the drain waits for
        job_id = httpx.post(f"{url}/v1/jobs", json={"items": [slow(6.0)] * 3},
                            timeout=30).json()["id"]
        poll(url, job_id, lambda job: job["progress"]["running"] == 2)
        process.send_signal(signal.SIGTERM)
        began = time.monotonic()
        while True:
            with engine.connect() as conn:
                rows = conn.execute(sa.text("SELECT status, lease_owner FROM job_items "
                                            "WHERE job_id = :job"), {"job": job_id}).all()
            if all(r.status == "queued" and r.lease_owner is None for r in rows):
                break
            assert time.monotonic() - began < 3.0, rows
            time.sleep(0.05)
        assert process.poll() is None  # handed back during the drain, not after it
        draining.join(timeout=120)
        assert process.wait(timeout=60) == 0
    engine.dispose()
    assert answers and answers[0].status_code == 200, answers


def test_a_claim_handed_back_unrun_is_no_attempt(tmp_path):
    """A full pool hands the item back before it ran: that claim does not count, so the item
    keeps its one retry after a crash; a claim that ran (a shutdown mid-item) does count."""
    from service.fleet.store import Store

    store = Store(f"sqlite:///{tmp_path / 'jobs.db'}", retention_s=86400)
    store.create_job("", ['{"start": {"x": 0, "y": 0}, "goal": {"x": 1, "y": 0}}'], None)
    [first] = store.claim("r1", 1, 30.0)
    assert first.attempts == 1
    store.release("r1", first, ran=False)
    [again] = store.claim("r1", 1, 30.0)
    assert again.attempts == 1
    store.release("r1", again)
    [third] = store.claim("r1", 1, 30.0)
    assert third.attempts == 2


def test_a_failed_item_says_why_as_a_synchronous_plan_does(one_worker):
    """A goal walled in by four rectangles: the item's problem carries NO_VALID_PATH's
    `reason`, so a client knows more iterations would not help."""
    url, _ = one_worker
    walls = [{"type": "rectangle", "min": lo, "max": hi} for lo, hi in (
        ([6.0, 4.0], [8.0, 4.3]), ([6.0, 5.7], [8.0, 6.0]), ([6.0, 4.0], [6.3, 6.0]),
        ([7.7, 4.0], [8.0, 6.0]))]
    item = {"start": {"x": 1.0, "y": 1.0}, "goal": {"x": 7.0, "y": 5.0},
            "bounds": {"min": [0, 0], "max": [10, 10]}, "obstacles": walls,
            "controllers": ["direct"], "validate": False}
    job_id = httpx.post(f"{url}/v1/jobs", json={"items": [item]}, timeout=30).json()["id"]
    job = poll(url, job_id, finished, timeout=90)
    problem = job["items"][0]["problem"]
    assert (job["status"], problem["code"], problem["reason"]) == (
        "failed", "NO_VALID_PATH", "disconnected")
