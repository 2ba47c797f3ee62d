"""A VDA 5050 2.1 order from one controller's motion in a plan.

Nodes are the points the controller passes (the path's vertices, or the staircase corners of
the decomposition, so a vehicle driving node to node executes the paper's method; for MPC and
optimal, which round the corners, the point of their motion nearest each vertex: see
service/formats/motion.py). Each edge's trajectory is the motion between its nodes as a NURBS:
the exact degree-1 curve between the nodes when that motion is straight (direct, the
staircase), else a clamped cubic B-spline (all weights 1) fitted to it by least squares with as
few control points as keep it within TRAJECTORY_TOLERANCE_M of the motion (Hausdorff distance
between the exact motion and the curve sampled at SAMPLES_PER_SPAN points per knot span), or,
when no fit with fewer control points than the motion has corners does, the motion's own
polyline as a degree-1 NURBS (exact to STRAIGHT_M: its corners, collinear runs joined, as
where a step under 1 mm was merged into a straight leg of the staircase). Each node's theta
is the motion's heading there and each edge's orientation its end node's theta, with
orientationType GLOBAL (the spec's default, TANGENTIAL, would turn the vehicle to face each
edge); rotationAllowed is false on an edge that holds its heading, else true with the
schedule's fastest yaw rate on it as maxRotationSpeed. A motion that turns (optimal with a
free heading, the MPC following it) gets a node added at the step where an edge would turn
more than MAX_EDGE_TURN_RAD (the range of its headings), or where its heading would leave the
heading turned in proportion to its arc length (what a vehicle that knows only the end nodes'
thetas does) by more than HEADING_LINEAR_RAD, so no edge does either.

Choices the spec leaves open (docs/vda5050.md says them for integrators):
- Steps shorter than MIN_EDGE_M (in a straight line from the last node) are merged into the
  next edge (the point between them is no node, the edge's trajectory still the motion through
  it), so no edge is shorter than 1 mm, whatever its curve; only an order whose whole motion
  is shorter keeps its one short edge (an order of one node would not drive at all), and a
  turn on the spot keeps the nodes that split it, however close (an edge turns 15 degrees
  at most).
- Headings. An edge that holds its heading is measured for the body at that heading; an edge
  that turns for the body at every heading between its lowest and highest (which hold its end
  nodes' thetas): a cover of the swept body, exact to about 0.01 mm (swept_world). A node's
  margin holds for the bodies of both edges beside it.
- allowedDeviationXY is the node's free margin: how far the reference point may be off the
  node and still keep the clearance (for a body, or swept body, that translates with it, so
  the clearance drops by at most the offset), at most DEVIATION_XY_MAX_M and at most the
  narrower side of the corridors of the edges before and after it (VDA 5050: a vehicle that
  has passed a node is inside the next edge's corridor), at least DEVIATION_XY_MIN_M. Never
  0, which the spec reads as "the vehicle's own default", an unknown tolerance; the cap keeps
  staircase corners sharp.
- corridor (KINEMATICCENTER) is, per side of the travel direction, the widest band beside the
  edge's trajectory in which the reference point may be anywhere and the body still keeps the
  clearance from every obstacle and stays in bounds: the band (beside each piece of the
  trajectory the rectangle its normal sweeps, mitred wedges at its bends; one rectangle for a
  straight edge) is measured exactly (service/formats/bands.py: where each band piece first
  meets a configuration-space obstacle, in closed form): the widest whole
  CORRIDOR_RESOLUTION_M that keeps it, the next one failing. An edge with
  less than DEVIATION_XY_MIN_M on a side (a taut side, or both when the trajectory itself does
  not keep the clearance) gets no corridor, since no node beside it could have a positive
  deviation within it; its edgeDescription says which side has no room. Left out without a
  World.
- length is the arc length of the edge's own NURBS (Gauss-Legendre per knot span).
- headerId: an export is not sent on a topic, so there is nothing to count; it is the
  orderUpdateId unless the caller gives one (the updates of one order rise with it).
- maxSpeed is the fastest body speed the schedule reaches on the edge (wheel speeds through
  kinematics.forward), and maxRotationSpeed its fastest yaw rate there, over the steps on
  the edge and the one beside each of its nodes (edge_speeds: a step holds its ramp's middle
  speed, so a body passes a node between its two steps' speeds); left out for the bare
  path, which has no schedule.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import shapely
from scipy.interpolate import BSpline, make_lsq_spline

from planners.errors import MecaplanError
from planners.geometry.footprint import Footprint, Part
from planners.geometry.polyline import frozen_array
from planners.geometry.world import World
from planners.robot.body import Robot
from service.formats.bands import Bands
from service.formats.motion import HELD_HEADING_RAD, PATH, Motion, motion_of, wrap_angle
from service.formats.vda5050_schema import VERSION, check

DEVIATION_XY_MIN_M = 1e-3  # the corridors' resolution: a smaller margin cannot be stated
DEVIATION_XY_MAX_M = 0.05  # larger would blur the staircase's 1-5 cm steps
DEVIATION_THETA_RAD = math.radians(1.0)  # the validation's heading tolerance
MAX_EDGE_TURN_RAD = math.radians(15.0)  # no edge turns more (nodes are added)
HEADING_LINEAR_RAD = math.radians(0.5)  # nor leaves its heading in proportion to arc length
SWEEP_BULGE_M = 1e-4  # the swept body's cover is this much too large at most (swept_world)
CORRIDOR_RESOLUTION_M = 1e-3
MIN_EDGE_M = 1e-3  # a shorter step is merged into the next edge
MAX_NODES = 10_000  # a 1000-leg staircase is still an order; beyond this something is wrong
STRAIGHT_M = 2e-6  # a motion this close to its chord is the straight edge (payload: 1 um)
TRAJECTORY_TOLERANCE_M = 1e-3  # a fitted curve keeps this close to the motion it stands for
SAMPLES_PER_SPAN = 32
END_STEP_M = 1e-7
DEGREE = 3
NO_CORRIDOR = "no corridor"  # how an edge's description starts when it has none
GAUSS_POINTS = 16  # per knot span: |C'| of a cubic span is smooth, this is exact to < 1 nm
_GAUSS = np.polynomial.legendre.leggauss(GAUSS_POINTS)


def order_from_plan(plan: dict, controller: str, *, robot: Robot, heading: float | None = None,
                    world: World | None = None, manufacturer: str = "mecaplan",
                    serial_number: str = "0", order_id: str, order_update_id: int = 0,
                    map_id: str = "map", header_id: int | None = None,
                    timestamp: dt.datetime | None = None,
                    nodes_at_waypoints: bool = False) -> dict:
    """The order for `controller` (one the plan ran, or "path"); its nodes at the controller's
    own waypoints when `nodes_at_waypoints` (formats/motion.py `motion_of`).

    `robot` and the start `heading` are the plan request's (the payload carries neither);
    `heading` defaults to world.heading. With `world`, corridors and node margins are
    measured; without it the margins are the minimum and corridors are left out.
    """
    if heading is None:
        if world is None:
            raise MecaplanError("the start heading is needed: give heading or world", "heading")
        heading = world.heading
    return order_from_route(OrderRoute.of(plan, controller, robot, heading, nodes_at_waypoints),
                            world=world, manufacturer=manufacturer, serial_number=serial_number,
                            order_id=order_id, order_update_id=order_update_id, map_id=map_id,
                            header_id=header_id, timestamp=timestamp)


@dataclass(frozen=True)
class OrderRoute:
    """One controller's motion cut into an order's edges (nodes added where an edge would turn
    too far), each edge's NURBS and that curve sampled: built once for both the order's
    estimate (service/planning/exports.py `order_s`) and the order written from it."""

    controller: str
    motion: Motion
    kept: list[int]  # the motion's points that are nodes
    curves: list[dict]  # per edge, its trajectory
    tracks: list[np.ndarray]  # per edge, its trajectory sampled: what corridors are measured on

    @classmethod
    def of(cls, plan: dict, controller: str, robot: Robot, heading: float,
           nodes_at_waypoints: bool = False) -> OrderRoute:
        """Refused as ORDER_TOO_LARGE beyond MAX_NODES nodes, before any edge is built."""
        motion = motion_of(plan, controller, robot, heading, nodes_at_waypoints)
        _within_node_limit(len(motion.points))
        motion, kept = turn_nodes(motion, kept_nodes(motion.points))
        _within_node_limit(len(kept))
        curves = trajectories([motion.piece(a, b) for a, b in zip(kept[:-1], kept[1:],
                                                                   strict=True)])
        return cls(controller, motion, kept, curves, [sampled(c) for c in curves])

    @cached_property
    def bands(self) -> Bands:
        """The bands beside every edge's track (all held at one heading: one World)."""
        return Bands.of(self.tracks)

    @cached_property
    def spans(self) -> list[tuple[float, float]]:
        return heading_spans(self.motion, self.kept)


