"""The HTTP edge's defects of issue 20 (item 6), each over HTTP against the real server: 401 and
429 seen by operators, tracebacks with the request id, log lines that cannot be forged, malformed
callback URLs, the idempotency fingerprint over the JSON value, HEAD, WebSocket upgrades and
requests with both Content-Length and Transfer-Encoding."""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from service.fleet import keys as auth
from service.fleet.settings import FleetSettings
from tests.support.server import free_port, raw_exchange, serve, wait_healthy

ROOT = Path(__file__).resolve().parents[1]
PROBLEM_JSON = "application/problem+json"
FAST = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
        "controllers": ["direct"], "validate": False}


def assert_problem(reply: httpx.Response, status: int, code: str, field: str | None = None):
    assert reply.status_code == status, reply.text
    assert reply.headers["content-type"] == PROBLEM_JSON
    assert reply.json()["code"] == code
    if field is not None:
        assert field in [e["field"] for e in reply.json()["errors"]], reply.json()


def answers(received: bytes) -> list[tuple[int, dict[str, str], bytes]]:
    """The HTTP/1.1 answers in `received`, each with its headers and body (by Content-Length)."""
    found = []
    while received:
        head, _, rest = received.partition(b"\r\n\r\n")
        lines = head.decode("latin-1").split("\r\n")
        headers = dict(line.lower().split(": ", 1) for line in lines[1:])
        length = int(headers.get("content-length", 0))
        found.append((int(lines[0].split()[1]), headers, rest[:length]))
        received = rest[length:]
    return found


def port_of(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


def metric(url: str, line_start: str) -> float:
    """The value of the Prometheus sample whose line starts with `line_start` (0 if none)."""
    for line in httpx.get(f"{url}/metrics").text.splitlines():
        if line.startswith(line_start + " "):
            return float(line.rsplit(" ", 1)[1])
    return 0.0


# --- 1. 401 and 429 seen by operators; tracebacks with the request id; escaped log lines -----


@pytest.fixture(scope="module")
def keyed(tmp_path_factory):
    """A server with one key that may have one request in flight and three a minute."""
    directory = tmp_path_factory.mktemp("keyed")
    keys = directory / "api-keys"
    key = auth.add_key(keys, "carol", concurrency=1, rate_per_min=3)
    settings = FleetSettings(data_dir=str(directory), api_keys_file=str(keys))
    with serve(workers=1, fleet_settings=settings) as (url, _):
        yield url, {"Authorization": f"Bearer {key}"}


def test_401_and_429_have_a_request_id_a_log_line_and_a_count(keyed, caplog):
    url, carol = keyed
    with caplog.at_level(logging.INFO, logger="mecaplan"):
        unknown = httpx.get(f"{url}/v1/plans/nothing", headers={"x-request-id": "no-key-1"})
        limited = [httpx.get(f"{url}/v1/plans/nothing", headers=carol | {
            "x-request-id": f"carol-{i}"}) for i in range(4)]  # the fourth is over 3 a minute
        time.sleep(0.2)
    assert_problem(unknown, 401, "UNAUTHORIZED")
    assert unknown.headers["x-request-id"] == "no-key-1"
    assert [r.status_code for r in limited] == [404, 404, 404, 429]
    assert_problem(limited[3], 429, "TOO_MANY_REQUESTS")
    assert limited[3].headers["x-request-id"] == "carol-3"
    lines = {r.request_id: r for r in caplog.records
             if getattr(r, "request_id", None) and getattr(r, "method", None)}
    assert (lines["no-key-1"].status, lines["no-key-1"].code) == (401, "UNAUTHORIZED")
    assert (lines["carol-3"].status, lines["carol-3"].code) == (429, "TOO_MANY_REQUESTS")
    assert sum(r.request_id == "carol-3" for r in caplog.records) == 1  # one line each
    assert metric(url, 'mecaplan_refusals_total{code="UNAUTHORIZED"}') == 1
    assert metric(url, 'mecaplan_refusals_total{code="TOO_MANY_REQUESTS"}') == 1
    for status in (401, 429):  # refused before routing: no route
        assert metric(url, f'mecaplan_requests_total{{method="GET",route="unmatched",'
                           f'status="{status}"}}') == 1


@contextmanager
def served_process(tmp_path: Path, *options: str, plugins: str = ""):
    """`python -m service.cli serve` with its stderr (the log) in a file: yields (url, log)."""
    port, log = free_port(), tmp_path / "stderr.log"
    env = os.environ | {"PYTHONPATH": str(ROOT)} | (
        {"MECAPLAN_PLUGINS": plugins} if plugins else {})
    with log.open("wb") as stderr:
        process = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--workers",
             "1", "--data-dir", str(tmp_path), *options],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=stderr)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, process)
        yield url, log
    finally:
        process.terminate()
        process.wait(timeout=30)


