"""`mecaplan vehicle` over a real Mosquitto: its connection, orders, driving and instant actions.

Each vehicle is its own process (the real command, MuJoCo and the MPC inside); the test is
master control with a plain paho client, and every message captured is checked against the
official VDA 5050 2.1.0 schemas as it was published. Orders are hand-made straight chains or
the exporter's own (a planned `mpc` motion, curved NURBS edges).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from planners.robot.body import Robot
from service.contract.plan_request import PlanRequest
from service.formats.vda5050 import order_from_plan
from service.planning import convert, pipeline
from sim.validate import TOLERANCES
from tests.support.vehicle import ROOT, Master, start_vehicle, stop

FAST = ("--speed", "20")


@pytest.fixture
def master(broker):
    running = Master(broker.url)
    yield running
    running.close()


@pytest.fixture
def vehicles(broker):
    started = []

    def start(serial: str, *extra: str):
        process = start_vehicle(broker.url, serial, *extra)
        started.append(process)
        return process

    yield start
    for process in started:
        stop(process)


def node(order_id: str, i: int, xy, released: bool = True, deviation: float = 0.05) -> dict:
    return {"nodeId": f"{order_id}-n{i}", "sequenceId": 2 * i, "released": released,
            "actions": [], "nodePosition": {"x": float(xy[0]), "y": float(xy[1]), "theta": 0.0,
                                            "mapId": "map", "allowedDeviationXY": deviation}}


def edge(order_id: str, i: int, a, b, released: bool = True, corridor: float = 0.05) -> dict:
    return {"edgeId": f"{order_id}-e{i}", "sequenceId": 2 * i + 1, "released": released,
            "startNodeId": f"{order_id}-n{i}", "endNodeId": f"{order_id}-n{i + 1}",
            "actions": [], "orientation": 0.0, "orientationType": "GLOBAL",
            "rotationAllowed": False,
            "corridor": {"leftWidth": corridor, "rightWidth": corridor,
                         "corridorRefPoint": "KINEMATICCENTER"},
            "trajectory": {"degree": 1, "knotVector": [0.0, 0.0, 1.0, 1.0], "controlPoints": [
                {"x": float(a[0]), "y": float(a[1]), "weight": 1.0},
                {"x": float(b[0]), "y": float(b[1]), "weight": 1.0}]}}


def straight(order_id: str, points, base: int | None = None, update_id: int = 0,
             first: int = 0) -> dict:
    """An order through `points` (node indices from `first`), the first `base` nodes released."""
    base = len(points) if base is None else base
    nodes = [node(order_id, first + i, p, i < base) for i, p in enumerate(points)]
    edges = [edge(order_id, first + i, a, b, i + 1 < base)
             for i, (a, b) in enumerate(zip(points[:-1], points[1:], strict=True))]
    return {"orderId": order_id, "orderUpdateId": update_id, "nodes": nodes, "edges": edges}


def online(master: Master, serial: str, timeout: float = 60.0) -> dict:
    """Wait for the vehicle's ONLINE and its first state."""
    master.wait(lambda m: m.serial == serial and m.name == "connection"
                and m.body["connectionState"] == "ONLINE", timeout)
    return master.state(serial, timeout=timeout)


def finished(state: dict) -> bool:
    return not state["driving"] and not state["nodeStates"]


def error_types(state: dict) -> list[str]:
    return [e["errorType"] for e in state["errors"]]


def position(state: dict) -> np.ndarray:
    return np.array([state["agvPosition"]["x"], state["agvPosition"]["y"]])


def assert_finished_at_goal(last: dict, order: dict) -> None:
    """The vehicle's last state: no errors, at the order's last node, within the validation's
    final error for the order's length and within the node's own deviation."""
    goal = order["nodes"][-1]["nodePosition"]
    length = sum(e["length"] for e in order["edges"])
    assert last["errors"] == [] and last["lastNodeId"] == order["nodes"][-1]["nodeId"]
    assert np.linalg.norm(position(last) - (goal["x"], goal["y"])) <= min(
        TOLERANCES.final_error_m(length), goal["allowedDeviationXY"])


def assert_all_valid(master: Master) -> None:
    assert master.messages
    assert master.invalid() == []


# --- connection and identity -------------------------------------------------------------

