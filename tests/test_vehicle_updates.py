"""An order driven through master control's base/horizon updates (service/fleet/dispatch.py:
the base released 3 nodes ahead, extended as nodes are reached), in process: the vehicle
(service/vehicle) is stepped period by period on real MuJoCo, never connected, and each update
reaches it some control periods after the state that triggered it.

A `decomposition` order with nodes at its waypoints has short edges and right-angled corners
with node margins of about 2 cm. An update used to restart the closed loop (a fresh MPC
bounding its first acceleration from the lagged measured velocity) and the reference (a chain
restarted at the last reached node, a corner just reached straightened into its first point):
the vehicle left a node's margin with a FATAL nodeDeviationError, depending on the latency."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from service.contract.plan_request import PlanRequest
from service.fleet.dispatch import advance, first_base, update_message
from service.fleet.store import Dispatch
from service.formats.vda5050 import order_from_plan
from service.formats.vda5050_mqtt import Broker, Headers
from service.planning import convert, pipeline
from service.vehicle.agent import Identity, Vehicle
from service.vehicle.drive import GOAL_M, PERIOD_S

AHEAD = 3  # master control's default base_ahead
LIMIT_S = 40.0  # simulated
# Around a circle: ten nodes, the corners of its jogs 2-3 cm apart, margins of 2.0-2.7 cm;
# the path goes below the circle for a goal at y 0, above it for one at y 0.02.
AROUND = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 0.0},
          "obstacles": [{"type": "circle", "center": [2.0, 0.0], "radius": 0.3},
                        {"type": "rectangle", "min": [3.5, 1.5], "max": [4.5, 2.5]}],
          "controllers": ["decomposition"], "validate": False}
GOALS = {"below": 0.0, "above": 0.02}
LATENCIES = range(12)  # periods; on main, below: 0, 1, 3 and 11 failed; above: 0, 1, 3, 5, 11
# The last of them (above, 10: corridorError, 32 mm right of edge e7 where it allows 24): the
# update that extends the base past n7 arrives as the body, still moving down at 0.14 m/s,
# finishes the corner where the old base ended; the new reference accelerates along x at the
# MPC's acceleration share from there, and the MPC, weighing a lag along the path as much as
# an offset across it, spent every wheel on catching up (service/vehicle/drive.py SETTINGS).
CORRIDOR_KEPT_M = 0.005  # of every corridor side (before: above, 10 left e7's; below, 10 came
# 3.6 mm past its side, inside the slack the vehicle allows)


@pytest.fixture(scope="module")
def planned():
    found = {}

    def plan(name: str):
        if name not in found:
            request = PlanRequest.model_validate(
                {**AROUND, "goal": {"x": 4.0, "y": GOALS[name]}})
            robot = convert.build_robot(request)
            world = convert.build_world(request, robot)
            found[name] = order_from_plan(pipeline.run(request), "decomposition", robot=robot,
                                          world=world, order_id="around",
                                          nodes_at_waypoints=True), robot
        return found[name]

    return plan


def dispatched(order: dict) -> Dispatch:
    """Master control's dispatch as its route creates it: the first base released."""
    return Dispatch("around", "owner", "m", "v", "plan", "decomposition", order, "created", 0,
                    0, first_base(order, AHEAD), [], None, None, 0.0, 0.0)


def drive(order: dict, robot, latency: int) -> Vehicle:
    """The vehicle after driving `order` as master control sends it (each update arriving
    `latency` periods after the state that asked for it), until it finished, failed or ran
    out of time."""
    start = order["nodes"][0]["nodePosition"]
    vehicle = Vehicle(Identity("m", "v", "uagv", "map", "1"), robot,
                      Broker("127.0.0.1", 1, False),
                      np.array([start["x"], start["y"], start["theta"]]))
    dispatch, headers, in_flight = dispatched(order), Headers("m", "v"), []
    for period in range(round(LIMIT_S / PERIOD_S)):
        step = advance(dispatch, vehicle.state() if period else None, period * PERIOD_S,
                       AHEAD, resend_s=float("inf"))
        dispatch = replace(dispatch, **step.values)
        if dispatch.status in ("finished", "failed", "rejected"):
            break
        if step.publish:
            in_flight.append((period + latency, headers.stamp("order", update_message(dispatch))))
        while in_flight and in_flight[0][0] <= period:
            vehicle.inbox.put(("order", json.dumps(in_flight.pop(0)[1])))
        vehicle.tick()
    assert dispatch.status == "finished", (dispatch.status, vehicle.errors)
    return vehicle


@pytest.mark.parametrize("name", GOALS)
def test_the_planned_order_has_the_tight_corners_it_is_meant_to_check(planned, name):
    order, _ = planned(name)
    nodes = order["nodes"]
    assert len(nodes) >= 8 > first_base(order, AHEAD)
    assert min(n["nodePosition"]["allowedDeviationXY"] for n in nodes) < 0.03
    side = max(abs(n["nodePosition"]["y"]) for n in nodes)
    assert side > 0.6 and np.sign(sum(n["nodePosition"]["y"] for n in nodes)) == (
        1 if name == "above" else -1)


@pytest.mark.parametrize(("name", "latency"), [
    (name, latency) for name in GOALS for latency in LATENCIES])
def test_a_decomposition_order_sent_in_updates_finishes_at_its_goal(planned, name, latency):
    order, robot = planned(name)
    vehicle = drive(order, robot, latency)
    assert vehicle.errors == {"order": [], "actions": [], "drive": []}
    assert vehicle.corridor_left_m >= CORRIDOR_KEPT_M
    goal = order["nodes"][-1]["nodePosition"]
    assert np.hypot(vehicle.pose()[0] - goal["x"], vehicle.pose()[1] - goal["y"]) <= GOAL_M
    assert not vehicle.driving and not vehicle.current.nodes
