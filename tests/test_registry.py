"""The Controller seam, proven by behaviour: a fifth controller registered without editing any
file of the service appears everywhere a controller does, and the service runs without mpc.

Each case runs the real service (`python -m service.cli serve`, uvicorn, spawned workers) or the
real study in a subprocess whose MECAPLAN_PLUGINS names a test module (tests/plugins/), as a
deployment would: the registry imports it before any model is built, and every worker process
inherits it.
"""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

from service.formats.vda5050_schema import validator
from tests.support.server import free_port, wait_healthy

ROOT = Path(__file__).resolve().parents[1]
FIFTH = "creep"  # tests/plugins/creep.py, registered only in the services started here
SMALL = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 0.8, "y": 0.2},
         "obstacles": [{"type": "circle", "center": [0.4, 0.7], "radius": 0.05}],
         "clearance": 0.05}


def _env(plugins: str) -> dict:
    return os.environ | {"MECAPLAN_PLUGINS": plugins, "PYTHONPATH": str(ROOT)}


@contextmanager
def served(plugins: str, data: Path):
    """`mecaplan serve` with these plugin modules, on a free loopback port: yields its URL."""
    port = free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port",
         str(port), "--workers", "1", "--data-dir", str(data)],
        cwd=ROOT, env=_env(plugins), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, process)
        yield url
    finally:
        process.terminate()
        process.wait(timeout=30)


def _schema(openapi: dict, name: str) -> dict:
    return openapi["components"]["schemas"][name]


@pytest.fixture(scope="module")
def fifth(tmp_path_factory):
    with served("tests.plugins.creep", tmp_path_factory.mktemp("fifth")) as url:
        yield url


def test_a_fifth_controller_is_in_the_schema_and_the_contract(fifth):
    openapi = httpx.get(f"{fifth}/openapi.json").json()
    request = _schema(openapi, "PlanRequest")["properties"]
    names = request["controllers"]["items"]["enum"]
    assert FIFTH in names and len(names) == 5
    assert FIFTH not in request["controllers"]["default"]  # it says it is not a default
    assert FIFTH in request  # its own request section
    assert FIFTH in _schema(openapi, "Metrics")["properties"]  # its metrics field
    exports = openapi["paths"]["/v1/plans/{plan_id}/vda5050/order"]["get"]["parameters"]
    controller = next(p for p in exports if p["name"] == "controller")
    assert FIFTH in controller["schema"]["enum"]


def test_a_fifth_controller_plans_answers_and_exports(fifth):
    body = SMALL | {"controllers": ["direct", FIFTH], FIFTH: {"share": 0.25}}
    plan = httpx.post(f"{fifth}/v1/plans", json=body, timeout=300)
    assert plan.status_code == 200, plan.text
    plan = plan.json()
    ours, direct = plan["controllers"][FIFTH], plan["controllers"]["direct"]
    assert ours["metrics"][FIFTH] == {"share": 0.25}
    # the shared metrics measure it like any other: a quarter of the limits is slower
    assert ours["metrics"]["duration_s"] > 2 * direct["metrics"]["duration_s"]
    assert ours["validation"]["passed"], ours["validation"]["failures"]
    compact = httpx.get(f"{fifth}/v1/plans/{plan['id']}", params={"format": "compact"}).json()
    assert len(compact["controllers"][FIFTH]["wheel_schedule"]["times"]) == len(
        ours["wheel_schedule"]["intervals"]) + 1
    order = httpx.get(f"{fifth}/v1/plans/{plan['id']}/vda5050/order",
                      params={"controller": FIFTH})
    assert order.status_code == 200, order.text
    validator("order").validate(order.json())
    path = httpx.get(f"{fifth}/v1/plans/{plan['id']}/path", params={"controller": FIFTH})
    assert path.status_code == 200, path.text
    assert len(path.json()["poses"]) >= 2
    colours = httpx.get(f"{fifth}/viewer/controllers.json").json()
    assert colours[FIFTH]["color"] == "#123456"


def test_the_budget_counts_a_fifth_controller_and_names_its_field(fifth):
    # direct at the full limits over this distance is within the budget; the fifth at a
    # twentieth of them is not, and its own option is what drives the estimate
    body = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 60.0, "y": 0.0},
            "controllers": [FIFTH], FIFTH: {"share": 0.05}}
    refused = httpx.post(f"{fifth}/v1/plans", json=body, timeout=60)
    assert refused.status_code == 422, refused.text
    assert refused.json()["code"] == "WORK_TOO_LARGE"
    assert refused.json()["errors"][0]["field"] == f"{FIFTH}.share"
    direct = body | {"controllers": ["direct"], "validate": False}
    assert httpx.post(f"{fifth}/v1/plans", json=direct, timeout=120).status_code == 200


