"""A map upload's conversion is counted in the work budget (issue 20, item 2): estimated from
the body, the grid's pixels and outline corners or the obstacles and their vertices, and
refused with WORK_TOO_LARGE naming the field that carries them before the conversion proper,
through a real uvicorn whose workers have a small budget; nothing is stored."""

from __future__ import annotations

import base64

import httpx
import numpy as np
import pytest

from bench.budget import comb_corridor, ros_upload, speckle
from service.fleet.settings import FleetSettings
from tests.support.server import serve

SMALL_BUDGET_S = 0.05
COMBS = comb_corridor(6)["obstacles"]  # 1000 vertices each


@pytest.fixture(scope="module")
def url(tmp_path_factory):
    settings = FleetSettings(data_dir=str(tmp_path_factory.mktemp("budget-maps")))
    with serve(workers=1, queue_size=2, work_budget_s=SMALL_BUDGET_S,
               fleet_settings=settings) as (running, _):
        yield running


@pytest.mark.parametrize("name,body,field", [
    ("combs", {"format": "obstacles", "obstacles": COMBS}, "obstacles"),
    ("speckle", ros_upload(speckle(600, 0.02)), "image_base64"),
    ("geojson", {"format": "geojson", "geojson": {"type": "MultiPolygon", "coordinates": [
        [c["points"] + [c["points"][0]]] for c in COMBS]}}, "geojson"),
])
def test_a_conversion_over_the_budget_is_refused_naming_its_field(url, name, body, field):
    refused = httpx.put(f"{url}/v1/maps/{name}", json=body, timeout=120)
    assert refused.status_code == 422, refused.text
    problem = refused.json()
    assert problem["code"] == "WORK_TOO_LARGE"
    assert problem["errors"][0]["field"] == field
    assert "converting the map" in problem["detail"]
    assert httpx.get(f"{url}/v1/maps/{name}", timeout=30).status_code == 404  # nothing stored


def test_a_small_map_within_the_budget_is_stored(url):
    grid = np.full((20, 20), 254, dtype=np.uint8)
    grid[5:8, 5:15] = 0
    body = ros_upload(grid)
    assert base64.b64decode(body["image_base64"]).startswith(b"P5")
    stored = httpx.put(f"{url}/v1/maps/small", json=body, timeout=120)
    assert stored.status_code == 201, stored.text
    assert stored.json()["version"] == 1
