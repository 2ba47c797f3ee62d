"""The fleet API: stored plans, durable jobs (SQLite and PostgreSQL), idempotency keys,
signed callbacks, API keys and quotas. Real servers: uvicorn in this process, or `mecaplan
serve` processes where one is killed."""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from service.fleet import keys as auth
from service.fleet.settings import FleetSettings
from service.fleet.store import SCHEMA_VERSION, Store
from tests.support.server import free_port, serve, wait_healthy

ROOT = Path(__file__).resolve().parents[1]
MECAPLAN = str(Path(sys.executable).parent / "mecaplan")
SECRET = "whsec_" + base64.b64encode(b"a test secret of the deployment").decode()
FAST = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
        "controllers": ["direct"], "validate": False}


def slow(seconds: float) -> dict:
    """A request that keeps its worker busy for about `seconds` or more: a straight run that
    is simulated (measured 50-60 m of travel per second of wall time here with 4 ms MuJoCo
    steps, less on a slower machine)."""
    return FAST | {"goal": {"x": 40.0 * seconds, "y": 0.0}, "validate": True}


def poll(url: str, job_id: str, until, timeout: float = 30.0, headers=None) -> dict:
    """The job once `until(job)` holds; every status seen is kept in job["seen"]."""
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = httpx.get(f"{url}/v1/jobs/{job_id}", headers=headers, timeout=10).json()
        if not seen or seen[-1] != job["status"]:
            seen.append(job["status"])
        if until(job):
            return job | {"seen": seen}
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} still {seen} after {timeout} s")


def finished(job: dict) -> bool:
    return job["status"] in ("succeeded", "failed", "cancelled")


class Receiver:
    """A loopback webhook receiver answering the scripted statuses, then 200."""

    def __init__(self, statuses: list[int]):
        self.statuses, self.calls = list(statuses), []
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802
                body = self.rfile.read(int(self.headers["content-length"]))
                receiver.calls.append((dict(self.headers), body))
                self.send_response(receiver.statuses.pop(0) if receiver.statuses else 200)
                self.end_headers()

            def log_message(self, *_):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()


@pytest.fixture(scope="module")
def receiver():
    receiver = Receiver([500])
    yield receiver
    receiver.server.shutdown()


@pytest.fixture(scope="module")
def jobs(receiver, tmp_path_factory):
    """A server on SQLite with callbacks allowed to the receiver only."""
    settings = FleetSettings(data_dir=str(tmp_path_factory.mktemp("data")), lease_s=3.0,
                             webhook_secret=SECRET,
                             callback_allow=(f"127.0.0.1:{receiver.port}",))
    with serve(workers=2, queue_size=8, fleet_settings=settings) as running:
        yield running


def test_a_batch_of_five_goes_queued_running_succeeded_and_its_plans_are_stored(jobs):
    url, _ = jobs
    busy = httpx.post(f"{url}/v1/jobs", json={"items": [slow(1.5), slow(1.5)]}).json()
    answer = httpx.post(f"{url}/v1/jobs", json={"items": [slow(0.3)] * 5})
    assert answer.status_code == 202
    assert answer.headers["location"] == f"/v1/jobs/{answer.json()['id']}"
    assert answer.json()["status"] == "queued"  # both workers are busy with the first job
    assert answer.json()["progress"]["total"] == 5
    job = poll(url, answer.json()["id"], finished)
    assert job["seen"] == ["queued", "running", "succeeded"]
    assert job["progress"] == {"total": 5, "queued": 0, "running": 0, "succeeded": 5,
                               "failed": 0, "cancelled": 0}
    assert [i["index"] for i in job["items"]] == [0, 1, 2, 3, 4]
    plan_ids = [i["plan_id"] for i in job["items"]]
    assert len(set(plan_ids)) == 5 and all(i["attempts"] == 1 for i in job["items"])
    for plan_id in plan_ids:
        plan = httpx.get(f"{url}/v1/plans/{plan_id}")
        assert plan.status_code == 200 and plan.json()["id"] == plan_id
        assert list(plan.json()["controllers"]) == ["direct"]
    poll(url, busy["id"], finished)


def fields(answer: httpx.Response) -> list[str]:
    return [e["field"] for e in answer.json()["errors"]]


