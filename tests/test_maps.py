"""Maps as stored resources, through a real uvicorn and database: upload, versions, plans on a
map by id, refusals that write nothing."""

from __future__ import annotations

import base64
import io
import json
import math
import re
import textwrap
import zlib

import httpx
import numpy as np
import pytest
import shapely
from PIL import Image

from planners.errors import MecaplanError
from service.contract.answers import MapVersionInfo, MapVersionObstacles, MapVersions
from service.contract.plan_request import PlanRequest
from service.fleet import keys as auth
from service.fleet.settings import FleetSettings
from service.fleet.store import SCHEMA_VERSION, Store
from service.formats import ros_map
from service.http.guard import MAX_MAP_BODY_BYTES
from service.planning import pipeline
from service.planning.map_data import map_data
from tests.support.server import serve
from tests.support.store import left_at_version

RESOLUTION, ORIGIN = 0.1, (-2.0, -1.0)
FAST = {"controllers": ["direct"], "validate": False, "clearance": 0.1,
        "robot": {"footprint": {"type": "circle", "radius": 0.15}}}


@pytest.fixture(scope="module")
def url(tmp_path_factory):
    settings = FleetSettings(data_dir=str(tmp_path_factory.mktemp("maps")))
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (running, _):
        yield running


def hall(occupied: int, free: int, unknown: int) -> np.ndarray:
    """Image order (row 0 at the top), 50 x 40 cells: walls, two racks with a gap, a closed
    room whose inside is free (a hole), a diagonal ragged wall, unknown cells, specks."""
    grid = np.full((40, 50), free, dtype=np.uint8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = occupied
    grid[8:30, 14:17] = occupied
    grid[8:30, 30:33] = occupied
    grid[13:20, 30:33] = free  # a gap through the second rack
    grid[30:38, 40:48] = occupied
    grid[32:36, 42:46] = free  # the room's inside
    for k in range(10):
        grid[2 + k, 36 + k] = occupied
    grid[2:5, 3:8] = unknown
    grid[20, 5] = grid[35, 25] = occupied
    return grid


def pgm(pixels: np.ndarray) -> bytes:
    h, w = pixels.shape
    return f"P5\n# test\n{w} {h}\n255\n".encode() + pixels.tobytes()


def ros_upload(image: bytes, negate: int, mode: str = "trinary", name: str = "hall.pgm",
               **extra) -> dict:
    yaml = (f"image: {name}\nresolution: {RESOLUTION}\norigin: [{ORIGIN[0]}, {ORIGIN[1]}, 0.0]\n"
            f"negate: {negate}\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: {mode}\n")
    return {"format": "ros", "yaml": yaml, "image_base64": base64.b64encode(image).decode(),
            **extra}


def cell_centres(shape) -> np.ndarray:
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    return np.stack([ORIGIN[0] + (cols + 0.5) * RESOLUTION,
                     ORIGIN[1] + (h - 1 - rows + 0.5) * RESOLUTION], axis=-1)


def shapes(obstacles: list[dict]):
    return shapely.union_all([shapely.box(*o["min"], *o["max"]) if o["type"] == "rectangle"
                              else shapely.Polygon(o["points"]) for o in obstacles])


def no_repeated_key(pairs: list) -> dict:
    keys = [k for k, _ in pairs]
    assert len(set(keys)) == len(keys), keys
    return dict(pairs)


def stored_obstacles(url: str, map_id: str, version: int) -> list[dict]:
    answer = httpx.get(f"{url}/v1/maps/{map_id}/versions/{version}", timeout=30)
    assert answer.status_code == 200
    body = json.loads(answer.text, object_pairs_hook=no_repeated_key)
    MapVersionObstacles.model_validate(body)  # what the OpenAPI document promises
    return body["obstacles"]


@pytest.mark.parametrize(("negate", "occupied", "free", "unknown"),
                         [(1, 255, 0, 128), (0, 0, 254, 205)])
def test_a_ros_map_is_stored_as_obstacles_matching_the_grid_cell_by_cell(url, negate, occupied,
                                                                         free, unknown):
    grid = hall(occupied, free, unknown)
    for unknown_is_occupied in (True, False):
        map_id = f"hall-{negate}-{unknown_is_occupied}"
        put = httpx.put(f"{url}/v1/maps/{map_id}", timeout=30, json=ros_upload(
            pgm(grid), negate, unknown_is_occupied=unknown_is_occupied))
        assert put.status_code == 201, put.text
        assert put.headers["location"] == f"/v1/maps/{map_id}/versions/1"
        stored = MapVersionInfo.model_validate(put.json()).model_dump(mode="json")
        h, w = grid.shape
        assert stored["bounds"] == [list(ORIGIN), [ORIGIN[0] + w * RESOLUTION,
                                                   ORIGIN[1] + h * RESOLUTION]]
        obstacles = stored_obstacles(url, map_id, 1)
        assert stored["obstacles"] == len(obstacles)
        centres = cell_centres(grid.shape)
        covered = shapely.contains_xy(shapes(obstacles), centres[..., 0], centres[..., 1])
        blocked = (grid == occupied) | (unknown_is_occupied & (grid == unknown))
        np.testing.assert_array_equal(covered, blocked)
        # Exact, not only at the centres: the obstacles are the blocked cells' union.
        cells = shapely.union_all([shapely.box(x - RESOLUTION / 2, y - RESOLUTION / 2,
                                               x + RESOLUTION / 2, y + RESOLUTION / 2)
                                   for x, y in centres[blocked]])
        assert shapes(obstacles).symmetric_difference(cells).area < 1e-9
        assert len(obstacles) < blocked.sum() / 4  # merged, not one piece per cell


def test_base64_wrapped_in_lines_as_gnu_base64_prints_it_is_read(url):
    """`jq --arg img "$(base64 map.pgm)"` sends base64 wrapped at 76 columns; it was refused
    as not base64 (outsider probe). Line breaks go; any other stray character is refused."""
    grid = hall(0, 254, 205)
    flat = ros_upload(pgm(grid), 0)
    wrapped = flat | {"image_base64": "\n".join(textwrap.wrap(flat["image_base64"], 76))}
    assert "\n" in wrapped["image_base64"]
    put = httpx.put(f"{url}/v1/maps/wrapped", timeout=30, json=wrapped)
    assert put.status_code == 201, put.text
    alone = httpx.put(f"{url}/v1/maps/flat", timeout=30, json=flat)
    assert stored_obstacles(url, "wrapped", 1) == stored_obstacles(url, "flat", 1)
    assert alone.json()["obstacles"] == put.json()["obstacles"]
    stray = flat | {"image_base64": flat["image_base64"][:40] + "*" + flat["image_base64"][40:]}
    refused = httpx.put(f"{url}/v1/maps/stray", timeout=30, json=stray)
    assert refused.status_code == 422 and refused.json()["errors"][0]["field"] == "image_base64"


def test_a_plan_on_a_stored_map_keeps_the_exact_clearance_and_names_the_version(url):
    grid = hall(255, 0, 128)
    for _ in range(2):
        put = httpx.put(f"{url}/v1/maps/plan-hall", timeout=30, json=ros_upload(pgm(grid), 1))
        assert put.status_code == 201
    listed = MapVersions.model_validate(
        httpx.get(f"{url}/v1/maps/plan-hall", timeout=10).json()).model_dump(mode="json")
    assert [v["version"] for v in listed["versions"]] == [1, 2] and listed["latest"] == 2
    # Through the gap in the second rack, past the free room's walls.
    body = FAST | {"start": {"x": -1.2, "y": 1.4}, "goal": {"x": 2.4, "y": 1.3},
                   "map": {"id": "plan-hall"}}
    plan = httpx.post(f"{url}/v1/plans", json=body, timeout=60)
    assert plan.status_code == 200, plan.text
    assert plan.json()["map"] == {"id": "plan-hall", "version": 2}
    # Independently of the stored obstacles: the disc against the grid's own blocked cells.
    centres = cell_centres(grid.shape)[grid != 0]
    walls = shapely.union_all([shapely.box(x - 0.05, y - 0.05, x + 0.05, y + 0.05)
                               for x, y in centres])
    path = shapely.LineString(plan.json()["path"]["waypoints"])
    assert path.distance(walls) - 0.15 >= 0.1 - 1e-9
    pinned = httpx.post(f"{url}/v1/plans", json=body | {"map": {"id": "plan-hall", "version": 1}},
                        timeout=60).json()
    assert pinned["map"] == {"id": "plan-hall", "version": 1}
    stored = httpx.get(f"{url}/v1/plans/{pinned['id']}", timeout=10).json()
    assert stored["map"] == {"id": "plan-hall", "version": 1}


def test_obstacles_in_the_request_lie_on_top_of_the_map(url):
    put = httpx.put(f"{url}/v1/maps/corridor", timeout=30, json={"format": "obstacles",
        "obstacles": [{"type": "rectangle", "min": [0.0, 1.0], "max": [6.0, 1.2]},
                      {"type": "rectangle", "min": [0.0, -1.2], "max": [6.0, -1.0]}]})
    assert put.status_code == 201, put.text
    body = FAST | {"start": {"x": 0.5, "y": 0.0}, "goal": {"x": 5.5, "y": 0.0},
                   "map": {"id": "corridor"},
                   "obstacles": [{"type": "circle", "center": [3.0, 0.3], "radius": 0.2}]}
    plan = httpx.post(f"{url}/v1/plans", json=body, timeout=60)
    assert plan.status_code == 200, plan.text
    path = shapely.LineString(plan.json()["path"]["waypoints"])
    racks = shapely.union_all([shapely.box(0.0, 1.0, 6.0, 1.2), shapely.box(0.0, -1.2, 6.0, -1.0)])
    assert path.distance(racks) - 0.15 >= 0.1 - 1e-9
    assert path.distance(shapely.Point(3.0, 0.3)) - 0.2 - 0.15 >= 0.1 - 1e-9
    assert path.length > 5.0 + 1e-3  # it bends around the added circle


def test_a_plan_on_a_map_kilometres_across_is_answered(url):
    """The map's planning graph once sized a raster by the map's bounds at 0.1 m cells: a
    20 km map (the contract fuzz run found one) asked for 298 GiB and the plan was a 500."""
    far = 9_998.0  # coordinates are bounded by 10 km; the map spans 20 km each way
    put = httpx.put(f"{url}/v1/maps/wide", timeout=30, json={"format": "obstacles",
        "obstacles": [{"type": "rectangle", "min": [2.0, -1.0], "max": [2.4, 1.0]},
                      {"type": "rectangle", "min": [far, far], "max": [far + 1.0, far + 1.0]},
                      {"type": "rectangle", "min": [-far - 1.0, -far - 1.0], "max": [-far, -far]}]})
    assert put.status_code == 201, put.text
    body = FAST | {"start": {"x": 0.5, "y": 0.0}, "goal": {"x": 4.0, "y": 0.0},
                   "map": {"id": "wide"}}
    plan = httpx.post(f"{url}/v1/plans", json=body, timeout=60)
    assert plan.status_code == 200, plan.text
    path = shapely.LineString(plan.json()["path"]["waypoints"])
    assert path.distance(shapely.box(2.0, -1.0, 2.4, 1.0)) - 0.15 >= 0.1 - 1e-9


def test_geojson_polygons_with_holes_are_stored_exactly(url):
    ring = [[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]]
    hole = [[1, 1], [1, 3], [3, 3], [3, 1], [1, 1]]
    put = httpx.put(f"{url}/v1/maps/yard", timeout=30, json={"format": "geojson", "geojson": {
        "type": "FeatureCollection", "features": [
            {"type": "Feature", "properties": {}, "geometry": {
                "type": "Polygon", "coordinates": [ring, hole]}},
            {"type": "Feature", "properties": {}, "geometry": {
                "type": "MultiPolygon", "coordinates": [[[[6, 0], [7, 0], [7, 1], [6, 0]]]]}}]}})
    assert put.status_code == 201, put.text
    stored = shapes(stored_obstacles(url, "yard", 1))
    expected = shapely.Polygon(ring, [hole]).union(shapely.Polygon([[6, 0], [7, 0], [7, 1]]))
    assert stored.symmetric_difference(expected).area < 1e-9


def test_unknown_maps_and_versions_are_named(url):
    body = FAST | {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.0, "y": 0.0}}
    missing = httpx.post(f"{url}/v1/plans", json=body | {"map": {"id": "nowhere"}}, timeout=30)
    assert missing.status_code == 422
    assert (missing.json()["code"], missing.json()["errors"][0]["field"]) == (
        "MAP_NOT_FOUND", "map.id")
    httpx.put(f"{url}/v1/maps/once", timeout=30, json={"format": "obstacles", "obstacles": [
        {"type": "circle", "center": [5.0, 5.0], "radius": 0.5}]})
    late = httpx.post(f"{url}/v1/plans", json=body | {"map": {"id": "once", "version": 7}},
                      timeout=30)
    assert (late.status_code, late.json()["code"], late.json()["errors"][0]["field"]) == (
        422, "MAP_NOT_FOUND", "map.version")
    assert httpx.get(f"{url}/v1/maps/once/versions/7", timeout=10).status_code == 404
    assert httpx.get(f"{url}/v1/maps/nowhere", timeout=10).status_code == 404
    job = httpx.post(f"{url}/v1/jobs", json=body | {"map": {"id": "once", "version": 7}},
                     timeout=30)  # a job of one request names it plan.* (docs/integration.md)
    assert (job.status_code, job.json()["errors"][0]["field"]) == (422, "plan.map.version")


