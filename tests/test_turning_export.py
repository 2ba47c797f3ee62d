"""A motion that turns, exported (issue 22 item 3): the VDA 5050 order and the nav_msgs Path of
optimal with a free heading and of the MPC following it.

The plan is made and exported over HTTP (the app in process, tests/conftest.py `client`;
validate false). Every check is made apart from the writer: the official schema; the schedule
integrated here in closed form (tests/support twist_step), finely; the body as a shapely
polygon at finely sampled headings against the obstacles as shapely polygons.
"""

from __future__ import annotations

import json
import math

import jsonschema
import numpy as np
import pytest
import shapely
from scipy.interpolate import BSpline

from planners.robot import kinematics
from service.contract.plan_request import PlanRequest
from service.formats.motion import schedule_of
from service.formats.vda5050_schema import SCHEMA_DIR
from service.planning import convert
from tests.support.geometry import twist_step, wrapped

ORDER_SCHEMA = json.loads((SCHEMA_DIR / "order.schema").read_text())
TURNING = ("optimal", "mpc")
GOAL_THETA = 0.9
BODY = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.0, "y": 1.5, "theta": GOAL_THETA},
        "obstacles": [{"type": "circle", "center": [1.0, 1.2], "radius": 0.2},
                      {"type": "rectangle", "min": [1.3, -0.6], "max": [2.2, 0.35]}],
        "clearance": 0.05, "validate": False, "controllers": ["optimal", "mpc", "direct"],
        "optimal": {"heading": "free"}, "mpc": {"reference": "optimal"},
        "planner": {"algorithm": "rrtconnect", "seed": 3}}
MAX_TURN = math.radians(15.0)
HEADING_LINEAR = math.radians(0.5)  # off a turn in proportion to arc length, at most
SAMPLE_M = 5e-4  # the independent integration: no point of the body moves more per sample
HEADING_STEP = math.radians(0.2)  # the independent sweep's headings
QUAD_SEGS = 16  # the outline's arcs as chords, this many a quarter circle
NEAR_M = 1e-3
SAMPLE_TURN = 3e-3  # rad: a sample's heading within this of a node's between them


@pytest.fixture(scope="module")
def turning(client):
    """(plan, robot, world, controller -> order, controller -> nav_msgs Path): the exports as
    the routes answer them; the robot and World rebuilt here from the request."""
    request = PlanRequest.model_validate(BODY)
    robot = convert.build_robot(request)
    world = convert.build_world(request, robot)
    answer = client.post("/v1/plans", json=BODY)
    assert answer.status_code == 200, answer.text
    plan = answer.json()
    assert plan["controllers"]["optimal"]["metrics"]["optimal"]["heading"] == "free"
    exports = {}
    for kind, route, query in (("order", "vda5050/order", {}),
                               ("path", "path", {"format": "nav_msgs_path"})):
        for controller in (*TURNING, "direct"):
            got = client.get(f"/v1/plans/{plan['id']}/{route}",
                             params={"controller": controller, **query})
            assert got.status_code == 200, got.text  # a turning motion is exported
            exports[kind, controller] = got.json()
    orders = {c: exports["order", c] for c in (*TURNING, "direct")}
    paths = {c: exports["path", c] for c in (*TURNING, "direct")}
    return plan, robot, world, orders, paths


def poses(plan: dict, controller: str, robot) -> np.ndarray:
    """(K, 3) x, y, theta along the schedule, integrated here in closed form, no point of the
    body moving more than SAMPLE_M between two."""
    sched = schedule_of(plan, controller, 0.0)
    twists = kinematics.forward(robot, sched.speeds)
    x, y, theta = *sched.start, sched.heading
    out = [(x, y, theta)]
    for (vx, vy, wz), step in zip(twists, sched.durations, strict=True):
        travel = (math.hypot(vx, vy) + abs(wz) * robot.outline.reach) * step
        tau = np.linspace(0.0, step, int(np.ceil(travel / SAMPLE_M)) + 1)[1:]
        dx, dy = twist_step(vx, vy, wz, tau)
        c, s = math.cos(theta), math.sin(theta)
        out += zip(x + c * dx - s * dy, y + s * dx + c * dy, theta + wz * tau, strict=True)
        x, y, theta = out[-1]
    return np.array(out)


