"""`mecaplan study` (issue 14): the same numbers as the service, nothing lost on a kill, a dead
worker retried once and then recorded. Tiny worlds (Table 3's short paths), so a case is well
under a second with MuJoCo."""

from __future__ import annotations

import functools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import cloudpickle
import httpx
import pytest

from service.controllers.registry import REGISTRY
from service.study import run, suites
from tests.support.server import serve

MACHINE_DEPENDENT = {"compute_time_s", "wall_time_s", "planning_time_s", "solve_time_ms"}
CRASHING = "paper-B2.direct"


def deterministic(value):
    """`value` without the wall-clock timings, which are the only numbers allowed to differ."""
    if isinstance(value, dict):
        return {k: deterministic(v) for k, v in value.items() if k not in MACHINE_DEPENDENT}
    if isinstance(value, list):
        return [deterministic(v) for v in value]
    return value


def rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / run.RESULTS).read_text().splitlines()]


@pytest.fixture(scope="module")
def client():
    with run.cluster(workers=2) as connected:
        yield connected


def three_worlds() -> list[suites.World]:
    worlds = {w.id: w for w in suites.load("paper")}
    return [worlds["paper-B1"], worlds["paper-B2"], worlds["paper-case-study"]]


def test_study_numbers_equal_the_service_and_the_report_is_written(client, tmp_path):
    todo = run.cases(three_worlds(), ["decomposition", "direct", "mpc"])
    summary = run.run_study(client, todo, tmp_path)
    assert (summary.total, summary.ran, summary.failed) == (9, 9, 0)
    from service.study import report

    figures = report.write(tmp_path)
    assert {p.name for p in figures} == {"distributions.png", "scatter.png", "worst.png"}
    page = (tmp_path / "index.html").read_text()
    sources = re.findall(r"src='([^']*)'", page)
    assert len(sources) == 3 and all(s.startswith("data:image/png;base64,") for s in sources)
    assert "<link" not in page and "<script" not in page
    assert "| mpc | 3 | 3 |" in (tmp_path / "summary.md").read_text()
    got = {r["case"]: r for r in rows(tmp_path)}
    assert sorted(got) == sorted(c.id for c in todo)
    with serve(workers=1, queue_size=16) as (url, _):
        for case in todo:
            answer = httpx.post(f"{url}/v1/plans", json=case.request, timeout=60).json()
            result = answer["controllers"][case.controller]
            del result["validation"]["trajectory"]
            row = got[case.id]
            assert row["status"] == "ok"
            assert deterministic(row["metrics"]) == deterministic(result["metrics"])
            assert deterministic(row["validation"]) == deterministic(result["validation"])
            assert row["path"]["waypoints"] == answer["path"]["waypoints"]


def test_a_refusal_is_a_result(client, tmp_path):
    blocked = suites.World("blocked", {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 3.0, "y": 0.0},
                                       "obstacles": [{"type": "rectangle", "min": [1.0, -5.0],
                                                      "max": [1.2, 5.0]}],
                                       "bounds": {"min": [-1.0, -5.0], "max": [4.0, 5.0]}})
    run.run_study(client, run.cases([blocked], ["direct"]), tmp_path)
    (row,) = rows(tmp_path)
    assert row["status"] == "refused" and row["refusal"]["code"] == "NO_VALID_PATH"


def test_a_killed_study_rerun_finishes_every_case_exactly_once(tmp_path):
    command = [sys.executable, "-m", "service.cli", "study", "--suite", "paper",
               "--out", str(tmp_path), "--workers", "1"]
    results = tmp_path / run.RESULTS
    first = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    try:
        while not results.exists() or len(results.read_text().splitlines()) < 3:
            assert first.poll() is None, "the study ended before it could be killed"
            time.sleep(0.05)
    finally:
        os.killpg(first.pid, signal.SIGKILL)  # the study, its cluster and its worker
        first.wait()
    done = results.read_text().count("\n")  # complete rows; the kill may have cut one more
    assert 3 <= done < 5 * len(REGISTRY.names())
    with results.open("a") as f:
        f.write('{"case": "paper-B4.mp')  # a row cut by the kill
    subprocess.run(command, check=True, timeout=120, capture_output=True)
    cases = [r["case"] for r in rows(tmp_path)]
    assert sorted(cases) == sorted(c.id for c in run.cases(suites.load("paper"), REGISTRY.names()))
    assert (tmp_path / "index.html").exists()


def crash_on_one(attempts: Path, case: run.Case) -> run.Outcome:
    """A case runner whose one case kills its worker process, noting each attempt."""
    if case.id == CRASHING:
        with attempts.open("a") as f:
            f.write("attempt\n")
        os._exit(1)
    return run.run_case(case)


def test_a_case_that_kills_its_worker_is_retried_then_failed(client, tmp_path):
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers lack tests/
    attempts = tmp_path / "attempts"
    todo = run.cases(three_worlds(), ["direct"])
    summary = run.run_study(client, todo, tmp_path / "study",
                            runner=functools.partial(crash_on_one, attempts))
    assert (summary.ran, summary.failed) == (3, 1)
    by_case = {r["case"]: r for r in rows(tmp_path / "study")}
    assert len(by_case) == 3
    assert by_case[CRASHING]["status"] == "failed"
    assert "worker died" in by_case[CRASHING]["failure"]
    assert attempts.read_text().count("attempt") == run.ALLOWED_FAILURES + 1
    assert all(by_case[c.id]["status"] == "ok" for c in todo if c.id != CRASHING)


