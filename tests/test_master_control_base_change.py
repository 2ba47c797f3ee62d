"""A replan that changes the base (issue 23 item 2): cancelOrder, then a new order planned
from where the vehicle stopped, over a real Mosquitto with a plain paho client as the
vehicle (tests/test_master_control.py's FakeVehicle, which checks every message it receives
against the official 2.1.0 schemas)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import httpx
import pytest
import sqlalchemy as sa

from service.fleet import dispatch as rules
from service.fleet.store import SCHEMA_VERSION, Store
from tests import test_master_control as master_tests
from tests.test_master_control import (
    CONTROLLER,
    _stored,
    accepted,
    dispatch,
    drive,
    status,
    until,
    valid,
    vehicle,
)

mosquitto, live = master_tests.mosquitto, master_tests.live  # the module's broker and service


def _cancelled_and_resent(live, fake, dispatched: dict, known: dict, goal: dict,
                          stop: dict, last: int) -> tuple[dict, dict]:
    """The replan to `goal` (it waits for the cancel), the vehicle's cancel finished with it
    stopped at `stop` after node `last` of `known` (the order as it knows it); the answer and
    the new order."""
    url = (f"{live[0]}/v1/vehicles/acme/{fake.serial}/orders/{dispatched['id']}/replan")
    with ThreadPoolExecutor(1) as pool:
        replanned = pool.submit(httpx.post, url, json={"goal": goal}, timeout=120)
        cancels = until(lambda: [a["actions"][0] for a in fake.actions()
                                 if a["actions"][0]["actionType"] == "cancelOrder"],
                        "the cancelOrder")
        assert len(cancels) == 1
        node = known["nodes"][last]
        fake.state(x=stop["x"], y=stop["y"], order_id=known["orderId"],
                   order_update_id=known["orderUpdateId"],
                   last_node=(node["nodeId"], node["sequenceId"]), action_states=[{
                       "actionId": cancels[0]["actionId"], "actionType": "cancelOrder",
                       "actionStatus": "FINISHED"}])
        answer = replanned.result()
    assert answer.status_code == 202, answer.text
    new = answer.json()
    assert (new["replan"], new["replaces"], new["status"]) == ("base", dispatched["id"], "sent")
    assert new["id"] != dispatched["id"]
    assert answer.headers["Location"].endswith(f"/orders/{new['id']}")
    old = status(live, fake.serial, dispatched["id"])
    assert (old["status"], old["replaced_by"], old["replan"]) == ("cancelled", new["id"], None)
    order = until(lambda: [o for o in fake.orders() if o["orderId"] == new["id"]],
                  "the new order")[0]
    valid(order, "order")
    assert order["orderUpdateId"] == 0
    start, end = order["nodes"][0]["nodePosition"], order["nodes"][-1]["nodePosition"]
    assert (start["x"], start["y"]) == pytest.approx((stop["x"], stop["y"]), abs=1e-9)
    assert (end["x"], end["y"]) == pytest.approx((goal["x"], goal["y"]), abs=1e-6)
    return new, order


def _old_not_extended(live, fake, known: dict, new: dict, order: dict) -> None:
    """The vehicle reports going on along the cancelled order: master control resends only
    the new order (its state does not show it yet) and never updates the old one again."""
    ahead = max(i for i, n in enumerate(known["nodes"]) if n["released"])
    fake.at(known, ahead)
    seen = len(fake.orders())
    until(lambda: [o for o in fake.orders()[seen:] if o["orderId"] == new["id"]],
          "the new order sent again")
    old = [o for o in fake.orders() if o["orderId"] == known["orderId"]]
    assert max(o["orderUpdateId"] for o in old) == known["orderUpdateId"]
    fake.at(order, 0)
    until(lambda: status(live, fake.serial, new["id"])["status"] == "accepted", "accepted")


def test_a_goal_back_along_the_base_cancels_and_orders_anew_from_the_vehicle(live):
    with vehicle(live, "rebased") as fake:
        dispatched, first = accepted(live, fake, "rebased")
        base = [n["nodePosition"] for n in first["nodes"] if n["released"]]
        goal = {"x": base[1]["x"], "y": base[1]["y"]}  # a released node short of the base's end
        stop = {"x": (base[0]["x"] + base[1]["x"]) / 2, "y": (base[0]["y"] + base[1]["y"]) / 2}
        new, order = _cancelled_and_resent(live, fake, dispatched, first, goal, stop, 0)
        _old_not_extended(live, fake, first, new, order)


def test_a_replan_of_a_wholly_released_order_cancels_and_orders_anew(live):
    with vehicle(live, "released") as fake:
        dispatched, first = accepted(live, fake, "released")
        known = drive(fake, first)  # the whole order released, the vehicle at the last base
        at = max(i for i, n in enumerate(known["nodes"]) if n["released"]) - 1
        stop = known["nodes"][at]["nodePosition"]
        new, order = _cancelled_and_resent(live, fake, dispatched, known,
                                           {"x": 2.2, "y": -0.5}, stop, at)
        assert new["controller"] == CONTROLLER
        _old_not_extended(live, fake, known, new, order)


def test_a_cancel_the_vehicle_does_not_finish_is_a_timeout_and_nothing_new_is_sent(live):
    master = live[1].state.fleet.master
    kept = master.settings
    master.settings = replace(kept, cancel_wait_s=1.0)
    try:
        with vehicle(live, "stubborn") as fake:
            dispatched, first = accepted(live, fake, "stubborn")
            goal = first["nodes"][1]["nodePosition"]
            answer = httpx.post(f"{live[0]}/v1/vehicles/acme/stubborn/orders/"
                                f"{dispatched['id']}/replan",
                                json={"goal": {"x": goal["x"], "y": goal["y"]}}, timeout=120)
            assert (answer.status_code, answer.json()["code"]) == (504, "TIMEOUT")
            cancel = [a["actions"][0]["actionId"] for a in fake.actions()
                      if a["actions"][0]["actionType"] == "cancelOrder"]
            assert len(cancel) == 1 and cancel[0] in answer.json()["detail"]
            assert "ends inside the base" in answer.json()["detail"]  # why the base changes
            assert status(live, "stubborn", dispatched["id"])["status"] == "accepted"
            assert {o["orderId"] for o in fake.orders()} == {dispatched["id"]}
            fake.at(first, 0, action_states=[{"actionId": cancel[0],
                                              "actionType": "cancelOrder",
                                              "actionStatus": "FINISHED"}])
            until(lambda: status(live, "stubborn", dispatched["id"])["status"] == "cancelled",
                  "cancelled once the vehicle says so")
    finally:
        master.settings = kept


def test_a_replan_of_an_ended_order_is_refused(live):
    with vehicle(live, "ended") as fake:
        fake.state()
        dispatched = dispatch(live, "ended").json()
        until(fake.orders, "the order")
        answer = httpx.post(f"{live[0]}/v1/vehicles/acme/ended/instant-actions",
                            json={"action_type": "cancelOrder"})
        fake.state(action_states=[{"actionId": answer.json()["action_id"],
                                   "actionType": "cancelOrder", "actionStatus": "FINISHED"}])
        until(lambda: status(live, "ended", dispatched["id"])["status"] == "cancelled",
              "cancelled")
        ended = httpx.post(f"{live[0]}/v1/vehicles/acme/ended/orders/{dispatched['id']}/"
                           "replan", json={"goal": {"x": 2.2, "y": -0.5}}, timeout=120)
        assert (ended.status_code, ended.json()["code"]) == (409, "VEHICLE_BUSY")


def test_which_goals_keep_the_base_and_which_change_it():
    nodes = [{"nodeId": f"o-n{i}", "sequenceId": 2 * i, "nodePosition": {
        "x": float(i), "y": 0.0, "allowedDeviationXY": 0.1}} for i in range(5)]
    three = _stored(order={"nodes": nodes, "edges": []}, released=3)  # n0..n2 released
    at = {"n0": {"lastNodeId": "o-n0", "lastNodeSequenceId": 0},
          "n2": {"lastNodeId": "o-n2", "lastNodeSequenceId": 4}}
    assert rules.base_change(three, at["n0"], {"x": 4.0, "y": 1.0}) is None  # beyond: horizon
    assert rules.base_change(three, None, {"x": 1.0, "y": 0.5}) is None  # beside the base
    on = rules.base_change(three, at["n0"], {"x": 1.5, "y": 0.05})  # between n1 and n2
    assert "o-n1" in on and "o-n2" in on
    assert rules.base_change(three, at["n2"], {"x": 1.5, "y": 0.0}) is None  # passed already
    assert "o-n2" in rules.base_change(three, at["n2"], {"x": 2.05, "y": 0.0})
    whole = _stored(order={"nodes": nodes, "edges": []}, released=5)
    assert "all 5 nodes" in rules.base_change(whole, at["n0"], {"x": 9.0, "y": 0.0})


def test_a_base_is_not_extended_while_a_cancel_is_pending():
    nodes = [{"nodeId": f"o-n{i}", "sequenceId": 2 * i} for i in range(5)]
    at_end = {"orderId": "o", "orderUpdateId": 0, "lastNodeId": "o-n1",
              "lastNodeSequenceId": 2, "nodeStates": [{}]}
    going = rules.advance(_stored("accepted", order={"nodes": nodes, "edges": []}), at_end,
                          1.0, 2, 5.0)
    assert (going.publish, going.values["released"]) == (True, 4)
    pending = _stored("accepted", order={"nodes": nodes, "edges": []}, cancel_action="c")
    assert rules.advance(pending, at_end, 1.0, 2, 5.0) == rules.Advance({})
    failed = at_end | {"actionStates": [{"actionId": "c", "actionStatus": "FAILED"}]}
    assert rules.advance(pending, failed, 1.0, 2, 5.0).values["released"] == 4  # goes on


def test_a_version_4_database_gains_the_replan_links(tmp_path):
    url = f"sqlite:///{tmp_path / 'mecaplan.db'}"
    Store(url, retention_s=86400).close()
    engine = sa.create_engine(url)
    with engine.begin() as conn:  # as a v4 server left it
        conn.execute(sa.text("ALTER TABLE dispatches DROP COLUMN replaces"))
        conn.execute(sa.text("ALTER TABLE dispatches DROP COLUMN replaced_by"))
        conn.execute(sa.text("UPDATE schema_version SET version = 4"))
    engine.dispose()
    store = Store(url, retention_s=86400)
    assert store.version() == SCHEMA_VERSION == 6
    order = {"orderId": "o2", "nodes": [{"nodeId": "n0"}], "edges": []}
    made = store.create_dispatch("", "acme", "1", "p", CONTROLLER, order, 1, replaces="o1")
    assert (made.replaces, made.replaced_by) == ("o1", None)
    store.close()
