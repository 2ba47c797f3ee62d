"""What the vehicle does with an incoming order, as VDA 5050 2.1 (section 6.6) says.

A malformed document is a `validationError`; an order the vehicle cannot drive (a field or an
action it cannot use, a first node outside its allowedDeviationXY) an `orderError`; an update
with a lower orderUpdateId, for a cancelled order, or not stitched at the last base node (the
same nodeId and sequenceId) an `orderUpdateError`; a repeated orderId + orderUpdateId is
ignored. A new orderId while the last order still has nodes ahead (released or horizon) is an
`orderError`: master control cancels first. This vehicle performs no node or edge actions
and turns only along an edge (an edge of no length that turns is a turn on the spot, at rest:
service/vehicle/track.py), never on a node itself, so it refuses orders that need either: a
heading change on an edge with rotationAllowed false, or a first node whose theta is not the
vehicle's heading. Each edge's heading at its end is its `orientation` (GLOBAL), else
its end node's theta, else the heading it starts with; the two, when both are given, agree
within the node's allowedDeviationTheta.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import jsonschema
import numpy as np

from service.formats.vda5050_schema import validator
from service.vehicle.track import Edge, Unusable, curve_points

DEFAULT_DEVIATION_XY_M = 0.05  # what allowedDeviationXY 0 ("the vehicle's default") means
DEFAULT_DEVIATION_THETA_RAD = math.radians(2.0)
END_SLACK_M = 1e-3  # a trajectory may end this far off its node even where the margin is 0


class Rejected(Exception):
    """An order (or an action) refused: the `errors` entry the state reports."""

    def __init__(self, error_type: str, description: str, references: dict | None = None):
        super().__init__(description)
        self.error = {"errorType": error_type, "errorLevel": "WARNING",
                      "errorDescription": description,
                      "errorReferences": [{"referenceKey": k, "referenceValue": str(v)}
                                          for k, v in (references or {}).items()]}


@dataclass(frozen=True)
class Current:
    """The vehicle's order: what is left of it (nodes and edges ahead, horizon included) and
    the node it last reached."""

    order_id: str
    update_id: int
    nodes: tuple[dict, ...]  # ahead, in order
    edges: tuple[dict, ...]  # ahead, in order
    last_node_id: str
    last_sequence_id: int
    last_position: tuple[float, float]
    heading: float  # at the node last reached
    cancelled: bool = False
    released_edges: tuple[Edge, ...] = field(default=(), compare=False)

    @property
    def busy(self) -> bool:
        return bool(self.nodes)

    def base(self) -> tuple[dict, ...]:
        """The released nodes ahead (the base the vehicle may drive)."""
        return tuple(n for n in self.nodes if n["released"])

    def reached(self) -> Current:
        """The next node reached: it and the edge to it leave what is ahead."""
        node = self.nodes[0]
        position = node["nodePosition"]
        return replace(self, nodes=self.nodes[1:], edges=self.edges[1:],
                       released_edges=self.released_edges[1:], last_node_id=node["nodeId"],
                       last_sequence_id=node["sequenceId"],
                       last_position=(position["x"], position["y"]),
                       heading=self.released_edges[0].theta if self.released_edges
                       else self.heading)

    def cancel(self) -> Current:
        return replace(self, nodes=(), edges=(), released_edges=(), cancelled=True)


def deviation_xy(node: dict) -> float:
    return node["nodePosition"].get("allowedDeviationXY") or DEFAULT_DEVIATION_XY_M


def receive(current: Current | None, order: object, pose: np.ndarray,
            map_id: str) -> Current | None:
    """The vehicle's order after `order` arrives at `pose` (x, y, theta); None: ignored (a
    repeat). Raises Rejected with the error the state reports."""
    error = jsonschema.exceptions.best_match(validator("order").iter_errors(order))
    if error is not None:
        where = ".".join(str(p) for p in error.absolute_path) or "order"
        refs = {"orderId": order.get("orderId")} if isinstance(order, dict) and isinstance(
            order.get("orderId"), str) else {}
        raise Rejected("validationError", f"not a VDA 5050 2.1 order: {error.message} "
                       f"(at {where})", refs)
    refs = {"orderId": order["orderId"], "orderUpdateId": order["orderUpdateId"]}
    nodes, edges = order["nodes"], order["edges"]
    if current is not None and current.order_id == order["orderId"]:
        if order["orderUpdateId"] == current.update_id:
            return None
        if order["orderUpdateId"] < current.update_id:
            raise Rejected("orderUpdateError", f"orderUpdateId {order['orderUpdateId']} is "
                           f"lower than the current {current.update_id}", refs)
        if current.cancelled:
            raise Rejected("orderUpdateError", "the order was cancelled", refs)
        base = current.base()
        stitch = (base[-1]["nodeId"], base[-1]["sequenceId"]) if base else (
            current.last_node_id, current.last_sequence_id)
        if (nodes[0]["nodeId"], nodes[0]["sequenceId"]) != stitch:
            raise Rejected("orderUpdateError", f"an update must start at the last base node "
                           f"{stitch[0]} (sequenceId {stitch[1]}), not at {nodes[0]['nodeId']} "
                           f"(sequenceId {nodes[0]['sequenceId']})",
                           {**refs, "nodeId": nodes[0]["nodeId"]})
        released = _usable(nodes, edges, map_id, current.released_edges[-1].theta
                           if current.released_edges else current.heading, refs)
        if base:  # the released part ahead, then the update from the stitch node on
            kept = len(base)  # the edges up to the stitch node, which the update repeats
            return replace(current, update_id=order["orderUpdateId"],
                           nodes=base[:-1] + tuple(nodes), edges=current.edges[:kept] +
                           tuple(edges), released_edges=current.released_edges[:kept] +
                           released)
        return replace(current, update_id=order["orderUpdateId"], nodes=tuple(nodes[1:]),
                       edges=tuple(edges), released_edges=released)
    if current is not None and current.busy:
        raise Rejected("orderError", f"order {current.order_id} still has nodes ahead; cancel "
                       "it first", refs)
    first = nodes[0]
    heading = first["nodePosition"].get("theta", float(pose[2])) if "nodePosition" in first \
        else float(pose[2])
    released = _usable(nodes, edges, map_id, heading, refs)
    off = math.dist(pose[:2], (first["nodePosition"]["x"], first["nodePosition"]["y"]))
    if off > deviation_xy(first):
        raise Rejected("orderError", f"the first node {first['nodeId']} is {off:.3f} m from "
                       f"the vehicle, beyond its allowedDeviationXY {deviation_xy(first)} m",
                       {**refs, "nodeId": first["nodeId"]})
    turn = abs(math.remainder(heading - float(pose[2]), 2 * math.pi))
    if turn > deviation_theta(first):
        raise Rejected("orderError", f"the first node's theta is {heading:.4f} rad, the vehicle "
                       f"is at {float(pose[2]):.4f} rad and does not turn on a node",
                       {**refs, "nodeId": first["nodeId"]})
    position = first["nodePosition"]
    return Current(order["orderId"], order["orderUpdateId"], tuple(nodes[1:]), tuple(edges),
                   first["nodeId"], first["sequenceId"], (position["x"], position["y"]),
                   heading, released_edges=released)


def deviation_theta(node: dict) -> float:
    return node["nodePosition"].get("allowedDeviationTheta") or DEFAULT_DEVIATION_THETA_RAD


def _usable(nodes: list, edges: list, map_id: str, heading: float,
            refs: dict) -> tuple[Edge, ...]:
    """The released edges as the vehicle drives them; Rejected(orderError) naming the first
    node or edge it cannot use."""
    def refuse(text: str, key: str, value: str):
        raise Rejected("orderError", text, {**refs, key: value})

    if len(edges) != len(nodes) - 1:
        refuse(f"{len(nodes)} nodes need {len(nodes) - 1} edges, got {len(edges)}", "orderId",
               refs["orderId"])
    horizon = False
    for node in nodes:
        nid = node["nodeId"]
        if "nodePosition" not in node:
            refuse("this free-navigating vehicle needs every node's nodePosition", "nodeId", nid)
        position = node["nodePosition"]
        if position["mapId"] != map_id:
            refuse(f"node on map {position['mapId']!r}; this vehicle is on {map_id!r}",
                   "nodeId", nid)
        if node.get("actions"):
            refuse("this vehicle performs no node actions", "nodeId", nid)
        if horizon and node["released"]:
            refuse("a released node after the horizon began", "nodeId", nid)
        horizon |= not node["released"]
    if not nodes[0]["released"]:
        refuse("the first node must be released", "nodeId", nodes[0]["nodeId"])
    released = []
    for i, edge in enumerate(edges):
        eid, start, end = edge["edgeId"], nodes[i], nodes[i + 1]
        if (edge["startNodeId"], edge["endNodeId"]) != (start["nodeId"], end["nodeId"]):
            refuse(f"edge {eid} must run from {start['nodeId']} to {end['nodeId']}", "edgeId", eid)
        if not start["sequenceId"] < edge["sequenceId"] < end["sequenceId"]:
            refuse("sequenceIds must grow along the order", "edgeId", eid)
        if edge["released"] != end["released"]:
            refuse("an edge is released exactly when its end node is", "edgeId", eid)
        if edge.get("actions"):
            refuse("this vehicle performs no edge actions", "edgeId", eid)
        if "orientation" in edge and edge.get("orientationType", "TANGENTIAL") != "GLOBAL":
            refuse("orientationType TANGENTIAL turns the body with the edge; this vehicle "
                   "takes GLOBAL orientations only", "edgeId", eid)
        theta = end["nodePosition"].get("theta")
        after = edge.get("orientation", heading if theta is None else theta)
        if theta is not None and _apart(after, theta) > deviation_theta(end):
            refuse(f"orientation {after} differs from its end node's theta {theta}", "edgeId",
                   eid)
        if edge.get("rotationAllowed") is False and _apart(after, heading) > deviation_theta(
                end):
            refuse(f"edge {eid} turns from {heading} to {after} rad with rotationAllowed false "
                   "(this vehicle does not turn on a node)", "edgeId", eid)
        if edge.get("maxRotationSpeed") is not None and not edge["maxRotationSpeed"] > 0:
            refuse(f"maxRotationSpeed {edge['maxRotationSpeed']} must be positive", "edgeId",
                   eid)
        corridor = edge.get("corridor")
        if corridor is not None and corridor.get("corridorRefPoint",
                                                 "KINEMATICCENTER") != "KINEMATICCENTER":
            refuse("only a KINEMATICCENTER corridor is tracked", "edgeId", eid)
        if edge.get("maxSpeed") is not None and not edge["maxSpeed"] > 0:
            refuse(f"maxSpeed {edge['maxSpeed']} must be positive", "edgeId", eid)
        if edge["released"]:
            released.append(_edge(edge, start, end, after, refuse))
        heading = heading + math.remainder(after - heading, 2 * math.pi)
    return tuple(released)


def _apart(a: float, b: float) -> float:
    """How far apart two headings are (radians, the short way)."""
    return abs(math.remainder(a - b, 2 * math.pi))


def _edge(edge: dict, start: dict, end: dict, theta: float, refuse) -> Edge:
    ends = [np.array([n["nodePosition"]["x"], n["nodePosition"]["y"]]) for n in (start, end)]
    if "trajectory" in edge:
        try:
            points = curve_points(edge["trajectory"])
        except Unusable as why:
            refuse(f"edge {edge['edgeId']}: {why}", "edgeId", edge["edgeId"])
        for node, at, point in ((start, ends[0], points[0]), (end, ends[1], points[-1])):
            gap = float(np.linalg.norm(point - at))
            if gap > max(deviation_xy(node), END_SLACK_M):
                refuse(f"the trajectory of {edge['edgeId']} ends {gap:.3f} m from node "
                       f"{node['nodeId']}", "edgeId", edge["edgeId"])
    else:
        points = np.array(ends)
    corridor = edge.get("corridor")
    return Edge(edge["edgeId"], edge["sequenceId"], end["nodeId"], end["sequenceId"], points,
                edge.get("maxSpeed"), None if corridor is None else
                (corridor["leftWidth"], corridor["rightWidth"]), theta,
                edge.get("maxRotationSpeed"))
