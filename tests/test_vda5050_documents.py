"""VDA 5050 documents as an integrator reads them over HTTP (issue 23, item 6 and the schema
part of item 4): one regression test per document defect, and every exported order checked
against the official 2.1.0 order schema as published.

Plans are made by a real POST /v1/plans through the ASGI app and read back through the export
route. The checks are made apart from the writers: the schemas from ../shared, the NURBS
evaluated by scipy, the World rebuilt here from the request.
"""

from __future__ import annotations

import copy
import difflib
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import shapely

from planners.geometry.world import CLEAR_TOLERANCE
from service.contract.plan_request import PlanRequest
from service.planning import convert
from tests.support.geometry import nurbs_arc_length
from tests.test_exports import WORLDS as EXPORT_WORLDS
from tests.test_exports import curve_points, factsheet, inside, offset, problem_of

SHARED = Path(__file__).resolve().parents[2] / "shared/vda5050/2.1.0"
VENDORED = Path(__file__).resolve().parents[1] / "service/formats/vda5050_2_1_0"
OFFICIAL = SHARED if SHARED.is_dir() else VENDORED  # as published, when ../shared is there
CONTROLLERS = ("decomposition", "direct", "mpc", "optimal")
BASE = {"validate": False, "controllers": list(CONTROLLERS),
        "planner": {"algorithm": "rrtconnect", "seed": 5}}
# the staircase of a path 0.09 mm off the x axis has a 0.09 mm leg (issue 23: c = 9.1e-5 m)
SHORT_LEG = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.0, "y": 9e-5}, "clearance": 0.1}
# the whole motion shorter than 1 mm: its one edge must stay (one node would not move it)
TINY = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4e-4, "y": 3e-4}, "clearance": 0.1}
# steps of 0.3 mm and 0.12 mm: merged by threes, 1.26 mm of motion whose curve may cut the
# corner, so an edge's own length must be what reaches 1 mm, not the motion's
FINE = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 0.3, "y": 0.12}, "clearance": 0.1,
        "decomposition": {"segments": 1000}}
WORLDS = EXPORT_WORLDS | {"short leg": SHORT_LEG, "under 1 mm": TINY, "fine staircase": FINE}
MM = 1e-3


def official(name: str) -> dict:
    return json.loads((OFFICIAL / f"{name}.schema").read_text())


def post_plan(client, body: dict) -> dict:
    answer = client.post("/v1/plans", json=BASE | body)
    assert answer.status_code == 200, answer.text
    return answer.json()


@pytest.fixture(scope="module")
def orders(client):
    """(world, controller) -> (order, world rebuilt here, plan), every controller and path."""
    out = {}
    for name, body in WORLDS.items():
        plan = post_plan(client, body)
        request = PlanRequest.model_validate(BASE | body)
        world = convert.build_world(request, convert.build_robot(request))
        for controller in (*CONTROLLERS, "path"):
            answer = client.get(f"/v1/plans/{plan['id']}/vda5050/order",
                                params={"controller": controller, "order_update_id": 4})
            assert answer.status_code == 200, answer.text
            out[name, controller] = answer.json(), world, plan
    return out


def test_every_exported_order_validates_against_the_official_schema(orders):
    schema = official("order")
    for (name, controller), (order, _, _) in orders.items():
        errors = list(jsonschema.Draft7Validator(
            schema, format_checker=jsonschema.FormatChecker()).iter_errors(order))
        assert not errors, (name, controller, errors[0].message)


def test_node_deviation_is_positive_and_within_the_corridors_beside_it(orders):
    checked = 0
    for key, (order, _, _) in orders.items():
        edges = order["edges"]
        for i, node in enumerate(order["nodes"]):
            deviation = node["nodePosition"]["allowedDeviationXY"]
            assert deviation > 0.0, key
            for edge in edges[max(i - 1, 0):i + 1]:  # the edge before and the edge after
                if "corridor" in edge:
                    corridor = edge["corridor"]
                    assert deviation <= min(corridor["leftWidth"], corridor["rightWidth"]), key
                    checked += 1
    assert checked > 0


