"""VDA 5050 master control over a real Mosquitto: `mecaplan serve --mqtt` and a plain paho
client acting as the vehicle, which validates every message it receives against the official
2.1.0 schemas and publishes only messages that validate."""

from __future__ import annotations

import json
import threading
import time
from contextlib import contextmanager

import httpx
import pytest

from service.contract.plan_request import PlanRequest
from service.fleet import dispatch as rules
from service.fleet.settings import FleetSettings, MqttSettings
from service.fleet.store import Dispatch as Stored
from service.formats.factsheet import factsheet_from_robot
from service.formats.vda5050_mqtt import Broker, Headers, topic
from service.formats.vda5050_schema import validator
from service.planning.convert import build_robot
from tests.support.broker import Broker as MosquittoBroker
from tests.support.broker import broker_binary
from tests.support.server import serve

INTERFACE = "uagv"
BASE_NODES = 2
RESEND_S = 0.5
CONTROLLER = "decomposition"  # a staircase: many nodes, so the base is a part of them
PLAN = {"start": {"x": 0.0, "y": 0.0, "theta": 0.0}, "goal": {"x": 2.0, "y": 0.8},
        "map": {"id": "site"}, "clearance": 0.1, "controllers": [CONTROLLER],
        "validate": False}
SITE = {"format": "obstacles",
        "obstacles": [{"type": "circle", "center": [1.0, 0.4], "radius": 0.05}]}
WAIT_S = 30.0


