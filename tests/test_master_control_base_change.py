"""A replan that changes the base (issue 23 item 2): cancelOrder, then a new order planned
from where the vehicle stopped, over a real Mosquitto with a plain paho client as the
vehicle (tests/test_master_control.py's FakeVehicle, which checks every message it receives
against the official 2.1.0 schemas)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import httpx
import pytest

from service.fleet import dispatch as rules
from service.fleet.store import SCHEMA_VERSION, Store
from tests import test_master_control as master_tests
from tests.support.store import left_at_version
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
    left_at_version(url, 4, "ALTER TABLE dispatches DROP COLUMN replaces",
                    "ALTER TABLE dispatches DROP COLUMN replaced_by")
    store = Store(url, retention_s=86400)
    assert store.version() == SCHEMA_VERSION == 6
    order = {"orderId": "o2", "nodes": [{"nodeId": "n0"}], "edges": []}
    made = store.create_dispatch("", "acme", "1", "p", CONTROLLER, order, 1, replaces="o1")
    assert (made.replaces, made.replaced_by) == ("o1", None)
    store.close()


def _held_order(count: int = 5) -> dict:
    """An order as the exporter names its parts: nodes o-nI (sequenceId 2I), edges o-eI."""
    nodes = [{"nodeId": f"o-n{i}", "sequenceId": 2 * i, "released": True, "actions": [],
              "nodePosition": {"x": float(i), "y": 0.0, "theta": 0.0,
                               "allowedDeviationXY": 0.05}} for i in range(count)]
    edges = [{"edgeId": f"o-e{i}", "sequenceId": 2 * i + 1, "released": True,
              "startNodeId": f"o-n{i}", "endNodeId": f"o-n{i + 1}", "actions": [],
              "trajectory": {"degree": 1, "knotVector": [0, 0, 1, 1], "controlPoints": [
                  {"x": float(i), "y": 0.0}, {"x": i + 1.0, "y": 0.0}]}}
             for i in range(count - 1)]
    return {"orderId": "o", "nodes": nodes, "edges": edges}


def _edited(order: dict, kind: str, index: int, **fields) -> dict:
    parts = [dict(p) for p in order[kind]]
    parts[index] = parts[index] | fields
    return order | {kind: parts}


def test_any_change_of_a_released_node_or_edge_the_vehicle_holds_changes_the_base():
    held = _held_order()
    three = _stored(order=held, released=3)  # n0..n2 and e0, e1 released
    at_n0 = {"lastNodeId": "o-n0", "lastNodeSequenceId": 0}
    horizon = _edited(_edited(held, "nodes", 4, nodePosition=held["nodes"][4]["nodePosition"]
                              | {"y": 1.0}), "edges", 3, maxSpeed=0.2)
    assert rules.base_difference(three, at_n0, horizon) is None
    longer = held | {"nodes": held["nodes"] + [held["nodes"][-1] | {"nodeId": "o-n5"}]}
    assert rules.base_difference(three, at_n0, longer) is None  # a horizon node more
    middle = held["nodes"][1]
    changes = {
        "nodePosition.y": _edited(held, "nodes", 1, nodePosition=middle["nodePosition"]
                                  | {"y": 0.01}),
        "nodeId": _edited(held, "nodes", 1, nodeId="o-u1-n1"),
        "sequenceId": _edited(held, "nodes", 1, sequenceId=3),
        "actions": _edited(held, "nodes", 1, actions=[{"actionType": "pick"}]),
        "maxSpeed": _edited(held, "edges", 0, maxSpeed=0.3),
        "trajectory.controlPoints.1.y": _edited(held, "edges", 1, trajectory=held["edges"][1][
            "trajectory"] | {"controlPoints": [{"x": 1.0, "y": 0.0}, {"x": 2.0, "y": 0.1}]}),
    }
    for field, candidate in changes.items():
        reason = rules.base_difference(three, at_n0, candidate)
        assert reason is not None and f"({field})" in reason, (field, reason)
    assert "o-n1" in rules.base_difference(three, at_n0, changes["nodePosition.y"])
    assert "o-e1" in rules.base_difference(three, at_n0, changes["trajectory.controlPoints.1.y"])
    shorter = held | {"nodes": held["nodes"][:2], "edges": held["edges"][:1]}
    assert "no node 2" in rules.base_difference(three, at_n0, shorter)
    flag = _edited(held, "nodes", 1, released=False)  # the update's to set
    assert rules.base_difference(three, at_n0, flag) is None
    at_n1 = {"lastNodeId": "o-n1", "lastNodeSequenceId": 2}  # n0 and e0 are behind it
    assert rules.base_difference(three, at_n1, changes["maxSpeed"]) is None
    assert rules.base_difference(three, at_n1, changes["nodeId"]) is not None  # its last node


def test_a_new_horizon_whose_first_edge_is_narrower_changes_the_stitching_node():
    held = _held_order()
    three = _stored(order=held, released=3)
    horizon = _held_order(3)  # rendered from n2: its node 0 is the stitching node
    for margin, changes in ((0.08, False), (0.05, False), (0.02, True)):
        first = horizon["nodes"][0]
        fresh = _edited(horizon, "nodes", 0, nodePosition=first["nodePosition"]
                        | {"allowedDeviationXY": margin})
        whole = rules.replanned(three, fresh)
        stitch = whole["nodes"][2]
        assert (stitch["nodeId"], stitch["sequenceId"]) == ("o-n2", 4)
        assert stitch["nodePosition"]["allowedDeviationXY"] == min(margin, 0.05)
        reason = rules.base_difference(three, None, whole)
        assert (reason is not None) == changes, reason
        assert not changes or "o-n2" in reason and "allowedDeviationXY" in reason


def test_a_new_plan_that_keeps_the_base_is_an_update_one_that_changes_it_a_new_order(live):
    with vehicle(live, "swapped") as fake:
        dispatched, first = accepted(live, fake, "swapped")
        url = f"{live[0]}/v1/vehicles/acme/swapped/orders/{dispatched['id']}/replan"
        unknown = httpx.post(url, json={"plan_id": "no-such-plan"}, timeout=60)
        assert (unknown.status_code, unknown.json()["errors"][0]["field"]) == (404, "plan_id")
        both = httpx.post(url, json={"plan_id": live[2], "goal": {"x": 1.0, "y": 0.0}})
        assert (both.status_code, both.json()["code"]) == (422, "INVALID_REQUEST")
        same = httpx.post(url, json={"plan_id": live[2]}, timeout=120)  # the base it holds
        assert same.status_code == 202, same.text
        assert (same.json()["replan"], same.json()["order_update_id"]) == ("horizon", 1)
        update = until(lambda: [o for o in fake.orders() if o["orderUpdateId"] == 1],
                       "the update")[0]
        known = master_tests.merged(first, update)  # stitched, the base as it was sent
        fake.at(known, 0)
        mirrored = master_tests.PLAN | {"goal": {"x": 2.0, "y": -0.8}}  # turns off at once
        other = httpx.post(f"{live[0]}/v1/plans", json=mirrored, timeout=120).json()["id"]
        stop = first["nodes"][0]["nodePosition"]
        with ThreadPoolExecutor(1) as pool:
            replanned = pool.submit(httpx.post, url, json={"plan_id": other}, timeout=120)
            cancel = until(lambda: [a["actions"][0] for a in fake.actions()
                                    if a["actions"][0]["actionType"] == "cancelOrder"],
                           "the cancelOrder")[0]
            fake.at(known, 0, action_states=[{"actionId": cancel["actionId"],
                                              "actionType": "cancelOrder",
                                              "actionStatus": "FINISHED"}])
            answer = replanned.result()
        assert answer.status_code == 202, answer.text
        new = answer.json()
        assert (new["replan"], new["replaces"]) == ("base", dispatched["id"])
        base = [n["nodeId"] for n in known["nodes"] if n["released"]]
        named = [n for n in base if f"node {n} " in new["replan_reason"]]
        # the same start, left the other way: the first change is inside the base
        assert named and named[0] in base[1:-1], new["replan_reason"]
        order = until(lambda: [o for o in fake.orders() if o["orderId"] == new["id"]],
                      "the new order")[0]
        start, end = order["nodes"][0]["nodePosition"], order["nodes"][-1]["nodePosition"]
        assert (start["x"], start["y"]) == pytest.approx((stop["x"], stop["y"]), abs=1e-9)
        assert (end["x"], end["y"]) == pytest.approx((2.0, -0.8), abs=1e-6)
        assert status(live, "swapped", dispatched["id"])["replaced_by"] == new["id"]