GOOD = pgm(hall(255, 0, 128))


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return (len(data).to_bytes(4, "big") + kind + data
            + zlib.crc32(kind + data).to_bytes(4, "big"))


def png_declaring(width: int, height: int) -> bytes:
    """A PNG that declares width x height 8-bit grey pixels and holds almost no data."""
    header = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    return (ros_map.PNG_MAGIC + png_chunk(b"IHDR", header)
            + png_chunk(b"IDAT", zlib.compress(b"\0" * 64)) + png_chunk(b"IEND", b""))


def png_with_a_bad_crc() -> bytes:
    out = io.BytesIO()
    Image.fromarray(hall(255, 0, 128)).save(out, format="PNG")
    data = bytearray(out.getvalue())
    data[29] ^= 0xFF  # the IHDR chunk's CRC
    return bytes(data)


def far_origin(x: str, y: str = "0.0", yaw: str = "0.0", resolution: float = RESOLUTION,
               image: bytes = GOOD) -> dict:
    upload = ros_upload(image, 1)
    yaml = upload["yaml"].replace(f"origin: [{ORIGIN[0]}, {ORIGIN[1]}, 0.0]",
                                  f"origin: [{x}, {y}, {yaw}]")
    return upload | {"yaml": yaml.replace(f"resolution: {RESOLUTION}",
                                          f"resolution: {resolution}")}


