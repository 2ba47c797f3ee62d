"""Validations run two at a time in a helper process give the same answers as one after another
(issue 21 item 5), the helper is used only while another worker is idle, and a helper that
dies is replaced."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time

import httpx
import pytest

from service.contract.plan_request import PlanRequest
from service.planning import pipeline, pool, validation
from tests.support.server import cpu_seconds, serve

README = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
          "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
          "clearance": 0.25}
AROUND_A_BOX = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.9, "y": 0.6},
                "obstacles": [{"type": "rectangle", "min": [1.2, -0.4], "max": [1.6, 0.5]}],
                "robot": {"footprint_radius": 0.34}, "clearance": 0.05}


@pytest.fixture(scope="module")
def helper():
    """A warm helper process, as pool.py starts one beside each worker."""
    context = multiprocessing.get_context("spawn")
    ours, theirs = context.Pipe()
    process = context.Process(target=pool._help, args=(theirs,), daemon=True)
    process.start()
    theirs.close()
    assert ours.poll(timeout=300)  # warm: its "ready" is waiting (read by the first request)
    busy = context.RawValue("i", 1)
    validation.attach(ours, busy, 2)  # this process: a worker of a pool of two
    yield busy
    validation.attach(None, None, 1)
    ours.close()
    process.join(timeout=10)
    if process.is_alive():
        process.kill()


CLOCK = {"compute_time_s", "wall_time_s", "solve_time_ms", "planning_time_s"}  # clock readings


def timeless(value):
    """The answer without what the clock says, at any depth."""
    if isinstance(value, dict):
        return {k: timeless(v) for k, v in value.items() if k not in CLOCK}
    if isinstance(value, list):
        return [timeless(v) for v in value]
    return value


def counted_runs(monkeypatch) -> list:
    """The checks this process runs itself, recorded as they run."""
    here = []
    original = validation.Check.run

    def run(check):
        here.append(check)
        return original(check)

    monkeypatch.setattr(validation.Check, "run", run)
    return here


@pytest.mark.parametrize("body", [README, AROUND_A_BOX], ids=["readme", "around a box"])
def test_parallel_and_sequential_validation_give_the_same_answer(helper, monkeypatch, body):
    request = PlanRequest.model_validate(body)
    assert len(request.controllers) >= 2
    here = counted_runs(monkeypatch)
    helper.value = 2  # the other worker busy: one after another, here
    sequential = pipeline.run(request)
    assert len(here) == len(request.controllers)
    helper.value = 1  # the other worker idle: two at a time
    parallel = pipeline.run(request)
    assert len(here) < 2 * len(request.controllers)  # the helper ran some
    # the default controllers' validations: one of them closed loop (its feedback policy)
    assert {c["validation"]["mode"] for c in parallel["controllers"].values()} == {
        "open_loop", "closed_loop"}
    assert timeless(parallel["controllers"]) == timeless(sequential["controllers"])
    assert timeless(parallel["path"]) == timeless(sequential["path"])


def test_a_request_that_validates_nothing_sends_nothing(helper, monkeypatch):
    here = counted_runs(monkeypatch)
    plan = pipeline.run(PlanRequest.model_validate(README | {"validate": False}))
    assert not here and all(c["validation"] is None for c in plan["controllers"].values())


def test_a_dead_helper_hands_its_validation_back(helper, monkeypatch):
    request = PlanRequest.model_validate(README)
    helper.value = 2
    sequential = pipeline.run(request)
    context = multiprocessing.get_context("spawn")
    ours, theirs = context.Pipe()
    process = context.Process(target=validation.serve_helper, args=(theirs,), daemon=True)
    process.start()
    theirs.close()
    assert ours.poll(timeout=300)
    process.kill()
    process.join(timeout=10)
    saved = validation._lane
    validation.attach(ours, helper, 2)
    helper.value = 1
    try:
        parallel = pipeline.run(request)
        assert validation._lane is None  # no helper from now on
    finally:
        validation._lane = saved
    assert timeless(parallel["controllers"]) == timeless(sequential["controllers"])


def test_a_helper_that_dies_is_replaced_while_its_worker_lives():
    """A helper killed beside a live worker: the next validated request still answers, the
    worker gets a new helper (counted as a restart), and the new one runs validations."""
    with serve(workers=2, queue_size=2) as (url, app):
        pool = app.state.pool
        worker = pool.workers[0]
        before = httpx.post(f"{url}/v1/plans", json=README, timeout=120).json()
        dead = worker.helper.pid
        os.kill(dead, signal.SIGKILL)
        reply = httpx.post(f"{url}/v1/plans", json=README, timeout=120)
        assert reply.status_code == 200, reply.text
        assert timeless(reply.json()["controllers"]) == timeless(before["controllers"])
        for _ in range(100):  # taken for that request, or found by the reaper
            if worker.helper.pid != dead:
                break
            time.sleep(0.1)
        assert worker.helper.pid != dead and worker.helper.is_alive()
        assert worker.pid in pool.pids()  # the worker itself was not replaced
        assert 'mecaplan_worker_restarts_total{reason="helper_died"} 1.0' in httpx.get(
            f"{url}/metrics").text
        warm = cpu_seconds(worker.helper.pid)
        while (time.sleep(1.0), cpu_seconds(worker.helper.pid))[1] != warm:  # warming up
            warm = cpu_seconds(worker.helper.pid)
        for _ in range(4):  # one at a time: the workers in turn, the other one idle
            assert httpx.post(f"{url}/v1/plans", json=README, timeout=120).status_code == 200
        assert cpu_seconds(worker.helper.pid) > warm  # it ran some of its worker's validations