def test_connection_sequence_factsheet_and_a_clean_stop(broker, master, vehicles):
    process = vehicles("v1", "--map", "hall", "--map-version", "7")
    state = online(master, "v1")
    assert state["maps"] == [{"mapId": "hall", "mapVersion": "7", "mapStatus": "ENABLED"}]
    assert state["agvPosition"]["positionInitialized"] and state["agvPosition"]["mapId"] == "hall"
    assert state["orderId"] == "" and state["nodeStates"] == [] and not state["driving"]
    master.wait(lambda m: m.name == "visualization" and m.serial == "v1")
    master.wait(lambda m: m.name == "factsheet" and m.serial == "v1")  # may follow a state
    # A late subscriber gets the retained connection and factsheet.
    late = Master(broker.url)
    try:
        sheet = late.wait(lambda m: m.name == "factsheet" and m.retained).body
        assert late.wait(lambda m: m.name == "connection" and m.retained).body[
            "connectionState"] == "ONLINE"
    finally:
        late.close()
    assert sheet["typeSpecification"]["agvKinematic"] == "OMNI"
    assert len(sheet["agvGeometry"]["wheelDefinitions"]) == 4
    offered = {a["actionType"] for a in sheet["protocolFeatures"]["agvActions"]}
    assert {"cancelOrder", "startPause", "stopPause", "initPosition", "stateRequest",
            "factsheetRequest"} <= offered
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=30) == 0
    states = [m.body["connectionState"] for m in master.messages
              if m.name == "connection" and m.serial == "v1"]
    assert states[-1] == "OFFLINE" and "CONNECTIONBROKEN" not in states
    headers = [m.body["headerId"] for m in master.messages if m.name == "visualization"]
    assert headers == sorted(headers) and len(set(headers)) == len(headers)
    assert_all_valid(master)


@pytest.mark.parametrize(("option", "name"), [("--serial-number", "a b"),
                                            ("--manufacturer", "acme\t1")])
def test_a_name_the_api_cannot_address_is_refused_at_the_command_line(option, name):
    """The API's names hold no whitespace (^[^/+#\\s]+$): a vehicle named so could never be
    sent an order. The command refuses it in one line, before it connects anywhere."""
    names = {"--manufacturer": "acme", "--serial-number": "1"} | {option: name}
    run = subprocess.run(
        [sys.executable, "-m", "service.cli", "vehicle", "--mqtt", "mqtt://127.0.0.1:1",
         *(part for pair in names.items() for part in pair)],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
        text=True, timeout=60)
    assert run.returncode != 0
    assert run.stderr.strip().count("\n") == 0 and "Traceback" not in run.stderr
    assert option in run.stderr and "whitespace" in run.stderr


def test_the_vehicle_docs_name_only_routes_the_service_has():
    """docs/vehicle.md once sent map files to `POST /v1/maps`, which is 405: every
    `METHOD /v1/...` the vehicle documents name is a method of a path of the app (parameter
    names aside: the docs write {m}, {s}, {id})."""
    import re

    from service.app import create_app

    def shape(path: str) -> str:
        return re.sub(r"\{[^}]*\}", "{}", path)

    routes = {(method.upper(), shape(path))
              for path, item in create_app().openapi()["paths"].items() for method in item}
    named = {(method, shape(path)) for doc in ("vehicle.md", "vda5050-live.md")
             for method, path in re.findall(r"`(GET|PUT|POST|DELETE|PATCH) (/v1/[^`\s]*)`",
                                            (ROOT / "docs" / doc).read_text())}
    assert named and named <= routes, sorted(named - routes)


def test_a_killed_vehicle_is_connectionbroken_by_its_will(master, vehicles):
    process = vehicles("v2", "--keep-alive", "2")
    online(master, "v2")
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=10)
    broken = master.wait(lambda m: m.serial == "v2" and m.name == "connection"
                         and m.body["connectionState"] == "CONNECTIONBROKEN", timeout=30)
    assert broken.body["serialNumber"] == "v2"
    assert_all_valid(master)