def test_a_sync_plan_is_stored_and_an_unknown_one_is_404(jobs):
    """An unknown id's 404 names its path parameter (errors[] was empty before session 37's
    outsider probe)."""
    url, _ = jobs
    plan = httpx.post(f"{url}/v1/plans", json=FAST).json()
    assert httpx.get(f"{url}/v1/plans/{plan['id']}").json() == plan
    missing = httpx.get(f"{url}/v1/plans/no-such-plan")
    assert missing.status_code == 404
    assert missing.headers["content-type"] == "application/problem+json"
    assert missing.json()["code"] == "NOT_FOUND" and fields(missing) == ["path.plan_id"]
    order = httpx.get(f"{url}/v1/plans/no-such-plan/vda5050/order")
    assert order.status_code == 404 and fields(order) == ["path.plan_id"]
    job = httpx.get(f"{url}/v1/jobs/no-such-job")
    assert job.json()["code"] == "NOT_FOUND" and fields(job) == ["path.job_id"]
    assert fields(httpx.delete(f"{url}/v1/jobs/no-such-job")) == ["path.job_id"]
    assert fields(httpx.get(f"{url}/v1/maps/no-such-map")) == ["path.map_id"]
    vehicle = httpx.get(f"{url}/v1/vehicles/acme/1/orders/no-such-order")  # no --mqtt here
    assert vehicle.status_code == 404
    assert fields(vehicle) == ["path.manufacturer", "path.serial_number"]


def test_a_failing_item_fails_the_job_with_its_problem(jobs):
    url, _ = jobs
    blocked = FAST | {"obstacles": [{"type": "circle", "center": [0.0, 0.0], "radius": 0.1}]}
    job_id = httpx.post(f"{url}/v1/jobs", json={"items": [FAST, blocked]}).json()["id"]
    job = poll(url, job_id, finished)
    assert job["status"] == "failed"
    assert job["items"][0]["status"] == "succeeded"
    assert job["items"][1]["status"] == "failed" and job["items"][1]["plan_id"] is None
    assert job["items"][1]["problem"]["code"] == "START_OCCUPIED"


def test_a_batch_over_the_limit_and_an_invalid_item_are_refused(jobs):
    url, _ = jobs
    too_many = httpx.post(f"{url}/v1/jobs", json={"items": [FAST] * 101})
    assert too_many.status_code == 422 and too_many.json()["code"] == "INVALID_REQUEST"
    bad = httpx.post(f"{url}/v1/jobs", json={"items": [FAST, FAST | {"clearance": -1}]})
    assert [e["field"] for e in bad.json()["errors"]] == ["batch.items.1.clearance"]


def test_cancel_stops_the_running_items_workers(jobs):
    url, app = jobs
    pool = app.state.pool
    before = set(pool.pids())
    job_id = httpx.post(f"{url}/v1/jobs", json={"items": [slow(8.0), slow(8.0), FAST]}).json()[
        "id"]
    poll(url, job_id, lambda job: job["progress"]["running"] == 2)
    began = time.monotonic()
    cancelled = httpx.delete(f"{url}/v1/jobs/{job_id}")
    assert cancelled.status_code == 200
    assert cancelled.json()["status"] == "cancelled"
    assert [i["status"] for i in cancelled.json()["items"]] == ["cancelled"] * 3
    while not before.isdisjoint(pool.pids()):
        assert time.monotonic() - began < 5.0, "the running items' workers were not stopped"
        time.sleep(0.05)
    time.sleep(1.0)
    job = httpx.get(f"{url}/v1/jobs/{job_id}").json()
    assert job["status"] == "cancelled" and all(i["plan_id"] is None for i in job["items"])
    again = httpx.delete(f"{url}/v1/jobs/{job_id}")
    assert again.status_code == 409 and again.json()["code"] == "JOB_NOT_CANCELLABLE"
    assert fields(again) == ["path.job_id"]


def test_a_job_cancelled_on_its_replica_stops_the_worker_at_once_not_at_the_heartbeat(
        tmp_path):
    """With the default 30 s lease the heartbeat that noticed a cancel came up to 10 s later,
    the worker busy till then (outsider probe: 5-9 s); the replica that cancels stops it."""
    settings = FleetSettings(data_dir=str(tmp_path), lease_s=30.0)
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (url, app):
        before = set(app.state.pool.pids())
        job_id = httpx.post(f"{url}/v1/jobs", json={"items": [slow(8.0)]}).json()["id"]
        poll(url, job_id, lambda job: job["progress"]["running"] == 1)
        time.sleep(0.5)  # the heartbeat's wait under way
        began = time.monotonic()
        assert httpx.delete(f"{url}/v1/jobs/{job_id}").json()["status"] == "cancelled"
        while not before.isdisjoint(app.state.pool.pids()):
            assert time.monotonic() - began < 5.0, "the worker was not stopped"
            time.sleep(0.05)


