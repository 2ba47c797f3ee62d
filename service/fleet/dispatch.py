"""What master control decides about one order to one vehicle, from the vehicle's reports.

Pure functions over the VDA 5050 documents (no broker, no store), so each rule is tested on
its own: whether a plan may go to a vehicle at all (`refusal`), which part of the whole order
an update sends (`update_message`: the base released, the rest as horizon, an update stitched
at the previous base's last node), and what the vehicle's last state says of the dispatch
(`advance`: accepted with the errors that name it, rejected with its errors, failed on a FATAL
one, finished, cancelled, the base to extend, or the update to send again), whether a replan
must change the base (`base_change` before planning, from the new goal; `base_difference`
after, from the new whole order against the base the vehicle holds: then cancelOrder and a new
order from the vehicle's position), and the whole order of a replan that keeps the base
(`replanned`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from service.fleet.store import Dispatch

# The errors a vehicle answers an order it will not run with (VDA 5050 2.1, 6.6 and 6.10.6).
REJECTIONS = ("validationError", "orderError", "orderUpdateError")
HEADER_FIELDS = ("headerId", "timestamp", "version", "manufacturer", "serialNumber")
SAME_GEOMETRY_M = 1e-6  # a factsheet's wheel positions are given to the micrometre at best
GEOMETRY = ("wheel_radius", "half_length", "half_width", "footprint", "footprint_radius")


@dataclass(frozen=True)
class Refusal:
    code: str
    detail: str
    field: str


def map_refusal(plan_map: dict | None, state: dict) -> Refusal | None:
    """MAP_MISMATCH unless the vehicle's state.maps holds the plan's stored map version (a
    plan on no stored map is not checked: its nodes' mapId is the caller's)."""
    if plan_map is None:
        return None
    held = {(m.get("mapId"), m.get("mapVersion")) for m in state.get("maps", [])
            if m.get("mapStatus", "ENABLED") == "ENABLED"}
    if (plan_map["id"], str(plan_map["version"])) in held:
        return None
    return Refusal("MAP_MISMATCH", f"the plan is on map {plan_map['id']} version "
                   f"{plan_map['version']}; the vehicle's state.maps enables "
                   f"{sorted(held) or 'none'}", "plan_id")


def robot_refusal(plan_robot: dict, vehicle_robot: dict | None) -> Refusal | None:
    """ROBOT_MISMATCH unless the plan's robot (its stored request's) has the wheels and the
    outline that the vehicle's factsheet gives (RobotIn from the factsheet)."""
    if vehicle_robot is None:
        return Refusal("ROBOT_MISMATCH", "the vehicle has published no factsheet to compare "
                       "the plan's robot with (send a factsheetRequest)", "plan_id")
    for name in GEOMETRY:
        if not _same(plan_robot.get(name), vehicle_robot.get(name)):
            return Refusal("ROBOT_MISMATCH", f"the plan's robot.{name} is "
                           f"{plan_robot.get(name)!r}, the vehicle's factsheet gives "
                           f"{vehicle_robot.get(name)!r}", "plan_id")
    return None


def start_refusal(order: dict, state: dict) -> Refusal | None:
    """START_NOT_AT_VEHICLE when the vehicle is farther from node 0 than its
    allowedDeviationXY, or reports no position."""
    position = state.get("agvPosition")
    first = order["nodes"][0]["nodePosition"]
    if position is None or not position.get("positionInitialized", False):
        return Refusal("START_NOT_AT_VEHICLE", "the vehicle reports no initialized "
                       "agvPosition (send initPosition)", "plan_id")
    off = math.hypot(position["x"] - first["x"], position["y"] - first["y"])
    if off > first["allowedDeviationXY"]:
        return Refusal("START_NOT_AT_VEHICLE", f"the plan starts at ({first['x']:.3f}, "
                       f"{first['y']:.3f}), {off:.3f} m from the vehicle at "
                       f"({position['x']:.3f}, {position['y']:.3f}); node 0 allows "
                       f"{first['allowedDeviationXY']:.3f} m", "plan_id")
    return None


def _same(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, int | float) and isinstance(b, int | float):
        return abs(a - b) <= SAME_GEOMETRY_M
    return a == b


def first_base(order: dict, ahead: int) -> int:
    """How many nodes the first order releases: node 0 (where the vehicle is) and `ahead`
    more."""
    return min(len(order["nodes"]), 1 + ahead)


def update_message(dispatch: Dispatch) -> dict:
    """The body (no header) of the dispatch's current update: nodes from base_from (the
    stitching node, exactly as the previous update sent it) on, the first `released` of the
    whole order released, the rest horizon; the edges between them alike."""
    order = dispatch.order
    nodes = [node | {"released": i < dispatch.released}
             for i, node in enumerate(order["nodes"])][dispatch.base_from:]
    edges = [edge | {"released": i + 1 < dispatch.released}
             for i, edge in enumerate(order["edges"])][dispatch.base_from:]
    body = {k: v for k, v in order.items() if k not in HEADER_FIELDS}
    return body | {"orderUpdateId": dispatch.order_update_id, "nodes": nodes, "edges": edges}