def _within_node_limit(nodes: int) -> None:
    if nodes > MAX_NODES:
        raise MecaplanError(f"{nodes} nodes exceed the order limit of {MAX_NODES}",
                            "controller", code="ORDER_TOO_LARGE")


def order_from_route(route: OrderRoute, *, world: World | None, manufacturer: str,
                     serial_number: str, order_id: str, order_update_id: int, map_id: str,
                     header_id: int | None, timestamp: dt.datetime | None) -> dict:
    """The order of order_from_plan from its route, already built."""
    motion, kept, curves, spans = route.motion, route.kept, route.curves, route.spans
    points, thetas = motion.points[kept], motion.headings[kept]
    node_ids = [f"{order_id}-n{i}" for i in range(len(points))]
    speeds = None if route.controller == PATH else edge_speeds(motion, kept)
    worlds = None if world is None else edge_worlds(world, spans)
    corridors = None if world is None else edge_corridors_at(worlds, route)
    margins = node_margins(worlds, points, corridors).tolist()
    thetas = [wrap_angle(t) for t in thetas.tolist()]  # Python floats: one conversion each
    nodes = [{
        "nodeId": node_ids[i], "sequenceId": 2 * i, "released": True, "actions": [],
        "nodePosition": {"x": x, "y": y, "theta": thetas[i], "mapId": map_id,
                         "allowedDeviationXY": margins[i],
                         "allowedDeviationTheta": DEVIATION_THETA_RAD},
    } for i, (x, y) in enumerate(points.tolist())]
    edges, lengths = [], arc_lengths(curves)
    for i, curve in enumerate(curves):
        turns = spans[i][1] - spans[i][0] > HELD_HEADING_RAD
        edge = {
            "edgeId": f"{order_id}-e{i}", "sequenceId": 2 * i + 1, "released": True,
            "startNodeId": node_ids[i], "endNodeId": node_ids[i + 1], "actions": [],
            "length": lengths[i], "orientation": thetas[i + 1],
            "orientationType": "GLOBAL", "rotationAllowed": bool(turns), "trajectory": curve,
        }
        if speeds is not None:
            edge["maxSpeed"] = speeds[i][0]
            if turns:
                edge["maxRotationSpeed"] = speeds[i][1]
        if corridors is not None:
            edge.update(corridors[i])
        edges.append(edge)
    when = timestamp or dt.datetime.now(dt.UTC)
    order = {
        "headerId": order_update_id if header_id is None else header_id,
        "timestamp": when.isoformat(timespec="milliseconds").replace("+00:00", "Z"),
        "version": VERSION, "manufacturer": manufacturer, "serialNumber": serial_number,
        "orderId": order_id, "orderUpdateId": order_update_id, "nodes": nodes, "edges": edges,
    }
    check(order, "order", "INVALID_ORDER", "order")  # a bug here, not the caller's fault
    return order


