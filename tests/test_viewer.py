"""The viewer at / and the self-hosted /docs, driven in headless Chromium against a real uvicorn.

Needs Debian's `chromium` and `chromium-driver` (`.ci/browser-deps` installs them) and the pinned
selenium (tests/support/browser.py); without them every test here is skipped with a reason that
says it did not run. Chromium resolves no host but the loopback one, so a page that needs the
internet fails here.
Set MECAPLAN_SCREENSHOT=docs/viewer.png to refresh the README's screenshot.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select, WebDriverWait

from tests.support.browser import (
    PLAN_WAIT_S,
    chromium,
    count,
    error_text,
    foreign,
    page_errors,
    points,
    requested,
    skip_without_browser,
    state,
    submit,
    viewbox,
)

skip_without_browser()
CASE_STUDY = "Case study (paper section 2.1)"


@pytest.fixture(scope="module")
def browser():
    with chromium() as driver:
        yield driver


def test_opening_plans_and_draws_the_case_study(browser, url, tmp_path):
    browser.get(f"{url}/")
    WebDriverWait(browser, PLAN_WAIT_S).until(lambda d: state(d) in ("drawn", "error"))
    assert state(browser) == "drawn", error_text(browser)
    Select(browser.find_element(By.ID, "preset")).select_by_visible_text(CASE_STUDY)
    assert submit(browser) == "drawn", error_text(browser)
    plan = browser.execute_script("return shown.plan")
    request = browser.execute_script("return shown.request")

    # The world to scale, in metres: the bounds the service planned in, the plan zoomed in.
    bounds = plan["path"]["bounds"]
    width = bounds["max"][0] - bounds["min"][0]
    rect = browser.find_element(By.ID, "bounds")
    assert float(rect.get_dom_attribute("width")) == pytest.approx(width)
    zoomed = viewbox(browser)
    assert zoomed[2] < width
    Select(browser.find_element(By.ID, "view")).select_by_value("bounds")
    assert viewbox(browser)[2] == pytest.approx(width * 1.04)
    Select(browser.find_element(By.ID, "view")).select_by_value("plan")
    assert viewbox(browser) == zoomed
    assert points(browser, "#planned-path") == plan["path"]["vertex_count"]
    assert count(browser, "#obstacles > *") == len(request["obstacles"]) == 1
    band = browser.find_element(By.CSS_SELECTOR, "#bands > circle")
    assert float(band.get_attribute("r")) == pytest.approx(request["clearance"])
    stair = plan["controllers"]["decomposition"]["waypoints"]
    assert points(browser, "#staircase") == len(stair)
    assert count(browser, "#outlines > polygon") == 5

    names = list(plan["controllers"])
    assert names == ["decomposition", "direct", "mpc"]
    header = [th.text for th in browser.find_elements(By.CSS_SELECTOR, "#metrics thead th")]
    assert header[1:] == names
    for name in names:
        rows = plan["controllers"][name]["validation"]["trajectory"]
        assert points(browser, f'.trajectory[data-controller="{name}"]') == len(rows)
        assert count(browser, f"#chart-{name} .uplot canvas") == 1
        legend = browser.find_element(By.CSS_SELECTOR, f"#chart-{name} .u-legend").text
        assert all(wheel in legend for wheel in ("front_left", "rear_right"))
    assert count(browser, "#metrics tr[data-key='validation.passed'] td") == len(names) + 1
    assert count(browser, "#legs tbody tr") == len(plan["legs"])

    browser.find_element(By.ID, "animate").click()
    WebDriverWait(browser, 10).until(lambda d: count(d, "#robots > polygon") == len(names))
    browser.find_element(By.ID, "animate").click()

    assert foreign(requested(browser), url) == []
    assert page_errors(browser) == []
    shot = Path(os.environ.get("MECAPLAN_SCREENSHOT") or tmp_path / "viewer.png")
    browser.execute_script("window.scrollTo(0, 0)")
    assert browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 10_000


def test_table3_and_random_world_are_ready_requests(browser, url):
    browser.get(f"{url}/")
    WebDriverWait(browser, PLAN_WAIT_S).until(lambda d: state(d) in ("drawn", "error"))
    select = Select(browser.find_element(By.ID, "preset"))
    labels = [o.text for o in select.options]
    assert sum(label.startswith("Table 3 B") for label in labels) == 4
    select.select_by_visible_text(next(x for x in labels if x.startswith("Table 3 B1")))
    request = json.loads(browser.find_element(By.ID, "request").get_attribute("value"))
    assert request["start"] == {"x": 0.0, "y": 0.0, "theta": 0.0}
    assert request["goal"] == {"x": 0.2, "y": 0.4}
    assert submit(browser) == "drawn", error_text(browser)
    assert count(browser, "#obstacles > *") == 0
    select.select_by_visible_text("Random world")
    request = json.loads(browser.find_element(By.ID, "request").get_attribute("value"))
    assert request["obstacles"] and request["start"]["x"] == 0


def test_an_invalid_request_shows_its_error_naming_the_field(browser, url):
    browser.get(f"{url}/")
    WebDriverWait(browser, PLAN_WAIT_S).until(lambda d: state(d) in ("drawn", "error"))
    bad = {"start": {"x": 0, "y": 0}, "goal": {"x": "far", "y": 0},
           "obstacles": [{"type": "circle", "center": [1, 1], "radius": -1}]}
    assert submit(browser, bad) == "error"
    text = error_text(browser)
    assert "INVALID_REQUEST" in text and "goal.x" in text
    assert "obstacles.0.circle.radius" in text
    assert submit(browser, '{"start": ') == "error"
    assert "not valid JSON" in error_text(browser) and "body" in error_text(browser)
    assert page_errors(browser) == []


def test_a_401_asks_for_the_key_and_sends_it_as_a_bearer_token(browser, url):
    """This branch's service has no API keys, so the page's fetch answers 401 the way it will."""
    browser.get(f"{url}/")
    WebDriverWait(browser, PLAN_WAIT_S).until(lambda d: state(d) in ("drawn", "error"))
    browser.execute_script("""
        const real = window.fetch;
        window.sentKeys = [];
        window.fetch = (target, options) => {
          if (!String(target).includes("v1/plans")) return real(target, options);
          const auth = options.headers.authorization || null;
          window.sentKeys.push(auth);
          if (auth === "Bearer sesame") return real(target, options);
          return Promise.resolve(new Response(JSON.stringify({
            type: "urn:mecaplan:problem:UNAUTHORIZED", title: "An API key is required",
            status: 401, detail: "missing or unknown API key", code: "UNAUTHORIZED", errors: []}),
            {status: 401, headers: {"content-type": "application/problem+json"}}));
        };""")
    assert not browser.find_element(By.ID, "api-key").is_displayed()
    assert submit(browser) == "error"
    assert "API key" in error_text(browser)
    key = browser.find_element(By.ID, "api-key")
    assert key.is_displayed()
    key.send_keys("sesame")
    assert submit(browser) == "drawn", error_text(browser)
    assert browser.execute_script("return window.sentKeys") == [None, "Bearer sesame"]
    assert browser.execute_script("return sessionStorage.getItem('mecaplan.apiKey')") == "sesame"
    assert browser.execute_script("return localStorage.length") == 0


def test_docs_render_offline_from_the_service_itself(browser, url):
    requested(browser)  # drop what came before
    browser.get(f"{url}/docs")
    WebDriverWait(browser, 60).until(
        lambda d: count(d, ".swagger-ui .opblock-summary-path") >= 2)
    assert "mecaplan" in browser.find_element(By.CSS_SELECTOR, ".swagger-ui .info .title").text
    paths = [e.text for e in browser.find_elements(By.CSS_SELECTOR, ".opblock-summary-path")]
    assert "/v1/plans" in " ".join(paths)
    urls = requested(browser)
    assert any(u.endswith("/static/vendor/swagger-ui/swagger-ui-bundle.js") for u in urls)
    assert foreign(urls, url) == []
    assert page_errors(browser) == []


def test_failures_are_highlighted_and_new_fields_shown_when_present(browser, url):
    browser.get(f"{url}/")
    WebDriverWait(browser, PLAN_WAIT_S).until(lambda d: state(d) in ("drawn", "error"))
    request = json.loads(browser.find_element(By.ID, "request").get_attribute("value"))
    request["robot"] = {"footprint_radius": 0.0}  # the paper's point robot: MuJoCo collides
    assert submit(browser, request) == "drawn", error_text(browser)
    plan = browser.execute_script("return shown.plan")
    cells = browser.find_elements(By.CSS_SELECTOR, "tr[data-key='validation.passed'] td")[1:]
    for name, cell in zip(plan["controllers"], cells, strict=True):
        passed = plan["controllers"][name]["validation"]["passed"]
        assert ("fail" in cell.get_attribute("class")) == (not passed), name
    assert not all(c["validation"]["passed"] for c in plan["controllers"].values())

    # Fields other branches add (validation.failures, legs[].robot_frame, move_orders).
    browser.execute_script("""
        const plan = structuredClone(shown.plan);
        plan.controllers.direct.validation.failures = [{criterion: "min_clearance_m",
            measured: 0.2, threshold: 0.25, unit: "m"}];
        plan.legs[0].robot_frame = {beta_deg: -18.4, b: -0.05, c: 0.15};
        plan.legs[0].move_orders = ["x", "y"];
        render(shown.request, plan);""")
    row = "tr[data-key='validation.failures'] td"
    failures = browser.find_elements(By.CSS_SELECTOR, row)
    names = list(plan["controllers"])
    assert "min_clearance_m: 0.2 m" in failures[1 + names.index("direct")].text
    assert "fail" in failures[1 + names.index("direct")].get_attribute("class")
    clearance = browser.find_elements(By.CSS_SELECTOR,
                                      "tr[data-key='validation.min_clearance_m'] td")
    assert "fail" in clearance[1 + names.index("direct")].get_attribute("class")
    legs = [th.text for th in browser.find_elements(By.CSS_SELECTOR, "#legs thead th")]
    assert "robot_frame" in legs and "move_orders" in legs
    assert "beta_deg -18.4" in browser.find_element(By.ID, "legs").text
    assert page_errors(browser) == []