def until(check, what: str, timeout: float = WAIT_S):
    """`check()` once it is truthy; fails naming `what` after `timeout`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def valid(message: dict, name: str) -> dict:
    errors = [e.message for e in validator(name).iter_errors(message)]
    assert not errors, (name, errors)
    return message


class FakeVehicle:
    """A vehicle as far as MQTT shows one: its connection (a will of CONNECTIONBROKEN, then
    ONLINE), its retained factsheet and the states the test makes it publish; it records the
    orders and instant actions it receives, each checked against its schema."""

    def __init__(self, url: str, serial: str, factsheet: dict | None = None,
                 manufacturer: str = "acme"):
        self.manufacturer, self.serial = manufacturer, serial
        self.headers = Headers(manufacturer, serial)
        self.received: dict[str, list[dict]] = {"order": [], "instantActions": []}
        self.invalid: list = []
        self.connects = 0
        self._lock = threading.Lock()
        self.factsheet = factsheet or default_factsheet()
        self.client = Broker.from_url(url).client("fake-vehicle")
        self.client.will_set(self._topic("connection"), json.dumps(
            self._stamp("connection", {"connectionState": "CONNECTIONBROKEN"})), 1, True)
        self.client.on_connect = self._on_connect
        self.client.on_message = self._on_message
        self.client.connect(self.client_host(url), int(url.rsplit(":", 1)[1]), 10)
        self.client.loop_start()
        until(lambda: self.connects, "the fake vehicle to connect")

    @staticmethod
    def client_host(url: str) -> str:
        return url.split("//", 1)[1].rsplit(":", 1)[0]

    def _topic(self, name: str) -> str:
        return topic(INTERFACE, self.manufacturer, self.serial, name)

    def _stamp(self, name: str, body: dict) -> dict:
        return valid(self.headers.stamp(name, body), name)

    def _on_connect(self, client, _userdata, _flags, _reason, _properties) -> None:
        client.subscribe([(self._topic("order"), 0), (self._topic("instantActions"), 0)])
        self.publish("connection", {"connectionState": "ONLINE"}, retain=True)
        header = ("headerId", "timestamp", "version", "manufacturer", "serialNumber")
        self.publish("factsheet", {k: v for k, v in self.factsheet.items() if k not in header},
                     retain=True)
        self.connects += 1

    def _on_message(self, _client, _userdata, message) -> None:
        name = message.topic.rsplit("/", 1)[1]
        body = json.loads(message.payload)
        errors = [e.message for e in validator(name).iter_errors(body)]
        with self._lock:
            if errors:
                self.invalid.append((name, errors))
            self.received[name].append(body)

    def publish(self, name: str, body: dict, retain: bool = False) -> None:
        self.client.publish(self._topic(name), json.dumps(self._stamp(name, body)),
                            qos=1 if name == "connection" else 0, retain=retain)

    def orders(self) -> list[dict]:
        with self._lock:
            return list(self.received["order"])

    def actions(self) -> list[dict]:
        with self._lock:
            return list(self.received["instantActions"])

    def state(self, x: float = 0.0, y: float = 0.0, maps=(("site", "1"),), order_id: str = "",
              order_update_id: int = 0, last_node: tuple[str, int] = ("", 0), nodes=(),
              edges=(), errors=(), action_states=(), driving: bool = False) -> None:
        self.publish("state", {
            "orderId": order_id, "orderUpdateId": order_update_id,
            "lastNodeId": last_node[0], "lastNodeSequenceId": last_node[1],
            "nodeStates": [{"nodeId": n["nodeId"], "sequenceId": n["sequenceId"],
                            "released": n["released"]} for n in nodes],
            "edgeStates": [{"edgeId": e["edgeId"], "sequenceId": e["sequenceId"],
                            "released": e["released"]} for e in edges],
            "driving": driving, "actionStates": list(action_states),
            "batteryState": {"batteryCharge": 80.0, "charging": False},
            "operatingMode": "AUTOMATIC", "errors": list(errors),
            "safetyState": {"eStop": "NONE", "fieldViolation": False},
            "agvPosition": {"x": x, "y": y, "theta": 0.0, "mapId": maps[0][0] if maps else "",
                            "positionInitialized": True},
            "maps": [{"mapId": m, "mapVersion": v, "mapStatus": "ENABLED"} for m, v in maps]})

    def at(self, order: dict, index: int, **fields) -> None:
        """The state of driving `order` (the whole of what it was sent so far) at node
        `index`: what is left of it still to drive."""
        nodes = order["nodes"]
        self.state(x=nodes[index]["nodePosition"]["x"], y=nodes[index]["nodePosition"]["y"],
                   order_id=order["orderId"], order_update_id=order["orderUpdateId"],
                   last_node=(nodes[index]["nodeId"], nodes[index]["sequenceId"]),
                   nodes=nodes[index + 1:], edges=order["edges"][index:], **fields)

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def default_factsheet() -> dict:
    robot = build_robot(PlanRequest.model_validate(PLAN))
    return valid(factsheet_from_robot(robot, manufacturer="acme") | {
        "timestamp": "2026-01-01T00:00:00.000Z"}, "factsheet")


@pytest.fixture(scope="module")
def mosquitto():
    running = MosquittoBroker(broker_binary()).start()
    yield running
    running.close()


@pytest.fixture(scope="module")
def live(mosquitto, tmp_path_factory):
    """The service with master control on the module's broker, a map and a stored plan."""
    settings = FleetSettings(data_dir=str(tmp_path_factory.mktemp("master")),
                             mqtt=MqttSettings(mosquitto.url, base_nodes=BASE_NODES,
                                               resend_s=RESEND_S))
    with serve(workers=1, queue_size=8, fleet_settings=settings) as (url, app):
        assert httpx.put(f"{url}/v1/maps/site", json=SITE, timeout=60).status_code == 201
        plan = httpx.post(f"{url}/v1/plans", json=PLAN, timeout=120)
        assert plan.status_code == 200, plan.text
        yield url, app, plan.json()["id"]


@contextmanager
def vehicle(live, serial: str, **options):
    url = live[1].state.fleet.master.broker
    fake = FakeVehicle(f"mqtt://{url.host}:{url.port}", serial, **options)
    try:
        until(lambda: httpx.get(f"{live[0]}/v1/vehicles/acme/{serial}").status_code == 200,
              "master control to hear the vehicle")
        hello = until(fake.actions, "the stateRequest to a vehicle without a state")
        assert [a["actions"][0]["actionType"] for a in hello] == ["stateRequest"]
        yield fake
    finally:
        assert not fake.invalid, fake.invalid
        fake.close()


