"""Stored plans exported over HTTP: VDA 5050 2.1 orders, nav_msgs paths and trajectories, and
robots given as VDA 5050 factsheets (issue 13, items 1, 2 and 5).

Plans are made by a real POST /v1/plans through the ASGI app (its worker pool, its SQLite
store) and read back through the export routes. Every check is made apart from the writers:
the official schema from ../shared, the World rebuilt here from the request, the schedule
integrated here, the NURBS evaluated by scipy.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.interpolate import BSpline

from planners.control.base import rollout
from planners.geometry.world import CLEAR_TOLERANCE
from service.app import create_app
from service.contract.plan_request import PlanRequest
from service.fleet import keys as auth
from service.fleet.settings import FleetSettings
from service.formats.motion import schedule_of
from service.planning import convert
from tests.support.geometry import without_straight_runs, wrapped

SHARED = Path("/work/shared/vda5050/2.1.0")
VENDORED = Path(__file__).resolve().parents[1] / "service/formats/vda5050_2_1_0"
SCHEMAS = SHARED if SHARED.is_dir() else VENDORED  # the official copy when it is there
ORDER_SCHEMA = json.loads((SCHEMAS / "order.schema").read_text())
CONTROLLERS = ("decomposition", "direct", "mpc", "optimal")
BASE = {"validate": False, "controllers": list(CONTROLLERS),
        "planner": {"algorithm": "rrtconnect", "seed": 5}}
WORLDS = {
    "case study": {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
                   "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
                   "clearance": 0.25},
    "taut": {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
             "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
             "clearance": 0.25, "execution_margin": 0.0, "planner": {"algorithm": "auto"}},
    "gap, turned": {"start": {"x": 0.0, "y": 0.0, "theta": 0.4}, "goal": {"x": 3.0, "y": 0.3},
                    "obstacles": [{"type": "rectangle", "min": [1.2, -2.0], "max": [1.6, -0.1]},
                                  {"type": "rectangle", "min": [1.2, 0.75], "max": [1.6, 2.0]}],
                    "bounds": {"min": [-1.0, -1.5], "max": [4.0, 1.5]}, "clearance": 0.05},
    "polygons, past pi": {
        "start": {"x": 0.0, "y": 0.0, "theta": 3.6}, "goal": {"x": 2.5, "y": 1.0},
        "obstacles": [{"type": "polygon", "points": [[0.8, -0.5], [1.4, 0.2], [0.9, 0.9]]},
                      {"type": "circle", "center": [2.0, 0.2], "radius": 0.15}],
        "robot": {"footprint_radius": 0.1}, "clearance": 0.1},
}


def post_plan(client, body: dict) -> dict:
    answer = client.post("/v1/plans", json=BASE | body)
    assert answer.status_code == 200, answer.text
    return answer.json()


@pytest.fixture(scope="module")
def planned(client):
    """name -> (plan, request, robot, world): the world rebuilt here from the request."""
    out = {}
    for name, body in WORLDS.items():
        request = PlanRequest.model_validate(BASE | body)
        robot = convert.build_robot(request)
        out[name] = (post_plan(client, body), request, robot,
                     convert.build_world(request, robot))
    return out


def order_of(client, plan_id: str, **query) -> dict:
    answer = client.get(f"/v1/plans/{plan_id}/vda5050/order", params=query)
    assert answer.status_code == 200, answer.text
    return answer.json()


def curve_points(curve: dict, count: int = 400) -> np.ndarray:
    control = np.array([[p["x"], p["y"]] for p in curve["controlPoints"]])
    assert all(p["weight"] == 1.0 for p in curve["controlPoints"])
    return BSpline(np.array(curve["knotVector"]), control, curve["degree"])(
        np.linspace(0.0, 1.0, count))


def offset(points: np.ndarray, width: float, side: float) -> np.ndarray:
    """The polyline moved `width` along its left (+1) or right (-1) normal, point by point."""
    tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return points + side * width * np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def inside(world, points: np.ndarray) -> bool:
    """In the bounds, to 1 um (a curve's band is made of its sampled pieces)."""
    return bool(np.all(points >= np.asarray(world.bounds_min) - 1e-6)
                and np.all(points <= np.asarray(world.bounds_max) + 1e-6))


# --- VDA 5050 orders ----------------------------------------------------------------------

@pytest.mark.parametrize("world_name", WORLDS)
@pytest.mark.parametrize("controller", [*CONTROLLERS, "path"])
def test_every_exported_order_is_a_valid_vda5050_order(client, planned, world_name, controller):
    plan, request, robot, world = planned[world_name]
    order = order_of(client, plan["id"], controller=controller, map_id="hall-2",
                     manufacturer="acme", serial_number="agv-7", order_update_id=3)
    jsonschema.validate(order, ORDER_SCHEMA, format_checker=jsonschema.FormatChecker())
    assert (order["manufacturer"], order["serialNumber"], order["orderUpdateId"],
            order["orderId"], order["version"]) == ("acme", "agv-7", 3, plan["id"], "2.1.0")
    nodes, edges = order["nodes"], order["edges"]
    assert len(edges) == len(nodes) - 1 >= 1
    assert [n["sequenceId"] for n in nodes] == [2 * i for i in range(len(nodes))]
    assert [e["sequenceId"] for e in edges] == [2 * i + 1 for i in range(len(edges))]
    theta = wrapped(request.start.theta)
    start, goal = (request.start.x, request.start.y), (request.goal.x, request.goal.y)
    first, last = (nodes[i]["nodePosition"] for i in (0, -1))
    assert (first["x"], first["y"]) == pytest.approx(start, abs=1e-9)
    assert (last["x"], last["y"]) == pytest.approx(goal, abs=0.02)  # where the motion stops
    for node in nodes:
        position = node["nodePosition"]
        assert -math.pi <= position["theta"] <= math.pi
        assert position["theta"] == pytest.approx(theta, abs=1e-12)
        assert position["mapId"] == "hall-2" and position["allowedDeviationXY"] > 0.0
    for i, edge in enumerate(edges):
        assert (edge["startNodeId"], edge["endNodeId"]) == (nodes[i]["nodeId"],
                                                            nodes[i + 1]["nodeId"])
        assert edge["orientationType"] == "GLOBAL" and edge["rotationAllowed"] is False
        assert edge["orientation"] == pytest.approx(theta, abs=1e-12)
        ends = [(p["x"], p["y"]) for p in (edge["trajectory"]["controlPoints"][0],
                                           edge["trajectory"]["controlPoints"][-1])]
        assert ends == [(n["nodePosition"]["x"], n["nodePosition"]["y"])
                        for n in (nodes[i], nodes[i + 1])]
        if controller in ("decomposition", "direct", "path"):  # straight moves, exactly
            assert edge["trajectory"]["degree"] == 1
            assert edge["trajectory"]["knotVector"] == [0.0, 0.0, 1.0, 1.0]
        if controller == "path":
            assert "maxSpeed" not in edge
        else:
            assert 0.0 < edge["maxSpeed"] <= robot.max_speed * (1 + 1e-9)


@pytest.mark.parametrize("world_name", WORLDS)
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_corridors_are_free_space_beside_the_motion(client, planned, world_name, controller):
    """Every offset of the trajectory within the stated width keeps the clearance and the
    bounds; a straight edge's corridor 2 mm wider would not."""
    plan, request, robot, world = planned[world_name]
    limit = world.clearance - CLEAR_TOLERANCE
    for edge in order_of(client, plan["id"], controller=controller)["edges"]:
        track = curve_points(edge["trajectory"])
        straight = edge["trajectory"]["degree"] == 1 and len(
            edge["trajectory"]["controlPoints"]) == 2
        if "corridor" not in edge:  # MPC cut a corner, or a side has under 1 mm of room
            assert edge["edgeDescription"].startswith("no corridor")  # (issue 23: its tests
            continue  # are tests/test_vda5050_documents.py)
        for side, key in ((+1.0, "leftWidth"), (-1.0, "rightWidth")):
            width = edge["corridor"][key]
            assert width >= 0.0
            for w in np.linspace(0.0, width, 5):
                moved = offset(track, w, side)
                assert world.segments_clearance(moved[:-1], moved[1:]).min() >= limit
                assert inside(world, moved)
            if straight:
                wider = offset(track, width + 2e-3, side)
                assert (world.segments_clearance(wider[:-1], wider[1:]).min() < limit
                        or not inside(world, wider)), (key, width)


def test_a_taut_path_has_no_corridor_on_its_obstacle_side(client, planned):
    """No room on the obstacle side: no corridor, its description naming that side only (the
    other side is open)."""
    plan, request, robot, world = planned["taut"]
    assert plan["path"]["min_clearance"] == pytest.approx(request.clearance, abs=1e-6)
    edges = order_of(client, plan["id"], controller="path")["edges"]
    notes = [e["edgeDescription"] for e in edges if "corridor" not in e]
    assert notes and all(("left" in note) != ("right" in note) for note in notes)


@pytest.mark.parametrize("controller", ["mpc", "optimal"])
def test_curved_motion_is_a_fitted_nurbs_on_the_schedules_own_track(client, planned,
                                                                    controller):
    plan, request, robot, world = planned["gap, turned"]
    order = order_of(client, plan["id"], controller=controller)
    motion = rollout(schedule_of(plan, controller, request.start.theta), robot).positions
    curve = np.vstack([curve_points(e["trajectory"], 2000) for e in order["edges"]])
    # both ways: the curve near the motion's corners and the motion's corners near the curve
    gaps = np.linalg.norm(curve[:, None] - motion[None], axis=2)
    along = np.linspace(0, 1, 50)[:, None, None]
    dense = (motion[:-1] + along * (motion[1:] - motion[:-1])).reshape(-1, 2)
    assert np.min(np.linalg.norm(curve[:, None] - dense[None], axis=2), axis=1).max() <= 1.05e-3
    assert np.min(gaps, axis=0).max() <= 1.05e-3
    assert sum(len(e["trajectory"]["controlPoints"]) for e in order["edges"]) < len(motion)


def test_order_ids_are_stable_across_identical_plans(client, planned):
    first = planned["gap, turned"][0]
    again = post_plan(client, WORLDS["gap, turned"])
    assert again["id"] != first["id"]
    for controller in (*CONTROLLERS, "path"):
        one, two = (order_of(client, p["id"], controller=controller, order_id="job-42")
                    for p in (first, again))
        assert one.pop("timestamp") and two.pop("timestamp")
        assert one == two
        assert [n["nodeId"] for n in one["nodes"]] == [
            f"job-42-n{i}" for i in range(len(one["nodes"]))]
        assert [e["edgeId"] for e in one["edges"]] == [
            f"job-42-e{i}" for i in range(len(one["edges"]))]


def problem_of(answer, status: int, code: str) -> dict:
    assert answer.status_code == status, answer.text
    assert answer.headers["content-type"].startswith("application/problem+json")
    body = answer.json()
    assert body["code"] == code
    return body


def test_unknown_plans_and_controllers_are_problems(client, planned):
    plan = planned["case study"][0]
    without = post_plan(client, WORLDS["case study"] | {"controllers": ["direct"]})
    for route in ("vda5050/order", "path"):
        body = problem_of(client.get(f"/v1/plans/{without['id']}/{route}",
                                     params={"controller": "mpc"}), 404, "UNKNOWN_CONTROLLER")
        assert body["errors"][0]["field"] == "controller"
        body = problem_of(client.get(f"/v1/plans/{plan['id']}/{route}",
                                     params={"controller": "pid"}), 422, "INVALID_REQUEST")
        assert body["errors"][0]["field"].endswith("controller")
        problem_of(client.get(f"/v1/plans/no-such-plan/{route}"), 404, "NOT_FOUND")


@pytest.mark.parametrize(("name", "value"), [("manufacturer", "a/b"),
                                             ("serial_number", "agv+7"),
                                             ("serial_number", "#1")])
def test_an_order_for_a_name_no_topic_level_holds_is_refused(client, planned, name, value):
    """Session 37's outsider probe: manufacturer=a/b was written into the order, a name
    docs/vehicle.md forbids and no vehicle's topic can carry; now 422 naming the parameter."""
    plan = planned["case study"][0]
    body = problem_of(client.get(f"/v1/plans/{plan['id']}/vda5050/order",
                                 params={name: value}), 422, "INVALID_REQUEST")
    assert [e["field"] for e in body["errors"]] == [f"query.{name}"]


def test_exports_are_read_with_the_key_that_made_the_plan(tmp_path):
    keys = tmp_path / "keys.txt"
    mine, theirs = (auth.add_key(keys, name, 4, 600) for name in ("mine", "theirs"))
    app = create_app(workers=1, queue_size=4, fleet_settings=FleetSettings(
        data_dir=str(tmp_path / "data"), api_keys_file=str(keys)))
    with TestClient(app) as http:
        def as_key(key):
            return {"Authorization": f"Bearer {key}"}

        answer = http.post("/v1/plans", json=BASE | WORLDS["case study"] | {
            "controllers": ["direct"]}, headers=as_key(mine))
        assert answer.status_code == 200, answer.text
        plan_id = answer.json()["id"]
        for route in ("vda5050/order", "path"):
            url, query = f"/v1/plans/{plan_id}/{route}", {"controller": "direct"}
            assert http.get(url, params=query, headers=as_key(mine)).status_code == 200
            problem_of(http.get(url, params=query, headers=as_key(theirs)), 404, "NOT_FOUND")
            problem_of(http.get(url, params=query), 401, "UNAUTHORIZED")


# --- nav_msgs paths and trajectories ------------------------------------------------------

def path_of(client, plan_id: str, **query) -> dict:
    answer = client.get(f"/v1/plans/{plan_id}/path", params=query)
    assert answer.status_code == 200, answer.text
    return answer.json()


@pytest.mark.parametrize("controller", ["decomposition", "direct", "path"])
def test_nav_msgs_path_is_the_staircase_or_the_polyline(client, planned, controller):
    plan, request, robot, world = planned["polygons, past pi"]
    path = path_of(client, plan["id"], controller=controller, format="nav_msgs_path")
    assert path["header"]["frame_id"] == "map"
    xy = np.array([[p["pose"]["position"]["x"], p["pose"]["position"]["y"]]
                   for p in path["poses"]])
    source = plan["controllers"]["decomposition"] if controller == "decomposition" else plan[
        "path"]
    np.testing.assert_allclose(xy, without_straight_runs(np.array(source["waypoints"])),
                               atol=2e-6)
    for pose in path["poses"]:
        assert pose["header"]["frame_id"] == "map" and pose["pose"]["position"]["z"] == 0.0
        q = pose["pose"]["orientation"]
        assert (q["x"], q["y"]) == (0.0, 0.0) and q["w"] >= 0.0
        assert math.hypot(q["z"], q["w"]) == pytest.approx(1.0, abs=1e-12)
        assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(wrapped(request.start.theta))


@pytest.mark.parametrize(("controller", "rate"), [("decomposition", 20.0), ("mpc", 7.5),
                                                  ("optimal", 50.0)])
def test_trajectory_is_sampled_at_the_rate(client, planned, controller, rate):
    plan, request, robot, world = planned["gap, turned"]
    samples = path_of(client, plan["id"], controller=controller, format="trajectory",
                      rate_hz=rate)
    assert samples["header"]["frame_id"] == "map"
    points = samples["points"]
    duration = plan["controllers"][controller]["metrics"]["duration_s"]
    assert len(points) in (math.floor(duration * rate) + 1, math.floor(duration * rate) + 2)
    times = np.array([p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"]
                      for p in points])
    np.testing.assert_allclose(times[: math.floor(duration * rate) + 1],
                               np.arange(math.floor(duration * rate) + 1) / rate, atol=1e-9)
    assert times[-1] == pytest.approx(duration, abs=1e-9)
    assert set(points[0]) == {"time_from_start", "pose", "velocity", "acceleration"}
    assert set(points[0]["velocity"]) == set(points[0]["acceleration"]) == {"linear", "angular"}
    end = plan["controllers"][controller]["metrics"]["end_point"]
    last = points[-1]["pose"]["position"]
    assert (last["x"], last["y"]) == pytest.approx(end, abs=1e-9)
    speeds = [math.hypot(p["velocity"]["linear"]["x"], p["velocity"]["linear"]["y"])
              for p in points]
    assert max(speeds) <= robot.max_speed * (1 + 1e-9) and speeds[-1] == 0.0
    assert all(p["velocity"]["angular"]["z"] == pytest.approx(0.0, abs=1e-9) for p in points)


def test_trajectory_rates_and_lengths_are_limited(client, planned):
    plan = planned["case study"][0]
    for rate in ("0", "-1", "5000", "nan", "fast"):
        body = problem_of(client.get(f"/v1/plans/{plan['id']}/path", params={
            "format": "trajectory", "controller": "direct", "rate_hz": rate}),
            422, "INVALID_REQUEST")
        assert body["errors"][0]["field"].endswith("rate_hz")
    problem_of(client.get(f"/v1/plans/{plan['id']}/path", params={
        "format": "trajectory", "controller": "path"}), 422, "NO_SCHEDULE")
    long = post_plan(client, {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 30.0, "y": 0.0},
                              "controllers": ["direct"]})
    duration = long["controllers"]["direct"]["metrics"]["duration_s"]
    assert duration * 1000.0 > 20_000  # more samples at 1 kHz than a trajectory may hold
    body = problem_of(client.get(f"/v1/plans/{long['id']}/path", params={
        "format": "trajectory", "controller": "direct", "rate_hz": 1000}),
        422, "TRAJECTORY_TOO_LONG")
    assert body["errors"][0]["field"] == "rate_hz"
    assert len(path_of(client, long["id"], format="trajectory", controller="direct",
                       rate_hz=100)["points"]) == math.floor(duration * 100) + 2


