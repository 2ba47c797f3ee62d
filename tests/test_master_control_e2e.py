"""End to end over a real Mosquitto: a plan on a stored map, dispatched by master control
(`mecaplan serve --mqtt`), driven by the simulated vehicle (`mecaplan vehicle`, its own
process), whose last state reports the order finished at the goal."""

from __future__ import annotations

import json
import threading

import httpx
import numpy as np

from service.fleet.settings import FleetSettings, MqttSettings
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


def test_a_dispatched_plan_is_driven_to_its_goal_by_the_simulated_vehicle(broker, tmp_path):
    settings = FleetSettings(data_dir=str(tmp_path), mqtt=MqttSettings(
        broker.url, base_nodes=1, resend_s=1.0))
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (url, app):
        assert httpx.put(f"{url}/v1/maps/site", json=SITE, timeout=60).status_code == 201
        plan = httpx.post(f"{url}/v1/plans", json=PLAN, timeout=120).json()
        orders, lock = [], threading.Lock()
        master = app.state.fleet.master
        # what master control publishes, as the vehicle receives it
        watcher = type(master.broker).from_url(broker.url).client("watcher")

        def received(_client, _userdata, message) -> None:
            with lock:
                orders.append(json.loads(message.payload))

        watcher.on_message = received
        watcher.connect("127.0.0.1", broker.port)
        watcher.subscribe("uagv/v2/acme/e2e/order", 0)
        watcher.loop_start()
        vehicle = start_vehicle(broker.url, "e2e", "--map", "site", "--map-version", "1",
                                "--speed", "20")
        try:
            until(lambda: (httpx.get(f"{url}/v1/vehicles/acme/e2e").json().get("state")
                           or {}).get("maps"), "the vehicle's state", timeout=120)
            answer = httpx.post(f"{url}/v1/vehicles/acme/e2e/orders", timeout=120,
                                json={"plan_id": plan["id"], "controller": "mpc"})
            assert answer.status_code == 202, answer.text
            dispatched = answer.json()
            assert dispatched["nodes"] > 2  # so the base is extended by updates
            done = until(lambda: (s := httpx.get(f"{url}/v1/vehicles/acme/e2e/orders/"
                                                 f"{dispatched['id']}").json())["status"]
                         in ("finished", "rejected", "cancelled") and s, "the end",
                         timeout=300)
            assert done["status"] == "finished", done
            last = httpx.get(f"{url}/v1/vehicles/acme/e2e").json()["state"]
        finally:
            stop(vehicle)
            watcher.disconnect()
            watcher.loop_stop()
        with lock:
            sent = list(orders)
        assert all(not list(validator("order").iter_errors(o)) for o in sent)
        assert max(o["orderUpdateId"] for o in sent) >= 1  # the base grew by updates
        whole = sent[-1]["nodes"][-1]
        assert last["orderId"] == dispatched["id"] and last["errors"] == []
        assert last["lastNodeId"] == whole["nodeId"]
        goal = whole["nodePosition"]
        length = httpx.get(f"{url}/v1/plans/{plan['id']}").json()["path"]["length"]
        reached = np.hypot(last["agvPosition"]["x"] - goal["x"],
                           last["agvPosition"]["y"] - goal["y"])
        assert reached <= min(TOLERANCES.final_error_m(length), goal["allowedDeviationXY"])