def square(corner: float) -> dict:
    return {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, corner], [0, 1], [0, 0]]]}


@pytest.mark.parametrize(("upload", "status", "code", "field"), [
    (ros_upload(b"P7\n4 4\n255\n" + bytes(16), 1), 422, "INVALID_MAP", "image_base64"),
    (ros_upload(b"P5\n4 4\n" + bytes(16), 1), 422, "INVALID_MAP", "image_base64"),
    (ros_upload(b"P5\n30000 30000\n255\n", 1), 413, "MAP_TOO_LARGE", "image_base64"),
    (ros_upload(b"P5\n3000 2000\n255\n" + bytes(64), 1), 413, "MAP_TOO_LARGE", "image_base64"),
    (ros_upload(b"%PDF-1.7 not an image at all", 1), 422, "INVALID_MAP", "image_base64"),
    (ros_upload(GOOD, 1, name="../../etc/passwd"), 422, "INVALID_MAP", "yaml.image"),
    (ros_upload(GOOD, 1, name="/etc/passwd"), 422, "INVALID_MAP", "yaml.image"),
    (ros_upload(GOOD, 1, mode="fancy"), 422, "INVALID_MAP", "yaml.mode"),
    (ros_upload(GOOD, 1) | {"image_base64": "not base64!"}, 422, "INVALID_MAP", "image_base64"),
    (ros_upload(GOOD, 1) | {"yaml": "image: [a\n"}, 422, "INVALID_MAP", "yaml.image"),
    ({"format": "geojson", "geojson": {"type": "Point", "coordinates": [0, 0]}}, 422,
     "INVALID_MAP", "geojson.type"),
    ({"format": "geojson", "geojson": {"type": "Polygon", "coordinates": [
        [[0, 0], [1, 1], [1, 0], [0, 1], [0, 0]]]}}, 422, "INVALID_MAP", "geojson.coordinates"),
    ({"format": "obstacles", "obstacles": [{"type": "rectangle", "min": [1, 1], "max": [0, 2]}]},
     422, "INVALID_MAP", "obstacles.0"),
    ({"format": "svg", "data": "<svg/>"}, 422, "INVALID_REQUEST", "format"),
    # values a plan cannot be made on, refused at upload naming their field (issue 20)
    (far_origin("1e300"), 422, "INVALID_MAP", "yaml.origin"),
    (far_origin("0.0", "-1e300"), 422, "INVALID_MAP", "yaml.origin"),
    (far_origin("0.0", "0.0", "1e300"), 422, "INVALID_MAP", "yaml.origin"),
    (far_origin("9999.0"), 422, "INVALID_MAP", "yaml.resolution"),  # the grid reaches past
    (far_origin("6000.0", resolution=99.0), 422, "INVALID_MAP", "yaml.resolution"),
    ({"format": "geojson", "geojson": square(1e300)}, 422, "INVALID_MAP",
     "geojson.coordinates.0.2"),
    ({"format": "geojson", "geojson": {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": square(1.0)},
        {"type": "Feature", "geometry": {"type": "MultiPolygon", "coordinates": [
            square(1.0)["coordinates"], [[[0, 0], [-1e300, 0], [0, 1], [0, 0]]]]}}]}},
     422, "INVALID_MAP", "geojson.features.1.geometry.coordinates.1.0.1"),
    (ros_upload(png_declaring(100_000, 100_000), 1), 413, "MAP_TOO_LARGE", "image_base64"),
    (ros_upload(png_declaring(30_000, 10), 1), 413, "MAP_TOO_LARGE", "image_base64"),
    (ros_upload(png_with_a_bad_crc(), 1), 422, "INVALID_MAP", "image_base64"),
    (ros_upload(ros_map.PNG_MAGIC + b"\0" * 40, 1), 422, "INVALID_MAP", "image_base64"),
])
def test_bad_maps_are_refused_and_nothing_is_written(url, upload, status, code, field):
    answer = httpx.put(f"{url}/v1/maps/refused", json=upload, timeout=30)
    assert answer.status_code == status, answer.text
    assert answer.headers["content-type"] == "application/problem+json"
    assert answer.json()["code"] == code
    assert answer.json()["errors"][0]["field"] == field
    assert not re.search(r"<[^>]* at 0x[0-9a-fA-F]+>", answer.text), answer.text  # no reprs
    assert httpx.get(f"{url}/v1/maps/refused", timeout=10).status_code == 404