def dispatch(live, serial: str, body: dict | None = None) -> httpx.Response:
    return httpx.post(f"{live[0]}/v1/vehicles/acme/{serial}/orders",
                      json=body or {"plan_id": live[2], "controller": CONTROLLER}, timeout=120)


def status(live, serial: str, dispatch_id: str) -> dict:
    answer = httpx.get(f"{live[0]}/v1/vehicles/acme/{serial}/orders/{dispatch_id}")
    assert answer.status_code == 200, answer.text
    return answer.json()


def accepted(live, fake, serial: str) -> tuple[dict, dict]:
    """A plan dispatched to the fake vehicle, which reports it taken at its first node: the
    dispatch and the order as received."""
    fake.state()
    dispatched = dispatch(live, serial).json()
    first = until(fake.orders, "the order")[0]
    fake.at(first, 0)
    until(lambda: status(live, serial, dispatched["id"])["status"] == "accepted", "accepted")
    return dispatched, first


def merged(sent: dict, update: dict) -> dict:
    """What the vehicle knows of the order after `update`: the nodes and edges before the
    stitching node, then the update's."""
    stitch = next(i for i, n in enumerate(sent["nodes"])
                  if n["nodeId"] == update["nodes"][0]["nodeId"])
    assert sent["nodes"][stitch] == update["nodes"][0] | {"released": True}
    return update | {"nodes": sent["nodes"][:stitch] + update["nodes"],
                     "edges": sent["edges"][:stitch] + update["edges"]}


def drive(fake: FakeVehicle, known: dict) -> dict:
    """Report reaching the end of the base until master control has released the whole order
    (each update stitched on what the vehicle knows); the order the vehicle then knows."""
    while not all(n["released"] for n in known["nodes"]):
        at = max(i for i, n in enumerate(known["nodes"]) if n["released"])  # end of base
        fake.at(known, at)
        update = until(lambda k=known: [o for o in fake.orders()
                                        if o["orderUpdateId"] == k["orderUpdateId"] + 1],
                       "the next update")[0]
        assert update["nodes"][0]["nodeId"] == known["nodes"][at]["nodeId"]
        known = merged(known, update)
        fake.at(known, at)  # acknowledged, still at the stitching node
    return known


def test_master_control_hears_each_vehicle_and_lists_it(live):
    with vehicle(live, "listed") as fake:
        fake.state(x=0.5, y=0.25)
        vehicles = httpx.get(f"{live[0]}/v1/vehicles").json()["vehicles"]
        mine = next(v for v in vehicles if v["serial_number"] == "listed")
        assert mine["connection"]["connectionState"] == "ONLINE"
        assert mine["factsheet"]["typeSpecification"]["agvKinematic"] == "OMNI"
        one = until(lambda: httpx.get(f"{live[0]}/v1/vehicles/acme/listed").json()["state"],
                    "the state")
        assert one["agvPosition"]["x"] == 0.5 and one["maps"][0]["mapId"] == "site"
    assert httpx.get(f"{live[0]}/v1/vehicles/acme/never").status_code == 404


def test_an_instant_action_to_a_vehicle_never_heard_from_is_404_and_not_sent(live):
    """As GET and orders are: a misspelt serial number is not sent a message no one reads."""
    mark = []
    listener = Broker.from_url(f"mqtt://{live[1].state.fleet.master.broker.host}:"
                               f"{live[1].state.fleet.master.broker.port}").client("listener")
    listener.on_message = lambda _c, _u, message: mark.append(message.topic)
    listener.on_connect = lambda client, *_: client.subscribe(
        topic(INTERFACE, "acme", "unheard", "instantActions"))
    listener.connect("127.0.0.1", live[1].state.fleet.master.broker.port)
    listener.loop_start()
    try:
        until(listener.is_connected, "the listener")
        time.sleep(0.5)  # subscribed
        answer = httpx.post(f"{live[0]}/v1/vehicles/acme/unheard/instant-actions",
                            json={"action_type": "stateRequest"})
        assert (answer.status_code, answer.json()["code"]) == (404, "NOT_FOUND"), answer.text
        assert "nothing heard from acme/unheard" in answer.json()["detail"]
        time.sleep(1.0)
        assert mark == []
    finally:
        listener.disconnect()
        listener.loop_stop()