def kept_nodes(points: np.ndarray) -> list[int]:
    """The points that stay nodes: a point closer than MIN_EDGE_M in a straight line to the
    last kept one is merged into the next edge (no curve between two points is shorter than
    the straight line, so no edge's own length is under MIN_EDGE_M, however its trajectory
    rounds the steps it holds), and a short tail into the edge before it; the first and last
    points always stay."""
    kept, listed = [0], np.asarray(points, dtype=float).tolist()  # plain floats: quicker
    for i in range(1, len(listed)):
        if math.dist(listed[i], listed[kept[-1]]) >= MIN_EDGE_M:
            kept.append(i)
    last = len(points) - 1
    if kept[-1] != last:
        if len(kept) > 1:
            kept.pop()
        kept.append(last)
    return kept


def turn_nodes(motion: Motion, kept: list[int]) -> tuple[Motion, list[int]]:
    """The motion with a node added wherever an edge would otherwise turn more than
    MAX_EDGE_TURN_RAD (the range of its headings) or leave the heading a vehicle takes on it
    (in proportion to arc length between its end nodes) by more than HEADING_LINEAR_RAD,
    greedily from its start, and the indices of the nodes kept: the kept points and the added
    ones (a step boundary of the motion each)."""
    if motion.roll is None:
        return motion, kept
    headings, at = motion.roll.headings, motion.node_at
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(motion.roll.positions, axis=0), axis=1))]
    added = []
    for a, b in zip(at[kept[:-1]], at[kept[1:]], strict=True):
        if np.ptp(headings[a:b + 1]) <= HELD_HEADING_RAD:
            continue
        start = a
        for j in range(a + 2, b + 1):
            if not _one_edge(headings[start:j + 1], s[start:j + 1]):  # it ends a step before
                added.append(j - 1)
                start = j - 1
    if not added:
        return motion, kept
    node = np.zeros(len(at) + len(added), dtype=bool)
    node[kept] = node[len(at):] = True
    boundary = np.r_[at, added]
    point = np.vstack([motion.points, motion.roll.positions[added]])
    order = np.lexsort((np.arange(len(boundary)), boundary))  # a point before a node added
    boundary, point, node = boundary[order], point[order], node[order]  # at its boundary
    first = np.flatnonzero(np.r_[True, np.diff(boundary) > 0])
    node = np.logical_or.reduceat(node, first)
    boundary, point = boundary[first], point[first]
    boundary.setflags(write=False)
    return (replace(motion, points=frozen_array(point), node_at=boundary),
            np.flatnonzero(node).tolist())


