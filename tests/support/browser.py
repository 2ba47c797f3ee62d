"""Headless Chromium driven by selenium, for the viewer tests: the browser and what they ask
of the page.

Needs Debian's `chromium` and `chromium-driver` (`.ci/browser-deps` installs them) and the pinned
selenium; `skip_without_browser()` skips a test module that cannot run, saying why. Chromium
resolves no host but the loopback one, so a page that needs the internet fails here.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from contextlib import contextmanager
from urllib.parse import urlsplit

import pytest
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
NOT_RUN = "browser test did not run: "
PLAN_WAIT_S = 180
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--window-size=1400,2300",
         # offline: every name but the loopback address fails to resolve
         "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1")


def skip_without_browser():
    """selenium's webdriver module; the calling test module is skipped without a browser."""
    if CHROMIUM is None or CHROMEDRIVER is None:
        pytest.skip(NOT_RUN + "Debian's chromium and chromium-driver are not installed "
                    "(run .ci/browser-deps)", allow_module_level=True)
    return pytest.importorskip("selenium.webdriver", reason=NOT_RUN + "selenium is not "
                               "installed (make install pins it in requirements.lock)")


@contextmanager
def chromium():
    """A fresh headless Chromium with its own profile, its network and console logged."""
    webdriver = skip_without_browser()
    profile = tempfile.mkdtemp(prefix="mecaplan-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.set_capability("goog:loggingPrefs", {"performance": "ALL", "browser": "ALL"})
    driver = webdriver.Chrome(options=options,
                              service=webdriver.ChromeService(executable_path=CHROMEDRIVER))
    driver.set_script_timeout(PLAN_WAIT_S)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def requested(driver) -> list[str]:
    """Every URL asked for since the last call (Chromium's network log; chrome:// pages too)."""
    urls = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
    return urls


def foreign(urls: list[str], url: str) -> list[str]:
    own = urlsplit(url).netloc
    return [u for u in urls if urlsplit(u).scheme in ("http", "https", "ws", "wss")
            and urlsplit(u).netloc != own]


def page_errors(driver) -> list[str]:
    """JavaScript errors (a 4xx answer the page handles is logged too, as source network)."""
    return [e["message"] for e in driver.get_log("browser")
            if e["level"] == "SEVERE" and e.get("source") != "network"]


def state(driver) -> str:
    return driver.execute_script("return document.body.dataset.state")


def submit(driver, request: dict | str | None = None) -> str:
    """Puts a request in the editor (or keeps it), presses Plan, waits for drawing or error."""
    if request is not None:
        text = request if isinstance(request, str) else json.dumps(request)
        driver.execute_script("document.getElementById('request').value = arguments[0]", text)
    driver.execute_script("document.body.dataset.state = 'submitted'")
    driver.find_element(By.ID, "send").click()
    WebDriverWait(driver, PLAN_WAIT_S).until(lambda d: state(d) in ("drawn", "error"))
    return state(driver)


def count(driver, css: str) -> int:
    return len(driver.find_elements(By.CSS_SELECTOR, css))


def points(driver, css: str) -> int:
    return driver.execute_script(
        "return document.querySelector(arguments[0]).points.numberOfItems", css)


def viewbox(driver) -> list[float]:
    return [float(v) for v in driver.find_element(By.ID, "world")
            .get_dom_attribute("viewBox").split()]


def error_text(driver) -> str:
    return driver.find_element(By.ID, "error").text