def test_a_stored_plan_goes_out_as_a_base_and_a_horizon_extended_by_stitched_updates(live):
    with vehicle(live, "driver") as fake:
        fake.state()
        answer = dispatch(live, "driver")
        assert answer.status_code == 202, answer.text
        dispatched = answer.json()
        assert dispatched["status"] == "sent" and dispatched["nodes"] > BASE_NODES + 2
        first = until(fake.orders, "the order")[0]
        assert first["orderId"] == dispatched["id"] and first["orderUpdateId"] == 0
        released = [n["released"] for n in first["nodes"]]
        assert released == [True] * (BASE_NODES + 1) + [False] * (len(released) - BASE_NODES - 1)
        assert [e["released"] for e in first["edges"]] == released[1:]
        assert first["nodes"][0]["nodePosition"]["mapId"] == "site"
        fake.at(first, 0)
        until(lambda: status(live, "driver", first["orderId"])["status"] == "accepted",
              "accepted")
        known = drive(fake, first)
        assert len(known["nodes"]) == dispatched["nodes"]
        assert [n["sequenceId"] for n in known["nodes"]] == [2 * i for i in range(
            len(known["nodes"]))]
        fake.at(known, len(known["nodes"]) - 1)
        done = until(lambda: (s := status(live, "driver", first["orderId"]))["status"]
                     == "finished" and s, "finished")
        assert done["released_nodes"] == done["nodes"]
        assert [o["headerId"] for o in fake.orders()] == list(range(len(fake.orders())))


def test_a_replan_changes_only_the_horizon(live):
    with vehicle(live, "replanned") as fake:
        dispatched, first = accepted(live, fake, "replanned")
        goal = {"x": 2.2, "y": -0.5}
        answer = httpx.post(f"{live[0]}/v1/vehicles/acme/replanned/orders/"
                            f"{dispatched['id']}/replan", json={"goal": goal}, timeout=120)
        assert answer.status_code == 202, answer.text
        assert (answer.json()["order_update_id"], answer.json()["replan"]) == (1, "horizon")
        replanned = answer.json()["plan_id"]
        assert replanned != dispatched["plan_id"]  # the plan from the base's last node
        later = status(live, "replanned", dispatched["id"])
        assert (later["plan_id"], later["order_update_id"]) == (replanned, 1)
        assert httpx.get(f"{live[0]}/v1/plans/{replanned}").status_code == 200
        update = until(lambda: [o for o in fake.orders() if o["orderUpdateId"] == 1],
                       "the replanned update")[0]
        known = merged(first, update)  # stitched at the base's last node, the base as sent
        base = [n for n in first["nodes"] if n["released"]]
        assert known["nodes"][:len(base)] == base
        assert not any(n["released"] for n in update["nodes"][1:])  # only the horizon is new
        end = known["nodes"][-1]["nodePosition"]
        assert (end["x"], end["y"]) == pytest.approx((goal["x"], goal["y"]), abs=1e-6)
        fake.at(known, 0)
        known = drive(fake, known)
        assert [n["sequenceId"] for n in known["nodes"]] == [2 * i for i in range(
            len(known["nodes"]))]
        assert len({n["nodeId"] for n in known["nodes"]}) == len(known["nodes"])
        fake.at(known, len(known["nodes"]) - 1)
        until(lambda: status(live, "replanned", dispatched["id"])["status"] == "finished",
              "finished")
        ended = httpx.post(f"{live[0]}/v1/vehicles/acme/replanned/orders/"
                           f"{dispatched['id']}/replan", json={"goal": goal}, timeout=120)
        assert (ended.status_code, ended.json()["code"]) == (409, "VEHICLE_BUSY")


