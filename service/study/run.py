"""The engine: every (world, controller) case on Dask, each finished one appended to
DIR/results.jsonl at once, so a killed study loses nothing and a rerun does only what is left.

A case is one request with one controller through service.pipeline.run, MuJoCo included: the
numbers are the ones POST /v1/plans gives for that request. A refusal is a result. A case that
kills its worker is retried once by Dask (allowed-failures = 1) and then recorded as failed; a
case that raises is recorded as failed with the traceback; neither stops the study.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import dask
import numpy as np
from distributed import Client, LocalCluster, as_completed
from distributed.scheduler import KilledWorker

from service.planning.arithmetic import child_environment
from service.study.disturbances import NONE, Disturbance
from service.study.suites import World

RESULTS = "results.jsonl"
TRAJECTORIES = "trajectories"
ALLOWED_FAILURES = 1  # a worker death is retried once: a native crash is rarely a coincidence
# Dask's own settings for a study: one retry, and each worker process started as the pool starts
# its workers (service/planning/arithmetic.py: one thread each, the same kernels on any CPU).
DASK_CONFIG = {"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
               "distributed.nanny.pre-spawn-environ": child_environment()}


@dataclass(frozen=True)
class Case:
    """One world with one controller under one disturbance: the request sent is the world's,
    for that controller, with the disturbance as its validation.disturbance."""

    id: str
    world: str
    controller: str
    request: dict
    disturbance: Disturbance = NONE


@dataclass(frozen=True)
class Outcome:
    """What a case runner gives back: the results row, and the MuJoCo trajectory (rows
    [t, x, y, theta]) kept beside it for the report's drawings, not in the row."""

    row: dict
    trajectory: np.ndarray | None = None


def cases(worlds: Iterable[World], controllers: Iterable[str],
          disturbances: Iterable[Disturbance] = (NONE,)) -> list[Case]:
    """Every world with every controller under every disturbance; an undisturbed case keeps
    the id it had before studies had disturbances."""
    return [Case(f"{w.id}.{c}" + ("" if d is NONE else f".{d.label}"), w.id, c,
                 w.request | {"controllers": [c]}, d)
            for w in worlds for c in controllers for d in disturbances]


def base_row(case: Case, status: str) -> dict:
    return {"case": case.id, "world": case.world, "controller": case.controller,
            "disturbance": case.disturbance.label, "disturbance_kind": case.disturbance.kind,
            "disturbance_size": case.disturbance.size,
            "request": case.request, "status": status, "path": None, "metrics": None,
            "validation": None, "refusal": None, "failure": None,
            "wall_s": None}  # the case's time in its worker: how busy the workers were


def run_case(case: Case) -> Outcome:
    """The default case runner: the service's pipeline on the case's request, in a worker."""
    from planners.errors import MecaplanError
    from service.contract.plan_request import PlanRequest
    from service.planning import pipeline

    began = time.perf_counter()
    try:
        request = case.request
        if case.disturbance is not NONE:
            duration = None
            if case.disturbance.kind == "push":  # it acts at a fraction of the motion
                dry = pipeline.run(PlanRequest.model_validate(request | {"validate": False}))
                duration = dry["controllers"][case.controller]["metrics"]["duration_s"]
            validation = request.get("validation", {}) | {
                "disturbance": case.disturbance.request_part(duration)}
            request = request | {"validation": validation}
        answer = pipeline.run(PlanRequest.model_validate(request))
    except MecaplanError as error:
        return Outcome(base_row(case, "refused") | {"refusal": {
            "code": error.code, "field": error.field, "detail": error.detail},
            "wall_s": time.perf_counter() - began})
    result = answer["controllers"][case.controller]
    validation = result["validation"]
    trajectory = None
    if validation is not None:
        trajectory = np.asarray(validation.pop("trajectory"), dtype=float)
    path = {k: answer["path"][k] for k in ("waypoints", "length", "min_clearance", "bounds")}
    return Outcome(base_row(case, "ok") | {"path": path, "metrics": result["metrics"],
                                           "validation": validation,
                                           "wall_s": time.perf_counter() - began}, trajectory)