def test_a_frozen_vehicle_is_connectionbroken_after_its_keep_alive(master, vehicles):
    process = vehicles("vf", "--keep-alive", "2")
    online(master, "vf")
    process.send_signal(signal.SIGSTOP)
    try:
        master.wait(lambda m: m.serial == "vf" and m.name == "connection"
                    and m.body["connectionState"] == "CONNECTIONBROKEN", timeout=30)
    finally:
        process.send_signal(signal.SIGCONT)
    assert_all_valid(master)


def test_the_will_after_a_reconnect_counts_on_from_the_connections_before_it(broker, master,
                                                                            vehicles):
    """The will is set again before every connect: after a broker restart, the
    CONNECTIONBROKEN of a vehicle frozen past its keep-alive has a headerId above every
    ONLINE it published and the reconnect's time, not headerId 0 and the start's time."""
    process = vehicles("vw", "--keep-alive", "2")
    online(master, "vw")
    broker.stop()
    broker.start()
    mark = master.mark()
    again = master.wait(lambda m: m.serial == "vw" and m.name == "connection"
                        and m.body["connectionState"] == "ONLINE", timeout=60, after=mark)
    process.send_signal(signal.SIGSTOP)
    try:
        broken = master.wait(lambda m: m.serial == "vw" and m.name == "connection"
                             and m.body["connectionState"] == "CONNECTIONBROKEN", timeout=30,
                             after=mark)
    finally:
        process.send_signal(signal.SIGCONT)
    before = [m.body["headerId"] for m in master.messages
              if m.serial == "vw" and m.name == "connection" and m is not broken]
    assert broken.body["headerId"] > max(before), (broken.body, before)
    assert broken.body["timestamp"] >= again.body["timestamp"]
    assert_all_valid(master)


# --- orders ------------------------------------------------------------------------------

def test_a_straight_order_is_accepted_driven_and_finished_at_its_goal(master, vehicles):
    vehicles("v3", *FAST)
    online(master, "v3")
    points = [(0.0, 0.0), (0.6, 0.0), (1.2, 0.3), (1.2, 0.9)]
    master.send("v3", "order", straight("o1", points))
    accepted = master.state("v3", lambda s: s["orderId"] == "o1")
    assert accepted["orderUpdateId"] == 0 and accepted["errors"] == []
    assert accepted["lastNodeId"] == "o1-n0" and accepted["lastNodeSequenceId"] == 0
    assert [n["nodeId"] for n in accepted["nodeStates"]] == ["o1-n1", "o1-n2", "o1-n3"]
    assert [e["edgeId"] for e in accepted["edgeStates"]] == ["o1-e0", "o1-e1", "o1-e2"]
    master.state("v3", lambda s: s["driving"])
    last = master.state("v3", lambda s: s["orderId"] == "o1" and finished(s), timeout=120)
    assert last["lastNodeId"] == "o1-n3" and last["lastNodeSequenceId"] == 6
    assert last["edgeStates"] == [] and last["errors"] == []
    assert np.linalg.norm(position(last) - points[-1]) <= 0.05  # the last node's deviation
    # Nodes were reached one by one, each reported in a state of its own.
    seen = [s["lastNodeId"] for s in master.of("v3", "state") if s["orderId"] == "o1"]
    assert [n for i, n in enumerate(seen) if i == 0 or n != seen[i - 1]] == [
        "o1-n0", "o1-n1", "o1-n2", "o1-n3"]
    assert_all_valid(master)


@pytest.fixture(scope="module")
def exported():
    """The exporter's order for a planned `mpc` motion through a gap off the straight line
    (it bends, so its NURBS edges are curved)."""
    request = PlanRequest.model_validate({
        "start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.6, "y": 0.3},
        "obstacles": [{"type": "rectangle", "min": [1.2, -2.0], "max": [1.6, 0.3]},
                      {"type": "rectangle", "min": [1.2, 1.35], "max": [1.6, 2.0]}],
        "bounds": {"min": [-1.0, -1.5], "max": [4.0, 1.5]}, "clearance": 0.05,
        "planner": {"algorithm": "rrtconnect", "seed": 3}, "validate": False,
        "controllers": ["mpc"]})
    robot = convert.build_robot(request)
    world = convert.build_world(request, robot)
    return order_from_plan(pipeline.run(request), "mpc", robot=robot, world=world,
                           manufacturer="acme", serial_number="v4", order_id="plan")


