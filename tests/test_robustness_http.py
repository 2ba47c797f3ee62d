"""Hostile and unlucky peers, against a real uvicorn with real workers (issue 9, items 5 to 8)."""

import asyncio
import gzip
import json
import logging
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import httpx
import pytest

from service.server import ServerSettings
from tests.support.server import free_port, raw_exchange, serve, wait_healthy, wait_until

ROOT = Path(__file__).resolve().parent.parent
PLAN = {"start": {"x": 0, "y": 0}, "goal": {"x": 1.5, "y": -0.5},
        "controllers": ["decomposition"], "validate": False}
# A straight run simulated: about 1.5 s of work on CI's machine and 7 s on a slower one. The
# tests wait until a worker has it, never a fixed time: 30 m once ended within the 0.5 s
# such a test slept.
SLOW = {"start": {"x": 0, "y": 0}, "goal": {"x": 90.0, "y": 3.0}, "controllers": ["direct"],
        "validate": True}
PROBLEM_JSON = "application/problem+json"


def assert_problem(reply: httpx.Response, status: int, code: str, field: str | None = None):
    assert reply.status_code == status, reply.text
    assert reply.headers["content-type"] == PROBLEM_JSON
    body = reply.json()
    assert body["status"] == status and body["code"] == code and body["title"]
    assert body["type"] == f"urn:mecaplan:problem:{code}"
    if field is not None:
        assert field in [e["field"] for e in body["errors"]], body


def parse_raw(received: bytes) -> tuple[int, dict[str, str], dict]:
    head, _, body = received.partition(b"\r\n\r\n")
    lines = head.decode().split("\r\n")
    headers = dict(line.lower().split(": ", 1) for line in lines[1:])
    return int(lines[0].split()[1]), headers, json.loads(body)


@pytest.mark.parametrize("method,path,content,code,field", [
    ("GET", "/nowhere", None, "NOT_FOUND", None),
    ("DELETE", "/v1/plans", None, "METHOD_NOT_ALLOWED", None),
    ("POST", "/v1/plans", b'{"start": {"x": 0, "y": 0}, "goal": \xff}', "INVALID_REQUEST", "body"),
    ("POST", "/v1/plans", b"[" * 5000 + b"]" * 5000, "INVALID_REQUEST", "body"),
    ("POST", "/v1/plans", b'{"start": {"x": 0, "y": 0}, "goal": {"x": 1, "y": 0, "x": 2}}',
     "INVALID_REQUEST", "body"),
    ("POST", "/v1/plans", b"{not json", "INVALID_REQUEST", "body"),
])
def test_every_error_is_problem_json(url, method, path, content, code, field):
    reply = httpx.request(method, f"{url}{path}", content=content,
                          headers={"content-type": "application/json"})
    status = {"NOT_FOUND": 404, "METHOD_NOT_ALLOWED": 405}.get(code, 422)
    assert_problem(reply, status, code, field)
    if code == "METHOD_NOT_ALLOWED":
        assert reply.headers["allow"] == "POST"


@pytest.mark.parametrize("path", ["/v1/plans", "/v1/jobs", "/v1/maps/packed"])
def test_a_compressed_body_is_415_not_read_as_json(url, path):
    body = gzip.compress(json.dumps({"start": {"x": 0, "y": 0}, "goal": {"x": 1, "y": 0}})
                         .encode())
    reply = httpx.request("PUT" if "maps" in path else "POST", f"{url}{path}", content=body,
                          headers={"content-type": "application/json",
                                   "content-encoding": "gzip"})
    assert_problem(reply, 415, "UNSUPPORTED_MEDIA_TYPE", "Content-Encoding")


@pytest.mark.parametrize("media", ["application/x-www-form-urlencoded", "text/plain"])
def test_a_json_body_sent_as_another_media_type_is_415_naming_the_content_type(url, media):
    """curl -d sends a form: the body is read as JSON only when it says it is JSON."""
    body = json.dumps({"start": {"x": 0, "y": 0}, "goal": {"x": 1, "y": 0}})
    reply = httpx.post(f"{url}/v1/plans", content=body, headers={"content-type": media})
    assert_problem(reply, 415, "UNSUPPORTED_MEDIA_TYPE", "Content-Type")
    assert media in reply.json()["detail"]


@pytest.mark.parametrize("change,field", [
    ({"start": {"x": "0", "y": 0}}, "start.x"),
    ({"validate": 0}, "validate"),
    ({"validate": "false"}, "validate"),
    ({"decomposition": {"segments": True}}, "decomposition.segments"),
    ({"decomposition": {"segments": 5.0}}, "decomposition.segments"),
    ({"obstacles": [{"type": "circle", "center": ["1", 2]}]}, "obstacles.0.circle.center.0"),
    ({"controllers": ["mpc", "mpc"]}, "controllers"),
])
def test_no_coercion_and_no_repeats(url, change, field):
    assert_problem(httpx.post(f"{url}/v1/plans", json=PLAN | change), 422, "INVALID_REQUEST",
                   field)