def test_an_order_is_sent_again_until_the_state_shows_it(live):
    with vehicle(live, "deaf") as fake:
        fake.state()
        dispatched = dispatch(live, "deaf").json()
        repeats = until(lambda: len(fake.orders()) >= 3 and fake.orders(), "resends")
        assert {(o["orderId"], o["orderUpdateId"]) for o in repeats} == {(dispatched["id"], 0)}
        assert [o["headerId"] for o in repeats[:3]] == [0, 1, 2]
        fake.at(repeats[0], 0)
        until(lambda: status(live, "deaf", dispatched["id"])["status"] == "accepted",
              "accepted")
        seen = len(fake.orders())
        time.sleep(4 * RESEND_S)  # several resend periods: nothing more is sent
        assert len(fake.orders()) == seen


def test_a_rejection_carries_the_vehicles_errors(live):
    with vehicle(live, "picky") as fake:
        fake.state()
        dispatched = dispatch(live, "picky").json()
        until(fake.orders, "the order")
        error = {"errorType": "orderError", "errorLevel": "WARNING",
                 "errorDescription": "cannot use the trajectory",
                 "errorReferences": [{"referenceKey": "orderId",
                                      "referenceValue": dispatched["id"]}]}
        fake.state(errors=[error])
        rejected = until(lambda: (s := status(live, "picky", dispatched["id"]))["status"]
                         == "rejected" and s, "rejected")
        assert rejected["errors"] == [error]
        assert dispatch(live, "picky").status_code == 202  # the vehicle is free again


def test_a_fatal_error_naming_the_order_fails_the_dispatch_and_frees_the_vehicle(live):
    """A vehicle that took the order and then stops with a FATAL error naming it (the
    simulated vehicle's nodeDeviationError) will not go on: the dispatch is failed, carries
    the error, and no longer holds the vehicle busy."""
    with vehicle(live, "stumbled") as fake:
        dispatched, first = accepted(live, fake, "stumbled")
        error = {"errorType": "nodeDeviationError", "errorLevel": "FATAL",
                 "errorDescription": "passed node n1 0.2 m off",
                 "errorReferences": [{"referenceKey": "orderId",
                                      "referenceValue": dispatched["id"]},
                                     {"referenceKey": "nodeId",
                                      "referenceValue": first["nodes"][1]["nodeId"]}]}
        fake.at(first, 0, errors=[error])
        failed = until(lambda: (s := status(live, "stumbled", dispatched["id"]))["status"]
                       == "failed" and s, "failed")
        assert failed["errors"] == [error]
        again = dispatch(live, "stumbled")
        assert again.status_code == 202, again.text


def test_the_errors_naming_a_running_order_are_carried_and_a_fatal_one_fails_it():
    warning = {"errorType": "lowBattery", "errorLevel": "WARNING", "errorReferences": [
        {"referenceKey": "orderId", "referenceValue": "o"}]}
    fatal = {"errorType": "corridorError", "errorLevel": "FATAL", "errorReferences": [
        {"referenceKey": "orderId", "referenceValue": "o"},
        {"referenceKey": "edgeId", "referenceValue": "o-e0"}]}
    unnamed = {"errorType": "corridorError", "errorLevel": "FATAL"}
    running = {"orderId": "o", "orderUpdateId": 0, "lastNodeId": "o-n0",
               "lastNodeSequenceId": 0}  # the base (2 nodes) still one ahead: no update
    taken = _stored("accepted")
    assert rules.advance(taken, running | {"errors": [warning, unnamed]}, 1.0, 1,
                         5.0).values == {"errors": [warning]}
    assert rules.advance(_stored("accepted", errors=[warning]), running | {"errors": []}, 1.0,
                         1, 5.0).values == {"errors": []}  # gone from the state: gone here
    assert rules.advance(taken, running | {"errors": [warning, fatal]}, 1.0, 1,
                         5.0).values == {"status": "failed", "errors": [warning, fatal]}