def node_samples(order: dict, track: np.ndarray) -> np.ndarray:
    """The index of the sample nearest each node, in order along the motion: the nearest of
    the first run of samples within NEAR_M of it."""
    at, index = [], 0
    for node in order["nodes"]:
        p = node["nodePosition"]
        gaps = np.hypot(track[index:, 0] - p["x"], track[index:, 1] - p["y"])
        near = np.flatnonzero(gaps <= NEAR_M)
        assert len(near), f"node {node['nodeId']} is off the motion"
        run = near[:int(np.argmax(np.r_[np.diff(near) > 1, True])) + 1]
        index += int(run[np.argmin(gaps[run])])
        at.append(index)
    return np.array(at)


@pytest.mark.parametrize("controller", TURNING)
def test_a_turning_order_is_valid_and_states_its_headings(turning, controller):
    plan, robot, _, orders, _ = turning
    order = orders[controller]
    jsonschema.validate(order, ORDER_SCHEMA)
    nodes, edges = order["nodes"], order["edges"]
    thetas = [n["nodePosition"]["theta"] for n in nodes]
    assert thetas[0] == pytest.approx(0.0, abs=1e-9)
    assert thetas[-1] == pytest.approx(GOAL_THETA, abs=1e-3)
    rates = np.abs(kinematics.forward(robot, schedule_of(plan, controller, 0.0).speeds)[:, 2])
    turned = 0
    for start, end, edge in zip(thetas[:-1], thetas[1:], edges, strict=True):
        assert edge["orientationType"] == "GLOBAL" and edge["orientation"] == end
        turns = abs(wrapped(end - start)) > 1e-9
        assert edge["rotationAllowed"] is turns
        if turns:
            turned += 1
            assert 0.0 < edge["maxRotationSpeed"] <= rates.max() + 1e-9
        else:
            assert "maxRotationSpeed" not in edge
    assert turned >= 3  # a 0.9 rad turn in edges of at most 15 degrees


@pytest.mark.parametrize("controller", TURNING)
def test_no_edge_turns_more_than_15_degrees(turning, controller):
    plan, robot, _, orders, _ = turning
    order = orders[controller]
    track = poses(plan, controller, robot)
    at = node_samples(order, track)
    assert np.all(np.diff(at) > 0)
    for a, b, node in zip(at[:-1], at[1:], order["nodes"][1:], strict=True):
        assert abs(wrapped(track[b, 2] - node["nodePosition"]["theta"])) <= SAMPLE_TURN
        assert np.ptp(track[a:b + 1, 2]) <= MAX_TURN + 2 * SAMPLE_TURN


@pytest.mark.parametrize("controller", TURNING)
def test_along_each_edge_the_heading_turns_in_proportion_to_arc_length(turning, controller):
    """What a vehicle that knows only the nodes' thetas does on an edge (docs/vda5050.md) is
    what the motion does, to half a degree: an edge over a bend and the straight after it,
    where optimal turns in the bend only, would turn the vehicle along the whole straight."""
    plan, robot, _, orders, _ = turning
    track = poses(plan, controller, robot)
    at = node_samples(orders[controller], track)
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(track[:, :2], axis=0).T))]
    for a, b in zip(at[:-1], at[1:], strict=True):
        if s[b] - s[a] <= 0.0:
            continue
        share = (s[a:b + 1] - s[a]) / (s[b] - s[a])
        linear = track[a, 2] + share * (track[b, 2] - track[a, 2])
        assert np.max(np.abs(track[a:b + 1, 2] - linear)) <= HEADING_LINEAR + 2 * SAMPLE_TURN


def corridor_points(curve: dict, left: float, right: float) -> np.ndarray:
    """(K, 2) points of the band beside a NURBS trajectory (weights 1): along the curve, offset
    along its normal at shares of each side's width, both edges of the band included."""
    control = np.array([[p["x"], p["y"]] for p in curve["controlPoints"]])
    spline = BSpline(np.array(curve["knotVector"]), control, curve["degree"])
    u = np.linspace(0.0, 1.0, 81)
    along = spline(u)
    tangent = spline.derivative()(u)
    if curve["degree"] == 1:  # a polyline: each sample on a leg, the normal of that leg
        tangent = np.gradient(along, axis=0)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offsets = np.r_[np.linspace(-right, 0.0, 4), np.linspace(0.0, left, 4)[1:]]
    return (along[:, None, :] + offsets[None, :, None] * normal[:, None, :]).reshape(-1, 2)


