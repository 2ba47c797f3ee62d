"""Master control with several replicas: dispatches in the shared store, one publisher per
vehicle under a database lease, every replica hearing the vehicles and serving the reads."""

from __future__ import annotations

import time
from contextlib import ExitStack

import httpx
import sqlalchemy as sa

from service.fleet.settings import FleetSettings, MqttSettings
from service.fleet.store import SCHEMA_VERSION, Store
from tests.support.broker import Broker as MosquittoBroker
from tests.support.broker import broker_binary
from tests.support.server import serve
from tests.support.store import left_at_version
from tests.test_fleet import postgres  # noqa: F401  (the fixture)
from tests.test_master_control import (
    CONTROLLER,
    PLAN,
    SITE,
    FakeVehicle,
    merged,
    status,
    until,
)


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


def test_headerids_are_counted_in_the_store_per_vehicle_and_topic(tmp_path):
    url = f"sqlite:///{tmp_path / 'headers.db'}"
    first, second = Store(url, 86400), Store(url, 86400)
    counted = [first.next_header_id("acme", "1", "order"),
               second.next_header_id("acme", "1", "order"),
               first.next_header_id("acme", "1", "instantActions"),
               second.next_header_id("acme", "2", "order"),
               first.next_header_id("acme", "1", "order")]
    assert counted == [0, 1, 0, 0, 2]
    first.close()
    second.close()


def test_a_version_5_database_gains_the_headerid_counts(tmp_path):
    url = f"sqlite:///{tmp_path / 'mecaplan.db'}"
    left_at_version(url, 5, "DROP TABLE header_ids")
    store = Store(url, retention_s=86400)
    assert store.version() == SCHEMA_VERSION == 6
    assert [store.next_header_id("acme", "1", "order") for _ in range(2)] == [0, 1]
    store.close()


def test_headerids_go_on_increasing_when_another_replica_takes_the_vehicle(tmp_path):
    """Replica a sends the order and holds the vehicle; b starts, and takes the vehicle over
    when a stops: b's order update and instant actions count on from a's headerIds (both
    replicas over one SQLite file)."""
    broker = MosquittoBroker(broker_binary()).start()
    try:
        def replica(name: str):
            return serve(workers=1, queue_size=4, fleet_settings=FleetSettings(
                data_dir=str(tmp_path), replica=name,
                mqtt=MqttSettings(broker.url, base_nodes=2, resend_s=0.5)))

        fake = None
        with ExitStack() as first:
            a = first.enter_context(replica("a"))[0]
            assert httpx.put(f"{a}/v1/maps/site", json=SITE, timeout=60).status_code == 201
            plan = httpx.post(f"{a}/v1/plans", json=PLAN, timeout=120).json()
            fake = FakeVehicle(broker.url, "handed")
            fake.state()
            until(lambda: httpx.get(f"{a}/v1/vehicles/acme/handed").json().get("state"),
                  "a to hear the state")
            dispatched = httpx.post(f"{a}/v1/vehicles/acme/handed/orders", json={
                "plan_id": plan["id"], "controller": CONTROLLER}, timeout=120).json()
            order = until(fake.orders, "the order")[0]
            fake.at(order, 0)
            until(lambda: status((a,), "handed", dispatched["id"])["status"] == "accepted",
                  "accepted")
            with replica("b") as (b, _):
                until(lambda: len(fake.actions()) == 2, "b's stateRequest")
                first.close()  # a stops and hands the vehicle's lease back
                fake.at(order, 1)  # the vehicle goes on: b extends the base
                update = until(lambda: [o for o in fake.orders() if o["orderUpdateId"] == 1],
                               "the update from b")[0]
                fake.at(merged(order, update), 1)
                assert httpx.post(f"{b}/v1/vehicles/acme/handed/instant-actions", json={
                    "action_type": "stateRequest"}).status_code == 202
                until(lambda: len(fake.actions()) == 3, "the stateRequest through b")
                store = Store(f"sqlite:///{tmp_path / 'mecaplan.db'}", 86400)
                with store.engine.connect() as conn:
                    holder = conn.scalar(sa.text("SELECT holder FROM vehicle_leases"))
                store.close()
                assert holder == "b"
        orders, actions = fake.orders(), fake.actions()
        assert [o["headerId"] for o in orders] == list(range(len(orders)))
        assert [o["headerId"] for o in actions] == [0, 1, 2]
        assert {o["orderUpdateId"] for o in orders} == {0, 1}
        assert not fake.invalid, fake.invalid
    finally:
        if fake is not None:
            fake.close()
        broker.close()
