"""The vehicle's pieces without a broker: NURBS evaluation, the timed chain, order decisions,
the state's bounds.

Checked against what is known independently: a rational quadratic NURBS is an exact circular
arc; the profile never exceeds the wheel limits integrated here from the kinematics; the
decisions are the standard's for hand-built orders.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from planners.robot import kinematics
from planners.robot.body import Robot
from service.formats.vda5050_mqtt import Broker, Headers
from service.vehicle import orders
from service.vehicle.agent import ACTION_STATES, Identity, Vehicle
from service.vehicle.drive import GOAL_M, PERIOD_S, REST, Driver
from service.vehicle.orders import Rejected
from service.vehicle.track import STEP_M, Edge, Unusable, chain, curve_points
from tests.test_vehicle import straight

ROBOT = Robot()


def test_a_rational_nurbs_quarter_circle_is_exact():
    w = math.sqrt(0.5)
    arc = {"degree": 2, "knotVector": [0, 0, 0, 1, 1, 1], "controlPoints": [
        {"x": 1.0, "y": 0.0, "weight": 1.0}, {"x": 1.0, "y": 1.0, "weight": w},
        {"x": 0.0, "y": 1.0, "weight": 1.0}]}
    points = curve_points(arc)
    assert np.allclose(np.linalg.norm(points, axis=1), 1.0, atol=1e-12)
    assert np.allclose(points[0], (1, 0)) and np.allclose(points[-1], (0, 1))


@pytest.mark.parametrize("broken", [
    {"degree": 1, "knotVector": [0, 0, 1], "controlPoints": [{"x": 0, "y": 0, "weight": 1}] * 2},
    {"degree": 1, "knotVector": [0, 1, 0, 1], "controlPoints": [{"x": 0, "y": 0, "weight": 1}] * 2},
    {"degree": 1, "knotVector": [0, 0, 1, 1], "controlPoints": [{"x": 0, "y": 0, "weight": 0}] * 2},
])
def test_an_unusable_nurbs_is_refused(broken):
    with pytest.raises(Unusable):
        curve_points(broken)


def test_the_profile_keeps_the_wheel_limits_and_stops_only_at_corners():
    legs = [np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[1.0, 0.0], [2.0, 0.0]]),
            np.array([[2.0, 0.0], [2.0 - math.sqrt(0.5), math.sqrt(0.5)]])]  # a corner of 135 deg
    edges = [Edge(f"e{i}", 2 * i + 1, f"n{i + 1}", 2 * i + 2, p, 0.5 if i == 2 else None, None)
             for i, p in enumerate(legs)]
    route = chain(np.zeros(2), edges, ROBOT, heading=0.3)
    track = route.timed(0.0, 0.0)
    assert np.isclose(route.length, 3.0)
    def at(s: float) -> float:
        return float(track.speeds[np.argmin(np.abs(track.s - s))])

    assert at(1.0) > 0.5 * max(track.speeds)  # a straight node: passed at speed
    assert at(2.0) == 0.0 and at(3.0) == 0.0  # the corner and the end: at rest
    body = track.velocities @ kinematics.rotation(0.3)  # world -> body frame at the heading
    wheels = kinematics.inverse(ROBOT, np.column_stack([body, np.zeros(len(body))]))
    assert np.max(np.abs(wheels)) <= ROBOT.max_wheel_speed * (1 + 1e-9)
    accel = np.diff(track.velocities, axis=0) / np.diff(track.times[:-1] + track.times[1:])[
        :, None] * 2
    body_accel = accel @ kinematics.rotation(0.3)
    wheel_accel = kinematics.inverse(ROBOT, np.column_stack([body_accel,
                                                             np.zeros(len(body_accel))]))
    assert np.max(np.abs(wheel_accel)) <= ROBOT.max_wheel_accel * 1.01
    third = np.linalg.norm(track.velocities[track.starts[:, 1] > 0.01], axis=1)
    assert np.max(third) <= 0.5 + 1e-9  # the last edge's maxSpeed


HEADERS = Headers("acme", "v0")


def accepted(order: dict, current=None, pose=(0.0, 0.0, 0.0)) -> orders.Current:
    return orders.receive(current, HEADERS.stamp("order", order), np.array(pose), "map")


def test_an_update_is_stitched_at_the_last_base_node():
    points = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)]
    first = accepted(straight("o", points, base=2))
    assert [n["nodeId"] for n in first.nodes] == ["o-n1", "o-n2", "o-n3"]
    assert len(first.released_edges) == 1
    update = straight("o", points[1:], update_id=1, first=1)
    second = accepted(update, first)
    assert [n["nodeId"] for n in second.nodes] == ["o-n1", "o-n2", "o-n3"]
    assert [e["edgeId"] for e in second.edges] == ["o-e0", "o-e1", "o-e2"]
    assert [e.edge_id for e in second.released_edges] == ["o-e0", "o-e1", "o-e2"]
    assert accepted(update, second) is None  # the same update again: ignored
    at_end = second.reached().reached()
    assert at_end.last_node_id == "o-n2" and [n["nodeId"] for n in at_end.nodes] == ["o-n3"]


@pytest.mark.parametrize("case, kind", [
    ("lower", "orderUpdateError"), ("stitch", "orderUpdateError"),
    ("cancelled", "orderUpdateError"), ("busy", "orderError"), ("far", "orderError"),
    ("turned", "orderError"), ("tangential", "orderError"), ("malformed", "validationError"),
])
def test_refusals(case, kind):
    points = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]
    current = accepted(straight("o", points, base=2, update_id=5))
    order = {"lower": straight("o", points[1:], update_id=4, first=1),
             "stitch": straight("o", points[2:] + [(3.0, 0.0)], update_id=6, first=2),
             "cancelled": straight("o", points[1:], update_id=6, first=1),
             "busy": straight("p", points),
             "far": straight("p", [(0.5, 0.0), (1.0, 0.0)]),
             "turned": straight("p", points),
             "tangential": straight("p", points),
             "malformed": {"orderId": "p"}}[case]
    if case == "cancelled":
        current = current.cancel()
    if case in ("far", "turned", "tangential"):
        current = None
    if case == "turned":
        order["nodes"][1]["nodePosition"]["theta"] = 0.5
    if case == "tangential":
        order["edges"][0]["orientationType"] = "TANGENTIAL"
    with pytest.raises(Rejected) as refused:
        accepted(order, current)
    assert refused.value.error["errorType"] == kind


def test_an_edge_of_no_length_is_nothing_to_drive():
    edges = [Edge("e0", 1, "n1", 2, np.array([[1.0, 1.0], [1.0, 1.0]]), None, None)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no speed computed as inf * 0 on the way
        driver = Driver(ROBOT, chain(np.array([1.0, 1.0]), edges, ROBOT, 0.0))
    assert driver.done
    assert np.all(driver.wheels(np.array([1.0, 1.0, 0.0]), np.zeros(3)) == 0.0)


def test_a_reference_restarted_just_past_a_rounded_corner_accelerates_as_the_whole_one():
    """An order update restarts the reference where it is (Chain.timed from s0 inside a
    step): the step leaving a rounded right angle has the acceleration the turn leaves it,
    whether the profile starts at the chain's start or in that step (it had all of it, and
    the reference ran away from a body still finishing the corner)."""
    edges = [Edge("e0", 1, "n1", 2, np.array([[0.0, 0.0], [0.5, 0.0]]), None, None),
             Edge("e1", 3, "n2", 4, np.array([[0.5, 0.0], [0.5, 0.5]]), None, None)]
    route = chain(np.zeros(2), edges, ROBOT, 0.0)
    whole = route.timed(0.0, 0.0)
    corner = int(np.searchsorted(route.s, 0.5 - 1e-9))
    assert 0 < route.vertex_cap[corner] < math.inf  # rounded, not stopped at
    s0 = float(route.s[corner]) + 0.4 * STEP_M
    v0 = float(np.interp(s0, whole.s, whole.speeds))
    again = route.timed(s0, v0)
    assert again.speeds[1] == pytest.approx(whole.speeds[corner + 1], rel=1e-6)


def test_an_order_finishes_at_rest_at_the_goal_braking_onto_it():
    """The finish rule: once the reference has ended, a body at the goal within the closed
    loop's tolerance (position and heading) brakes its wheels towards zero at their
    acceleration limit and the drive is done once every wheel is under REST; a body outside
    the tolerance is tracked by the MPC, and nothing finishes before the reference ends."""
    edges = [Edge("e0", 1, "n1", 2, np.array([[0.0, 0.0], [0.5, 0.0]]), None, None)]
    route = chain(np.zeros(2), edges, ROBOT, 0.0)

    def ended() -> Driver:
        driver = Driver(ROBOT, route)
        driver.t = driver.track.duration
        return driver

    goal = np.array([0.5, 0.0, 0.0])
    still = np.zeros(3)
    for off in (np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.0, 3 * GOAL_M / ROBOT.k])):
        driver = ended()
        assert np.max(np.abs(driver.wheels(goal + off, still))) > 0.0 and not driver.done
    moving = np.array([0.05, 0.0, 0.0])  # 5 cm/s at the goal: 1 rad/s on every wheel
    spinning = kinematics.inverse(ROBOT, moving)
    driver = ended()
    command = driver.wheels(goal + [GOAL_M / 2, 0.0, 0.0], moving)
    assert not driver.done
    assert np.all(np.abs(command) < np.abs(spinning))
    assert np.all(np.abs(spinning - command) <= ROBOT.max_wheel_accel * PERIOD_S + 1e-9)
    assert np.all(np.sign(command) * np.sign(spinning) >= 0)
    slow = moving * 0.9 * REST / np.max(np.abs(spinning))
    assert np.all(driver.wheels(goal, slow) == 0.0) and driver.done
    early = Driver(ROBOT, route)
    early.wheels(goal, still)
    assert not early.done


def test_the_state_keeps_the_newest_instant_action_states_only():
    """A master asking for the state every second must not grow the state without end."""
    vehicle = Vehicle(Identity("acme", "v0", "uagv", "map", "1"), ROBOT,
                      Broker("127.0.0.1", 1, False), np.zeros(3))  # never connected
    for i in range(ACTION_STATES + 10):
        vehicle.inbox.put(("instantActions", json.dumps(HEADERS.stamp("instantActions", {
            "actions": [{"actionId": f"a{i}", "actionType": "stateRequest",
                         "blockingType": "NONE"}]}))))
    vehicle.tick()
    ids = [a["actionId"] for a in vehicle.state()["actionStates"]]
    assert ids == [f"a{i}" for i in range(10, ACTION_STATES + 10)]


def test_a_node_passed_at_speed_between_two_periods_is_reached_within_a_tight_margin():
    """At speed one control period moves the body farther than a 5 mm node margin: the node
    is judged by the period's move past it, not by the two poses either side."""
    vehicle = Vehicle(Identity("acme", "v0", "uagv", "map", "1"), ROBOT,
                      Broker("127.0.0.1", 1, False), np.zeros(3))  # never connected
    order = straight("o", [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)])
    order["nodes"][1]["nodePosition"]["allowedDeviationXY"] = 0.005
    vehicle.inbox.put(("order", json.dumps(HEADERS.stamp("order", order))))
    vehicle.tick()
    top = 0.0
    while vehicle.driving:
        vehicle.tick()
        top = max(top, float(np.linalg.norm(vehicle.body.state()[1][:2])))
    state = vehicle.state()
    assert top * PERIOD_S > 2 * 0.005  # the margin is narrower than a period's move
    assert state["errors"] == [] and state["nodeStates"] == []
    assert state["lastNodeId"] == "o-n2"