def test_idempotency_key_replays_the_first_answer_and_refuses_another_body(jobs):
    url, _ = jobs
    key = {"Idempotency-Key": "plan-1"}
    first = httpx.post(f"{url}/v1/plans", json=FAST, headers=key, timeout=60)
    reordered = json.dumps(dict(reversed(list(FAST.items()))))  # the same body, parsed
    again = httpx.post(f"{url}/v1/plans", content=reordered,
                       headers=key | {"content-type": "application/json"}, timeout=60)
    assert again.status_code == 200 and again.json() == first.json()
    assert again.headers["idempotent-replayed"] == "true"
    other = httpx.post(f"{url}/v1/plans", json=FAST | {"clearance": 0.2}, headers=key, timeout=60)
    assert other.status_code == 409 and other.json()["code"] == "IDEMPOTENCY_KEY_REUSED"
    assert fields(other) == ["Idempotency-Key"]
    job_key = {"Idempotency-Key": "job-1"}
    job = httpx.post(f"{url}/v1/jobs", json={"items": [FAST]}, headers=job_key, timeout=60)
    replay = httpx.post(f"{url}/v1/jobs", json={"items": [FAST]}, headers=job_key, timeout=60)
    assert job.status_code == replay.status_code == 202
    assert replay.json()["id"] == job.json()["id"]
    poll(url, job.json()["id"], finished)


def test_a_second_request_while_the_first_with_its_key_runs_is_409_in_use(jobs):
    url, _ = jobs
    key = {"Idempotency-Key": "slow-1"}
    first = {}
    thread = threading.Thread(target=lambda: first.update(response=httpx.post(
        f"{url}/v1/plans", json=slow(1.5), headers=key, timeout=30)))
    thread.start()
    time.sleep(0.5)
    second = httpx.post(f"{url}/v1/plans", json=slow(1.5), headers=key)
    thread.join()
    assert second.status_code == 409 and second.json()["code"] == "IDEMPOTENCY_KEY_IN_USE"
    assert fields(second) == ["Idempotency-Key"]
    assert first["response"].status_code == 200
    third = httpx.post(f"{url}/v1/plans", json=slow(1.5), headers=key)
    assert third.json()["id"] == first["response"].json()["id"]


def test_callback_is_signed_and_retried_and_other_hosts_are_refused(jobs, receiver):
    url, _ = jobs
    callback = f"http://127.0.0.1:{receiver.port}/done"
    job_id = httpx.post(f"{url}/v1/jobs", json={"items": [FAST], "callback_url": callback}
                        ).json()["id"]
    poll(url, job_id, finished)
    deadline = time.monotonic() + 10
    while len(receiver.calls) < 2:  # the first delivery is answered 500: retried after 1 s
        assert time.monotonic() < deadline, f"{len(receiver.calls)} deliveries"
        time.sleep(0.05)
    secret = base64.b64decode(SECRET.removeprefix("whsec_"))
    for headers, body in receiver.calls:
        headers = {k.lower(): v for k, v in headers.items()}
        assert headers["webhook-id"] == f"job_{job_id}"
        assert abs(int(headers["webhook-timestamp"]) - time.time()) < 60
        signed = f"{headers['webhook-id']}.{headers['webhook-timestamp']}.".encode() + body
        expected = base64.b64encode(hmac.new(secret, signed, hashlib.sha256).digest()).decode()
        assert headers["webhook-signature"] == f"v1,{expected}"
        assert json.loads(body)["id"] == job_id and json.loads(body)["status"] == "succeeded"
    for refused in (f"http://127.0.0.2:{receiver.port}/done",  # another address
                    f"http://127.0.0.1:{free_port()}/done",  # another port
                    "http://localhost.invalid/done", "file:///etc/passwd"):
        answer = httpx.post(f"{url}/v1/jobs", json={"items": [FAST], "callback_url": refused})
        assert answer.status_code == 422, refused
        assert answer.json()["code"] == "CALLBACK_NOT_ALLOWED"
        assert fields(answer) == ["batch.callback_url"]  # as INVALID_REQUEST names it