def failed(case: Case, error: BaseException) -> Outcome:
    if isinstance(error, KilledWorker):
        reason = (f"the worker died running this case {ALLOWED_FAILURES + 1} times "
                  f"(retried {ALLOWED_FAILURES}x): {error}")
    else:
        reason = "".join(traceback.format_exception(error, limit=5)).strip()
    return Outcome(base_row(case, "failed") | {"failure": reason})


def finished(out: Path, todo: list[Case]) -> set[str]:
    """The ids of `todo`'s cases DIR/results.jsonl already holds (rows of other cases, from a
    command with other disturbances or controllers, are kept but not counted). A last line
    cut by a kill is
    dropped from the file (the next row must start on a line of its own); a row whose request
    differs from this study's is refused: DIR belongs to another study."""
    path = out / RESULTS
    if not path.exists():
        return set()
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        with path.open("r+b") as f:
            f.truncate(end)
    requests = {c.id: c.request for c in todo}
    done = set()
    for line in data[:end].splitlines():
        row = json.loads(line)
        if requests.get(row["case"], row["request"]) != row["request"]:
            raise ValueError(f"{path} holds case {row['case']} with another request: another "
                             "study wrote it; use another --out")
        if row["case"] in requests:
            done.add(row["case"])
    return done


def record(out: Path, outcome: Outcome) -> None:
    """The trajectory first, then the row, flushed: a row on disk always has its trajectory."""
    if outcome.trajectory is not None:
        np.save(out / TRAJECTORIES / f"{outcome.row['case']}.npy", outcome.trajectory)
    with (out / RESULTS).open("a") as f:
        f.write(json.dumps(outcome.row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def warm_up() -> None:
    from service.planning import pipeline

    pipeline.warm_up()


@contextmanager
def cluster(workers: int | None = None, scheduler: str | None = None):
    """A Client on the cluster at `scheduler`, or on a LocalCluster of `workers` processes
    (default: one per core this process may use), one thread each. Its workers are warmed up
    first (imports and the drive calibration), so no case pays for them. On an existing
    cluster, allowed-failures is the scheduler's own setting (docker/study-compose.yaml)."""
    with dask.config.set(DASK_CONFIG):
        if scheduler is not None:
            with Client(scheduler) as client:
                client.run(warm_up)
                yield client
            return
        with LocalCluster(n_workers=workers or len(os.sched_getaffinity(0)), threads_per_worker=1,
                          processes=True, dashboard_address=None) as local, \
                Client(local) as client:
            client.run(warm_up)
            yield client


@dataclass(frozen=True)
class Summary:
    total: int
    skipped: int  # already in results.jsonl before this run
    ran: int
    failed: int


def run_study(client: Client, todo: list[Case], out: Path,
              runner: Callable[[Case], Outcome] = run_case,
              progress: Callable[[int, int, int], None] | None = None) -> Summary:
    """Run the cases of `todo` not yet in `out`, appending each row as it finishes.
    `progress(done, total, failures)` is called after each row."""
    (out / TRAJECTORIES).mkdir(parents=True, exist_ok=True)
    done = finished(out, todo)
    pending = {}
    for case in todo:
        if case.id not in done:
            pending[client.submit(runner, case, key=f"case-{case.id}", pure=False)] = case
    failures, count = 0, len(done)
    if progress:
        progress(count, len(todo), failures)
    for future in as_completed(pending):
        case = pending[future]
        error = future.exception()
        outcome = failed(case, error) if error is not None else future.result()
        failures += outcome.row["status"] == "failed"
        record(out, outcome)
        count += 1
        if progress:
            progress(count, len(todo), failures)
        future.release()
    return Summary(len(todo), len(done), len(pending), failures)
