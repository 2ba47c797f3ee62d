import asyncio
import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import httpx
import pytest

from planners import paper
from planners.robot.body import Robot, body_outline
from service.app import create_app
from tests.support.server import serve, wait_until

ROOT = Path(__file__).resolve().parent.parent
CASE = {  # the README's worked example: the paper's case study with the default robot
    "start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
    "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
    "clearance": 0.25,
}
PLAN_ONLY = {"controllers": ["decomposition"], "validate": False}


def post(url, body, timeout=120):
    return httpx.post(f"{url}/v1/plans", json=body, timeout=timeout)


def test_healthz(url):
    health = httpx.get(f"{url}/healthz").json()
    assert health["status"] == "ok" and health["alive"] == health["workers"] == 2


def test_case_study_with_all_three_controllers_validated(url):
    reply = post(url, CASE)
    assert reply.status_code == 200
    body = reply.json()
    path = body["path"]
    assert body["footprint"]["type"] == "body"  # the real chassis with its wheels, by default
    assert body["footprint"]["covers_body"] is True
    assert path["min_clearance"] >= 0.25 - 1e-6
    assert path["waypoints"][0] == [0.0, 0.0] and path["waypoints"][-1] == [1.5, -0.5]
    assert path["vertex_count"] == len(path["waypoints"])
    assert sum(leg["length"] for leg in body["legs"]) == pytest.approx(path["length"])
    for leg in body["legs"]:
        assert math.hypot(leg["b"], leg["c"]) == pytest.approx(leg["a"])
        assert leg["a"] * leg["segments"] == pytest.approx(leg["length"])
        assert len(leg["move_orders"]) == leg["segments"]
    assert set(body["controllers"]) == {"decomposition", "direct", "mpc"}
    for name, result in body["controllers"].items():
        schedule = result["wheel_schedule"]
        assert schedule["wheel_order"] == ["front_left", "front_right", "rear_left",
                                           "rear_right"]
        assert schedule["intervals"][0]["t_start"] == 0.0
        metrics, validation = result["metrics"], result["validation"]
        assert metrics["end_point"] == pytest.approx([1.5, -0.5], abs=5e-3)
        assert metrics["keeps_clearance"] and metrics["min_clearance_m"] >= 0.25 - 1e-6, name
        assert metrics["time_ratio"] >= 1.0 - 1e-9
        assert metrics["peak_wheel_speed"] <= 16.0 + 1e-9  # one cap for every controller
        assert validation["simulator"] == "mujoco" and len(validation["trajectory"]) <= 300
        assert len(validation["achieved_beta_deg"]) == len(body["legs"])
        assert validation["passed"], (name, validation["failures"])
        assert validation["min_clearance_m"] >= 0.25 - validation["tolerances"]["clearance_m"]
    assert "solve_time_ms" in body["controllers"]["mpc"]["metrics"]


def test_the_papers_straight_line_and_staircase_break_the_clearance(url):
    # The paper's point robot on its straight line passes 23.7 cm from O, not 25 cm; our path
    # bends around it, and the paper's n = 5 staircase on it still cuts into the clearance:
    # reported as such, never as fine.
    body = post(url, CASE | {"robot": {"footprint": {"type": "circle", "radius": 0.0}},
                             "execution_margin": 0.0,
                             "decomposition": {"segments": 5, "wheel_speed": 10.0}}).json()
    assert body["path"]["length"] == pytest.approx(paper.case_study_optimum(), abs=1e-4)
    assert paper.straight_line_clearance() < 0.25
    staircase = body["controllers"]["decomposition"]
    assert not staircase["metrics"]["keeps_clearance"]
    assert staircase["metrics"]["min_clearance_m"] < 0.25 - 0.02
    assert not staircase["validation"]["passed"]
    assert "clearance" in {f["criterion"] for f in staircase["validation"]["failures"]}
    assert body["controllers"]["direct"]["metrics"]["keeps_clearance"]
    # the point planned for does not hold the body MuJoCo drives, and the answer says so
    assert body["footprint"]["covers_body"] is False