def test_an_edge_without_a_corridor_says_why_and_has_no_room(orders):
    """An edge is without a corridor only when its trajectory does not keep the clearance, or
    a side (named in its edgeDescription) has less than 1 mm of room: the trajectory moved 1 mm
    to that side loses the clearance or leaves the bounds. The taut world has such edges."""
    without = 0
    for key, (order, world, _) in orders.items():
        limit = world.clearance - CLEAR_TOLERANCE
        for edge in order["edges"]:
            if "corridor" in edge:
                assert "edgeDescription" not in edge
                continue
            without += 1
            note = edge["edgeDescription"]
            assert note.startswith("no corridor"), key
            track = curve_points(edge["trajectory"])
            if "trajectory itself" in note:  # MPC cut a corner
                assert (world.segments_clearance(track[:-1], track[1:]).min() < limit
                        or not inside(world, track)), (key, edge["edgeId"])
                continue
            sides = [s for s, n in ((+1.0, "left"), (-1.0, "right")) if n in note]
            assert sides, note
            for side in sides:
                moved = offset(track, MM, side)
                assert (world.segments_clearance(moved[:-1], moved[1:]).min() < limit
                        or not inside(world, moved)), (key, edge["edgeId"], note)
    assert without > 0
    assert all("corridor" in e for e in orders["case study", "direct"][0]["edges"])


def test_no_edge_is_shorter_than_a_millimetre(orders):
    order, _, plan = orders["short leg", "decomposition"]
    corners = np.array(plan["controllers"]["decomposition"]["waypoints"])
    steps = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    assert steps.min() < 0.1 * MM  # the staircase's own leg is that short
    for (name, controller), (document, _, _) in orders.items():
        arcs = [nurbs_arc_length(edge["trajectory"]) for edge in document["edges"]]
        if name == "under 1 mm":  # one edge, start to end
            assert len(arcs) == 1 and arcs[0] < MM, controller
        else:
            assert min(arcs) >= MM, (name, controller)
    # the short leg's corner is no node, but the edge still drives through it, and the order
    # still ends where the staircase ends
    nodes = np.array([[n["nodePosition"]["x"], n["nodePosition"]["y"]] for n in order["nodes"]])
    assert len(nodes) < len(corners)
    np.testing.assert_allclose(nodes[[0, -1]], corners[[0, -1]], atol=1e-9)
    for edge in order["edges"]:  # a staircase still: straight legs, exactly
        assert edge["trajectory"]["degree"] == 1
    legs = np.vstack([[[p["x"], p["y"]] for p in e["trajectory"]["controlPoints"]]
                      for e in order["edges"]])
    assert all(np.min(np.linalg.norm(legs - c, axis=1)) < 1e-9 for c in corners)


def test_an_edges_length_is_the_arc_length_of_its_own_trajectory(orders):
    curved = 0
    for key, (order, _, _) in orders.items():
        for edge in order["edges"]:
            arc = nurbs_arc_length(edge["trajectory"])
            assert edge["length"] == pytest.approx(arc, abs=0.1 * MM), (key, edge["edgeId"])
            curved += edge["trajectory"]["degree"] > 1
    assert curved > 0  # mpc and optimal fit cubic curves, whose length is not their polygon's


def test_the_header_id_is_the_order_update_id(orders):
    for order, _, _ in orders.values():
        assert order["headerId"] == order["orderUpdateId"] == 4


# --- factsheets ---------------------------------------------------------------------------

def rectangle(half_x: float, half_y: float, cx: float = 0.0) -> list[dict]:
    return [{"x": cx + sx * half_x, "y": sy * half_y}
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]


def with_envelopes(*envelopes: tuple[str, list[dict]]) -> dict:
    sheet = factsheet()
    sheet["agvGeometry"]["envelopes2d"] = [{"set": name, "polygonPoints": points}
                                           for name, points in envelopes]
    return sheet


