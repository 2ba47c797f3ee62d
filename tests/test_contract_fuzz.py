"""A bounded schemathesis run over openapi/openapi.json against the served app (issue 9, item 5).

All checks, a fixed seed, a few hundred cases; the service runs with a small work budget, so
an expensive request is a 422 WORK_TOO_LARGE, not a worker busy until its deadline. POST
/v1/jobs is left out: each accepted batch queues up to 100 plans that keep running after their
202, so the run's length would depend on the machine; its items are PlanRequests, which POST
/v1/plans fuzzes here, and tests/test_fleet.py covers the job resource. One schemathesis
worker: with two threads its case generator (which parses source with `ast`) failed once with
CPython 3.11's "AST constructor recursion depth mismatch".
"""

import subprocess
from pathlib import Path

from tests.support.server import serve

ROOT = Path(__file__).resolve().parent.parent
TEST_WORK_BUDGET_S = 2.0


def test_schemathesis_finds_nothing(tmp_path):
    with serve(workers=2, queue_size=8, deadline_s=20.0,
               work_budget_s=TEST_WORK_BUDGET_S) as (url, _):
        run = subprocess.run(
            [str(ROOT / ".venv/bin/st"), "--no-color",
             "--config-file", str(ROOT / "tests/schemathesis.toml"),
             "run", str(ROOT / "openapi/openapi.json"), "--url", url,
             "--checks", "all", "--seed", "1", "--max-examples", "40", "--workers", "1",
             "--generation-database", "none", "--exclude-name", "POST /v1/jobs",
             "--request-timeout", "30"],
            capture_output=True, text=True, timeout=300,
            cwd=tmp_path)  # schemathesis keeps a cache in its working directory
    assert run.returncode == 0, run.stdout[-6000:]