def test_map_uploads_have_their_own_size_limit(url):
    """Larger than a plan may be (a warehouse PGM in base64 fits), but bounded."""
    big = np.zeros((1200, 2000), dtype=np.uint8)  # 100 m x 60 m at 5 cm, all free
    put = httpx.put(f"{url}/v1/maps/big", json=ros_upload(pgm(big), 1), timeout=60)
    assert put.status_code == 201, put.text
    assert math.isclose(put.json()["bounds"][1][0], ORIGIN[0] + 2000 * RESOLUTION)
    over = b"x" * (MAX_MAP_BODY_BYTES + 1)
    answer = httpx.put(f"{url}/v1/maps/huge", content=over, timeout=60,
                       headers={"content-type": "application/json"})
    assert (answer.status_code, answer.json()["code"]) == (413, "PAYLOAD_TOO_LARGE")
    plan = httpx.post(f"{url}/v1/plans", content=b"x" * (2 << 20), timeout=60,
                      headers={"content-type": "application/json"})
    assert plan.status_code == 413  # other routes keep the 1 MiB limit
    assert httpx.get(f"{url}/v1/maps/huge", timeout=10).status_code == 404
    assert ros_map.MAX_IMAGE_BYTES * 4 / 3 <= MAX_MAP_BODY_BYTES