@pytest.mark.parametrize("case", ["start", "robot", "map", "busy"])
def test_a_plan_the_vehicle_cannot_drive_is_refused(live, case):
    factsheet = None
    if case == "robot":  # a wider vehicle
        wider = PLAN | {"robot": {"half_width": 0.2}}
        factsheet = valid(factsheet_from_robot(build_robot(PlanRequest.model_validate(
            wider)), manufacturer="acme") | {"timestamp": "2026-01-01T00:00:00.000Z"},
            "factsheet")
    with vehicle(live, f"refuse-{case}", factsheet=factsheet) as fake:
        fake.state(**{"start": {"x": 0.5}, "map": {"maps": (("site", "2"),)}}.get(case, {}))
        until(lambda: httpx.get(f"{live[0]}/v1/vehicles/acme/refuse-{case}").json()["state"],
              "the state")
        if case == "busy":
            assert dispatch(live, "refuse-busy").status_code == 202
        answer = dispatch(live, f"refuse-{case}")
        code = {"start": "START_NOT_AT_VEHICLE", "robot": "ROBOT_MISMATCH",
                "map": "MAP_MISMATCH", "busy": "VEHICLE_BUSY"}[case]
        assert (answer.status_code, answer.json()["code"]) == (
            409 if case == "busy" else 422, code), answer.text
        assert len(until(fake.orders, "one order") if case == "busy" else fake.orders()) \
            == (1 if case == "busy" else 0)


def test_an_order_request_names_one_stored_plan_or_a_goal(live):
    with vehicle(live, "asked") as fake:
        fake.state()
        until(lambda: httpx.get(f"{live[0]}/v1/vehicles/acme/asked").json()["state"],
              "the state")
        both = dispatch(live, "asked", {"plan_id": live[2], "goal": {"x": 1.0, "y": 0.0},
                                        "controller": CONTROLLER})
        neither = dispatch(live, "asked", {"controller": CONTROLLER})
        for answer in (both, neither):
            assert (answer.status_code, answer.json()["code"]) == (422, "INVALID_REQUEST")
        unknown = dispatch(live, "asked", {"plan_id": "no-such-plan", "controller": CONTROLLER})
        assert (unknown.status_code, unknown.json()["code"]) == (404, "NOT_FOUND")
        assert unknown.json()["errors"][0]["field"] == "plan_id"
        assert fake.orders() == []


@pytest.mark.parametrize("name", ["a+b", "a%23b"])
def test_a_vehicle_name_with_a_wildcard_is_refused(live, name):
    for answer in (httpx.get(f"{live[0]}/v1/vehicles/acme/{name}"),
                   httpx.post(f"{live[0]}/v1/vehicles/{name}/x/instant-actions",
                              json={"action_type": "stateRequest"})):
        assert (answer.status_code, answer.json()["code"]) == (422, "INVALID_REQUEST")


def test_instant_actions_are_published_and_cancel_order_ends_the_dispatch(live):
    with vehicle(live, "acted") as fake:
        fake.state()
        dispatched = dispatch(live, "acted").json()
        order = until(fake.orders, "the order")[0]
        fake.at(order, 0)
        sent = {}
        for action_type, parameters in (
                ("startPause", {}), ("stopPause", {}), ("stateRequest", {}),
                ("factsheetRequest", {}),
                ("initPosition", {"x": 0.0, "y": 0.0, "theta": 0.0, "mapId": "site",
                                  "lastNodeId": ""}),
                ("cancelOrder", {})):
            answer = httpx.post(f"{live[0]}/v1/vehicles/acme/acted/instant-actions",
                                json={"action_type": action_type, "parameters": parameters})
            assert answer.status_code == 202, answer.text
            sent[action_type] = answer.json()["action_id"]
        actions = until(lambda: len(fake.actions()) == 7 and fake.actions(), "six actions")
        assert [a["actions"][0]["actionType"] for a in actions[1:]] == list(sent)
        assert [a["headerId"] for a in actions] == list(range(7))  # after the stateRequest
        assert {p["key"]: p["value"] for p in actions[5]["actions"][0]["actionParameters"]} \
            == {"x": 0.0, "y": 0.0, "theta": 0.0, "mapId": "site", "lastNodeId": ""}
        assert status(live, "acted", dispatched["id"])["status"] == "accepted"
        fake.state(action_states=[{"actionId": sent["cancelOrder"], "actionType": "cancelOrder",
                                   "actionStatus": "FINISHED"}])
        until(lambda: status(live, "acted", dispatched["id"])["status"] == "cancelled",
              "cancelled")