def test_integers_are_numbers(url):
    reply = httpx.post(f"{url}/v1/plans", timeout=60, json=PLAN | {
        "goal": {"x": 2, "y": -1}, "clearance": 0,
        "obstacles": [{"type": "rectangle", "min": [5, 5], "max": [6, 6]}]})
    assert reply.status_code == 200, reply.text
    assert reply.json()["path"]["waypoints"][-1] == [2.0, -1.0]


def test_a_content_length_that_is_not_a_number_is_400(service):
    port = int(service[0].rsplit(":", 1)[1])
    received, _ = raw_exchange(port, b"POST /v1/plans HTTP/1.1\r\nHost: t\r\n"
                                     b"Content-Length: abc\r\n\r\n{}")
    status, headers, body = parse_raw(received)
    assert status == 400 and headers["content-type"] == PROBLEM_JSON
    assert body["code"] == "BAD_REQUEST" and headers["x-request-id"]


def test_request_id_is_echoed_sanitised_and_logged(url, caplog):
    with caplog.at_level(logging.INFO, logger="mecaplan"):
        given = httpx.get(f"{url}/healthz", headers={"x-request-id": "fleet-7.abc_123"})
        hostile = httpx.get(f"{url}/nowhere", headers={"x-request-id": "a b\x7f" + "x" * 99})
        time.sleep(0.2)
    assert given.headers["x-request-id"] == "fleet-7.abc_123"
    fresh = hostile.headers["x-request-id"]
    assert len(fresh) == 32 and fresh.isalnum()
    lines = {r.request_id: r for r in caplog.records if hasattr(r, "request_id")}
    assert lines["fleet-7.abc_123"].status == 200 and lines[fresh].code == "NOT_FOUND"


def test_metrics_count_routes_stages_and_refusals(url):
    assert httpx.post(f"{url}/v1/plans", json=PLAN | {"validate": True}, timeout=60
                      ).status_code == 200
    httpx.get(f"{url}/nowhere")
    text = httpx.get(f"{url}/metrics").text
    assert 'mecaplan_requests_total{method="POST",route="/v1/plans",status="200"}' in text
    assert 'mecaplan_request_duration_seconds_count{method="POST",route="/v1/plans"}' in text
    for stage in ('controller="",stage="planning"', 'controller="decomposition",stage="controller"',
                  'controller="decomposition",stage="validation"'):
        assert f"mecaplan_stage_duration_seconds_count{{{stage}}}" in text
    assert 'mecaplan_refusals_total{code="NOT_FOUND"}' in text
    assert "mecaplan_busy_workers " in text and "mecaplan_queue_depth " in text


@pytest.fixture(scope="module")
def guarded():
    """One worker, no queue, a 1 s read deadline and at most 6 connections."""
    settings = ServerSettings(read_timeout_s=1.0, max_connections=6, grace_period_s=1.0)
    with serve(settings, workers=1, queue_size=0, deadline_s=60.0) as (url, app):
        yield url, app, int(url.rsplit(":", 1)[1])


@pytest.mark.parametrize("partial", [
    b"POST /v1/plans HTTP/1.1\r\nHost: t\r\nContent-Length: 100\r\n\r\n{",  # body never sent
    b"GET /healthz HTTP/1.1\r\nHost: t\r\n",  # headers never finished
])
def test_a_request_that_does_not_arrive_in_time_is_408_and_closed(guarded, partial):
    received, waited = raw_exchange(guarded[2], partial)
    status, headers, body = parse_raw(received)
    assert status == 408 and body["code"] == "REQUEST_TIMEOUT"
    assert headers["connection"] == "close" and 0.9 <= waited < 3.0


def test_a_trickling_client_is_cut_off_at_the_read_deadline(guarded):
    with socket.create_connection(("127.0.0.1", guarded[2])) as sock:
        began = time.perf_counter()
        try:
            for byte in b"GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n":
                sock.sendall(bytes([byte]))
                time.sleep(0.2)
        except OSError:
            pass
        sock.settimeout(5)
        received = b""
        while chunk := sock.recv(4096):
            received += chunk
    assert received.startswith(b"HTTP/1.1 408") and time.perf_counter() - began < 3.0


def test_open_connections_are_capped(guarded):
    url, _, port = guarded
    idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(6)]
    try:
        time.sleep(0.2)
        received, _ = raw_exchange(port, b"GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n")
        status, headers, body = parse_raw(received)
        assert status == 503 and body["code"] == "OVERLOADED"
        assert int(headers["retry-after"]) > 0
    finally:
        for sock in idle:
            sock.close()
    time.sleep(0.2)
    assert httpx.get(f"{url}/healthz").status_code == 200