def test_suites_are_seeded_requests_the_api_accepts(tmp_path):
    assert suites.load("maze:2", 5) == suites.load("maze:2", 5) != suites.load("maze:2", 6)
    narrow = suites.load("narrow:1", 3)[0]
    assert narrow.request["planner"]["seed"] == 3
    walls = narrow.request["obstacles"]
    gap = walls[1]["min"][1] - walls[0]["max"][1]
    body = 0.35 + 2 * (suites.NARROW_CLEARANCE_M + 0.02)  # body, clearance and margin each side
    assert body + 0.01 <= gap <= body + 0.05
    requests = tmp_path / "requests.json"
    requests.write_text(json.dumps({"mine": narrow.request | {"planner": {"seed": 9}}}))
    (world,) = suites.load(str(requests), 1)
    assert world.id == "mine" and world.request["planner"]["seed"] == 9
    (case,) = run.cases([world], ["direct"])
    outcome = run.run_case(case)
    assert outcome.row["status"] == "ok" and outcome.row["validation"]["passed"]
    assert outcome.trajectory.shape[1] == 4
    requests.write_text('[{"start": {"x": 0, "y": 0}}]')
    with pytest.raises(suites.SuiteError, match="file-0000"):
        suites.load(str(requests))


def test_a_study_under_two_disturbances_breaks_results_down_by_disturbance(tmp_path):
    worlds = {f"small-{i}": {"start": {"x": 0.0, "y": 0.0},
                             "goal": {"x": 1.2 + 0.2 * i, "y": 0.3 * i}} for i in range(3)}
    (tmp_path / "worlds.json").write_text(json.dumps(worlds))
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "service.cli", "study", "--suite", str(tmp_path / "worlds.json"),
         "--out", str(out), "--workers", "2", "--controllers", "direct", "mpc",
         "--disturbance", "push:60@0.5", "--disturbance", "slip:0.3"],
        capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = [json.loads(line) for line in (out / run.RESULTS).read_text().splitlines()]
    assert len(rows) == 3 * 2 * 3  # worlds x controllers x (none, push, slip)
    assert {r["disturbance"] for r in rows} == {"none", "push:60@0.5", "slip:0.3"}
    summary = (out / "summary.md").read_text()
    assert "disturbances do not exist yet" not in summary
    table = [line for line in summary.splitlines() if line.startswith("| push:60@0.5 ")]
    assert {line.split(" | ")[1] for line in table} == {"direct", "mpc"}
    direct = next(line for line in table if line.split(" | ")[1] == "direct")
    acted, total = direct.split(" | ")[5].split("/")
    assert int(total) == 3 and int(acted) >= 1  # a 60 N s push moves an open-loop robot
    assert (out / "disturbances.png").exists()
    assert "Pass rate against disturbance size" in (out / "index.html").read_text()


@pytest.mark.parametrize(("spec", "inside"), [
    ("slip:0", "slip:0.3"), ("slip:2", "slip:1"), ("payload:-1", "payload:1"),
    ("payload:100", "payload:20"), ("wheel_noise:9", "wheel_noise:0.5"),
    ("push:200@0.5", "push:60@0.5"), ("push:60@1.5", "push:60@1")])
def test_a_disturbance_outside_the_api_s_range_is_refused_at_the_command_line(spec, inside):
    """Every case under it failed with a pydantic traceback, the command exited 0 and the
    report showed none of it (outsider probe); a push after the motion never acted."""
    from service.study import disturbances
    with pytest.raises(ValueError, match=re.escape(spec)):
        disturbances.parse(spec)
    assert disturbances.parse(inside).kind == spec.split(":")[0]


def test_the_help_names_the_disturbances_it_documents():
    from service.study.command import HELP
    assert "do not exist" not in HELP and "--disturbance" in HELP


def test_a_directory_reused_with_other_disturbances_counts_and_reports_this_command_s_cases(
        tmp_path):
    """The second command in one --out, with another disturbance, said "3/2" and "2 already
    done" for its two cases, and its summary listed the first command's disturbance too
    (outsider probe): rows of other cases stay in the file but are neither counted nor
    reported."""
    from service.study import disturbances, report
    worlds = suites.load("random:1", 1)
    first = run.cases(worlds, ["direct"], (disturbances.NONE, disturbances.parse("push:60")))
    second = run.cases(worlds, ["direct"], (disturbances.NONE, disturbances.parse("slip:0.5")))
    rows = [run.base_row(case, "refused") for case in first]
    (tmp_path / run.RESULTS).write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert run.finished(tmp_path, second) == {second[0].id} == {first[0].id}
    assert [r["case"] for r in report.load(tmp_path, {c.id for c in second})] == [second[0].id]
    assert len(report.load(tmp_path)) == 2