@pytest.fixture(scope="module")
def keyed(tmp_path_factory):
    """A server with two keys: alice may have one request in flight, bob three a minute."""
    directory = tmp_path_factory.mktemp("keyed")
    keys = directory / "api-keys"
    alice = auth.add_key(keys, "alice", concurrency=1, rate_per_min=100)
    bob = auth.add_key(keys, "bob", concurrency=4, rate_per_min=3)
    settings = FleetSettings(data_dir=str(directory), api_keys_file=str(keys))
    with serve(workers=2, fleet_settings=settings) as (url, _):
        yield url, {"Authorization": f"Bearer {alice}"}, {"Authorization": f"Bearer {bob}"}


def test_without_a_valid_key_v1_is_401_and_health_stays_open(keyed):
    url, _, _ = keyed
    assert httpx.get(f"{url}/healthz").status_code == 200
    for headers in ({}, {"Authorization": "Bearer mk_wrong"}, {"Authorization": "Basic eA=="}):
        answer = httpx.post(f"{url}/v1/plans", json=FAST, headers=headers)
        assert answer.status_code == 401
        assert answer.headers["content-type"] == "application/problem+json"
        assert answer.json()["code"] == "UNAUTHORIZED"


def test_per_key_concurrency_and_rate_and_ownership(keyed):
    url, alice, bob = keyed
    first = {}
    thread = threading.Thread(target=lambda: first.update(response=httpx.post(
        f"{url}/v1/plans", json=slow(1.5), headers=alice, timeout=30)))
    thread.start()
    time.sleep(0.5)
    busy = httpx.post(f"{url}/v1/plans", json=FAST, headers=alice)
    assert busy.status_code == 429 and busy.json()["code"] == "TOO_MANY_REQUESTS"
    assert int(busy.headers["retry-after"]) >= 1
    began = time.monotonic()
    bobs = httpx.post(f"{url}/v1/plans", json=FAST, headers=bob)  # alice does not starve bob
    assert bobs.status_code == 200
    own = f"{url}/v1/plans/{bobs.json()['id']}"
    for _ in range(2):  # bob's second and third requests this minute
        assert httpx.get(own, headers=bob).status_code == 200
    limited = httpx.get(own, headers=bob)  # his fourth
    # three a minute: his first comes back 20 s after it was taken, less what has passed
    # since (measured here, so that a slow machine does not shorten what is asserted)
    assert limited.status_code == 429
    assert int(limited.headers["retry-after"]) >= 20 - (time.monotonic() - began)
    thread.join()
    alices = first["response"].json()["id"]
    assert httpx.get(f"{url}/v1/plans/{alices}", headers=alice).status_code == 200
    assert httpx.get(own, headers=alice).json()["code"] == "NOT_FOUND"  # not her plan