@pytest.fixture(scope="module")
def text_logged(tmp_path_factory):
    """A served process logging text lines, with a controller whose every motion is a bug."""
    with served_process(tmp_path_factory.mktemp("text"), "--log-format", "text",
                        plugins="tests.plugins.faulty") as running:
        yield running


def log_lines(log: Path, marker: str, timeout: float = 5.0) -> list[str]:
    """The log's lines, once one contains `marker`."""
    deadline = time.monotonic() + timeout
    while True:
        lines = log.read_text(encoding="utf-8", errors="replace").splitlines()
        if any(marker in line for line in lines) or time.monotonic() > deadline:
            return lines
        time.sleep(0.05)


def test_a_workers_internal_error_is_logged_with_its_traceback_and_request_id(text_logged):
    url, log = text_logged
    rid = f"bug-{uuid.uuid4().hex[:8]}"
    reply = httpx.post(f"{url}/v1/plans", json=FAST | {"controllers": ["faulty"]},
                       headers={"x-request-id": rid}, timeout=60)
    assert_problem(reply, 500, "INTERNAL_ERROR")
    assert reply.headers["x-request-id"] == rid
    lines = log_lines(log, "POST /v1/plans 500")
    first = next(i for i, line in enumerate(lines) if "pipeline failed" in line)
    assert lines[first].endswith(f"request_id={rid}")
    traceback = []
    for line in lines[first + 1:]:  # the traceback: indented lines under the record's line
        if not line.startswith("    "):
            break
        traceback.append(line)
    assert any("KeyError" in line for line in traceback), lines[first:first + 12]
    assert any("the key a faulty controller looks up" in line for line in traceback)
    assert any("POST /v1/plans 500" in line and line.endswith(f"request_id={rid}")
               for line in lines)  # the request's own line, with the same id


@pytest.mark.parametrize("encoded,escape", [
    ("%0a", "\\n"), ("%0d", "\\r"), ("%0d%0a", "\\r\\n"), ("%00", "\\x00"), ("%1b", "\\x1b"),
    ("%7f", "\\x7f"), ("%c2%85", "\\x85"), ("%e2%80%a8", "\\u2028"), ("%09", "\\t")])
def test_control_characters_in_a_path_cannot_forge_a_text_log_line(text_logged, encoded, escape):
    url, log = text_logged
    forged = f"2026-01-01 00:00:00,000 INFO mecaplan forged-{uuid.uuid4().hex[:8]}"
    rid = f"forge-{uuid.uuid4().hex[:8]}"
    reply = httpx.get(f"{url}/x{encoded}{forged.replace(' ', '%20')}",
                      headers={"x-request-id": rid})
    assert_problem(reply, 404, "NOT_FOUND")
    lines = log_lines(log, rid)
    mine = [line for line in lines if forged in line]
    assert len(mine) == 1, mine  # the forged text is inside the request's own line
    assert f"GET /x{escape}{forged} 404" in mine[0] and mine[0].endswith(f"request_id={rid}")
    assert not any(line.startswith(forged[:10]) for line in lines)
    assert not any(c in mine[0] for c in "\r\x00\x1b\x7f\x85\u2028\t")


# --- 2. malformed callback URLs ---------------------------------------------------------------


@pytest.fixture(scope="module")
def callbacks(tmp_path_factory):
    """A server that may call back a loopback receiver only; yields (url, receiver)."""
    from tests.test_fleet import SECRET, Receiver

    receiver = Receiver([])
    settings = FleetSettings(data_dir=str(tmp_path_factory.mktemp("callbacks")),
                             webhook_secret=SECRET,
                             callback_allow=(f"127.0.0.1:{receiver.port}",))
    with serve(workers=1, fleet_settings=settings) as (url, _):
        yield url, receiver
    receiver.server.shutdown()


@pytest.mark.parametrize("template", [
    "http://127.0.0.1:99999/done", "http://127.0.0.1:-1/done", "http://127.0.0.1:0/done",
    "http://127.0.0.1:8o/done", "http://[127.0.0.1]/done", "http://[127.0.0.1]:{port}/done",
    "http://[::1/done", "http://user:pw@127.0.0.1:{port}/done", "http://user@127.0.0.1:{port}/",
    "http://127.0.0.1:{port}/do ne", "http://127.0.0.1:{port}/\r\nx-injected: 1",
])
def test_a_malformed_callback_url_or_one_with_userinfo_is_422_naming_it(callbacks, template):
    url, receiver = callbacks
    callback = template.format(port=receiver.port)
    reply = httpx.post(f"{url}/v1/jobs", json={"items": [FAST], "callback_url": callback})
    assert_problem(reply, 422, "INVALID_REQUEST", "batch.callback_url")
    assert "pw" not in reply.text