def _one_edge(headings: np.ndarray, s: np.ndarray) -> bool:
    """Whether the motion's steps with these headings at these arc lengths can be one edge:
    turning at most MAX_EDGE_TURN_RAD, and within HEADING_LINEAR_RAD of the heading turned in
    proportion to arc length from the first to the last (a turn on the spot, of no length,
    is only bounded by the range)."""
    if np.ptp(headings) > MAX_EDGE_TURN_RAD:
        return False
    length = s[-1] - s[0]
    if length <= 0.0:
        return True
    linear = headings[0] + (headings[-1] - headings[0]) * (s - s[0]) / length
    return bool(np.max(np.abs(headings - linear)) <= HEADING_LINEAR_RAD)


def heading_spans(motion: Motion, kept: list[int]) -> list[tuple[float, float]]:
    """Per edge, the lowest and highest heading the motion takes on it (unwrapped; equal when
    it holds its heading there)."""
    if motion.roll is None:
        return [(motion.heading, motion.heading)] * (len(kept) - 1)
    at = motion.node_at[kept]
    headings, ends = motion.roll.headings[:at[-1]], motion.roll.headings[at[1:]]
    lows = np.minimum(np.minimum.reduceat(headings, at[:-1]), ends)
    highs = np.maximum(np.maximum.reduceat(headings, at[:-1]), ends)
    return list(zip(lows.tolist(), highs.tolist(), strict=True))