@pytest.mark.parametrize("extra_m,covers", [(-0.01, False), (0.001, True)])
def test_the_answer_says_whether_a_disc_footprint_holds_the_body(url, extra_m, covers):
    """The default body reaches Footprint.reach from its centre (a wheel's outer corner): a
    disc just short of it leaves that corner out, one just over holds it all."""
    reach = body_outline(Robot()).reach
    body = post(url, CASE | {"robot": {"footprint": {"type": "circle", "radius": reach + extra_m}},
                             "controllers": ["direct"], "validate": False}).json()
    assert body["footprint"]["covers_body"] is covers


@pytest.mark.parametrize("name", list(paper.TABLE3_DESTINATIONS))
def test_table3_destinations(url, name):
    x, y = paper.TABLE3_DESTINATIONS[name]
    body = post(url, {"start": {"x": 0, "y": 0}, "goal": {"x": x, "y": y}}).json()
    assert body["path"]["planner"] == "straight"
    theory = math.degrees(math.atan2(y, x))
    assert body["legs"][0]["beta_deg"] == pytest.approx(theory)
    for result in body["controllers"].values():
        validation = result["validation"]
        assert validation["passed"], validation["reason"]
        assert validation["final_position_error_m"] <= 0.02
        assert abs(validation["achieved_beta_deg"][0] - theory) <= 1.0


BASE = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5}} | PLAN_ONLY


@pytest.mark.parametrize("change,code,field", [
    ({"start": {"x": 0.8, "y": 0.0}, "obstacles": CASE["obstacles"]}, "START_OCCUPIED", "start"),
    ({"goal": {"x": 0.7, "y": 0.1}, "obstacles": CASE["obstacles"]}, "GOAL_OCCUPIED", "goal"),
    ({"bounds": {"min": [0.5, -1], "max": [2, 1]}}, "START_OUTSIDE_BOUNDS", "start"),
    ({"bounds": {"min": [-1, -0.2], "max": [2, 1]}}, "GOAL_OUTSIDE_BOUNDS", "goal"),
    ({"obstacles": [{"type": "rectangle", "min": [0.6, -5], "max": [0.7, 5]}],
      "bounds": {"min": [-1, -2], "max": [2, 2]}, "planner": {"algorithm": "rrtconnect",
                                                              "iterations": 2000}},
     "NO_VALID_PATH", "goal"),
    ({"obstacles": [{"type": "circle", "center": [5, 5], "radius": 0.1}] * 1001},
     "INVALID_REQUEST", "obstacles"),
    ({"obstacles": [{"type": "polygon", "points": [[i, i % 2] for i in range(1001)]}]},
     "INVALID_REQUEST", "obstacles.0.polygon.points"),
    ({"obstacles": [{"type": "polygon", "points": [[0, 0], [2, 2], [2, 0], [0, 1]]}]},
     "INVALID_REQUEST", "obstacles.0"),
    ({"goal": {"x": 2e4, "y": 0}}, "INVALID_REQUEST", "goal.x"),
    ({"planner": {"time_limit": 0}}, "INVALID_REQUEST", "planner.time_limit"),
    ({"planner": {"time_limit": 11}}, "INVALID_REQUEST", "planner.time_limit"),
    ({"decomposition": {"segments": 0}}, "INVALID_REQUEST", "decomposition.segments"),
    ({"decomposition": {"segments": 1001}}, "INVALID_REQUEST", "decomposition.segments"),
    ({"decomposition": {"wheel_speed": 0}}, "INVALID_REQUEST", "decomposition.wheel_speed"),
    ({"decomposition": {"wheel_speed": 17}}, "INVALID_REQUEST", "decomposition.wheel_speed"),
    ({"controllers": ["teleport"]}, "INVALID_REQUEST", "controllers.0"),
    ({"planner": {"algorithm": "astar"}}, "INVALID_REQUEST", "planner.algorithm"),
    ({"colour": "red"}, "INVALID_REQUEST", "colour"),
    ({"robot": {"wheel_radius": -1}}, "INVALID_REQUEST", "robot.wheel_radius"),
    # each value in range, but 1 m wheels on a 10 cm base overlap (MuJoCo: "tipped over")
    ({"robot": {"wheel_radius": 1.0, "half_length": 0.05, "half_width": 0.05}},
     "INVALID_REQUEST", "robot.wheel_radius"),
])
def test_requests_that_cannot_be_served_get_a_problem(url, change, code, field):
    reply = post(url, BASE | change)
    assert reply.status_code == 422
    assert reply.headers["content-type"] == "application/problem+json"
    problem = reply.json()
    assert problem["code"] == code and problem["status"] == 422 and problem["title"]
    assert field in [e["field"] for e in problem["errors"]]