def test_a_map_is_only_seen_with_the_key_that_stored_it(tmp_path):
    keys = tmp_path / "api-keys"
    alice = {"Authorization": f"Bearer {auth.add_key(keys, 'alice', 4, 100)}"}
    bob = {"Authorization": f"Bearer {auth.add_key(keys, 'bob', 4, 100)}"}
    settings = FleetSettings(data_dir=str(tmp_path), api_keys_file=str(keys))
    with serve(workers=1, fleet_settings=settings) as (keyed, _):
        upload = {"format": "obstacles", "obstacles": [
            {"type": "circle", "center": [2.0, 0.0], "radius": 0.3}]}
        assert httpx.put(f"{keyed}/v1/maps/site", json=upload, timeout=30).status_code == 401
        assert httpx.put(f"{keyed}/v1/maps/site", json=upload, headers=alice,
                         timeout=30).status_code == 201
        assert httpx.get(f"{keyed}/v1/maps/site", headers=bob, timeout=10).status_code == 404
        body = FAST | {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 0.0},
                       "map": {"id": "site"}}
        refused = httpx.post(f"{keyed}/v1/plans", json=body, headers=bob, timeout=30)
        assert (refused.status_code, refused.json()["code"]) == (422, "MAP_NOT_FOUND")
        plan = httpx.post(f"{keyed}/v1/plans", json=body, headers=alice, timeout=60)
        assert plan.status_code == 200 and plan.json()["path"]["length"] > 4.0 + 1e-3
        # bob's own map of the same name is his own, version 1
        assert httpx.put(f"{keyed}/v1/maps/site", json=upload, headers=bob,
                         timeout=30).json()["version"] == 1


