"""End to end over a real Mosquitto: a plan on a stored map, dispatched by master control
(`mecaplan serve --mqtt`), driven by the simulated vehicle (`mecaplan vehicle`, its own
process), whose last state reports the order finished at the goal."""

from __future__ import annotations

import json
import threading
import time

import httpx
import numpy as np

from service.fleet.settings import FleetSettings, MqttSettings
from service.formats.vda5050_mqtt import Broker
from service.formats.vda5050_schema import validator
from sim.validate import TOLERANCES
from tests.support.server import serve
from tests.support.vehicle import start_vehicle, stop
from tests.test_master_control import until

SITE = {"format": "obstacles", "obstacles": [
    {"type": "rectangle", "min": [1.2, -2.0], "max": [1.6, -0.2]},
    {"type": "rectangle", "min": [1.2, 0.85], "max": [1.6, 2.0]}]}
PLAN = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.8, "y": -0.9}, "map": {"id": "site"},
        "bounds": {"min": [-1.0, -1.5], "max": [4.0, 1.5]}, "clearance": 0.05,
        "planner": {"algorithm": "rrtconnect", "seed": 3}, "validate": False,
        "controllers": ["mpc"]}


def run(broker, tmp_path, speed: str, mid_order=None) -> tuple[list, dict, dict, float]:
    """A plan on a stored map dispatched to `mecaplan vehicle` until its dispatch ends, with
    `mid_order()` called once the vehicle drives: the orders published, the dispatch, the
    vehicle's last state and the plan's path length."""
    settings = FleetSettings(data_dir=str(tmp_path), mqtt=MqttSettings(
        broker.url, base_nodes=1, resend_s=1.0))
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (url, _):
        assert httpx.put(f"{url}/v1/maps/site", json=SITE, timeout=60).status_code == 201
        plan = httpx.post(f"{url}/v1/plans", json=PLAN, timeout=120).json()
        orders, lock = [], threading.Lock()

        def received(_client, _userdata, message) -> None:
            with lock:
                orders.append(json.loads(message.payload))

        # what master control publishes, as the vehicle receives it
        watcher = Broker.from_url(broker.url).client("watcher")
        watcher.on_message = received
        watcher.reconnect_delay_set(1, 1)  # back on the broker before the others, after a restart
        watcher.on_connect = lambda client, *_: client.subscribe("uagv/v2/acme/e2e/order", 0)
        watcher.connect("127.0.0.1", broker.port)
        watcher.loop_start()
        vehicle = start_vehicle(broker.url, "e2e", "--map", "site", "--map-version", "1",
                                "--speed", speed)
        try:
            until(lambda: (httpx.get(f"{url}/v1/vehicles/acme/e2e").json().get("state")
                           or {}).get("maps"), "the vehicle's state", timeout=120)
            answer = httpx.post(f"{url}/v1/vehicles/acme/e2e/orders", timeout=120,
                                json={"plan_id": plan["id"], "controller": "mpc"})
            assert answer.status_code == 202, answer.text
            dispatched = answer.json()
            assert dispatched["nodes"] > 2  # so the base is extended by updates
            if mid_order is not None:
                until(lambda: httpx.get(f"{url}/v1/vehicles/acme/e2e").json()["state"]
                      ["driving"], "the vehicle to drive")
                mid_order()
            done = until(lambda: (s := httpx.get(f"{url}/v1/vehicles/acme/e2e/orders/"
                                                 f"{dispatched['id']}").json())["status"]
                         in ("finished", "rejected", "cancelled") and s, "the end",
                         timeout=300)
            last = httpx.get(f"{url}/v1/vehicles/acme/e2e").json()["state"]
            length = httpx.get(f"{url}/v1/plans/{plan['id']}").json()["path"]["length"]
        finally:
            stop(vehicle)
            watcher.disconnect()
            watcher.loop_stop()
        with lock:
            return list(orders), done, last, length


def finished_at_the_goal(orders: list, done: dict, last: dict, length: float) -> None:
    assert done["status"] == "finished", done
    assert all(not list(validator("order").iter_errors(o)) for o in orders)
    assert {o["orderId"] for o in orders} == {done["id"]}
    assert max(o["orderUpdateId"] for o in orders) == done["order_update_id"] >= 1
    whole = orders[-1]["nodes"][-1]
    assert last["orderId"] == done["id"] and last["errors"] == []
    assert last["lastNodeId"] == whole["nodeId"]
    goal = whole["nodePosition"]
    reached = np.hypot(last["agvPosition"]["x"] - goal["x"],
                       last["agvPosition"]["y"] - goal["y"])
    assert reached <= min(TOLERANCES.final_error_m(length), goal["allowedDeviationXY"])


def test_a_dispatched_plan_is_driven_to_its_goal_by_the_simulated_vehicle(broker, tmp_path):
    finished_at_the_goal(*run(broker, tmp_path, "20"))


def test_the_broker_killed_and_restarted_mid_order_loses_and_repeats_nothing(
        broker, tmp_path):
    def restart() -> None:
        broker.stop()
        time.sleep(2.0)  # the vehicle drives on to the end of its base, then waits
        broker.start()

    orders, done, last, length = run(broker, tmp_path, "2", mid_order=restart)
    finished_at_the_goal(orders, done, last, length)
    by_update = {}
    for order in orders:  # each update sent is one update, repeats of it identical
        body = {k: v for k, v in order.items() if k not in ("headerId", "timestamp")}
        assert by_update.setdefault(order["orderUpdateId"], body) == body
    assert sorted(by_update) == list(range(len(by_update)))
    assert last["orderUpdateId"] == done["order_update_id"]  # the vehicle has the last one