FIND_PLAN = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.0, "y": 0.5}, "clearance": 0.1,
             "obstacles": [{"type": "circle", "center": [1.0, -0.6], "radius": 0.1}],
             "controllers": ["direct"]}


def planned_outline(client, robot: dict) -> tuple[dict, shapely.Geometry]:
    footprint = post_plan(client, FIND_PLAN | {"robot": robot})["footprint"]
    parts = [shapely.MultiPoint(p["core"]).convex_hull for p in footprint["parts"]]
    assert all(p["radius"] == 0.0 for p in footprint["parts"])
    return footprint, shapely.union_all(parts)


def same_shape(a: shapely.Geometry, b: shapely.Geometry) -> bool:
    return a.symmetric_difference(b).area <= 1e-12


def test_blocking_types_are_accepted_and_checked_on_their_items(client):
    sheet = factsheet()
    sheet["protocolFeatures"]["agvActions"] = [
        {"actionType": "pick", "actionScopes": ["NODE"], "blockingTypes": ["HARD", "SOFT"]}]
    with pytest.raises(jsonschema.ValidationError):  # why the patched copy exists
        jsonschema.validate(sheet, official("factsheet"))
    post_plan(client, FIND_PLAN | {"robot": {"factsheet": sheet}})
    bad = copy.deepcopy(sheet)
    bad["protocolFeatures"]["agvActions"][0]["blockingTypes"] = ["HARD", "MAYBE"]
    body = problem_of(client.post("/v1/plans", json=BASE | FIND_PLAN | {
        "robot": {"factsheet": bad}}), 422, "INVALID_FACTSHEET")
    assert body["errors"][0]["field"] == (
        "robot.factsheet.protocolFeatures.agvActions.0.blockingTypes.1")


def test_the_vendored_schemas_are_the_official_ones_and_the_patch_is_only_blocking_types():
    if SHARED.is_dir():
        published = sorted(p.name for p in SHARED.iterdir())
        assert "LICENSE.txt" in published
        for name in published:
            assert (VENDORED / name).read_bytes() == (SHARED / name).read_bytes(), name
    original = (VENDORED / "factsheet.schema").read_text()
    patched = (VENDORED / "factsheet.patched.schema.json").read_text()
    diff = "".join(difflib.unified_diff(original.splitlines(keepends=True),
                                        patched.splitlines(keepends=True),
                                        "factsheet.schema", "factsheet.patched.schema.json"))
    assert diff == (VENDORED / "factsheet.patched.schema.diff").read_text()
    before, after = json.loads(original), json.loads(patched)
    actions = ("properties", "protocolFeatures", "properties", "agvActions", "items",
               "properties", "blockingTypes")
    old, new = before, after
    for key in actions[:-1]:
        old, new = old[key], new[key]
    enum = old["blockingTypes"].pop("enum")
    assert new["blockingTypes"].pop("items") == {"type": "string", "enum": enum}
    assert before == after  # nothing else differs


def test_the_envelope_is_the_footprint(client):
    """A 1.2 m x 0.8 m envelope is planned as that, not as the 0.9 m x 0.7 m length x width."""
    envelope = rectangle(0.6, 0.4)
    footprint, outline = planned_outline(client, {"factsheet": with_envelopes(("base", envelope))})
    assert same_shape(outline, shapely.Polygon([(p["x"], p["y"]) for p in envelope]))
    assert "envelopes2d" in footprint["source"] and "'base'" in footprint["source"]
    _, box = planned_outline(client, {"factsheet": factsheet()})  # without envelopes
    assert same_shape(box, shapely.box(-0.45, -0.35, 0.45, 0.35))