def edge_worlds(world: World, spans: list[tuple[float, float]]) -> list[World]:
    """Per edge, the World its corridor is measured in: `world` where the edge holds
    world.heading, the body turned to the edge's held heading, or, on an edge that turns,
    the body swept over its heading span (swept_world)."""
    out, memo = [], {}
    for lo, hi in spans:
        if _in_world_itself(world, lo, hi):
            out.append(world)
            continue
        key = (lo, hi)
        if key not in memo:
            memo[key] = (world.at_heading(lo) if hi - lo <= HELD_HEADING_RAD
                         else swept_world(world, lo, hi))
        out.append(memo[key])
    return out


def _in_world_itself(world: World, lo: float, hi: float) -> bool:
    """Whether an edge of heading span [lo, hi] holds world.heading (edge_worlds measures it in
    `world` itself)."""
    return hi - lo <= HELD_HEADING_RAD and abs(lo - world.heading) <= HELD_HEADING_RAD


def turned_pieces(world: World, spans: list[tuple[float, float]]) -> int:
    """How many configuration-space pieces the Worlds edge_worlds builds have: a turned one as
    many as `world`, a swept one sweep_steps times as many (none for `world` itself)."""
    built = {(lo, hi) for lo, hi in spans if not _in_world_itself(world, lo, hi)}
    return len(world.radii) * sum(sweep_steps(world, lo, hi) if hi - lo > HELD_HEADING_RAD
                                  else 1 for lo, hi in built)


def swept_world(world: World, lo: float, hi: float) -> World:
    """The world with its body replaced by a cover of the body at every heading in [lo, hi]:
    the span cut into equal steps, and for each step and convex part the hull of the part at
    both ends of the step, grown by how far a core point q may bulge off its chord while
    turning through the step (|q| (1 - cos(step / 2))). Every point of the part at a heading
    inside the step lies on an arc between its two end positions, so within that of the hull:
    a band clear in this world is clear at every heading of the span. The steps are as few as
    keep the bulge within SWEEP_BULGE_M (the default body: 2.7 degrees), the cover's only
    excess over the swept body; more steps would make more configuration-space pieces to
    test for every band."""
    angles = np.linspace(lo, hi, sweep_steps(world, lo, hi) + 1)
    parts = []
    for part in world.footprint.parts:
        reach = float(np.max(np.linalg.norm(np.asarray(part.core, dtype=float), axis=1)))
        for a, b in zip(angles[:-1], angles[1:], strict=True):
            hull = shapely.MultiPoint(np.vstack([part.turned(a), part.turned(b)])).convex_hull
            core = np.asarray(hull.exterior.coords[:-1] if hull.geom_type == "Polygon"
                              else hull.coords)
            bulge = reach * (1 - math.cos((b - a) / 2))
            parts.append(Part(tuple(map(tuple, core.tolist())), part.radius + bulge))
    swept = Footprint(world.footprint.kind, tuple(dict.fromkeys(parts)),
                      f"{world.footprint.source}, swept over headings [{lo:.6f}, {hi:.6f}]")
    return World(world.bounds_min, world.bounds_max, world.obstacles, swept, world.clearance,
                 0.0)


def sweep_steps(world: World, lo: float, hi: float) -> int:
    """How many steps swept_world cuts the heading span [lo, hi] into: each convex part of
    the body becomes this many parts, so the swept World has as many times the held one's
    configuration-space pieces (the budget counts them, service/planning/budget.py)."""
    reach = max(float(np.max(np.linalg.norm(np.asarray(p.core, dtype=float), axis=1)))
                for p in world.footprint.parts)
    step = 2 * math.acos(max(-1.0, 1 - SWEEP_BULGE_M / reach)) if reach > 0 else math.inf
    return max(1, math.ceil((hi - lo) / step))