def test_non_finite_coordinates_and_malformed_json(url):
    reply = httpx.post(f"{url}/v1/plans", content=b'{"start": {"x": NaN, "y": 0}, "goal": '
                       b'{"x": 1, "y": 0}}', headers={"content-type": "application/json"})
    assert reply.status_code == 422 and reply.json()["code"] == "INVALID_REQUEST"
    assert reply.json()["errors"][0]["field"] == "start.x"
    reply = httpx.post(f"{url}/v1/plans", content=b"{not json",
                       headers={"content-type": "application/json"})
    assert reply.status_code == 422 and reply.json()["errors"][0]["field"] == "body"


def test_body_over_one_mebibyte_is_413(url):
    big = json.dumps(BASE | {"padding": "x" * (1 << 20)}).encode()
    reply = httpx.post(f"{url}/v1/plans", content=big, headers={"content-type":
                                                                 "application/json"})
    assert reply.status_code == 413 and reply.json()["code"] == "PAYLOAD_TOO_LARGE"

    def chunks():  # no Content-Length: counted as it streams
        for _ in range(9):
            yield b" " * (1 << 17)

    reply = httpx.post(f"{url}/v1/plans", content=chunks(), headers={"content-type":
                                                                     "application/json"})
    assert reply.status_code == 413


def test_eight_concurrent_requests_are_all_answered(url):
    async def main():
        async with httpx.AsyncClient(timeout=120) as client:
            goals = [(1.0 + 0.1 * i, -0.5 + 0.05 * i) for i in range(8)]
            replies = await asyncio.gather(*(client.post(f"{url}/v1/plans", json={
                "start": {"x": 0, "y": 0}, "goal": {"x": x, "y": y},
                "obstacles": CASE["obstacles"]} | PLAN_ONLY) for x, y in goals))
            return goals, replies

    goals, replies = asyncio.run(main())
    for (x, y), reply in zip(goals, replies, strict=True):
        assert reply.status_code == 200
        assert reply.json()["path"]["waypoints"][-1] == pytest.approx([x, y])


def test_healthz_answers_while_plans_run(url):
    """Health checks are answered while three plans are in flight, not queued behind them
    (their latency under load is a bench figure, bench/isolation.py, not asserted here)."""
    async def main():
        async with httpx.AsyncClient(timeout=120) as client:
            plans = [asyncio.create_task(client.post(f"{url}/v1/plans", json=CASE))
                     for _ in range(3)]
            await asyncio.sleep(0.3)
            during = []
            for _ in range(10):
                assert (await client.get(f"{url}/healthz")).status_code == 200
                during.append(not all(p.done() for p in plans))
            await asyncio.gather(*plans)
            return during

    assert all(asyncio.run(main()))