@pytest.mark.parametrize(("parameters", "field"), [
    ('{"x": "abc", "y": 1e400}', "parameters.y"), ('{"x": NaN}', "parameters.x"),
    ('{"theta": -1e999}', "parameters.theta"), ('{"x": Infinity}', "parameters.x")])
def test_an_instant_action_with_a_number_json_cannot_carry_is_refused(live, parameters,
                                                                      field):
    """1e400, -1e999 and NaN would go out as Infinity and NaN tokens: not JSON."""
    with vehicle(live, "unsent") as fake:
        answer = httpx.post(f"{live[0]}/v1/vehicles/acme/unsent/instant-actions",
                            content='{"action_type": "initPosition", "parameters": '
                                    f'{parameters}}}',
                            headers={"content-type": "application/json"})
        assert answer.status_code == 422, answer.text
        assert answer.headers["content-type"] == "application/problem+json"
        assert (answer.json()["code"], [e["field"] for e in answer.json()["errors"]]) == (
            "INVALID_REQUEST", [field])
        time.sleep(2 * RESEND_S)
        assert [a["actions"][0]["actionType"] for a in fake.actions()] == ["stateRequest"]


def test_a_goal_is_planned_from_where_the_vehicle_is(live):
    with vehicle(live, "goer") as fake:
        fake.state(x=0.2, y=0.1)
        answer = dispatch(live, "goer", {"goal": {"x": 1.8, "y": 0.9},
                                         "controller": CONTROLLER})
        assert answer.status_code == 202, answer.text
        order = until(fake.orders, "the order")[0]
        start = order["nodes"][0]["nodePosition"]
        assert (start["x"], start["y"]) == pytest.approx((0.2, 0.1), abs=1e-9)
        plan = httpx.get(f"{live[0]}/v1/plans/{answer.json()['plan_id']}").json()
        assert plan["map"] == {"id": "site", "version": 1}


def test_a_goal_heading_is_turned_to_by_optimal_and_refused_for_a_controller_that_holds_it(
        live):
    """goal.theta was dropped: the plan held the vehicle's heading and the dispatch finished
    there (outsider probe). optimal now plans it with a free heading; a controller that holds
    the heading is refused, naming goal.theta."""
    with vehicle(live, "turner") as fake:
        fake.state(x=0.2, y=0.1)
        held = dispatch(live, "turner", {"goal": {"x": 1.8, "y": 0.9, "theta": 0.5},
                                         "controller": "direct"})
        assert held.status_code == 422, held.text
        assert [e["field"] for e in held.json()["errors"]] == ["goal.theta"]
        answer = dispatch(live, "turner", {"goal": {"x": 1.8, "y": 0.9, "theta": 0.5},
                                           "controller": "optimal"})
        assert answer.status_code == 202, answer.text
        order = until(fake.orders, "the order")[0]
        assert order["nodes"][-1]["nodePosition"]["theta"] == pytest.approx(0.5, abs=1e-6)
        plan = httpx.get(f"{live[0]}/v1/plans/{answer.json()['plan_id']}").json()
        assert plan["controllers"]["optimal"]["metrics"]["optimal"]["heading"] == "free"