@dataclass(frozen=True)
class Advance:
    """What to change on the dispatch (store columns), and whether to publish its update
    (the one these values make current)."""

    values: dict
    publish: bool = False


def advance(dispatch: Dispatch, state: dict | None, now: float, ahead: int,
            resend_s: float) -> Advance:
    """The dispatch after the vehicle's last state."""
    if dispatch.sent_at is None:  # created by the route: published by the loop
        return Advance({"sent_at": now}, publish=True)
    if state is None:
        return _resend(dispatch, now, resend_s)
    ours = state.get("orderId") == dispatch.id
    if dispatch.cancel_action is not None and cancelled(state, dispatch.cancel_action, ours):
        return Advance({"status": "cancelled"})
    acknowledged = ours and state.get("orderUpdateId") == dispatch.order_update_id
    errors = [] if acknowledged else rejections(state, dispatch.id, ours)
    if errors:
        return Advance({"status": "rejected", "errors": errors})
    if not acknowledged:
        return _resend(dispatch, now, resend_s)
    reported = referring(state, dispatch.id)
    if any(error.get("errorLevel") == "FATAL" for error in reported):
        return Advance({"status": "failed", "errors": reported})
    noted = {} if reported == dispatch.errors else {"errors": reported}
    nodes = dispatch.order["nodes"]
    if (dispatch.released == len(nodes) and state.get("lastNodeId") == nodes[-1]["nodeId"]
            and not state.get("nodeStates") and not state.get("edgeStates")):
        return Advance({"status": "finished"} | noted)
    at = _node_index(nodes, state)
    wanted = min(len(nodes), at + 1 + ahead)
    if wanted > dispatch.released and not cancelling(dispatch, state):  # the base grows
        return Advance({"status": "accepted", "order_update_id": dispatch.order_update_id + 1,
                        "base_from": dispatch.released - 1, "released": wanted,
                        "sent_at": now} | noted, publish=True)
    return Advance(({"status": "accepted"} if dispatch.status != "accepted" else {}) | noted)


def cancelled(state: dict, action_id: str, ours: bool) -> bool:
    """Whether the cancelOrder `action_id` ended the order: the vehicle reports it FINISHED,
    or, for an order it never took, FAILED or answered with noOrderToCancel."""
    status = {a.get("actionId"): a.get("actionStatus") for a in state.get("actionStates", [])}
    if status.get(action_id) == "FINISHED":
        return True
    return not ours and (status.get(action_id) == "FAILED" or any(
        e.get("errorType") == "noOrderToCancel" for e in state.get("errors", [])))


def cancelling(dispatch: Dispatch, state: dict) -> bool:
    """Whether a cancelOrder went out for the dispatch and the vehicle has not reported it
    FAILED: its base is not extended meanwhile (a replan that changes the base waits for it)."""
    if dispatch.cancel_action is None:
        return False
    return not any(a.get("actionId") == dispatch.cancel_action
                   and a.get("actionStatus") == "FAILED" for a in state.get("actionStates", []))


def _resend(dispatch: Dispatch, now: float, resend_s: float) -> Advance:
    """The same update again (a new headerId) once `resend_s` passed unacknowledged."""
    if now - dispatch.sent_at < resend_s:
        return Advance({})
    return Advance({"sent_at": now}, publish=True)


def _node_index(nodes: list[dict], state: dict) -> int:
    """Where the vehicle is in the whole order: its last node's index (0 before node 0)."""
    sequence = state.get("lastNodeSequenceId", 0)
    for i, node in enumerate(nodes):
        if node["sequenceId"] == sequence and node["nodeId"] == state.get("lastNodeId"):
            return i
    return 0


def rejections(state: dict, order_id: str, ours: bool) -> list[dict]:
    """The state's errors that refuse the order: those naming its orderId, or, while the
    vehicle has not taken it, those naming no order at all."""
    found = []
    for error in state.get("errors", []):
        if error.get("errorType") not in REJECTIONS:
            continue
        named = _named_order(error)
        if named == order_id or (named is None and not ours):
            found.append(error)
    return found


def referring(state: dict, order_id: str) -> list[dict]:
    """The state's errors whose errorReferences name the orderId, of any type and level: what
    the vehicle says of the order it has taken (a FATAL one, such as the simulated vehicle's
    nodeDeviationError or corridorError, means it will not go on with it: failed)."""
    return [error for error in state.get("errors", []) if _named_order(error) == order_id]


def _named_order(error: dict) -> str | None:
    """The orderId an error's errorReferences name, None when they name none."""
    return {r.get("referenceKey"): r.get("referenceValue")
            for r in error.get("errorReferences", [])}.get("orderId")