def test_an_exported_order_is_finished_at_its_goal(master, vehicles, exported):
    vehicles("v4", *FAST)
    online(master, "v4")
    assert any(e["trajectory"]["degree"] > 1 for e in exported["edges"])
    master.send("v4", "order", {k: exported[k] for k in ("orderId", "orderUpdateId", "nodes",
                                                          "edges")})
    last = master.state("v4", lambda s: s["orderId"] == "plan" and finished(s), timeout=180)
    assert_finished_at_goal(last, exported)
    assert_all_valid(master)


def test_a_hand_edited_order_is_followed(master, vehicles):
    """A node moved off the straight line, with its two edges' NURBS: the track follows it
    (real time, so that visualization samples the track densely)."""
    vehicles("v5")
    online(master, "v5")
    points = [(0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.5, 0.0)]
    order = straight("o5", points)
    moved = (1.0, 0.25)
    order["nodes"][2]["nodePosition"].update(x=moved[0], y=moved[1])
    order["edges"][1]["trajectory"]["controlPoints"][1].update(x=moved[0], y=moved[1])
    order["edges"][2]["trajectory"]["controlPoints"][0].update(x=moved[0], y=moved[1])
    mark = master.mark()
    master.send("v5", "order", order)
    master.state("v5", lambda s: s["orderId"] == "o5" and finished(s), timeout=120, after=mark)
    track = np.array([[v["agvPosition"]["x"], v["agvPosition"]["y"]]
                      for v in master.of("v5", "visualization")])
    assert np.min(np.linalg.norm(track - moved, axis=1)) <= 0.05
    assert np.max(track[:, 1]) >= 0.2  # it went up to the moved node, off the old line
    assert_all_valid(master)


def test_the_base_is_driven_and_an_update_extends_it(master, vehicles):
    vehicles("v6", *FAST)
    online(master, "v6")
    points = [(0.0, 0.0), (0.4, 0.0), (0.8, 0.0), (1.2, 0.0), (1.6, 0.0)]
    master.send("v6", "order", straight("o6", points, base=3))
    waiting = master.state("v6", lambda s: s["orderId"] == "o6" and not s["driving"]
                           and s["lastNodeId"] == "o6-n2", timeout=120)
    assert [(n["nodeId"], n["released"]) for n in waiting["nodeStates"]] == [
        ("o6-n3", False), ("o6-n4", False)]
    assert np.linalg.norm(position(waiting) - points[2]) <= 0.05  # horizon not driven
    update = straight("o6", points[2:], update_id=1, first=2)
    master.send("v6", "order", update)
    last = master.state("v6", lambda s: s["orderUpdateId"] == 1 and finished(s), timeout=120)
    assert last["lastNodeId"] == "o6-n4" and last["errors"] == []
    assert np.linalg.norm(position(last) - points[-1]) <= 0.05
    assert_all_valid(master)


def test_each_rejection_is_reported_as_the_standard_says(master, vehicles):
    vehicles("v7")
    online(master, "v7")

    def rejected(order: dict) -> list[str]:
        mark = master.mark()
        master.send("v7", "order", order)
        return error_types(master.state("v7", lambda s: s["errors"], after=mark))

    malformed = straight("bad", [(0, 0), (1, 0)])
    del malformed["nodes"][0]["sequenceId"]
    assert rejected(malformed) == ["validationError"]
    assert rejected(straight("far", [(2.0, 0.0), (3.0, 0.0)])) == ["orderError"]
    with_action = straight("act", [(0, 0), (1, 0)])
    with_action["nodes"][1]["actions"] = [{"actionType": "pick", "actionId": "a1",
                                           "blockingType": "HARD"}]
    assert rejected(with_action) == ["orderError"]
    other_map = straight("map", [(0, 0), (1, 0)])
    other_map["nodes"][1]["nodePosition"]["mapId"] = "elsewhere"
    assert rejected(other_map) == ["orderError"]
    # A base and a horizon: the vehicle waits at n1 for an update.
    master.send("v7", "order", straight("o7", [(0, 0), (0.3, 0), (0.6, 0)], base=2,
                                        update_id=3))
    master.state("v7", lambda s: s["orderId"] == "o7" and s["lastNodeId"] == "o7-n1"
                 and not s["driving"], timeout=120)
    assert rejected(straight("o7", [(0, 0), (0.3, 0)], update_id=2)) == ["orderUpdateError"]
    bad_stitch = straight("o7", [(0.6, 0), (0.9, 0)], update_id=4, first=2)
    assert rejected(bad_stitch) == ["orderUpdateError"]
    # A repeat of the accepted orderId + orderUpdateId is ignored: no error, nothing changes.
    mark = master.mark()
    master.send("v7", "order", straight("o7", [(0, 0), (0.3, 0), (0.6, 0)], base=2,
                                        update_id=3))
    master.action("v7", "stateRequest")
    again = master.state("v7", after=mark)
    assert again["errors"] == [] and again["orderUpdateId"] == 3
    assert [n["nodeId"] for n in again["nodeStates"]] == ["o7-n2"]
    # A new order while this one still has nodes ahead.
    assert rejected(straight("new", [(0.3, 0), (0.9, 0)])) == ["orderError"]
    cancel = master.action("v7", "cancelOrder")
    master.state("v7", lambda s: {"actionId": cancel, "actionType": "cancelOrder",
                                  "actionStatus": "FINISHED"} in s["actionStates"])
    assert rejected_action(master, "v7", "cancelOrder") == ["noOrderToCancel"]
    assert rejected_action(master, "v7", "dance") == ["unsupportedAction"]
    assert_all_valid(master)