# Far beyond the 2 s deadline on any machine: ten times the 120 m that took 8-12 s here and
# finished within 2 s on CI's faster machine. The deadline kills its worker long before it
# ends, so its length costs the test nothing.
LONG = {"start": {"x": 0, "y": 0}, "goal": {"x": 1200.0, "y": 3.0}, "controllers": ["direct"],
        "validate": True}


def wait_until_healthy(url, bound_s=60.0):
    """A killed worker is replaced in the background: its 504/500 is not held up by the
    replacement's warm-up, so the next request waits for that instead (beyond a 2 s deadline)."""
    wait_until(lambda: httpx.get(f"{url}/healthz").json()["status"] == "ok", bound_s)


def test_overload_timeout_and_a_crashed_worker():
    with serve(workers=1, queue_size=0, deadline_s=2.0, work_budget_s=3600.0) as (small, app):
        pool = app.state.pool
        results = {}

        def long_request():
            results["long"] = post(small, LONG)

        first = threading.Thread(target=long_request)
        first.start()
        time.sleep(0.5)
        overloaded = post(small, BASE)
        assert overloaded.status_code == 503 and overloaded.json()["code"] == "OVERLOADED"
        assert int(overloaded.headers["retry-after"]) > 0
        first.join()
        assert results["long"].status_code == 504 and results["long"].json()["code"] == "TIMEOUT"
        wait_until_healthy(small)
        assert post(small, BASE).status_code == 200  # the killed worker was replaced

        crash = threading.Thread(target=long_request)
        crash.start()
        time.sleep(0.8)
        os.kill(pool.pids()[0], signal.SIGKILL)  # stands in for a native crash
        crash.join()
        assert results["long"].status_code == 500
        assert results["long"].json()["code"] == "WORKER_CRASHED"
        wait_until_healthy(small)
        assert post(small, BASE).status_code == 200


def test_work_over_the_cpu_limit_is_stopped_and_its_worker_replaced():
    """The budget's estimate is a machine's seconds; the CPU-time limit holds on any machine:
    a request that uses more is WORK_TOO_LARGE, saying so, and its worker, which may
    hold half-written caches, is replaced. 0.05 s is far below the README example's three
    validated schedules on any machine. The `optimal` motion alone spends most of its time in
    IPOPT, which catches the limit's signal and reports a failed solve (the controller would
    fall back and answer 200): it is stopped all the same."""
    with serve(workers=1, work_cpu_limit_s=0.05) as (small, app):
        before = httpx.get(f"{small}/healthz").json()["restarts"]
        for count, body in enumerate(
                [CASE, {**CASE, "controllers": ["optimal"], "validate": False}], start=1):
            reply = post(small, body)
            assert reply.status_code == 422, reply.text[:2000]
            problem = reply.json()
            assert problem["code"] == "WORK_TOO_LARGE"
            assert problem["errors"][0]["field"] == "body"
            assert "0.05 s of worker CPU time" in problem["detail"]
            wait_until_healthy(small)
            assert httpx.get(f"{small}/healthz").json()["restarts"] == before + count
            assert f'mecaplan_worker_restarts_total{{reason="cpu_limit"}} {count}.0' in (
                httpx.get(f"{small}/metrics").text)


def test_openapi_document_matches_the_app():
    committed = json.loads((ROOT / "openapi" / "openapi.json").read_text())
    assert committed == json.loads(json.dumps(create_app().openapi()))
    responses = committed["paths"]["/v1/plans"]["post"]["responses"]
    assert {"413", "422", "500", "503", "504"} <= set(responses)


def test_dockerfile_installs_the_same_pinned_file():
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    assert "requirements.lock" in dockerfile and "pip install" in dockerfile
    assert "-r requirements.lock" in dockerfile
    assert "\nUSER " in dockerfile and "USER root" not in dockerfile
    assert "HEALTHCHECK" in dockerfile and "/healthz" in dockerfile
    compose = (ROOT / "docker" / "compose.yaml").read_text()
    assert "docker/Dockerfile" in compose and "8000" in compose
