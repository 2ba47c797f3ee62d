"""What the benches share: the repository's root, a command line that shows the bench's
docstring, a generated world as a plan request, median timings, another revision's tree, and
`mecaplan serve` on a free loopback port with the requests sent to it."""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tarfile
import time
from pathlib import Path

from bench.worlds import Case
from service.formats.obstacles import obstacle_json
from tests.support.server import free_port, wait_healthy

ROOT = Path(__file__).resolve().parent.parent
MECAPLAN = str(ROOT / ".venv/bin/mecaplan")
# The requests the service benches send: the paper's case study planned only, and a 3 m path
# around an obstacle with the default controllers, validated in MuJoCo.
PLAN_ONLY = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
             "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
             "clearance": 0.25, "controllers": ["decomposition"], "validate": False}
FULL = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.9, "y": 0.6},
        "obstacles": [{"type": "rectangle", "min": [1.2, -0.4], "max": [1.6, 0.5]}],
        "robot": {"footprint_radius": 0.34}, "clearance": 0.05}


def parser(doc: str, worlds: int | None = None,
           clearance: float | None = None) -> argparse.ArgumentParser:
    """The bench's command line, its docstring for --help; with a default given, --worlds (how
    many generated worlds) and --clearance (C, in m)."""
    out = argparse.ArgumentParser(description=doc,
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
    if worlds is not None:
        out.add_argument("--worlds", type=int, default=worlds)
    if clearance is not None:
        out.add_argument("--clearance", type=float, default=clearance)
    return out


def case_request(case: Case, **fields) -> dict:
    """A generated world's start, goal, obstacles and bounds as a plan request, with `fields`."""
    world = case.world
    return {"start": {"x": case.start[0], "y": case.start[1]},
            "goal": {"x": case.goal[0], "y": case.goal[1]},
            "obstacles": [obstacle_json(o) for o in world.obstacles],
            "bounds": {"min": list(world.bounds_min), "max": list(world.bounds_max)}} | fields


def timed(work, runs: int) -> tuple[float, object]:
    """The median wall time of `runs` calls of `work`, in s, and the last call's answer."""
    times, out = [], None
    for _ in range(runs):
        began = time.perf_counter()
        out = work()
        times.append(time.perf_counter() - began)
    return statistics.median(times), out


def unpacked(revision: str, scratch: str) -> Path:
    """This repository's tree at git `revision`, unpacked in the directory `scratch`."""
    archive = Path(scratch) / "tree.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), revision],
                   check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(Path(scratch) / "tree", filter="data")
    return Path(scratch) / "tree"


def serve(command: list[str], **popen) -> tuple[subprocess.Popen, str]:
    """`command`, a `mecaplan serve` given no --port, on a free loopback port with its output
    discarded, once its /healthz answers: (process, url). The caller stops it."""
    port = free_port()
    process = subprocess.Popen([*command, "--port", str(port)], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, **popen)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, process)
    except BaseException:
        process.kill()
        raise
    return process, url