def test_a_study_reports_a_fifth_controller(tmp_path):
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"small": SMALL}))
    done = subprocess.run(
        [sys.executable, "-m", "service.cli", "study", "--suite", str(cases), "--out",
         str(tmp_path / "out"), "--workers", "1", "--controllers", "direct", FIFTH],
        cwd=ROOT, env=_env("tests.plugins.creep"), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = [json.loads(line) for line in (tmp_path / "out" / "results.jsonl").read_text()
            .splitlines() if line.strip()]
    assert {r["controller"] for r in rows} == {"direct", FIFTH}
    assert FIFTH in (tmp_path / "out" / "summary.md").read_text()
    assert FIFTH in (tmp_path / "out" / "index.html").read_text()


def test_the_service_starts_and_answers_without_mpc(tmp_path):
    with served("tests.plugins.without_mpc", tmp_path) as url:
        openapi = httpx.get(f"{url}/openapi.json").json()
        request = _schema(openapi, "PlanRequest")["properties"]
        assert "mpc" not in request["controllers"]["items"]["enum"]
        assert "mpc" not in request and "mpc" not in _schema(openapi, "Metrics")["properties"]
        plan = httpx.post(f"{url}/v1/plans", json=SMALL | {"validate": False}, timeout=300)
        assert plan.status_code == 200, plan.text
        assert list(plan.json()["controllers"]) == ["decomposition", "direct"]
        asked = httpx.post(f"{url}/v1/plans", json=SMALL | {"controllers": ["mpc"]})
        assert asked.status_code == 422
        assert asked.json()["errors"][0]["field"] == "controllers.0"


# The second guard: no controller is named outside its own modules and the registry. A name
# may appear inside prose (docstrings, messages); what is refused is the name as a whole
# string literal, an attribute or keyword (Python), or an object key, a property or a string
# (the viewer's JavaScript), which is how code branches on a controller.
BUILT_IN = ("decomposition", "direct", "mpc", "optimal")
REGISTRY_FILE = "service/controllers/registry.py"


def _own(name: str, path: str) -> bool:
    return path in (f"service/controllers/{name}.py", f"planners/control/{name}.py")


def _docstrings(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def _python_names(tree: ast.AST):
    docs = _docstrings(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            yield node.lineno, node.value
        elif isinstance(node, ast.Attribute):
            yield node.lineno, node.attr
        elif isinstance(node, ast.keyword) and node.arg is not None:
            yield node.value.lineno, node.arg


def test_no_controller_is_named_outside_its_own_modules():
    found = []
    for path in sorted(p for top in ("planners", "sim", "service") for p in (ROOT / top).rglob(
            "*.py")):
        where = path.relative_to(ROOT).as_posix()
        if where == REGISTRY_FILE:
            continue
        for line, text in _python_names(ast.parse(path.read_text())):
            if text in BUILT_IN and not _own(text, where):
                found.append(f"{where}:{line}: {text}")
    for path in sorted((ROOT / "service" / "http" / "static").glob("*.js")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            for name in BUILT_IN:
                if re.search(rf"(\b{name}\s*:|\.{name}\b|[\"'`]{name}[\"'`])", line):
                    found.append(f"{path.relative_to(ROOT)}:{number}: {name}")
    assert not found, "controller names outside their modules:\n" + "\n".join(found)


def test_the_viewer_draws_a_fifth_controller(fifth):
    browser_support = pytest.importorskip("tests.support.browser")
    if browser_support.CHROMIUM is None or browser_support.CHROMEDRIVER is None:
        pytest.skip(browser_support.NOT_RUN + "Debian's chromium and chromium-driver are not "
                    "installed (run .ci/browser-deps)")
    with browser_support.chromium() as browser:
        browser.get(f"{fifth}/")
        WebDriverWait(browser, browser_support.PLAN_WAIT_S).until(
            lambda d: browser_support.state(d) in ("drawn", "error"))
        body = SMALL | {"controllers": ["direct", FIFTH]}
        assert browser_support.submit(browser, body) == "drawn", browser_support.error_text(
            browser)
        line = browser.find_element(By.CSS_SELECTOR, f'.trajectory[data-controller="{FIFTH}"]')
        assert line.get_dom_attribute("stroke") == "#123456"  # its plugin's colour
        assert f"{FIFTH} in MuJoCo (passed)" in browser.find_element(By.ID, "legend").text
        assert browser.find_elements(By.CSS_SELECTOR, f"#chart-{FIFTH}")  # its wheel speeds
        assert not browser_support.page_errors(browser)