def node_margins(worlds: list[World] | None, points: np.ndarray,
                 corridors: list[dict] | None) -> np.ndarray:
    """allowedDeviationXY per node (see the module docstring): its free margin in the worlds
    of the edges before and after it (the body at every heading either may take there),
    within the narrower side of each stated corridor beside it."""
    if worlds is None:
        return np.full(len(points), DEVIATION_XY_MIN_M)
    groups: dict[int, tuple[World, list[int]]] = {}
    for i, w in enumerate(worlds):  # nodes i and i + 1 are the ends of edge i
        groups.setdefault(id(w), (w, []))[1].extend((i, i + 1))
    free = np.full(len(points), np.inf)
    for w, nodes in groups.values():
        nodes = np.unique(nodes)
        free[nodes] = np.minimum(free[nodes], w.segments_clearance(points[nodes], points[nodes])
                                 - w.clearance)
    free = np.nan_to_num(free, posinf=DEVIATION_XY_MAX_M)
    narrower = np.array([min(c["corridor"]["leftWidth"], c["corridor"]["rightWidth"])
                         if "corridor" in c else np.inf for c in corridors])
    beside = np.minimum(np.r_[np.inf, narrower], np.r_[narrower, np.inf])
    return np.clip(np.minimum(free, beside), DEVIATION_XY_MIN_M, DEVIATION_XY_MAX_M)


def edge_corridors_at(worlds: list[World], route: OrderRoute) -> list[dict]:
    """edge_corridors with each edge of the route measured in its own World (edge_worlds),
    the edges that share one measured together (on the route's own bands when that is all)."""
    out = [None] * len(route.tracks)
    for w in {id(w): w for w in worlds}.values():
        mine = [i for i, v in enumerate(worlds) if v is w]
        bands = (route.bands if len(mine) == len(route.tracks)
                 else Bands.of([route.tracks[i] for i in mine]))
        for i, corridor in zip(mine, edge_corridors(w, bands), strict=True):
            out[i] = corridor
    return out


def edge_corridors(world: World, bands: Bands) -> list[dict]:
    """Per edge of `bands`, {"corridor": ...} when both sides have at least DEVIATION_XY_MIN_M
    of room, else {"edgeDescription": ...} saying which side has none (module docstring)."""
    clear = bands.clear_tracks(world)  # the tracks themselves, either side's
    left, right = (corridor_widths(side.widest(world)) for side in (bands, bands.mirrored()))
    out = []
    for lw, rw in zip(left, right, strict=True):
        if min(lw, rw) >= DEVIATION_XY_MIN_M:
            out.append({"corridor": {"leftWidth": lw, "rightWidth": rw,
                                     "corridorRefPoint": "KINEMATICCENTER"}})
            continue
        if not clear[len(out)]:
            why = "the trajectory itself does not keep the clearance or the bounds"
        else:
            why = "less than {:g} mm of room within the clearance on its {}".format(
                DEVIATION_XY_MIN_M * 1e3, " and ".join(
                    name for name, w in (("left", lw), ("right", rw)) if w < DEVIATION_XY_MIN_M))
        out.append({"edgeDescription": f"{NO_CORRIDOR}: {why}"})
    return out


def corridor_widths(widest: np.ndarray) -> list[float]:
    """Each side's corridor from its band's widest (bands.py Bands.widest): the whole
    CORRIDOR_RESOLUTION_M in it (within 1e-12 m of a whole step counts as it), 0 where the
    track itself is not clear."""
    step = CORRIDOR_RESOLUTION_M
    whole = np.floor(np.where(widest >= 0.0, widest, 0.0) / step + 1e-9)
    return np.round(whole * step, 9).tolist()


def edge_speeds(motion: Motion, kept: list[int]) -> list[tuple[float, float]]:
    """The fastest body speed and yaw rate of the schedule on each edge: over the steps
    between the edge's two node boundaries and the step beside each of them. A schedule's
    step holds the speed a ramp has at its middle (optimal's, the staircase's and direct's
    ramps), so a body passes a node at a speed between its two steps': the turning optimal's
    first step, turning from rest, holds 0.033 m/s where the body leaves it at 0.066 m/s."""
    at = motion.node_at[kept]
    speeds, rates = motion.speeds[:at[-1]], np.abs(motion.steps[:at[-1], 2])
    fastest = []
    for values in (speeds, rates):
        beside = np.maximum(np.r_[values[1:], 0.0], np.r_[0.0, values[:-1]])
        own = np.maximum.reduceat(values, at[:-1])
        ends = np.maximum(beside[at[:-1]], beside[at[1:] - 1])  # the steps beyond the nodes
        fastest.append(np.maximum(own, ends).tolist())
    return list(zip(*fastest, strict=True))