def base_change(dispatch: Dispatch, state: dict | None, goal: dict) -> str | None:
    """Why a replan to `goal` cannot keep the released base (the vehicle may drive all of it:
    VDA 5050 lets only the horizon change), or None when a new horizon from the base's last
    node is enough. The base must change when the whole order is released (no horizon is
    left), or when the goal lies on the base still ahead of the vehicle: within the
    allowedDeviationXY of the straight line through its released nodes (a curved edge is
    taken as its chord), so the vehicle should stop inside the base rather than drive it."""
    nodes = dispatch.order["nodes"]
    if dispatch.released == len(nodes):
        return f"all {len(nodes)} nodes of order {dispatch.id} are released: no horizon is left"
    ahead = nodes[_node_index(nodes, state or {}):dispatch.released]
    for a, b in list(zip(ahead, ahead[1:], strict=False)) or [(n, n) for n in ahead]:
        off = _off_segment(goal, a["nodePosition"], b["nodePosition"])
        if off <= max(a["nodePosition"]["allowedDeviationXY"],
                      b["nodePosition"]["allowedDeviationXY"]):
            return (f"the goal is {off:.3f} m from the released base between nodes "
                    f"{a['nodeId']} and {b['nodeId']}, ahead of the vehicle: the new path "
                    "ends inside the base")
    return None


def base_difference(dispatch: Dispatch, state: dict | None, candidate: dict) -> str | None:
    """Why a replan's new whole order `candidate` changes the base the vehicle holds, or None
    when it changes only the horizon (then an order update, stitched at the base's last
    node, sends it). The vehicle holds the released nodes from its last node to the base's
    end and the edges between them; any difference in one of them (its position, ids,
    sequenceId, actions, corridor or any other content; a node or edge the candidate lacks)
    is a change of the base, which VDA 5050 leaves to the vehicle: cancelOrder and a new
    order."""
    held = dispatch.order
    at = _node_index(held["nodes"], state or {})
    for kind, key, end in (("nodes", "nodeId", dispatch.released),
                           ("edges", "edgeId", dispatch.released - 1)):
        for i in range(at, end):
            old = held[kind][i]
            if i >= len(candidate[kind]):
                return (f"the new order has no {kind[:-1]} {i}, where the released base has "
                        f"{old[key]}")
            field = _first_difference(old, candidate[kind][i])
            if field is not None:
                return (f"{kind[:-1]} {old[key]} of the released base would change "
                        f"({field})")
    return None


def _first_difference(old, new, path: str = "") -> str | None:
    """The first field (a dotted path) in which two JSON values differ, None when equal; a
    node's or edge's `released` flag is the update's to set, not a content."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(old.keys() | new.keys()):
            if path == "" and key == "released":
                continue
            if key not in old or key not in new:
                return f"{path}{key}"
            found = _first_difference(old[key], new[key], f"{path}{key}.")
            if found is not None:
                return found
        return None
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            found = _first_difference(a, b, f"{path}{i}.")
            if found is not None:
                return found
        return None
    return None if old == new else path.rstrip(".") or "value"


def _off_segment(point: dict, a: dict, b: dict) -> float:
    """The distance from `point` to the segment a-b (each with x and y)."""
    dx, dy = b["x"] - a["x"], b["y"] - a["y"]
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((point["x"] - a["x"]) * dx
                                                    + (point["y"] - a["y"]) * dy) / length2))
    return math.hypot(point["x"] - a["x"] - t * dx, point["y"] - a["y"] - t * dy)


def replanned(dispatch: Dispatch, order: dict) -> dict:
    """The whole order with its horizon replaced by `order` (rendered from a plan that starts
    at the base's last node): the base as sent, but for the stitching node's
    allowedDeviationXY, which must also lie within the new first edge's corridor (the smaller
    of the two; when it shrinks, base_difference says the base changes); the new nodes and
    edges follow the stitching node with ids and sequenceIds of their own
    (`{orderId}-u{update}-nI`)."""
    kept = dispatch.released
    old = dispatch.order
    stitch = old["nodes"][kept - 1]
    held = stitch["nodePosition"]["allowedDeviationXY"]
    narrower = min(held, order["nodes"][0]["nodePosition"]["allowedDeviationXY"])
    stitched = stitch | {"nodePosition": stitch["nodePosition"] | {
        "allowedDeviationXY": narrower}}
    tag = f"{dispatch.id}-u{dispatch.order_update_id + 1}"
    ids = [stitch["nodeId"]] + [f"{tag}-n{i}" for i in range(1, len(order["nodes"]))]
    nodes = [node | {"nodeId": ids[i], "sequenceId": stitch["sequenceId"] + 2 * i}
             for i, node in enumerate(order["nodes"]) if i > 0]
    edges = [edge | {"edgeId": f"{tag}-e{i}", "sequenceId": stitch["sequenceId"] + 2 * i + 1,
                     "startNodeId": ids[i], "endNodeId": ids[i + 1]}
             for i, edge in enumerate(order["edges"])]
    return old | {"nodes": old["nodes"][:kept - 1] + [stitched] + nodes,
                  "edges": old["edges"][:kept - 1] + edges}
