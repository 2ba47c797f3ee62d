"""Load, measured: the service at and beyond capacity, and next to an abusive client.

    .venv/bin/python -m bench.load            # about 2000 requests
    .venv/bin/python -m bench.load --short    # a quick look, about 400

Starts `mecaplan serve` on a free loopback port (its own subprocess, stopped at the end), and
sends only to 127.0.0.1, a bounded number of requests per phase:

- plan-only and full requests, with as many clients as workers (at capacity) and with three
  times workers + queue (beyond: the excess is refused with 503);
- well-behaved plan-only clients while one abusive client keeps the most expensive requests
  the service accepts in flight (the longest straight line, every controller, validated);

and, throughout, /healthz once every 50 ms. Prints throughput, p50/p95/p99 of the answered
requests, the 503 share, any 5xx other than 503/504 (target: none), and the resident memory of
the server and its workers at start and end (target: growth < 50 MB over 2000 requests).
"""

from __future__ import annotations

import asyncio
import sys
import time
from collections import Counter
from dataclasses import dataclass, field

import httpx
import numpy as np
import psutil

from bench.common import FULL, MECAPLAN, PLAN_ONLY, parser, serve

WORKERS, QUEUE = 2, 8
# The schema's far corners: the longest move there is, with every controller, validated.
ABUSIVE = {"start": {"x": -1e4, "y": -1e4}, "goal": {"x": 1e4, "y": 1e4},
           "controllers": ["decomposition", "direct", "mpc"], "validate": True,
           "decomposition": {"segments": 1000}}


@dataclass
class Tally:
    latencies: list[float] = field(default_factory=list)  # answered with 2xx or 4xx
    statuses: Counter = field(default_factory=Counter)
    began: float = field(default_factory=time.perf_counter)
    ended: float = 0.0

    def line(self, name: str) -> str:
        total = sum(self.statuses.values())
        ok = self.statuses[200]
        lat = np.array(self.latencies or [np.nan]) * 1000
        p50, p95, p99 = np.percentile(lat, [50, 95, 99])
        return (f"{name:<34} {total:>5} req  {ok / (self.ended - self.began):>6.1f} ok/s  "
                f"p50 {p50:>7.1f}  p95 {p95:>7.1f}  p99 {p99:>7.1f} ms  "
                f"503 {self.statuses[503] / max(total, 1):>4.0%}  "
                f"statuses {dict(sorted(self.statuses.items()))}")


async def clients(client: httpx.AsyncClient, url: str, body: dict, concurrency: int,
                  count: int, tally: Tally, stop: asyncio.Event | None = None,
                  pause_s: float = 0.0) -> Tally:
    """`concurrency` clients sending `body` until `count` are sent (or `stop`), each waiting
    `pause_s` after an answer."""
    sent = 0

    async def one_client():
        nonlocal sent
        while sent < count and not (stop and stop.is_set()):
            sent += 1
            if pause_s and sent > 1:
                await asyncio.sleep(pause_s)
            began = time.perf_counter()
            try:
                reply = await client.post(f"{url}/v1/plans", json=body)
                status = reply.status_code
            except httpx.HTTPError as error:
                status = type(error).__name__
            tally.statuses[status] += 1
            if status != 503:
                tally.latencies.append(time.perf_counter() - began)

    await asyncio.gather(*(one_client() for _ in range(concurrency)))
    tally.ended = time.perf_counter()
    return tally


async def poll_health(url: str, stop: asyncio.Event, out: list[float]) -> None:
    async with httpx.AsyncClient(timeout=10) as client:
        while not stop.is_set():
            began = time.perf_counter()
            await client.get(f"{url}/healthz")
            out.append(time.perf_counter() - began)
            await asyncio.sleep(0.05)


async def settled(url: str) -> None:
    """Until every worker is alive and idle (replacements of killed ones warmed up)."""
    async with httpx.AsyncClient(timeout=10) as client:
        for _ in range(600):
            health = (await client.get(f"{url}/healthz")).json()
            if health["status"] == "ok" and health["busy"] == health["queued"] == 0:
                return
            await asyncio.sleep(0.1)