def arc_lengths(curves: list[dict]) -> list[float]:
    """The length of each trajectory's own curve: its control polygon when degree 1 (all
    such at once), else GAUSS_POINTS-point Gauss-Legendre of |C'(u)| over each knot span."""
    polygons = [i for i, c in enumerate(curves) if c["degree"] == 1]
    out = [0.0] * len(curves)
    if polygons:
        sizes = np.array([len(curves[i]["controlPoints"]) for i in polygons])
        control = np.array([[p["x"], p["y"]] for i in polygons
                            for p in curves[i]["controlPoints"]])
        steps = np.r_[np.linalg.norm(np.diff(control, axis=0), axis=1), 0.0]
        last = np.cumsum(sizes) - 1
        steps[last] = 0.0  # from a polygon's last point to the next one's first
        lengths = np.add.reduceat(steps, last - sizes + 1)
        for i, length in zip(polygons, lengths.tolist(), strict=True):
            out[i] = length
    for i, curve in enumerate(curves):
        if curve["degree"] != 1:
            out[i] = _spline_length(curve)
    return out


def _spline_length(curve: dict) -> float:
    control = np.array([[p["x"], p["y"]] for p in curve["controlPoints"]])
    knots = np.asarray(curve["knotVector"])
    speed = BSpline(knots, control, curve["degree"]).derivative()
    x, w = _GAUSS
    breaks = np.unique(knots)
    lo, hi = breaks[:-1, None], breaks[1:, None]
    u = (lo + hi) / 2 + (hi - lo) / 2 * x
    return float(np.sum((hi - lo) / 2 * w * np.linalg.norm(speed(u), axis=-1)))


def _nurbs(degree: int, knots, points) -> dict:
    """A NURBS of Python floats (tolist: one conversion, not one per number)."""
    return {"degree": degree, "knotVector": np.asarray(knots, dtype=float).tolist(),
            "controlPoints": [{"x": x, "y": y, "weight": 1.0}
                              for x, y in np.asarray(points, dtype=float).tolist()]}


def _polyline(points: np.ndarray) -> dict:
    """The exact degree-1 NURBS through `points`, knots at their arc length share."""
    corners = points.tolist()  # few points each, most often: plain floats are quicker
    run = [0.0]
    for (x0, y0), (x1, y1) in zip(corners[:-1], corners[1:], strict=True):
        run.append(run[-1] + math.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2))
    return {"degree": 1, "knotVector": [0.0, *(r / run[-1] for r in run), 1.0],
            "controlPoints": [{"x": x, "y": y, "weight": 1.0} for x, y in corners]}


def trajectories(pieces: list[np.ndarray]) -> list[dict]:
    """The NURBS of each edge's motion (see the module docstring): the straight ones, found
    all at once, as the exact line between their ends, the others fitted, their corners
    (the motion simplified to STRAIGHT_M) found all at once too."""
    straight = _straight(pieces)
    out = [_nurbs(1, [0.0, 0.0, 1.0, 1.0], p[[0, -1]]) if s else None
           for p, s in zip(pieces, straight, strict=True)]
    bent = np.flatnonzero(~straight)
    if len(bent):
        sizes = [len(pieces[i]) for i in bent]
        motions = shapely.linestrings(np.concatenate([pieces[i] for i in bent]),
                                      indices=np.repeat(np.arange(len(bent)), sizes))
        points, which = shapely.get_coordinates(
            shapely.simplify(motions, STRAIGHT_M, preserve_topology=False), return_index=True)
        corners = np.split(points, np.cumsum(np.bincount(which, minlength=len(bent)))[:-1])
        for i, motion, its_corners in zip(bent, motions, corners, strict=True):
            out[i] = _fitted(pieces[i], motion, its_corners)
    return out