def test_a_vehicle_put_down_by_init_position_after_a_drive_stays_where_it_was_put():
    """initPosition after an order: the chassis stands still where it was put (a chassis
    moved with its joints' velocities zeroed crept on by millimetres)."""
    vehicle = Vehicle(Identity("acme", "v0", "uagv", "map", "1"), ROBOT,
                      Broker("127.0.0.1", 1, False), np.zeros(3))  # never connected
    vehicle.inbox.put(("order", json.dumps(HEADERS.stamp(
        "order", straight("o1", [(0.0, 0.0), (0.6, 0.0)])))))
    for _ in range(round(10.0 / PERIOD_S)):
        vehicle.tick()
        if vehicle.current is not None and not vehicle.driving and not vehicle.current.nodes:
            break
    assert not vehicle.current.nodes and not vehicle.errors["drive"]
    placed = np.array([3.0, 2.0, 0.5])
    vehicle.inbox.put(("instantActions", json.dumps(HEADERS.stamp("instantActions", {
        "actions": [{"actionId": "put", "actionType": "initPosition", "blockingType": "HARD",
                     "actionParameters": [
                         {"key": "x", "value": 3.0}, {"key": "y", "value": 2.0},
                         {"key": "theta", "value": 0.5}, {"key": "mapId", "value": "map"},
                         {"key": "lastNodeId", "value": "here"}]}]}))))
    vehicle.tick()
    assert np.linalg.norm(vehicle.pose()[:2] - placed[:2]) < 1e-4
    for _ in range(round(4.0 / PERIOD_S)):
        vehicle.tick()
    pose = vehicle.pose()
    assert np.linalg.norm(pose[:2] - placed[:2]) < 1e-4 and abs(pose[2] - placed[2]) < 1e-4


