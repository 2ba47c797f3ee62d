"""A real uvicorn serving the app on a free loopback port, for the HTTP tests."""

from __future__ import annotations

import os
import socket
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import replace

import httpx

from service import server as service_server
from service.fleet.settings import FleetSettings


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_until(condition, bound_s: float = 30.0) -> None:
    """Until `condition()` holds; fails after `bound_s` (a bound on a hang, not a timing)."""
    began = time.perf_counter()
    while not condition():
        assert time.perf_counter() - began < bound_s
        time.sleep(0.02)


def wait_healthy(url: str, process=None, seconds: float = 60.0) -> None:
    """Until /healthz says 200; fails if `process` (a served subprocess) exits first."""
    for _ in range(int(seconds * 10)):
        assert process is None or process.poll() is None, "mecaplan serve exited"
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError("service did not start")


@contextmanager
def serve(settings: service_server.ServerSettings | None = None, **app_settings):
    """The service as `mecaplan serve` runs it, in a thread: yields (url, app).

    A short grace period by default, so work left in flight ends with its test and does not
    load the machine under the next one.
    """
    port = free_port()
    settings = replace(settings or service_server.ServerSettings(grace_period_s=1.0), port=port)
    if "fleet_settings" not in app_settings:  # a store of its own, never the checkout's data/
        app_settings["fleet_settings"] = FleetSettings(data_dir=tempfile.mkdtemp(prefix="serve-"))
    server = service_server.build(settings, **app_settings)
    app = server.config.app
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    wait_healthy(url)
    try:
        yield url, app
    finally:
        server.should_exit = True
        thread.join(timeout=30)


def cpu_seconds(pid: int) -> float:
    """User and system CPU time of a process, from /proc."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def raw_exchange(port: int, data: bytes, wait_s: float = 10.0) -> tuple[bytes, float]:
    """Send `data` on a fresh connection; everything read until the server closes, and when."""
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.settimeout(wait_s)
        sock.sendall(data)
        began, received = time.perf_counter(), b""
        while chunk := sock.recv(65536):
            received += chunk
        return received, time.perf_counter() - began