def test_the_envelope_set_is_chosen_or_the_covering_one_or_the_union(client):
    big, small = rectangle(0.6, 0.4), rectangle(0.5, 0.35)
    sheet = with_envelopes(("small", small), ("loaded", big))
    polygon = {k: shapely.Polygon([(p["x"], p["y"]) for p in v])
               for k, v in (("big", big), ("small", small))}
    footprint, outline = planned_outline(client, {"factsheet": sheet})  # covers the other
    assert same_shape(outline, polygon["big"]) and "'loaded'" in footprint["source"]
    footprint, outline = planned_outline(client, {"factsheet": sheet, "envelope_set": "small"})
    assert same_shape(outline, polygon["small"]) and "'small'" in footprint["source"]
    # neither covers the other: a cross, their union, which is not convex
    long, wide = rectangle(0.7, 0.3), rectangle(0.4, 0.5)
    footprint, outline = planned_outline(client, {"factsheet": with_envelopes(
        ("long", long), ("wide", wide))})
    cross = shapely.union_all([shapely.Polygon([(p["x"], p["y"]) for p in v])
                               for v in (long, wide)])
    assert same_shape(outline, cross) and outline.area < outline.convex_hull.area - 0.1
    assert "union" in footprint["source"] and len(footprint["parts"]) > 1


def test_a_non_convex_envelope_is_split_into_convex_parts_not_its_hull(client):
    notch = [(-0.6, -0.4), (0.6, -0.4), (0.6, 0.4), (0.45, 0.4), (0.45, 0.3), (-0.45, 0.3),
             (-0.45, 0.4), (-0.6, 0.4)]  # a U: the body sits in it below the notch
    footprint, outline = planned_outline(client, {"factsheet": with_envelopes(
        ("u", [{"x": x, "y": y} for x, y in notch]))})
    assert same_shape(outline, shapely.Polygon(notch))
    for part in footprint["parts"]:
        hull = shapely.MultiPoint(part["core"]).convex_hull
        assert hull.area > 0 and len(part["core"]) == len(hull.exterior.coords) - 1  # convex
    assert footprint["type"] == "polygon"


@pytest.mark.parametrize(("robot", "field"), [
    ({"factsheet": with_envelopes(("base", rectangle(0.6, 0.4))), "envelope_set": "other"},
     "robot.envelope_set"),
    ({"factsheet": with_envelopes(("base", rectangle(0.2, 0.1)))},  # inside the wheels
     "robot.factsheet.agvGeometry.envelopes2d"),
    ({"factsheet": with_envelopes(("a", rectangle(0.6, 0.4)), ("b", rectangle(0.6, 0.4, 3.0)))},
     "robot.factsheet.agvGeometry.envelopes2d"),  # apart: no one outline
    ({"factsheet": with_envelopes(("bow", [{"x": x, "y": y} for x, y in
                                            ((-1, -1), (1, 1), (1, -1), (-1, 1))]))},
     "robot.factsheet.agvGeometry.envelopes2d.0.polygonPoints"),  # crosses itself
])
def test_an_envelope_that_cannot_be_the_footprint_is_refused_naming_the_field(client, robot,
                                                                               field):
    body = problem_of(client.post("/v1/plans", json=BASE | FIND_PLAN | {"robot": robot}), 422,
                      "INVALID_FACTSHEET")
    assert body["errors"][0]["field"] == field


def test_an_envelope_set_without_a_factsheet_is_refused(client):
    answer = client.post("/v1/plans", json=BASE | FIND_PLAN | {
        "robot": {"envelope_set": "base"}})
    assert answer.status_code == 422, answer.text
    assert answer.json()["errors"][0]["field"] == "robot.envelope_set"


@pytest.mark.parametrize("wheel", [0, 2, 3])
def test_a_wheel_off_the_rectangle_is_named_by_its_index(client, wheel):
    sheet = factsheet()
    sheet["agvGeometry"]["wheelDefinitions"][wheel]["position"]["x"] *= 1.1
    body = problem_of(client.post("/v1/plans", json=BASE | FIND_PLAN | {
        "robot": {"factsheet": sheet}}), 422, "INVALID_FACTSHEET")
    assert body["errors"][0]["field"] == (
        f"robot.factsheet.agvGeometry.wheelDefinitions.{wheel}.position")
    assert f"wheel {wheel}" in body["errors"][0]["message"]