def rejected_action(master: Master, serial: str, kind: str) -> list[str]:
    mark = master.mark()
    action_id = master.action(serial, kind)
    state = master.state(serial, lambda s: any(a["actionId"] == action_id
                                                for a in s["actionStates"]), after=mark)
    status = next(a for a in state["actionStates"] if a["actionId"] == action_id)
    assert status["actionStatus"] == "FAILED"
    return [e["errorType"] for e in state["errors"]
            if {"referenceKey": "actionId", "referenceValue": action_id}
            in e["errorReferences"]]


# --- instant actions ---------------------------------------------------------------------

def test_cancel_order_mid_run_stops_the_vehicle(master, vehicles):
    vehicles("v8")  # real time, so that there is a middle to cancel in
    online(master, "v8")
    points = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)]
    master.send("v8", "order", straight("o8", points))
    master.state("v8", lambda s: s["orderId"] == "o8" and s["lastNodeId"] == "o8-n1",
                 timeout=120)
    cancel = master.action("v8", "cancelOrder")
    stopped = master.state("v8", lambda s: any(
        a["actionId"] == cancel and a["actionStatus"] == "FINISHED" for a in s["actionStates"]),
        timeout=60)
    assert not stopped["driving"] and stopped["nodeStates"] == [] and stopped[
        "edgeStates"] == []
    assert stopped["orderId"] == "o8" and stopped["errors"] == []
    x = position(stopped)[0]
    assert 1.0 - 0.05 <= x < points[-1][0] - 0.5  # stopped after n1, well short of the goal
    master.action("v8", "stateRequest")
    later = master.state("v8", lambda s: s["actionStates"] and not s["driving"],
                         after=master.mark())
    assert np.linalg.norm(position(later) - position(stopped)) < 0.01  # and stays there
    assert_all_valid(master)


def test_pause_init_position_and_requests(master, vehicles):
    vehicles("v9", *FAST)
    online(master, "v9")
    master.action("v9", "initPosition", {"x": 5.0, "y": -1.0, "theta": 0.0, "mapId": "map",
                                         "lastNodeId": "start"})
    placed = master.state("v9", lambda s: s["lastNodeId"] == "start")
    assert np.linalg.norm(position(placed) - (5.0, -1.0)) < 0.01
    points = [(5.0, -1.0), (5.0, 0.5)]
    master.send("v9", "order", straight("o9", points))
    master.state("v9", lambda s: s["orderId"] == "o9" and s["driving"])
    master.action("v9", "startPause")
    paused = master.state("v9", lambda s: s["paused"] and not s["driving"], timeout=60)
    assert paused["nodeStates"]  # paused before its end: the order is still there
    mark = master.mark()
    master.action("v9", "factsheetRequest")
    master.wait(lambda m: m.serial == "v9" and m.name == "factsheet", after=mark)
    master.action("v9", "stopPause")
    last = master.state("v9", lambda s: s["orderId"] == "o9" and finished(s), timeout=120)
    assert not last["paused"] and last["errors"] == []
    assert np.linalg.norm(position(last) - points[-1]) <= 0.05
    # initPosition while an order is under way is refused.
    master.send("v9", "order", straight("o10", [points[-1], (5.0, 2.5)]))
    master.state("v9", lambda s: s["orderId"] == "o10" and s["driving"])
    assert rejected_action(master, "v9", "initPosition") == ["actionError"]
    assert_all_valid(master)