def _straight(pieces: list[np.ndarray]) -> np.ndarray:
    """Whether each motion is its chord: two points, or every point within STRAIGHT_M of the
    chord and none going back along it by more."""
    sizes = np.array([len(p) for p in pieces])
    points = np.concatenate(pieces)
    owner = np.repeat(np.arange(len(pieces)), sizes)
    start = np.cumsum(sizes) - sizes
    chord = points[start + sizes - 1] - points[start]
    rel = points - points[start][owner]
    with np.errstate(divide="ignore", invalid="ignore"):  # no chord: not straight
        length = np.linalg.norm(chord, axis=1)[owner]
        along = np.sum(rel * chord[owner], axis=1) / length
        off = np.abs(rel[:, 0] * chord[owner, 1] - rel[:, 1] * chord[owner, 0]) / length
    onward = np.r_[True, np.diff(along) >= -STRAIGHT_M]
    onward[start] = True
    out = np.ones(len(pieces), dtype=bool)
    np.logical_and.at(out, owner, (off <= STRAIGHT_M) & onward)
    return out | (sizes == 2)


def _fitted(piece: np.ndarray, motion: shapely.LineString, corners: np.ndarray) -> dict:
    """A curved motion's NURBS (`motion` its line, `corners` that simplified): the
    fewest-span clamped cubic within the tolerance, else its polyline."""
    if 1 + DEGREE >= len(corners):  # no cubic has fewer control points than its corners
        return _polyline(corners)
    run = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(piece, axis=0), axis=1))]
    u = np.linspace(0.0, 1.0, max(8 * len(piece), 64))  # evenly along it, as the fit needs
    xy = np.stack([np.interp(u * run[-1], run, piece[:, k]) for k in (0, 1)], axis=1)
    spans = 1
    while spans + DEGREE < len(corners):
        knots = np.r_[[0.0] * (DEGREE + 1), np.linspace(0, 1, spans + 1)[1:-1],
                      [1.0] * (DEGREE + 1)]
        try:
            fit = make_lsq_spline(u, xy, knots, k=DEGREE)
        except (ValueError, np.linalg.LinAlgError):
            break  # too few samples in a span: more spans will not do
        control = np.array(fit.c)
        control[0], control[-1] = piece[0], piece[-1]  # clamped: the curve ends at the nodes
        curve = BSpline(knots, control, DEGREE)
        along_curve = curve(np.linspace(0.0, 1.0, SAMPLES_PER_SPAN * spans + 1))
        if shapely.hausdorff_distance(shapely.LineString(along_curve), motion,
                                      densify=0.25) <= TRAJECTORY_TOLERANCE_M:
            return _nurbs(DEGREE, knots, control)
        spans *= 2
    return _polyline(corners)


def sampled(curve: dict) -> np.ndarray:
    """(K, 2) points along a trajectory: its control polygon when degree 1, else the curve at
    SAMPLES_PER_SPAN points per knot span, with a step of END_STEP_M along its exact tangent
    at each end (a clamped curve leaves along its first control leg), so that the bands'
    wedges hold the normals at the ends too."""
    control = np.array([[p["x"], p["y"]] for p in curve["controlPoints"]])
    if curve["degree"] == 1:
        return control
    knots = np.asarray(curve["knotVector"])
    spans = len(np.unique(knots)) - 1
    points = BSpline(knots, control, curve["degree"])(
        np.linspace(0.0, 1.0, SAMPLES_PER_SPAN * spans + 1))
    first, last = control[1] - control[0], control[-1] - control[-2]
    return np.vstack([points[0], points[0] + END_STEP_M * first / np.linalg.norm(first),
                      points[1:-1], points[-1] - END_STEP_M * last / np.linalg.norm(last),
                      points[-1]])
