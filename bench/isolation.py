"""Whether the edge stays responsive while workers are busy: /healthz latency and the API
process's memory under refused map uploads, long exports and full plans at once.

    .venv/bin/python -m bench.isolation [--uploads 3] [--exports 3] [--plans 4]

It starts `mecaplan serve --workers 2` (its own process, so its VmHWM is the API process's
alone), plans a long staircase once (the export's subject), then sends at the same time:
`--uploads` map uploads of 50 000 small triangles (about 4.5 MB, refused as MAP_TOO_COMPLEX),
`--exports` VDA 5050 orders of that staircase and `--plans` validated plans (bench/common.py
FULL), while probing /healthz every 50 ms. It prints each request's status and time, the
probe's p50, p99 and max, and the API process's VmRSS and VmHWM before and after. Issue 20's
targets: p99 < 50 ms and < 50 MB growth.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import time

import httpx
import numpy as np

from bench.common import FULL, MECAPLAN, parser, serve

STAIRCASE = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 1.6},
             "decomposition": {"segments": 200}, "controllers": ["decomposition"],
             "validate": False}


def memory_kb(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM of a process, kB."""
    lines = open(f"/proc/{pid}/status").read().splitlines()
    return {k: int(v.split()[0]) for k, v in (line.split(":", 1) for line in lines)
            if k in ("VmRSS", "VmHWM")}


def big_upload(count: int = 50_000, seed: int = 3) -> bytes:
    """`count` small triangles scattered over 200 m: more pieces than a map may have."""
    corners = np.random.default_rng(seed).uniform(0.0, 200.0, (count, 2)).round(3)
    obstacles = [{"type": "polygon", "points": [[x, y], [x + 0.1, y], [x, y + 0.1]]}
                 for x, y in corners.tolist()]
    return json.dumps({"format": "obstacles", "obstacles": obstacles}).encode()


async def load(url: str, uploads: int, exports: int, plans: int) -> tuple[list, list]:
    body = big_upload()
    latencies, done = [], []
    async with httpx.AsyncClient(timeout=600) as client:
        plan_id = (await client.post(f"{url}/v1/plans", json=STAIRCASE)).json()["id"]
        stop = asyncio.Event()

        async def probe():
            while not stop.is_set():
                began = time.perf_counter()
                await client.get(f"{url}/healthz")
                latencies.append(time.perf_counter() - began)
                await asyncio.sleep(0.05)

        async def timed(name, call):
            began = time.perf_counter()
            answer = await call
            code = answer.json().get("code", "") if answer.status_code != 200 else ""
            done.append((name, answer.status_code, code, time.perf_counter() - began))

        probing = asyncio.create_task(probe())
        await asyncio.gather(
            *(timed("upload", client.put(f"{url}/v1/maps/big{i}", content=body, headers={
                "content-type": "application/json"})) for i in range(uploads)),
            *(timed("export", client.get(f"{url}/v1/plans/{plan_id}/vda5050/order",
                                         params={"controller": "decomposition"}))
              for _ in range(exports)),
            *(timed("plan", client.post(f"{url}/v1/plans", json=FULL)) for _ in range(plans)))
        stop.set()
        await probing
    return latencies, done


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--uploads", type=int, default=3)
    options.add_argument("--exports", type=int, default=3)
    options.add_argument("--plans", type=int, default=4)
    args = options.parse_args()
    process, url = serve([MECAPLAN, "serve", "--workers", "2", "--data-dir",
                          tempfile.mkdtemp(prefix="mecaplan-isolation-")])
    try:
        before = memory_kb(process.pid)
        latencies, done = asyncio.run(load(url, args.uploads, args.exports, args.plans))
        after = memory_kb(process.pid)
    finally:
        process.terminate()
        process.wait(timeout=30)
    for name, status, code, seconds in sorted(done):
        print(f"{name:7s} {status} {code:18s} {seconds:7.2f} s")
    ordered = np.sort(latencies)
    print(f"/healthz: {len(ordered)} probes, p50 {np.percentile(ordered, 50) * 1e3:.1f} ms, "
          f"p99 {np.percentile(ordered, 99) * 1e3:.1f} ms, max {ordered[-1] * 1e3:.1f} ms")
    print(f"API process: VmRSS {before['VmRSS'] / 1024:.0f} -> {after['VmRSS'] / 1024:.0f} MB, "
          f"VmHWM {before['VmHWM'] / 1024:.0f} -> {after['VmHWM'] / 1024:.0f} MB")


if __name__ == "__main__":
    main()
