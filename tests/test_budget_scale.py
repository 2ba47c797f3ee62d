"""The machine's scales (service/planning/budget.py): a deployment on a slower machine says how
much slower, and every estimate its workers check grows by it."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import httpx

from service.contract.plan_request import PLAN_EXAMPLE, PlanRequest
from service.planning import budget, pipeline
from service.planning.convert import build_robot
from service.planning.scales import SCALES
from tests.support.server import serve

MECAPLAN = str(Path(sys.executable).parent / "mecaplan")


def test_the_workers_multiply_every_estimate_by_the_machines_scales(monkeypatch):
    # This process keeps scale 1; the workers, spawned inside, read the variables.
    request = PlanRequest.model_validate(PLAN_EXAMPLE)
    at_one = budget.total_s(pipeline.work_of(request, build_robot(request)))
    assert at_one < budget.DEFAULT_WORK_BUDGET_S
    scale = 2 * budget.DEFAULT_WORK_BUDGET_S / at_one
    for name in SCALES:
        monkeypatch.setenv(name, f"{scale:.6g}")
    with serve(workers=1) as (url, _):
        answer = httpx.post(f"{url}/v1/plans", json=PLAN_EXAMPLE, timeout=60)
    assert answer.status_code == 422
    problem = answer.json()
    assert problem["code"] == "WORK_TOO_LARGE"
    assert "(before planning)" in problem["detail"]
    stated = float(re.search(r"about ([0-9.e+]+) s of work", problem["detail"]).group(1))
    assert abs(stated - scale * at_one) <= 0.005 * scale * at_one


def test_a_scale_that_is_not_a_positive_number_is_refused_at_start():
    for option, value in (("--work-scale", "0"), ("--sim-scale", "nan"), ("--work-scale", "x")):
        refused = subprocess.run([MECAPLAN, "serve", option, value], capture_output=True,
                                 text=True, timeout=60)
        assert refused.returncode == 2
        assert option in refused.stderr and "positive number" in refused.stderr
    # The same from the environment, named by its variable: a usage error, not a traceback.
    refused = subprocess.run([MECAPLAN, "serve"], capture_output=True, text=True, timeout=60,
                             env={**os.environ, "MECAPLAN_SIM_SCALE": "-1"})
    assert refused.returncode == 2
    assert "MECAPLAN_SIM_SCALE" in refused.stderr and "Traceback" not in refused.stderr