def test_two_vehicles_drive_at_once_each_its_own_process(master, vehicles, tmp_path):
    robot = tmp_path / "robot.json"
    robot.write_text(json.dumps({"wheel_radius": 0.06, "half_length": 0.3, "half_width": 0.2}))
    vehicles("va", *FAST)
    vehicles("vb", *FAST, "--robot", str(robot))
    for serial in ("va", "vb"):
        online(master, serial)
    for serial, diameter in (("va", 0.1), ("vb", 0.12)):  # each its own robot file
        sheet = master.wait(lambda m, s=serial: m.serial == s and m.name == "factsheet").body
        assert [w["diameter"] for w in sheet["agvGeometry"]["wheelDefinitions"]] == [
            pytest.approx(diameter)] * 4
    master.send("va", "order", straight("oa", [(0.0, 0.0), (1.0, 0.0)]))
    master.send("vb", "order", straight("ob", [(0.0, 0.0), (0.0, 1.0)]))
    for serial, goal in (("va", (1.0, 0.0)), ("vb", (0.0, 1.0))):
        order_id = f"o{serial[1]}"
        last = master.state(serial, lambda s, o=order_id: s["orderId"] == o and finished(s),
                            timeout=120)
        assert np.linalg.norm(position(last) - goal) <= 0.05
        assert math.isclose(last["agvPosition"]["theta"], 0.0, abs_tol=math.radians(1))
    assert_all_valid(master)


# --- driving -----------------------------------------------------------------------------

def test_nodes_on_a_straight_line_are_passed_at_speed(master, vehicles):
    """Real time, so that visualization (every 0.1 s of wall clock) samples the run densely."""
    vehicles("vc")
    online(master, "vc")
    points = [(0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.5, 0.0)]
    master.send("vc", "order", straight("oc", points))
    master.state("vc", lambda s: s["orderId"] == "oc" and finished(s), timeout=120)
    samples = [(v["agvPosition"]["x"], math.hypot(v["velocity"]["vx"], v["velocity"]["vy"]))
               for v in master.of("vc", "visualization")]
    top = max(speed for _, speed in samples)
    assert top > 0.5  # it did speed up (the default robot's top speed is 0.8 m/s)
    for x in (0.5, 1.0):  # and did not slow down for the inner nodes: the samples either
        # side of each (how dense they are depends on the machine; a stop there would brake
        # over about 0.3 m, so its neighbours would show it)
        before = max((at, speed) for at, speed in samples if at < x)
        after = min((at, speed) for at, speed in samples if at >= x)
        assert min(before[1], after[1]) > 0.8 * top, (before, after, top)
    assert_all_valid(master)


def test_a_node_it_cannot_reach_within_its_deviation_stops_it_with_an_error(master, vehicles):
    vehicles("vd", *FAST)
    online(master, "vd")
    order = straight("od", [(0.0, 0.0), (0.6, 0.0)])
    order["nodes"][1]["nodePosition"]["allowedDeviationXY"] = 1e-5  # 10 um: past tracking
    master.send("vd", "order", order)
    failed = master.state("vd", lambda s: s["errors"], timeout=120)
    assert error_types(failed) == ["nodeDeviationError"]
    assert failed["errors"][0]["errorLevel"] == "FATAL"
    assert [n["nodeId"] for n in failed["nodeStates"]] == ["od-n1"]  # not reached
    assert np.linalg.norm(position(failed) - (0.6, 0.0)) < 0.05  # it got there, roughly
    assert_all_valid(master)