def test_turns_on_the_spot_in_an_order_are_driven_at_rest_to_each_node_heading():
    """An order whose edges e1 and e3 have no length and turn (the exporter's turn on the spot,
    as a free-heading optimum ends when it reaches the goal before its heading): the vehicle
    stops at the node, turns there at rest and goes on, reaching every node at its theta
    (it used to refuse such an order with orderError)."""
    spots = [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.5, 0.0, 0.6), (1.0, 0.3, 0.6), (1.0, 0.3, -0.4)]
    order = straight("spin", [(x, y) for x, y, _ in spots])
    for index, (node, (_, _, theta)) in enumerate(zip(order["nodes"], spots, strict=True)):
        node["nodePosition"]["theta"] = theta
        if index:
            edge = order["edges"][index - 1]
            edge.update(orientation=theta, rotationAllowed=theta != spots[index - 1][2])
    vehicle = Vehicle(Identity("acme", "v0", "uagv", "map", "1"), ROBOT,
                      Broker("127.0.0.1", 1, False), np.zeros(3))  # never connected
    vehicle.inbox.put(("order", json.dumps(HEADERS.stamp("order", order))))
    reached, moved = [], []
    for _ in range(round(20.0 / PERIOD_S)):
        before = vehicle.pose()
        vehicle.tick()
        assert not vehicle.errors["order"] and not vehicle.errors["drive"], vehicle.errors
        left = len(vehicle.current.nodes)
        if len(reached) < len(spots) - 1 - left:  # a node reached this period
            reached.append(vehicle.pose())
        moved.append((np.linalg.norm(vehicle.pose()[:2] - before[:2]), vehicle.pose()[2]))
        if not vehicle.driving and not vehicle.current.nodes:
            break
    assert len(reached) == len(spots) - 1
    for pose, (x, y, theta) in zip(reached, spots[1:], strict=True):
        assert np.hypot(pose[0] - x, pose[1] - y) <= 0.05
        assert abs(math.remainder(pose[2] - theta, 2 * math.pi)) <= math.radians(2.0)
    end = vehicle.pose()
    assert np.hypot(end[0] - 1.0, end[1] - 0.3) <= GOAL_M
    assert abs(math.remainder(end[2] + 0.4, 2 * math.pi)) <= math.radians(1.0)