# --- robots from VDA 5050 factsheets ------------------------------------------------------

EXPLICIT = {"wheel_radius": 0.0762, "half_length": 0.3, "half_width": 0.22,
            "max_wheel_speed": 20.0, "max_wheel_accel": 40.0,
            "footprint": {"type": "polygon", "points": [[-0.45, -0.35], [0.45, -0.35],
                                                        [0.45, 0.35], [-0.45, 0.35]],
                          "source": "factsheet.physicalParameters length x width"}}


def factsheet(**changes) -> dict:
    """A 2.1 factsheet written by hand for EXPLICIT: 6-inch mecanum wheels at (+-0.3, +-0.22),
    1.524 m/s = 20 rad/s x 0.0762 m, 3.048 m/s^2 = 40 rad/s^2 x 0.0762 m (braking harder),
    a 0.9 m x 0.7 m outline."""
    wheels = [{"type": "MECANUM", "isActiveDriven": True, "isActiveSteered": False,
               "position": {"x": x, "y": y, "theta": 0.0}, "diameter": 0.1524, "width": 0.05}
              for x in (0.3, -0.3) for y in (0.22, -0.22)]
    sheet = {
        "headerId": 1, "version": "2.1.0", "manufacturer": "acme", "serialNumber": "agv-7",
        "typeSpecification": {"seriesName": "omni-600", "agvKinematic": "OMNI",
                              "agvClass": "CARRIER", "maxLoadMass": 300.0,
                              "localizationTypes": ["NATURAL"],
                              "navigationTypes": ["AUTONOMOUS"]},
        "physicalParameters": {"speedMin": 0.0, "speedMax": 1.524, "accelerationMax": 3.048,
                               "decelerationMax": 4.0, "heightMax": 0.4, "width": 0.7,
                               "length": 0.9},
        "protocolLimits": {"maxStringLens": {}, "maxArrayLens": {},
                           "timing": {"minOrderInterval": 0.5, "minStateInterval": 0.5}},
        "protocolFeatures": {"optionalParameters": [], "agvActions": []},
        "agvGeometry": {"wheelDefinitions": wheels}, "loadSpecification": {}}
    for path, value in changes.items():
        *parents, key = path.split(".")
        target = sheet
        for part in parents:
            target = target[int(part)] if part.isdigit() else target[part]
        if value is None:
            del target[key]
        else:
            target[key] = value
    return sheet


