"""Latency and throughput of the running service, with a real HTTP client over loopback.

    .venv/bin/python -m bench.service [--against REV]

Starts `mecaplan serve` on a free loopback port, once with 1 worker and once with 2, and
measures: plan-only requests (the paper's case study, validate false, decomposition only), full
requests (a 3 m path around an obstacle, three controllers, validated in MuJoCo), and the
throughput of full requests sent 4 at a time. The 1- and 2-worker runs are side by side in one
run, so their ratio is meaningful on a noisy machine. With --against, the service of git
revision REV (unpacked, run with this tree's environment) runs beside this tree's, requests
alternating between the two, so their ratio holds too.
"""

from __future__ import annotations

import asyncio
import os
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from bench.common import FULL, PLAN_ONLY, ROOT, parser, serve, unpacked


def start(workers: int, tree: Path = ROOT):
    """`mecaplan serve` of `tree` (its packages first on the path) on a free loopback port."""
    return serve([sys.executable, "-c", "from service.cli import main; main()", "serve",
                  "--workers", str(workers)], cwd=tree,
                 env={**os.environ, "PYTHONPATH": str(tree)})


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
    options = parser(__doc__)
    options.add_argument("--against", help="a git revision to measure side by side")
    args = options.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        trees = {"this tree": ROOT}
        if args.against:
            trees = {args.against: unpacked(args.against, scratch), **trees}
        measure(trees)


def measure(trees: dict[str, Path]) -> None:
    rates, p50 = {}, {}
    for workers in (1, 2):
        servers = {name: start(workers, tree) for name, tree in trees.items()}
        try:
            plan_only = {name: [] for name in trees}
            full = {name: [] for name in trees}
            for _, url in servers.values():
                latencies(url, FULL, 2)  # warm-up
            for rounds, body, out in ((40, PLAN_ONLY, plan_only), (8, FULL, full)):
                for _ in range(rounds):  # taking turns, so both see the same load
                    for name, (_, url) in servers.items():
                        out[name].extend(latencies(url, body, 1))
            for name, (_, url) in servers.items():
                rates[name, workers] = throughput(url, FULL, 12, 4)
        finally:
            for process, _ in servers.values():
                process.terminate()
                process.wait(timeout=30)
        for name in trees:
            p50[name, workers] = np.median(full[name])
            print(f"{name}, {workers} worker(s): plan-only p50 "
                  f"{1000 * np.median(plan_only[name]):.1f} ms, p95 "
                  f"{1000 * np.percentile(plan_only[name], 95):.1f} ms; full (3 m, 3 "
                  f"controllers, validated) p50 {p50[name, workers]:.3f} s, p95 "
                  f"{np.percentile(full[name], 95):.3f} s; throughput "
                  f"{rates[name, workers]:.2f} full requests/s", flush=True)
    for name in trees:
        print(f"{name}: 2 workers / 1 worker throughput: "
              f"{rates[name, 2] / rates[name, 1]:.2f}x")
    if len(trees) == 2:
        old, new = trees
        for workers in (1, 2):
            print(f"{workers} worker(s): full p50 {new} / {old}: "
                  f"{p50[new, workers] / p50[old, workers]:.2f}")


if __name__ == "__main__":
    sys.exit(main())