def resident_mb(pid: int) -> float:
    """Resident memory of the server and every process under it."""
    root = psutil.Process(pid)
    return sum(p.memory_info().rss for p in [root, *root.children(recursive=True)]) / 2**20


async def run(url: str, scale: int, abuse_s: float) -> list[str]:
    lines, health = [], []
    stop_health = asyncio.Event()
    poller = asyncio.create_task(poll_health(url, stop_health, health))
    beyond = 3 * (WORKERS + QUEUE)
    phases = [("plan-only at capacity", PLAN_ONLY, WORKERS, 80 * scale),
              ("plan-only beyond capacity", PLAN_ONLY, beyond, 80 * scale),
              ("full at capacity", FULL, WORKERS, 3 * scale),
              ("full beyond capacity", FULL, beyond, 6 * scale)]
    async with httpx.AsyncClient(timeout=120, limits=httpx.Limits(max_connections=200)) as c:
        for name, body, concurrency, count in phases:
            lines.append((await clients(c, url, body, concurrency, count, Tally())).line(name))
        await settled(url)
        quiet = await clients(c, url, PLAN_ONLY, 1, 10 * scale, Tally(), pause_s=0.2)
        lines.append(quiet.line("well-behaved alone (1 client, 5/s)"))
        stop = asyncio.Event()
        abusive = asyncio.create_task(clients(c, url, ABUSIVE, WORKERS + QUEUE, 10**6,
                                              Tally(), stop))
        await asyncio.sleep(1.0)
        victim = await clients(c, url, PLAN_ONLY, 1, int(abuse_s / 0.2), Tally(), pause_s=0.2)
        stop.set()
        lines.append(victim.line("well-behaved while abused (5/s)"))
        lines.append((await abusive).line("abusive client"))
    stop_health.set()
    await poller
    lat = np.array(health) * 1000
    lines.append(f"healthz: {len(lat)} polls, p50 {np.percentile(lat, 50):.1f} ms, "
                 f"p99 {np.percentile(lat, 99):.1f} ms, max {lat.max():.1f} ms")
    return lines


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--short", action="store_true", help="a fifth of the requests")
    options.add_argument("--deadline", type=float, default=20.0, help="the server's --deadline")
    args = options.parse_args()
    scale = 10 if not args.short else 2
    server, url = serve([MECAPLAN, "serve", "--workers", str(WORKERS), "--queue-size",
                         str(QUEUE), "--deadline", str(args.deadline)])
    try:
        start_mb = resident_mb(server.pid)
        began = time.perf_counter()
        lines = asyncio.run(run(url, scale, abuse_s=args.deadline + 2))
        asyncio.run(settled(url))
        end_mb = resident_mb(server.pid)
        total = httpx.get(f"{url}/metrics").text
    finally:
        server.terminate()
        server.wait(timeout=60)
    requests = sum(float(line.rsplit(" ", 1)[1]) for line in total.splitlines()
                   if line.startswith("mecaplan_requests_total{") and "/v1/plans" in line)
    other_5xx = sum(float(line.rsplit(" ", 1)[1]) for line in total.splitlines()
                    if line.startswith("mecaplan_requests_total{")
                    and 'status="5' in line and 'status="503"' not in line
                    and 'status="504"' not in line)
    print(f"mecaplan load: {WORKERS} workers, queue {QUEUE}, deadline {args.deadline:g} s, "
          f"{psutil.cpu_count()} cores, {time.perf_counter() - began:.0f} s")
    print("\n".join(lines))
    print(f"plan requests answered: {requests:.0f}; 5xx other than 503/504: {other_5xx:.0f}")
    print(f"resident memory, server + workers: {start_mb:.0f} MB at start, {end_mb:.0f} MB at "
          f"end ({end_mb - start_mb:+.0f} MB)")


if __name__ == "__main__":
    sys.exit(main())