def test_without_the_broker_sending_is_503_and_a_restart_loses_and_repeats_nothing(
        live, mosquitto):
    with vehicle(live, "survivor") as fake:
        dispatched, first = accepted(live, fake, "survivor")
        mosquitto.stop()
        refused = until(lambda: (a := httpx.post(
            f"{live[0]}/v1/vehicles/acme/survivor/instant-actions",
            json={"action_type": "stateRequest"})).status_code == 503 and a, "503")
        assert refused.json()["code"] == "BROKER_UNAVAILABLE" and "Retry-After" in \
            refused.headers
        assert dispatch(live, "survivor").json()["code"] == "BROKER_UNAVAILABLE"
        mosquitto.start()
        until(lambda: fake.connects >= 2, "the vehicle to reconnect")
        until(lambda: live[1].state.fleet.master.connected, "master control to reconnect")
        known = drive(fake, first)
        fake.at(known, len(known["nodes"]) - 1)
        until(lambda: status(live, "survivor", dispatched["id"])["status"] == "finished",
              "finished")
        updates = [(o["orderId"], o["orderUpdateId"]) for o in fake.orders()]
        assert {u[0] for u in updates} == {dispatched["id"]}  # one order, no second one
        ids = sorted({u[1] for u in updates})
        assert ids == list(range(len(ids)))  # no update lost
        by_update = {}
        for o in fake.orders():  # a repeat is the same update, never another one
            body = {k: v for k, v in o.items() if k not in ("headerId", "timestamp")}
            assert by_update.setdefault(o["orderUpdateId"], body) == body


def test_a_vehicle_gone_without_a_word_shows_its_will(live):
    with vehicle(live, "lost") as fake:
        fake.client.loop_stop()
        fake.client.socket().close()  # no DISCONNECT: the broker publishes the will
        until(lambda: httpx.get(f"{live[0]}/v1/vehicles/acme/lost").json()["connection"]
              ["connectionState"] == "CONNECTIONBROKEN", "CONNECTIONBROKEN")


def _stored(status: str = "sent", **fields) -> Stored:
    nodes = [{"nodeId": f"o-n{i}", "sequenceId": 2 * i} for i in range(5)]
    return Stored(**{"id": "o", "owner": "", "manufacturer": "acme", "serial_number": "1",
                     "plan_id": "p", "controller": CONTROLLER, "order": {"nodes": nodes,
                                                                          "edges": []},
                     "status": status, "order_update_id": 0, "base_from": 0, "released": 2,
                     "errors": [], "cancel_action": None, "sent_at": 0.0, "created": 0.0,
                     "updated": 0.0} | fields)


def test_which_errors_reject_an_order_and_which_answers_cancel_it():
    refusing = {"errorType": "orderError", "errorLevel": "WARNING"}
    other = {"errorType": "orderError", "errorLevel": "WARNING", "errorReferences": [
        {"referenceKey": "orderId", "referenceValue": "another"}]}
    untaken = {"orderId": "", "orderUpdateId": 0}
    assert rules.advance(_stored(), untaken | {"errors": [refusing]}, 1.0, 2, 5.0).values == {
        "status": "rejected", "errors": [refusing]}
    assert rules.advance(_stored(), untaken | {"errors": [other]}, 1.0, 2, 5.0).values == {}
    running = {"orderId": "o", "orderUpdateId": 0, "lastNodeId": "o-n0",
               "lastNodeSequenceId": 0, "errors": [refusing]}  # taken: not about this order
    assert rules.advance(_stored(), running, 1.0, 1, 5.0).values == {"status": "accepted"}
    cancel = _stored(cancel_action="c")
    failed = {"actionStates": [{"actionId": "c", "actionStatus": "FAILED"}]}
    assert rules.advance(cancel, untaken | failed, 1.0, 2, 5.0).values == {
        "status": "cancelled"}
    assert rules.advance(cancel, running | failed, 1.0, 1, 5.0).values == {
        "status": "accepted"}  # the cancel failed on the running order: it goes on
    assert rules.advance(cancel, untaken | {"errors": [{"errorType": "noOrderToCancel",
                                                        "errorLevel": "WARNING"}]},
                         1.0, 2, 5.0).values == {"status": "cancelled"}


def test_without_mqtt_there_are_no_vehicles(url):
    assert httpx.get(f"{url}/v1/vehicles").json() == {"vehicles": []}
    answer = httpx.get(f"{url}/v1/vehicles/acme/one")
    assert (answer.status_code, answer.json()["code"]) == (404, "NOT_FOUND")
