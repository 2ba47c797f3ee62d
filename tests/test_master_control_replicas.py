"""Master control with several replicas: dispatches in the shared store, one publisher per
vehicle under a database lease, every replica hearing the vehicles and serving the reads."""

from __future__ import annotations

import time

import httpx

from service.fleet.settings import FleetSettings, MqttSettings
from service.fleet.store import Store
from tests.support.broker import Broker as MosquittoBroker
from tests.support.broker import broker_binary
from tests.support.server import serve
from tests.test_fleet import postgres  # noqa: F401  (the fixture)
from tests.test_master_control import CONTROLLER, PLAN, SITE, FakeVehicle, until


def test_a_vehicle_lease_has_one_holder_until_it_runs_out(tmp_path):
    url = f"sqlite:///{tmp_path / 'leases.db'}"
    first, second = Store(url, 86400), Store(url, 86400)
    assert first.take_vehicle_lease("acme", "1", "a", 0.5)
    assert not second.take_vehicle_lease("acme", "1", "b", 0.5)
    assert second.take_vehicle_lease("acme", "2", "b", 0.5)  # per vehicle
    assert first.take_vehicle_lease("acme", "1", "a", 0.5)  # renewed by its holder
    time.sleep(0.6)
    assert second.take_vehicle_lease("acme", "1", "b", 0.5)  # ran out: taken over
    assert not first.take_vehicle_lease("acme", "1", "a", 0.5)
    second.release_vehicle_leases("b")
    assert first.take_vehicle_lease("acme", "1", "a", 0.5)
    first.close()
    second.close()


def test_two_replicas_on_postgres_publish_each_order_once_and_both_serve_it(
        postgres, tmp_path):  # noqa: F811
    broker = MosquittoBroker(broker_binary()).start()
    try:
        def replica():
            return serve(workers=1, queue_size=4, fleet_settings=FleetSettings(
                data_dir=str(tmp_path), database_url=postgres,
                mqtt=MqttSettings(broker.url, base_nodes=2, resend_s=0.5)))

        with replica() as (a, _), replica() as (b, _):
            assert httpx.put(f"{a}/v1/maps/site", json=SITE, timeout=60).status_code == 201
            plan = httpx.post(f"{b}/v1/plans", json=PLAN, timeout=120).json()
            fake = FakeVehicle(broker.url, "shared")
            try:
                fake.state()
                for replica_url in (a, b):  # every replica hears the vehicle
                    until(lambda u=replica_url: httpx.get(
                        f"{u}/v1/vehicles/acme/shared").status_code == 200, "heard")
                dispatched = httpx.post(f"{a}/v1/vehicles/acme/shared/orders", json={
                    "plan_id": plan["id"], "controller": CONTROLLER}, timeout=120).json()
                first = until(fake.orders, "the order")[0]
                fake.at(first, 0)
                for replica_url in (a, b):  # the dispatch is in the store: both show it
                    until(lambda u=replica_url: httpx.get(
                        f"{u}/v1/vehicles/acme/shared/orders/{dispatched['id']}").json()
                        ["status"] == "accepted", "accepted")
                time.sleep(1.0)  # two replicas polling: still one publisher
                orders = fake.orders()
                assert [o["headerId"] for o in orders] == list(range(len(orders)))
                assert {(o["orderId"], o["orderUpdateId"]) for o in orders} == {
                    (dispatched["id"], 0)}
                assert not fake.invalid, fake.invalid
            finally:
                fake.close()
    finally:
        broker.close()