def test_a_non_loopback_bind_without_keys_is_refused(tmp_path):
    refused = subprocess.run([MECAPLAN, "serve", "--host", "0.0.0.0", "--data-dir",
                              str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2
    assert "--api-keys" in refused.stderr and "--insecure" in refused.stderr


def test_keys_add_prints_a_key_whose_hash_is_appended(tmp_path):
    keys = tmp_path / "keys"
    printed = subprocess.run([MECAPLAN, "keys", "add", "fleet-a", "--file", str(keys)],
                             capture_output=True, text=True, timeout=60, check=True)
    key = printed.stdout.strip()
    assert key not in keys.read_text()
    assert auth.load_keys(keys)[auth.digest(key)].id == "fleet-a"


def test_a_version_1_database_is_migrated(tmp_path):
    """A file as a v1 server left it: plans without expiry, job items without attempts."""
    path = tmp_path / "mecaplan.db"
    with sqlite3.connect(path) as db:
        db.executescript("""
            CREATE TABLE schema_version (version INTEGER NOT NULL);
            INSERT INTO schema_version VALUES (1);
            CREATE TABLE plans (id VARCHAR(36) PRIMARY KEY, owner VARCHAR(64) NOT NULL,
                request TEXT NOT NULL, response TEXT NOT NULL, created FLOAT NOT NULL);
            CREATE TABLE jobs (id VARCHAR(36) PRIMARY KEY, owner VARCHAR(64) NOT NULL,
                status VARCHAR(16) NOT NULL, callback_url TEXT, created FLOAT NOT NULL,
                updated FLOAT NOT NULL, expires FLOAT NOT NULL);
            CREATE TABLE job_items (job_id VARCHAR(36) REFERENCES jobs (id) ON DELETE CASCADE,
                idx INTEGER, request TEXT NOT NULL, status VARCHAR(16) NOT NULL,
                plan_id VARCHAR(36), problem TEXT, lease_owner VARCHAR(128), lease_until FLOAT,
                created FLOAT NOT NULL, PRIMARY KEY (job_id, idx));
            CREATE TABLE idempotency_keys (owner VARCHAR(64), key VARCHAR(255),
                fingerprint VARCHAR(64) NOT NULL, resource VARCHAR(36), taken FLOAT NOT NULL,
                expires FLOAT NOT NULL, PRIMARY KEY (owner, key));
        """)
        now = time.time()
        db.execute("INSERT INTO plans VALUES ('old', '', '{}', '{\"id\": \"old\"}', ?)", (now,))
        db.execute("INSERT INTO plans VALUES ('older', '', '{}', '{\"id\": \"older\"}', ?)",
                   (now - 3 * 86400,))
        db.execute("INSERT INTO jobs VALUES ('j', '', 'queued', NULL, ?, ?, ?)",
                   (now, now, now + 86400))
        db.execute("INSERT INTO job_items VALUES ('j', 0, '{}', 'queued', NULL, NULL, NULL, "
                   "NULL, ?)", (now,))
    store = Store(f"sqlite:///{path}", retention_s=2 * 86400)
    assert store.version() == SCHEMA_VERSION == 6
    assert store.get_plan("old", "") == {"id": "old"}
    assert store.get_plan("older", "") is None  # past the retention, counted from created
    assert store.get_job("j", "").items[0].attempts == 0
    assert [c.index for c in store.claim("replica", 5, 10.0)] == [0]
    assert store.get_job("j", "").items[0].attempts == 1
    store.close()
    assert Store(f"sqlite:///{path}", retention_s=86400).version() == SCHEMA_VERSION  # as is


@contextmanager
def server(*options: str, log: Path | None = None):
    """`mecaplan serve` in a process group of its own, so kill -9 takes its workers too; its
    log in `log` when given (else dropped)."""
    port = free_port()
    process = subprocess.Popen([MECAPLAN, "serve", "--port", str(port), "--workers", "2",
                                *options], start_new_session=True, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL if log is None else log.open("w"))
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, process)
        yield url, process
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGTERM)
            process.wait(timeout=30)


def _kill_9(process: subprocess.Popen) -> None:
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=10)


def test_kill_9_mid_job_then_restart_and_the_job_completes_once(tmp_path):
    receiver = Receiver([])
    (tmp_path / "secret").write_text(SECRET)
    options = ("--data-dir", str(tmp_path), "--job-lease-s", "2", "--webhook-secret-file",
               str(tmp_path / "secret"), "--callback-allow", f"127.0.0.1:{receiver.port}")
    with server(*options) as (url, process):
        job_id = httpx.post(f"{url}/v1/jobs", json={
            "items": [slow(1.0)] * 5, "callback_url": f"http://127.0.0.1:{receiver.port}/"}
                            ).json()["id"]
        poll(url, job_id, lambda job: job["progress"]["succeeded"] >= 1
             and job["progress"]["running"] >= 1)
        _kill_9(process)
    with server(*options) as (url, _):
        job = poll(url, job_id, finished)
        deadline = time.monotonic() + 10
        while not receiver.calls:  # the restarted server sends the callback, once
            assert time.monotonic() < deadline, "no callback after the restart"
            time.sleep(0.05)
    receiver.server.shutdown()
    assert len(receiver.calls) == 1
    assert json.loads(receiver.calls[0][1])["status"] == "succeeded"
    assert job["status"] == "succeeded"
    plan_ids = [i["plan_id"] for i in job["items"]]
    assert len(set(plan_ids)) == 5
    assert any(i["attempts"] == 2 for i in job["items"])  # interrupted, run again
    assert all(i["attempts"] in (1, 2) for i in job["items"])
    engine = sa.create_engine(f"sqlite:///{tmp_path / 'mecaplan.db'}")
    with engine.connect() as conn:  # no interrupted run left a plan behind
        assert sorted(r.id for r in conn.execute(sa.text("SELECT id FROM plans"))) == sorted(
            plan_ids)
    engine.dispose()