def test_a_broker_restart_mid_order_loses_nothing(broker, master, vehicles):
    vehicles("ve", "--speed", "2", "--keep-alive", "2")
    online(master, "ve")
    points = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)]
    master.send("ve", "order", straight("oe", points))
    master.state("ve", lambda s: s["orderId"] == "oe" and s["driving"])
    broker.stop()
    broker.start()
    mark = master.mark()
    master.wait(lambda m: m.serial == "ve" and m.name == "connection"
                and m.body["connectionState"] == "ONLINE", timeout=60, after=mark)
    last = master.state("ve", lambda s: s["orderId"] == "oe" and finished(s), timeout=120)
    assert last["errors"] == [] and last["lastNodeId"] == "oe-n3"
    assert np.linalg.norm(position(last) - points[-1]) <= 0.05
    assert_all_valid(master)


def test_leaving_a_corridor_stops_it_with_an_error(master, vehicles):
    """Started 4 cm beside the first edge: within the first node's 5 cm margin, so the order is
    accepted, but outside the edge's 1 cm corridor (and the 5 mm measurement slack)."""
    vehicles("vg", *FAST, "--pose", "0,0.04,0")
    online(master, "vg")
    order = straight("og", [(0.0, 0.0), (1.0, 0.0)])
    order["edges"][0]["corridor"].update(leftWidth=0.01, rightWidth=0.01)
    master.send("vg", "order", order)
    failed = master.state("vg", lambda s: s["errors"], timeout=120)
    assert error_types(failed) == ["corridorError"]
    assert {"referenceKey": "edgeId", "referenceValue": "og-e0"} in failed["errors"][0][
        "errorReferences"]
    stopped = master.state("vg", lambda s: not s["driving"] and s["errors"], timeout=60)
    assert [n["nodeId"] for n in stopped["nodeStates"]] == ["og-n1"]
    assert position(stopped)[0] < 0.5  # it stopped, far short of the end
    assert_all_valid(master)


def test_a_wall_in_its_map_file_stops_it_physically(master, vehicles, tmp_path):
    """The map file's obstacles are simulated: an order through a wall (the vehicle does not
    plan, it only drives) ends against it, with an error, short of the goal; the same order
    without the map file is driven to the end (test_a_straight_order_...)."""
    wall = tmp_path / "map.json"
    wall.write_text(json.dumps({"format": "obstacles", "obstacles": [
        {"type": "rectangle", "min": [0.8, -1.0], "max": [0.9, 1.0]}]}))
    vehicles("vh", *FAST, "--map-file", str(wall))
    online(master, "vh")
    master.send("vh", "order", straight("oh", [(0.0, 0.0), (1.5, 0.0)]))
    failed = master.state("vh", lambda s: s["errors"] and not s["driving"], timeout=120)
    assert error_types(failed)[0] in ("corridorError", "nodeDeviationError")
    robot = Robot()  # the default: the chassis, and the wheels beyond it by at most a radius
    front = failed["agvPosition"]["x"] + robot.half_length + robot.wheel_radius
    assert front < 0.8 + 0.02 and [n["nodeId"] for n in failed["nodeStates"]] == ["oh-n1"]
    assert_all_valid(master)


def test_an_update_while_driving_extends_the_base_without_a_stop(master, vehicles):
    """Real time: the update arrives while the vehicle is still on its way to the end of the
    first base, so it drives through that node instead of stopping there."""
    vehicles("vi")
    online(master, "vi")
    points = [(0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.5, 0.0), (2.0, 0.0)]
    master.send("vi", "order", straight("oi", points, base=3))
    master.state("vi", lambda s: s["orderId"] == "oi" and s["driving"])
    master.send("vi", "order", straight("oi", points[2:], update_id=1, first=2))
    last = master.state("vi", lambda s: s["orderUpdateId"] == 1 and finished(s), timeout=120)
    assert last["lastNodeId"] == "oi-n4" and last["errors"] == []
    assert np.linalg.norm(position(last) - points[-1]) <= 0.05
    seen = [s["lastNodeId"] for s in master.of("vi", "state") if s["orderId"] == "oi"]
    assert [n for i, n in enumerate(seen) if i == 0 or n != seen[i - 1]] == [
        f"oi-n{i}" for i in range(5)]
    near = [math.hypot(v["velocity"]["vx"], v["velocity"]["vy"])
            for v in master.of("vi", "visualization") if abs(v["agvPosition"]["x"] - 1.0) < 0.05]
    assert near and min(near) > 0.3  # through the old end of the base at speed
    assert_all_valid(master)