def least_distance(robot, points: np.ndarray, headings: np.ndarray, world) -> float:
    """The least shapely distance from the body at every point and heading to the obstacles:
    to the polygons, and to each disc's centre less its radius (exact for a disc)."""
    walls = shapely.union_all(world.polygons)
    outline = np.asarray(robot.outline.shape(quad_segs=QUAD_SEGS).exterior.coords)
    least = math.inf
    for theta in headings:
        c, s = math.cos(theta), math.sin(theta)
        ring = outline @ np.array([[c, s], [-s, c]])
        bodies = shapely.polygons(ring[None, :, :] + points[:, None, :])
        least = min(least, float(np.min(shapely.distance(bodies, walls))))
        for x, y, r in world.circles:
            least = min(least, float(np.min(shapely.distance(bodies, shapely.Point(x, y)))) - r)
    return least


@pytest.mark.parametrize("controller", TURNING)
def test_the_body_at_every_heading_of_an_edge_keeps_the_clearance_in_its_corridor(
        turning, controller):
    """At finely sampled headings between each turning edge's end thetas, the body anywhere in
    the corridor, and anywhere within allowedDeviationXY of its end nodes, keeps C."""
    _, robot, world, orders, _ = turning
    order = orders[controller]
    # The outline's polygon lies inside the arcs it stands for, by at most their chords' sagitta.
    radius = max(p.radius for p in robot.outline.parts)
    tolerance = radius * (1 - math.cos(math.pi / (4 * QUAD_SEGS))) + 1e-6
    checked = 0
    for i, edge in enumerate(order["edges"]):
        if not edge["rotationAllowed"] or "corridor" not in edge:
            continue
        start, end = (order["nodes"][k]["nodePosition"] for k in (i, i + 1))
        turn = wrapped(end["theta"] - start["theta"])
        headings = start["theta"] + turn * np.linspace(
            0.0, 1.0, int(np.ceil(abs(turn) / HEADING_STEP)) + 1)
        band = corridor_points(edge["trajectory"], edge["corridor"]["leftWidth"],
                               edge["corridor"]["rightWidth"])
        ring = np.stack([np.cos(np.linspace(0, 2 * math.pi, 16, endpoint=False)),
                         np.sin(np.linspace(0, 2 * math.pi, 16, endpoint=False))], axis=1)
        near = np.vstack([np.array([p["x"], p["y"]]) + p["allowedDeviationXY"] * ring
                          for p in (start, end)])
        assert least_distance(robot, np.vstack([band, near]), headings, world) \
            >= world.clearance - tolerance
        checked += 1
    assert checked >= 3


def test_a_held_order_is_unchanged_by_the_turning_rules(turning):
    _, _, _, orders, _ = turning
    order = orders["direct"]
    assert {n["nodePosition"]["theta"] for n in order["nodes"]} == {0.0}
    assert all(e["rotationAllowed"] is False and "maxRotationSpeed" not in e
               for e in order["edges"])


@pytest.mark.parametrize("controller", TURNING)
def test_nav_msgs_poses_carry_the_motions_heading(turning, controller):
    plan, robot, _, _, paths = turning
    path = paths[controller]
    track = poses(plan, controller, robot)
    yaws = []
    for pose in path["poses"]:
        p, q = pose["pose"]["position"], pose["pose"]["orientation"]
        assert q["x"] == q["y"] == 0.0 and q["w"] >= 0.0
        assert q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0)
        yaw = 2 * math.atan2(q["z"], q["w"])
        k = int(np.argmin(np.hypot(track[:, 0] - p["x"], track[:, 1] - p["y"])))
        assert abs(wrapped(yaw - track[k, 2])) <= 2e-3  # the nearest sample's heading
        yaws.append(yaw)
    assert yaws[0] == pytest.approx(0.0, abs=1e-9)
    assert yaws[-1] == pytest.approx(GOAL_THETA, abs=1e-3)
    assert np.max(np.abs(np.diff(np.unwrap(yaws)))) <= math.radians(1.0) + 1e-9