def test_a_version_2_database_gains_the_maps_table(tmp_path):
    url = f"sqlite:///{tmp_path / 'mecaplan.db'}"
    left_at_version(url, 2, "DROP TABLE maps")
    store = Store(url, retention_s=86400)
    assert store.version() == SCHEMA_VERSION == 6
    stored = store.put_map("", "m", "obstacles", {"obstacles": 0}, "[]")
    assert (stored.version, store.get_map("", "m").obstacles) == (1, "[]")


def test_too_much_work_on_a_map_names_the_map_not_the_obstacles_the_request_never_sent():
    racks = [{"type": "rectangle", "min": [x, y], "max": [x + 0.5, y + 0.2]}
             for x in np.arange(2.0, 40.0, 1.0) for y in np.arange(2.0, 40.0, 1.0)]
    stored = map_data("racks", 1, "racks-1", {"bounds": None, "extent": [[2, 2], [40.5, 39.2]]},
                      json.dumps(racks))
    request = PlanRequest.model_validate({"start": {"x": 0.5, "y": 0.5},
                                          "goal": {"x": 41.0, "y": 40.0},
                                          "map": {"id": "racks"}, "validate": False,
                                          "controllers": ["direct"]})
    with pytest.raises(MecaplanError) as refused:
        pipeline.run(request, work_budget_s=0.01, map_data=stored)
    assert refused.value.code == "WORK_TOO_LARGE" and refused.value.field == "map"