def test_a_callback_names_only_host_and_port_in_its_host_header(callbacks):
    url, receiver = callbacks
    reply = httpx.post(f"{url}/v1/jobs", json={
        "items": [FAST], "callback_url": f"http://127.0.0.1:{receiver.port}/done"})
    assert reply.status_code == 202, reply.text
    deadline, sent = time.monotonic() + 30, []
    while not sent:
        assert time.monotonic() < deadline, "no callback"
        time.sleep(0.05)
        sent = [{k.lower(): v for k, v in headers.items()} for headers, _ in receiver.calls]
        sent = [headers for headers in sent if headers["webhook-id"] == f"job_{reply.json()['id']}"]
    assert sent[0]["host"] == f"127.0.0.1:{receiver.port}"


# --- 3. the idempotency fingerprint is over the JSON value ----------------------------------


def test_an_idempotency_key_sees_the_json_value_not_its_spelling(url):
    key = {"Idempotency-Key": f"value-{uuid.uuid4().hex}", "content-type": "application/json"}
    first = httpx.post(f"{url}/v1/plans", headers=key, timeout=60, content=(
        b'{"start": {"x": 0, "y": 0}, "goal": {"x": 1.5, "y": -0.5}, "clearance": 0,'
        b' "controllers": ["direct"], "validate": false}'))
    assert first.status_code == 200, first.text
    for same in (  # 0.0 for 0, keys reordered, no whitespace, 1.5 as 15e-1, an escaped letter
            b'{"validate":false,"controllers":["direct"],"clearance":0.0,'
            b'"goal":{"y":-0.5,"x":15e-1},"start":{"y":0.0,"x":-0}}',
            b'{"start":{"x":0e3,"y":0},"goal":{"x":1.50,"y":-5E-1},"clearance":0.000,'
            b'"controllers":["\\u0064irect"],"validate":false}'):
        replayed = httpx.post(f"{url}/v1/plans", headers=key, content=same, timeout=60)
        assert replayed.status_code == 200, replayed.text
        assert replayed.headers["idempotent-replayed"] == "true"
        assert replayed.json()["id"] == first.json()["id"]
    other = httpx.post(f"{url}/v1/plans", headers=key, timeout=60, content=(
        b'{"start": {"x": 0, "y": 0}, "goal": {"x": 1.5, "y": -0.5}, "clearance": 0.001,'
        b' "controllers": ["direct"], "validate": false}'))
    assert_problem(other, 409, "IDEMPOTENCY_KEY_REUSED")


# --- 4. HEAD, WebSocket upgrades, Content-Length with Transfer-Encoding ----------------------


@pytest.fixture(scope="module")
def stored(service):
    """The session's service with a plan, a job and a map stored: (url, app, path values)."""
    url, app = service
    plan = httpx.post(f"{url}/v1/plans", json=FAST, timeout=60).json()["id"]
    job = httpx.post(f"{url}/v1/jobs", json=FAST).json()["id"]
    map_id = f"head-{uuid.uuid4().hex[:8]}"
    version = httpx.put(f"{url}/v1/maps/{map_id}", json={"format": "obstacles", "obstacles": [
        {"type": "circle", "center": [1.0, 1.0], "radius": 0.2}]}).json()["version"]
    return url, app, {"plan_id": plan, "job_id": job, "map_id": map_id, "version": version,
                      "manufacturer": "acme", "serial_number": "agv1", "dispatch_id": "none"}


def get_routes(app) -> list[str]:
    """Every path of the app that serves GET: the API's (in its OpenAPI document) and the
    viewer's (its own routes), static files aside."""
    api = {path for path, item in app.openapi()["paths"].items() if "get" in item}
    return sorted(api | {route.path for route in app.routes
                         if "GET" in (getattr(route, "methods", None) or ())})


