"""The simulated vehicle drives a turning order (issue 22 item 3), over a real Mosquitto.

The order is the exporter's for optimal with a free heading turning 0.9 rad to its goal among
obstacles that the vehicle simulates (its map file): the vehicle accepts the changing thetas,
turns along the edges as it drives (closed loop, the MPC on the MuJoCo pose) and finishes at
the goal pose within the validation's tolerances. Every message is checked against the
official schemas as published. Refusals of what it cannot do are checked without a broker.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.vehicle import drive
from service.contract.plan_request import PlanRequest
from service.formats.vda5050 import order_from_plan
from service.formats.vda5050_mqtt import Headers
from service.planning import convert, pipeline
from service.vehicle import orders
from service.vehicle.drive import PERIOD_S
from service.vehicle.orders import Rejected
from tests.support.geometry import wrapped
from tests.test_vehicle import (  # noqa: F401 (master and vehicles are fixtures)
    FAST,
    assert_all_valid,
    assert_finished_at_goal,
    finished,
    master,
    online,
    straight,
    vehicles,
)

GOAL_THETA = 0.9
BODY = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.0, "y": 1.5, "theta": GOAL_THETA},
        "obstacles": [{"type": "circle", "center": [1.0, 1.2], "radius": 0.2},
                      {"type": "rectangle", "min": [1.3, -0.6], "max": [2.2, 0.35]}],
        "clearance": 0.05, "validate": False, "controllers": ["optimal"],
        "optimal": {"heading": "free"}, "planner": {"algorithm": "rrtconnect", "seed": 3}}
HEADERS = Headers("acme", "v0")


@pytest.fixture(scope="module")
def turning_order():
    request = PlanRequest.model_validate(BODY)
    robot = convert.build_robot(request)
    world = convert.build_world(request, robot)
    order = order_from_plan(pipeline.run(request), "optimal", robot=robot, world=world,
                            manufacturer="acme", serial_number="vt", order_id="turn")
    return {k: order[k] for k in ("orderId", "orderUpdateId", "nodes", "edges")}


def test_a_turning_order_is_driven(master, vehicles, tmp_path, turning_order):  # noqa: F811
    walls = tmp_path / "map.json"
    walls.write_text(json.dumps({"format": "obstacles", "obstacles": BODY["obstacles"]}))
    vehicles("vt", *FAST, "--map-file", str(walls))
    online(master, "vt")
    assert sum(e["rotationAllowed"] for e in turning_order["edges"]) >= 3
    master.send("vt", "order", turning_order)
    accepted = master.state("vt", lambda s: s["orderId"] == "turn")
    assert accepted["errors"] == []
    last = master.state("vt", lambda s: s["orderId"] == "turn" and finished(s), timeout=240)
    assert_finished_at_goal(last, turning_order)
    assert abs(wrapped(last["agvPosition"]["theta"] - GOAL_THETA)) <= math.radians(1.0)
    # It turned as it drove: the headings it showed rise from the start's to the goal's.
    shown = np.unwrap([v["agvPosition"]["theta"] for v in master.of("vt", "visualization")])
    assert np.min(shown) >= -math.radians(1.0) and np.max(shown) <= GOAL_THETA + math.radians(1)
    assert np.any((shown > 0.2) & (shown < GOAL_THETA - 0.2))
    assert_all_valid(master)


def test_a_turn_onto_the_goal_heading_is_finished_without_standing_to_correct_it():
    """The order that ends turning by 8 degrees in its last 4 cm: the vehicle lands on the
    goal heading as its reference ends. With the MPC's default heading weight it overshot by
    0.47 degrees and stood 0.2 s correcting it (service/vehicle/drive.py SETTINGS)."""
    body = BODY | {"goal": BODY["goal"] | {"theta": -0.6}}
    request = PlanRequest.model_validate(body)
    robot = convert.build_robot(request)
    order = order_from_plan(pipeline.run(request), "optimal", robot=robot,
                            world=convert.build_world(request, robot), order_id="turn")
    took, reference, state, _ = drive(order, request)
    assert state["errors"] == [] and state["nodeStates"] == []
    goal = order["nodes"][-1]["nodePosition"]
    assert abs(wrapped(state["agvPosition"]["theta"] - goal["theta"])) <= math.radians(1.0)
    assert took <= reference + 3 * PERIOD_S


def accepted(order: dict, pose=(0.0, 0.0, 0.0)) -> orders.Current:
    return orders.receive(None, HEADERS.stamp("order", order), np.array(pose), "map")


def test_the_chain_turns_from_node_to_node_as_the_order_says(turning_order):
    current = accepted(turning_order)
    thetas = [n["nodePosition"]["theta"] for n in turning_order["nodes"]]
    assert [e.theta for e in current.released_edges] == thetas[1:]
    assert current.reached().heading == thetas[1]


@pytest.mark.parametrize("case", ["rotation not allowed", "disagrees", "first node turned"])
def test_a_turn_it_cannot_make_is_an_order_error(case):
    order = straight("o", [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)])
    node, edge = order["nodes"][1]["nodePosition"], order["edges"][0]
    if case == "rotation not allowed":  # it would have to turn on the node
        node["theta"] = edge["orientation"] = 0.5
    elif case == "disagrees":  # the edge's orientation is not its end node's theta
        node["theta"], edge["orientation"], edge["rotationAllowed"] = 0.5, 0.2, True
    else:
        order["nodes"][0]["nodePosition"]["theta"] = 0.5
    with pytest.raises(Rejected) as refused:
        accepted(order)
    assert refused.value.error["errorType"] == "orderError"
    node["theta"] = edge["orientation"] = 0.5
    edge["rotationAllowed"] = True
    order["nodes"][0]["nodePosition"]["theta"] = 0.0
    order["nodes"][2]["nodePosition"]["theta"] = order["edges"][1]["orientation"] = 0.5
    assert [e.theta for e in accepted(order).released_edges] == [0.5, 0.5]  # this one it takes
