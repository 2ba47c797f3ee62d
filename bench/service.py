"""Latency and throughput of the running service, with a real HTTP client over loopback.

    .venv/bin/python -m bench.service [--against REV] [--seed 0] [--rounds 8]
    .venv/bin/python -m bench.service --gil

Starts `mecaplan serve` on a free loopback port, once with 1 worker and once with 2, and
measures, one request in flight: plan-only requests (the paper's case study, validate false,
decomposition only), the README example (the case study with every default: three
controllers, validated in MuJoCo), full requests (a 3 m path around an obstacle, three
controllers, validated); then the throughput of full requests sent 4 at a time. Every request's
start and goal are moved by up to JITTER_M in x and y, drawn from --seed, so that no answer is
a repeat of another. The 1- and 2-worker runs are side by side in one run, so their ratio is
meaningful on a noisy machine. With --against, the service of git revision REV (unpacked, run
with this tree's environment) runs beside this tree's, requests alternating between the two
(each pair the same jittered request) and the throughput batches taken in the order A B B A,
so their ratio holds too. Beside each throughput, the CPU time its batches took in the server's
processes (API, workers, helpers) per request: on a shared machine the steadier figure.

--gil: whether MuJoCo's mj_step lets two threads run at once (two models stepped in two threads
against one after the other), the reason validations run in processes.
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
import psutil

from bench.common import FULL, PLAN_ONLY, ROOT, parser, serve, unpacked

README_EXAMPLE = {key: PLAN_ONLY[key] for key in ("start", "goal", "obstacles", "clearance")}
JITTER_M = 0.05


def jittered(body: dict, rng: np.random.Generator) -> dict:
    """`body` with its start and goal each moved by up to JITTER_M in x and y."""
    moved = dict(body)
    for end in ("start", "goal"):
        dx, dy = rng.uniform(-JITTER_M, JITTER_M, size=2)
        moved[end] = body[end] | {"x": body[end]["x"] + dx, "y": body[end]["y"] + dy}
    return moved


def start(workers: int, tree: Path = ROOT):
    """`mecaplan serve` of `tree` (its packages first on the path) on a free loopback port."""
    return serve([sys.executable, "-c", "from service.cli import main; main()", "serve",
                  "--workers", str(workers)], cwd=tree,
                 env={**os.environ, "PYTHONPATH": str(tree)})


def latency(url: str, body: dict) -> float:
    with httpx.Client(timeout=120) as client:
        began = time.perf_counter()
        reply = client.post(f"{url}/v1/plans", json=body)
        assert reply.status_code == 200, reply.text
        return time.perf_counter() - began


def throughput(url: str, bodies: list[dict], concurrency: int) -> float:
    async def main() -> float:
        gate = asyncio.Semaphore(concurrency)
        async with httpx.AsyncClient(timeout=300) as client:
            async def one(body):
                async with gate:
                    reply = await client.post(f"{url}/v1/plans", json=body)
                    assert reply.status_code == 200, reply.text

            began = time.perf_counter()
            await asyncio.gather(*(one(body) for body in bodies))
            return len(bodies) / (time.perf_counter() - began)

    return asyncio.run(main())


def cpu_seconds(pid: int) -> float:
    """User and system CPU time of process `pid` and every process under it, now."""
    total = 0.0
    root = psutil.Process(pid)
    for process in [root, *root.children(recursive=True)]:
        try:
            times = process.cpu_times()
        except psutil.NoSuchProcess:
            continue
        total += times.user + times.system
    return total


def gil() -> None:
    """Two MuJoCo models stepped in two threads, against one after the other."""
    import threading

    import mujoco

    from planners.geometry.world import Circle, World
    from planners.robot.body import Robot
    from sim.model import compiled

    robot = Robot()
    model = compiled(robot, World((-2.0, -2.0), (4.0, 4.0), (Circle((1.0, 0.0), 0.1),),
                                  robot.outline, 0.05))

    def steps(count: int, chunk: int) -> None:
        data = mujoco.MjData(model)
        for _ in range(count):
            mujoco.mj_step(model, data, nstep=chunk)

    for chunk in (2, 50):  # sim/validate.py steps 2 at a time
        count = 6000 // chunk
        began = time.perf_counter()
        steps(count, chunk)
        steps(count, chunk)
        one_by_one = time.perf_counter() - began
        threads = [threading.Thread(target=steps, args=(count, chunk)) for _ in range(2)]
        began = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        both = time.perf_counter() - began
        print(f"mj_step nstep={chunk}: 2 x {count} calls one after the other {one_by_one:.3f} s,"
              f" in two threads {both:.3f} s: overlap {one_by_one / both:.2f}x (2.00x: the GIL "
              "released)")


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--against", help="a git revision to measure side by side")
    options.add_argument("--seed", type=int, default=0, help="of the start and goal jitter")
    options.add_argument("--rounds", type=int, default=8,
                         help="validated requests of each case per server and worker count")
    options.add_argument("--gil", action="store_true")
    args = options.parse_args()
    if args.gil:
        gil()
        return
    with tempfile.TemporaryDirectory() as scratch:
        trees = {"this tree": ROOT}
        if args.against:
            trees = {args.against: unpacked(args.against, scratch), **trees}
        measure(trees, np.random.default_rng(args.seed), args.rounds)


CASES = {"plan-only": PLAN_ONLY, "README example (3 controllers, validated)": README_EXAMPLE,
         "full (3 m, 3 controllers, validated)": FULL}


def measure(trees: dict[str, Path], rng: np.random.Generator, rounds: int) -> None:
    rates, p50, cpu = {}, {}, {}
    for workers in (1, 2):
        servers = {name: start(workers, tree) for name, tree in trees.items()}
        try:
            times = {(case, name): [] for case in CASES for name in trees}
            for _, url in servers.values():
                for _ in range(2):  # warm-up
                    latency(url, jittered(FULL, rng))
            for case, body in CASES.items():
                for _ in range(5 * rounds if case == "plan-only" else rounds):
                    sent = jittered(body, rng)
                    for name, (_, url) in servers.items():  # taking turns: the same load
                        times[case, name].append(latency(url, sent))
            batch = [jittered(FULL, rng) for _ in range(8)]
            turns = [*servers.items(), *reversed(servers.items())]  # A B B A: the same load
            for name in trees:
                rates[name, workers], cpu[name, workers] = 0.0, 0.0
            for name, (process, url) in turns:
                began = cpu_seconds(process.pid)
                rates[name, workers] += throughput(url, batch, 4) / 2
                cpu[name, workers] += (cpu_seconds(process.pid) - began) / (2 * len(batch))
        finally:
            for process, _ in servers.values():
                process.terminate()
                process.wait(timeout=30)
        for name in trees:
            for case in CASES:
                p50[case, name, workers] = np.median(times[case, name])
            print(f"{name}, {workers} worker(s): " + "; ".join(
                f"{case} p50 {p50[case, name, workers]:.3f} s, p95 "
                f"{np.percentile(times[case, name], 95):.3f} s" for case in CASES)
                + f"; throughput {rates[name, workers]:.2f} full requests/s (4 at a time), "
                f"{cpu[name, workers]:.3f} s of CPU a request", flush=True)
    for name in trees:
        print(f"{name}: 2 workers / 1 worker throughput: "
              f"{rates[name, 2] / rates[name, 1]:.2f}x")
    if len(trees) == 2:
        old, new = trees
        for workers in (1, 2):
            print(f"{workers} worker(s), {new} / {old}: " + ", ".join(
                f"{case} p50 {p50[case, new, workers] / p50[case, old, workers]:.2f}"
                for case in CASES) + f", throughput "
                f"{rates[new, workers] / rates[old, workers]:.2f}, CPU a full request "
                f"{cpu[new, workers] / cpu[old, workers]:.2f}")


if __name__ == "__main__":
    sys.exit(main())
