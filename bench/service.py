"""Latency and throughput of the running service, with a real HTTP client over loopback.

    .venv/bin/python bench/service.py

Starts `mecaplan serve` on a free loopback port, once with 1 worker and once with 2, and
measures: plan-only requests (the paper's case study, validate false, decomposition only), full
requests (a 3 m path around an obstacle, three controllers, validated in MuJoCo), and the
throughput of full requests sent 4 at a time. The 1- and 2-worker runs are side by side in one
run, so their ratio is meaningful on a noisy machine.
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CASE = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
        "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
        "clearance": 0.25, "controllers": ["decomposition"], "validate": False}
FULL = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.9, "y": 0.6},
        "obstacles": [{"type": "rectangle", "min": [1.2, -0.4], "max": [1.6, 0.5]}],
        "robot": {"footprint_radius": 0.34}, "clearance": 0.05}


def start(workers: int):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    process = subprocess.Popen(
        [str(ROOT / ".venv/bin/mecaplan"), "serve", "--port", str(port), "--workers",
         str(workers)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return process, url
        except httpx.HTTPError:
            time.sleep(0.1)
    process.kill()
    raise RuntimeError("service did not start")


def latencies(url: str, body: dict, count: int) -> np.ndarray:
    out = []
    with httpx.Client(timeout=120) as client:
        for _ in range(count):
            began = time.perf_counter()
            reply = client.post(f"{url}/v1/plans", json=body)
            out.append(time.perf_counter() - began)
            assert reply.status_code == 200, reply.text
    return np.array(out)


def throughput(url: str, body: dict, total: int, concurrency: int) -> float:
    async def main() -> float:
        gate = asyncio.Semaphore(concurrency)
        async with httpx.AsyncClient(timeout=300) as client:
            async def one():
                async with gate:
                    reply = await client.post(f"{url}/v1/plans", json=body)
                    assert reply.status_code == 200, reply.text

            began = time.perf_counter()
            await asyncio.gather(*(one() for _ in range(total)))
            return total / (time.perf_counter() - began)

    return asyncio.run(main())


def main() -> None:
    rates = {}
    for workers in (1, 2):
        process, url = start(workers)
        try:
            latencies(url, FULL, 2)  # warm-up
            plan_only = latencies(url, CASE, 40)
            full = latencies(url, FULL, 8)
            rates[workers] = throughput(url, FULL, 12, 4)
        finally:
            process.terminate()
            process.wait(timeout=30)
        print(f"{workers} worker(s): plan-only p50 {1000 * np.median(plan_only):.1f} ms, "
              f"p95 {1000 * np.percentile(plan_only, 95):.1f} ms; full (3 m, 3 controllers, "
              f"validated) p50 {np.median(full):.3f} s, p95 {np.percentile(full, 95):.3f} s; "
              f"throughput {rates[workers]:.2f} full requests/s", flush=True)
    print(f"2 workers / 1 worker throughput: {rates[2] / rates[1]:.2f}x")


if __name__ == "__main__":
    sys.exit(main())