def test_head_answers_every_get_route_with_its_headers_and_no_body(stored, caplog):
    url, app, values = stored
    paths = get_routes(app)
    assert {"/healthz", "/v1/plans/{plan_id}", "/v1/plans/{plan_id}/vda5050/order",
            "/v1/maps/{map_id}/versions/{version}", "/"} <= set(paths)
    plain = {"accept-encoding": "identity"}
    with caplog.at_level(logging.INFO, logger="mecaplan"):
        for path in [*paths, "/static/viewer.js"]:
            target = url + path.format(**values) + (
                "?controller=direct" if path.startswith("/v1/plans/{plan_id}/") else "")
            got, head = httpx.get(target, headers=plain), httpx.head(target, headers=plain)
            if "{manufacturer}" in path:  # no vehicle reports here (no broker): its problem
                assert got.status_code in (404, 503), (path, got.text[:300])
                assert head.status_code == got.status_code and head.content == b"", path
                continue
            assert got.status_code == 200, (path, got.text[:300])
            assert head.status_code == 200 and head.content == b"", path
            assert head.headers["content-type"] == got.headers["content-type"], path
            assert head.headers["x-request-id"] and head.headers["x-request-id"] != \
                got.headers["x-request-id"]
            if path not in ("/metrics", "/healthz", "/readyz", "/v1/jobs/{job_id}"):
                assert head.headers["content-length"] == got.headers["content-length"], path
        zipped = httpx.head(f"{url}/v1/plans/{values['plan_id']}",
                            headers={"accept-encoding": "gzip"})
        time.sleep(0.2)
    assert zipped.headers["content-encoding"] == "gzip" and zipped.content == b""
    heads = [r for r in caplog.records if getattr(r, "method", None) == "HEAD"]
    assert len(heads) >= len(paths) and all(r.status in (200, 404, 503) for r in heads)
    assert metric(url, 'mecaplan_requests_total{method="HEAD",route="/v1/plans/{plan_id}",'
                       'status="200"}') >= 1


def test_head_of_a_missing_resource_is_its_problem_without_a_body(stored):
    url, _, _ = stored
    missing = httpx.head(f"{url}/v1/plans/nothing-here")
    assert missing.status_code == 404 and missing.content == b""
    assert missing.headers["content-type"] == PROBLEM_JSON
    not_allowed = httpx.delete(f"{url}/v1/plans/nothing-here")
    assert_problem(not_allowed, 405, "METHOD_NOT_ALLOWED")
    assert not_allowed.headers["allow"] == "GET, HEAD"
    posted = httpx.head(f"{url}/v1/plans")  # a POST-only route
    assert posted.status_code == 405 and posted.headers["allow"] == "POST"


UPGRADE = (b"GET /healthz HTTP/1.1\r\nHost: t\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n"
           b"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n")


def test_a_websocket_upgrade_is_a_problem_with_a_request_id(service, caplog):
    url, _ = service
    refused = metric(url, 'mecaplan_refusals_total{code="NOT_FOUND"}')
    with caplog.at_level(logging.INFO, logger="mecaplan"):
        received, _ = raw_exchange(port_of(url), UPGRADE + b"X-Request-Id: ws-upgrade-1\r\n\r\n")
        anonymous, _ = raw_exchange(port_of(url), UPGRADE + b"\r\n")
    [(status, headers, body)] = answers(received)
    assert status == 404 and headers["content-type"] == PROBLEM_JSON
    assert headers["x-request-id"] == "ws-upgrade-1" and headers["connection"] == "close"
    assert json.loads(body)["code"] == "NOT_FOUND" and b"WebSocket" in body
    assert json.loads(body)["errors"][0]["field"] == "Upgrade"
    [(_, other, _)] = answers(anonymous)
    assert re.fullmatch("[0-9a-f]{32}", other["x-request-id"])
    [line] = [r for r in caplog.records if getattr(r, "request_id", None) == "ws-upgrade-1"]
    assert (line.status, line.method, line.path) == (404, "GET", "/healthz")
    assert metric(url, 'mecaplan_refusals_total{code="NOT_FOUND"}') == refused + 2


@pytest.mark.parametrize("framing", [
    b"Content-Length: 5\r\nTransfer-Encoding: chunked\r\n",
    b"Transfer-Encoding: chunked\r\nContent-Length: 0\r\n",
])
def test_content_length_with_transfer_encoding_is_400_and_the_connection_closed(service,
                                                                                 framing):
    """RFC 9112 6.3: a smuggling attempt; the request after it on the connection is never
    read."""
    url, _ = service
    smuggled = b"GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n"
    received, waited = raw_exchange(port_of(url), b"POST /v1/plans HTTP/1.1\r\nHost: t\r\n"
                                + framing + b"X-Request-Id: smuggle-1\r\n\r\n0\r\n\r\n"
                                + smuggled)
    [(status, headers, body)] = answers(received)  # one answer: the smuggled GET is dropped
    assert status == 400 and headers["content-type"] == PROBLEM_JSON
    assert headers["connection"] == "close" and headers["x-request-id"] == "smuggle-1"
    assert json.loads(body)["code"] == "BAD_REQUEST"
    assert json.loads(body)["errors"][0]["field"] == "Transfer-Encoding"
    assert waited < 5.0  # closed by the server, not by the client's timeout