def test_a_worker_that_dies_idle_is_replaced_before_it_gets_work(guarded):
    url, app, _ = guarded
    pool = app.state.pool
    before = httpx.get(f"{url}/healthz").json()
    os.kill(pool.pids()[0], signal.SIGKILL)
    time.sleep(0.1)
    noticed = httpx.get(f"{url}/healthz").json()
    assert noticed["restarts"] == before["restarts"] + 1 and noticed["status"] == "degraded"
    reply = httpx.post(f"{url}/v1/plans", json=PLAN, timeout=60)
    assert reply.status_code == 200, reply.text
    assert httpx.get(f"{url}/healthz").json()["status"] == "ok"
    assert 'mecaplan_worker_restarts_total{reason="died_idle"} 1.0' in httpx.get(
        f"{url}/metrics").text


def test_readyz_and_retry_after_when_full(guarded):
    url, app, _ = guarded
    client = httpx.Client(base_url=url, timeout=120)
    assert client.get("/readyz").json() == {"status": "ready"}
    reply = {}
    long = threading.Thread(target=lambda: reply.update(r=httpx.post(
        f"{url}/v1/plans", json=SLOW, timeout=120)))
    long.start()
    try:
        wait_until(lambda: app.state.pool.busy == 1)
        for answer in (client.get("/readyz"), client.post("/v1/plans", json=PLAN)):
            assert_problem(answer, 503, "OVERLOADED")
            assert int(answer.headers["retry-after"]) > 0
        assert client.get("/healthz").json()["busy"] == 1  # the only worker
        assert long.is_alive()  # answered while that worker was busy, not after it
    finally:
        long.join()
    assert reply["r"].status_code == 200
    assert client.get("/readyz").status_code == 200


def test_sigterm_finishes_the_request_in_flight_then_exits_0():
    port = free_port()
    process = subprocess.Popen(
        [str(ROOT / ".venv/bin/mecaplan"), "serve", "--port", str(port), "--workers", "1",
         "--grace-period", "60", "--log-format", "json"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, process)

        async def main():
            async with httpx.AsyncClient(timeout=120) as client:
                long = asyncio.create_task(client.post(f"{url}/v1/plans", json=SLOW,
                                                       headers={"x-request-id": "in-flight"}))
                while (await client.get(f"{url}/healthz")).json()["busy"] == 0:
                    await asyncio.sleep(0.05)
                assert not long.done()  # in flight when the signal comes
                process.send_signal(signal.SIGTERM)
                await asyncio.sleep(0.5)
                with pytest.raises(httpx.ConnectError):  # no longer accepting
                    await client.get(f"{url}/healthz")
                return await long

        reply = asyncio.run(main())
        assert reply.status_code == 200 and reply.json()["controllers"]["direct"]
        assert process.wait(timeout=30) == 0
    finally:
        process.kill()
        log = process.stderr.read()
    records = [json.loads(line) for line in log.splitlines() if line.strip()]
    assert any(r.get("request_id") == "in-flight" and r.get("status") == 200 for r in records)


# The requests that locked every client out on main for 60 s at a time (issue 9), each now
# refused at once by the schema or the work budget.
ABUSIVE = [
    PLAN | {"robot": {"wheel_radius": 1e-4}},
    PLAN | {"robot": {"max_wheel_accel": 1e-6}},
    PLAN | {"goal": {"x": 9999.0, "y": 0.0}, "controllers": ["decomposition", "direct", "mpc"],
            "validate": True},
    PLAN | {"obstacles": [{"type": "circle", "center": [50.0 + i, 50.0], "radius": 0.2}
                          for i in range(1000)], "validate": True,
            "planner": {"algorithm": "rrtstar"}},  # auto routes 1000 pieces on a grid, cheaply
]


def test_an_abusive_client_does_not_lock_a_well_behaved_one_out():
    with serve(workers=2, queue_size=8) as (url, _):
        async def main():
            async with httpx.AsyncClient(timeout=60) as client:
                async def abuse():
                    while True:
                        await asyncio.gather(*(client.post(f"{url}/v1/plans", json=body)
                                               for body in ABUSIVE * 3))

                abuser = asyncio.create_task(abuse())
                await asyncio.sleep(0.5)
                waits = []
                for _ in range(5):
                    began = time.perf_counter()
                    reply = await client.post(f"{url}/v1/plans", json=PLAN)
                    waits.append((reply.status_code, time.perf_counter() - began))
                abuser.cancel()
                refused = [(await client.post(f"{url}/v1/plans", json=body)) for body in ABUSIVE]
                return waits, refused

        waits, refused = asyncio.run(main())
    assert all(reply.status_code == 422 for reply in refused)
    assert {reply.json()["code"] for reply in refused} <= {"INVALID_REQUEST", "WORK_TOO_LARGE"}
    assert [status for status, _ in waits] == [200] * 5
    assert max(wait for _, wait in waits) < 10.0  # on main: 503s for 61 s