def test_a_factsheet_gives_the_robot_it_describes(client):
    body = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.0, "y": 0.6}, "clearance": 0.1,
            "obstacles": [{"type": "circle", "center": [1.0, 0.3], "radius": 0.1}],
            "controllers": ["decomposition", "direct", "mpc"]}
    explicit, from_sheet = (PlanRequest.model_validate(BASE | body | {"robot": robot})
                            for robot in (EXPLICIT, {"factsheet": factsheet()}))
    assert convert.build_robot(from_sheet) == convert.build_robot(explicit)
    answers = [post_plan(client, body | {"robot": robot})
               for robot in (EXPLICIT, {"factsheet": factsheet()})]

    def comparable(plan: dict) -> dict:
        plan = json.loads(json.dumps(plan))
        plan.pop("id")
        plan["path"].pop("planning_time_s")
        for result in plan["controllers"].values():  # timings of this machine, not results
            result["metrics"].pop("compute_time_s")
            result["metrics"].pop("solve_time_ms", None)
        return plan

    assert comparable(answers[0]) == comparable(answers[1])
    order = order_of(client, answers[1]["id"], controller="direct")  # the stored request too
    jsonschema.validate(order, ORDER_SCHEMA)


@pytest.mark.parametrize(("changes", "code", "field"), [
    ({"typeSpecification.agvKinematic": "DIFF"}, "UNSUPPORTED_KINEMATICS",
     "robot.factsheet.typeSpecification.agvKinematic"),
    ({"agvGeometry.wheelDefinitions.2.type": "CASTER"}, "UNSUPPORTED_KINEMATICS",
     "robot.factsheet.agvGeometry.wheelDefinitions"),
    ({"physicalParameters.speedMax": None}, "INVALID_FACTSHEET",
     "robot.factsheet.physicalParameters.speedMax"),
    ({"physicalParameters.speedMax": 30.0}, "INVALID_FACTSHEET",  # 394 rad/s: over 200
     "robot.factsheet.physicalParameters.speedMax"),
    ({"physicalParameters.decelerationMax": 0.001}, "INVALID_FACTSHEET",  # under 0.1 rad/s^2
     "robot.factsheet.physicalParameters.decelerationMax"),
    ({"physicalParameters.width": 0.2}, "INVALID_FACTSHEET",
     "robot.factsheet.physicalParameters.width"),
    ({"agvGeometry.wheelDefinitions": None}, "INVALID_FACTSHEET",
     "robot.factsheet.agvGeometry.wheelDefinitions"),
    ({"agvGeometry.wheelDefinitions.1.diameter": 0.2}, "INVALID_FACTSHEET",
     "robot.factsheet.agvGeometry.wheelDefinitions.diameter"),
    ({"version": 2}, "INVALID_FACTSHEET", "robot.factsheet.version"),
    ({"typeSpecification": None}, "INVALID_FACTSHEET", "robot.factsheet.typeSpecification"),
])
def test_a_factsheet_that_cannot_give_the_robot_is_refused_naming_the_field(client, changes,
                                                                           code, field):
    answer = client.post("/v1/plans", json=BASE | WORLDS["case study"] | {
        "robot": {"factsheet": factsheet(**changes)}})
    body = problem_of(answer, 422, code)
    assert body["errors"][0]["field"] == field


def test_a_factsheet_stands_alone(client):
    body = problem_of(client.post("/v1/plans", json=BASE | WORLDS["case study"] | {
        "robot": {"factsheet": factsheet(), "wheel_radius": 0.05}}), 422, "INVALID_FACTSHEET")
    assert body["errors"][0]["field"] == "robot.wheel_radius"
    body = problem_of(client.post("/v1/plans", json=BASE | WORLDS["case study"] | {
        "robot": {"factsheet": [1, 2]}}), 422, "INVALID_FACTSHEET")
    assert body["errors"][0]["field"] == "robot.factsheet"


def test_wheels_out_of_the_robots_range_are_named_as_wheels(client):
    sheet = factsheet()
    for wheel in sheet["agvGeometry"]["wheelDefinitions"]:  # a 12 m wheelbase: over 5 m half
        wheel["position"]["x"] *= 20.0
    body = problem_of(client.post("/v1/plans", json=BASE | WORLDS["case study"] | {
        "robot": {"factsheet": sheet}}), 422, "INVALID_FACTSHEET")
    assert body["errors"][0]["field"] == "robot.factsheet.agvGeometry.wheelDefinitions.position"
    assert "half_length" in body["errors"][0]["message"]