@pytest.fixture(scope="module")
def postgres():
    """MECAPLAN_TEST_DATABASE_URL (as .ci/postgres exports it), or a throwaway cluster."""
    url = os.environ.get("MECAPLAN_TEST_DATABASE_URL")
    if url:
        yield url
        return
    directory = tempfile.mkdtemp(prefix="mecaplan-pg-")  # not pytest's: root-only (0700)
    script = ["bash", str(ROOT / ".ci" / "postgres")]
    started = subprocess.run([*script, "start", directory], capture_output=True, text=True,
                             timeout=120, env=os.environ | {"MECAPLAN_PG_INSTALL": "no"})
    if started.returncode != 0:
        shutil.rmtree(directory, ignore_errors=True)
        pytest.skip(f"PostgreSQL cannot run here: {started.stderr.strip()[-300:]}")
    yield started.stdout.strip().split("=", 1)[1]
    subprocess.run([*script, "stop", directory], capture_output=True, timeout=60)
    shutil.rmtree(directory, ignore_errors=True)


def _warnings(logs: list[Path]) -> str:
    """The replicas' log records above INFO: why an item ran again, if it did."""
    return "\n".join(line for path in logs for line in path.read_text().splitlines()
                     if '"level": "INFO"' not in line)


def _items(url: str, job_id: str) -> list:
    engine = sa.create_engine(url)
    with engine.connect() as conn:
        rows = conn.execute(sa.text("SELECT idx, lease_owner, attempts, plan_id FROM job_items "
                                    "WHERE job_id = :job ORDER BY idx"), {"job": job_id}).all()
    engine.dispose()
    return rows


def test_two_replicas_on_postgres_run_each_item_once_and_sigterm_hands_back(postgres, tmp_path):
    # A lease long enough that a loaded machine's late heartbeat does not expire it (an
    # expired lease is run again, by design: that is another test's case; with 15 s a busy CI
    # run still ran an item twice); SIGTERM hands the items back at once whatever the lease.
    options = ("--database-url", postgres, "--job-lease-s", "120", "--log-format", "json")
    logs = [tmp_path / "first.log", tmp_path / "second.log"]
    with server(*options, log=logs[0]) as (first, first_process), \
            server(*options, log=logs[1]) as (second, _):
        job_id = httpx.post(f"{first}/v1/jobs", json={"items": [slow(0.8)] * 8}).json()["id"]
        # the queue is shared: either replica answers (8 items: 30-40 s on a slow, busy machine)
        job = poll(second, job_id, finished, timeout=120)
        assert job["status"] == "succeeded"
        rows = _items(postgres, job_id)
        assert [r.attempts for r in rows] == [1] * 8, _warnings(logs)
        assert len({r.lease_owner for r in rows}) == 2  # both replicas took items
        assert len({r.plan_id for r in rows}) == 8

        job_id = httpx.post(f"{first}/v1/jobs", json={"items": [slow(1.5)] * 6}).json()["id"]
        poll(first, job_id, lambda job: job["progress"]["running"] == 4)
        first_process.send_signal(signal.SIGTERM)  # graceful: its items go back to the queue
        first_process.wait(timeout=30)
        job = poll(second, job_id, finished, timeout=180)  # 6 items on its 2 workers
        assert job["status"] == "succeeded"
        rows = _items(postgres, job_id)
        assert len({r.plan_id for r in rows}) == 6
        assert any(r.attempts == 2 for r in rows)  # handed back by the first, run by the second


def test_an_idempotency_key_left_by_a_dead_request_is_taken_over(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'keys.db'}", retention_s=86400)
    assert store.begin_idempotent("alice", "k", "body-1", 60.0).state == "new"
    assert store.begin_idempotent("alice", "k", "body-1", 60.0).state == "in_use"
    assert store.begin_idempotent("alice", "k", "body-2", 60.0).state == "reused"
    assert store.begin_idempotent("bob", "k", "body-2", 60.0).state == "new"  # per API key
    time.sleep(0.05)
    assert store.begin_idempotent("alice", "k", "body-1", 0.01).state == "new"  # abandoned
    store.complete_idempotent("alice", "k", "plan-1")
    time.sleep(0.05)
    held = store.begin_idempotent("alice", "k", "body-1", 0.01)  # completed: never stale
    assert (held.state, held.resource) == ("done", "plan-1")
    store.close()
