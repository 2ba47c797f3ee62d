"""Fleet formats: VDA 5050 orders and factsheets, ROS map_server maps, nav_msgs paths.

Plans come from the real pipeline (validate false, so no MuJoCo); every check of a converted
value is made independently of the converter: the official schema, the World's exact
clearance of offset segments, the grid's own cells, the schedule's own integration.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import io
import json
import math

import jsonschema
import numpy as np
import pytest
import shapely
from scipy.interpolate import BSpline

from planners.control.base import rollout
from planners.errors import MecaplanError
from planners.geometry.footprint import Footprint
from planners.geometry.world import World
from planners.robot import kinematics
from planners.robot.body import Robot
from service.contract.plan_request import PlanRequest
from service.formats import ros_map
from service.formats.factsheet import factsheet_from_robot, robot_from_factsheet
from service.formats.motion import schedule_of
from service.formats.nav_path import nav_msgs_path, trajectory
from service.formats.vda5050 import TRAJECTORY_TOLERANCE_M, order_from_plan
from service.formats.vda5050_schema import SCHEMA_DIR
from service.planning import convert, pipeline
from service.planning.exports import nodes_at_waypoints
from tests.support.geometry import without_straight_runs, wrapped

CONTROLLERS = ("decomposition", "direct", "mpc", "optimal")
ROUNDING = ("mpc", "optimal")  # controllers whose motion rounds the path's corners
ORDER_SCHEMA = json.loads((SCHEMA_DIR / "order.schema").read_text())
WHEN = dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.UTC)
WORLDS = {
    "disc": {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
             "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
             "clearance": 0.25, "execution_margin": 0.0,
             "planner": {"algorithm": "auto"}},  # tightened: taut at the clearance itself
    "gap": {"start": {"x": 0.0, "y": 0.0, "theta": 0.4}, "goal": {"x": 3.0, "y": 0.3},
            "obstacles": [{"type": "rectangle", "min": [1.2, -2.0], "max": [1.6, -0.1]},
                          {"type": "rectangle", "min": [1.2, 0.75], "max": [1.6, 2.0]}],
            "bounds": {"min": [-1.0, -1.5], "max": [4.0, 1.5]}, "clearance": 0.05},
    "polygons": {"start": {"x": 0.0, "y": 0.0, "theta": 3.6}, "goal": {"x": 2.5, "y": 1.0},
                 "obstacles": [{"type": "polygon", "points": [[0.8, -0.5], [1.4, 0.2],
                                                              [0.9, 0.9]]},
                               {"type": "circle", "center": [2.0, 0.2], "radius": 0.15}],
                 "robot": {"footprint_radius": 0.1}, "clearance": 0.1},
}


def request_of(body: dict) -> PlanRequest:
    return PlanRequest.model_validate(
        {"planner": {"algorithm": "rrtconnect", "seed": 3}, "validate": False,
         "controllers": list(CONTROLLERS)} | body)


@pytest.fixture(scope="module")
def planned():
    """name -> (plan, robot, world) for every world, planned once."""
    out = {}
    for name, body in WORLDS.items():
        request = request_of(body)
        robot = convert.build_robot(request)
        out[name] = (pipeline.run(request), robot, convert.build_world(request, robot))
    return out


def expected_nodes(plan: dict, controller: str) -> np.ndarray:
    key = plan["controllers"]["decomposition"] if controller == "decomposition" else plan["path"]
    points = np.asarray(key["waypoints"])
    return points[np.r_[True, np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9]]


# --- VDA 5050 orders ---------------------------------------------------------------------

def rolled(plan: dict, controller: str, robot: Robot, heading: float) -> np.ndarray:
    """The controller's motion at its schedule's boundaries, integrated here."""
    return rollout(schedule_of(plan, controller, heading), robot).positions


def curve_points(curve: dict, count: int = 2001) -> np.ndarray:
    """A VDA 5050 NURBS (weights 1, clamped) evaluated by scipy's B-spline."""
    assert all(p["weight"] == 1.0 for p in curve["controlPoints"])
    control = np.array([[p["x"], p["y"]] for p in curve["controlPoints"]])
    knots = np.array(curve["knotVector"])
    assert len(knots) == len(control) + curve["degree"] + 1
    return BSpline(knots, control, curve["degree"])(np.linspace(0.0, 1.0, count))


@pytest.mark.parametrize("world_name", WORLDS)
@pytest.mark.parametrize("controller", [*CONTROLLERS, "path"])
def test_order_is_valid_vda5050_with_held_global_heading(planned, world_name, controller):
    plan, robot, world = planned[world_name]
    order = order_from_plan(plan, controller, robot=robot,
                            nodes_at_waypoints=nodes_at_waypoints(controller),
                            world=world, order_id="o-7",
                            map_id="hall", timestamp=WHEN)
    jsonschema.validate(order, ORDER_SCHEMA)
    nodes, edges = order["nodes"], order["edges"]
    theta = wrapped(world.heading)
    assert -math.pi <= theta <= math.pi
    xy = np.array([[n["nodePosition"]["x"], n["nodePosition"]["y"]] for n in nodes])
    vertices = expected_nodes(plan, controller)
    if controller in ROUNDING:  # on its own motion, where it comes nearest each vertex
        motion = rolled(plan, controller, robot, world.heading)
        # a vertex whose point is within 1 mm (along the motion) of the last node is no node
        # of its own (issue 23): each node stands for the nearest of the vertices after the last
        kept = [0]
        for p in xy[1:]:
            rest = np.arange(kept[-1] + 1, len(vertices))
            kept.append(int(rest[np.argmin(np.linalg.norm(vertices[rest] - p, axis=1))]))
        assert kept[-1] == len(vertices) - 1
        vertices = vertices[kept]
        at = [int(np.argmin(np.linalg.norm(motion - p, axis=1))) for p in xy]
        assert np.all(np.diff(at) > 0) and at[-1] == len(motion) - 1
        np.testing.assert_allclose(xy, motion[at], atol=1e-5)
        # The least total distance in order (service/formats/motion.py): so each node, its
        # neighbours fixed, is the motion's nearest point to its vertex between them (the
        # first is the start; the last, where it stops).
        for i in range(1, len(xy) - 1):
            between = motion[at[i - 1] + 1:at[i + 1]]
            nearest = np.min(np.linalg.norm(between - vertices[i], axis=1))
            assert np.linalg.norm(xy[i] - vertices[i]) <= nearest + 1e-5
    else:
        np.testing.assert_allclose(xy, vertices, atol=1e-12)
    assert [n["sequenceId"] for n in nodes] == list(range(0, 2 * len(nodes), 2))
    assert [e["sequenceId"] for e in edges] == list(range(1, 2 * len(edges), 2))
    for n in nodes:
        position = n["nodePosition"]
        assert position["theta"] == pytest.approx(theta) and position["mapId"] == "hall"
        assert position["allowedDeviationXY"] > 0  # 0 would mean "the vehicle's default"
        assert n["released"] is True
    for i, e in enumerate(edges):
        assert (e["startNodeId"], e["endNodeId"]) == (nodes[i]["nodeId"], nodes[i + 1]["nodeId"])
        assert e["orientationType"] == "GLOBAL" and e["orientation"] == pytest.approx(theta)
        assert e["rotationAllowed"] is False and e["released"] is True
        curve = e["trajectory"]
        ends = [nodes[i]["nodePosition"], nodes[i + 1]["nodePosition"]]
        assert [(p["x"], p["y"]) for p in (curve["controlPoints"][0],
                                           curve["controlPoints"][-1])] == [
            (p["x"], p["y"]) for p in ends]
        if controller not in ROUNDING:  # straight: the exact degree-1 curve
            assert curve["degree"] == 1 and curve["knotVector"] == [0.0, 0.0, 1.0, 1.0]
    assert ("maxSpeed" in edges[0]) == (controller != "path")


@pytest.mark.parametrize("world_name", WORLDS)
@pytest.mark.parametrize("controller", ROUNDING)
def test_curved_trajectory_is_within_its_tolerance_of_the_motion(planned, world_name,
                                                                 controller):
    plan, robot, world = planned[world_name]
    order = order_from_plan(plan, controller, robot=robot,
                            nodes_at_waypoints=nodes_at_waypoints(controller),
                            world=world, order_id="o")
    motion = rolled(plan, controller, robot, world.heading)
    curve = np.vstack([curve_points(e["trajectory"]) for e in order["edges"]])
    track = shapely.LineString(motion)
    assert shapely.hausdorff_distance(shapely.LineString(curve), track, densify=0.1) <= (
        TRAJECTORY_TOLERANCE_M + 1e-5)
    sizes = [len(e["trajectory"]["controlPoints"]) for e in order["edges"]]
    assert sum(sizes) < len(motion)  # fitted, not the motion's every corner
    for edge in order["edges"]:  # its own curve's length (issue 23), not the motion's
        points = curve_points(edge["trajectory"], 20_001)
        assert edge["length"] == pytest.approx(
            np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)), abs=1e-4)


@pytest.mark.parametrize("world_name", WORLDS)
@pytest.mark.parametrize("controller", ["decomposition", "direct"])
def test_max_speed_is_the_schedules_fastest_body_speed_on_the_edge_and_beside_it(
        planned, world_name, controller):
    """Over the moving steps on the edge and the step beside each of its nodes (a body passes
    a node at a speed between its two steps')."""
    plan, robot, world = planned[world_name]
    order = order_from_plan(plan, controller, robot=robot,
                            nodes_at_waypoints=nodes_at_waypoints(controller),
                            world=world, order_id="o")
    schedule = schedule_of(plan, controller, world.heading)
    positions = rollout(schedule, robot).positions
    speeds = np.hypot(*kinematics.forward(robot, schedule.speeds)[:, :2].T)
    for edge in order["edges"]:
        a, b = (np.array([p["x"], p["y"]]) for p in edge["trajectory"]["controlPoints"])
        line = shapely.LineString([a, b])
        on_edge = [k for k, (s, p, q) in enumerate(zip(speeds, positions[:-1], positions[1:],
                                                        strict=True))
                   if s > 0 and line.distance(shapely.Point(p)) < 1e-6
                   and line.distance(shapely.Point(q)) < 1e-6]
        beside = [k for k in (on_edge[0] - 1, on_edge[-1] + 1) if 0 <= k < len(speeds)]
        assert edge["maxSpeed"] == pytest.approx(max(speeds[on_edge + beside]), rel=1e-9)
        assert edge["maxSpeed"] <= robot.max_speed * (1 + 1e-9)


def _offset_clearances(world: World, a, b, normal, width):
    """Clearance of the band's four sides (the offset edge, both ends) and whether it is in
    bounds: an independent look at the band of that width."""
    ends = a + width * normal, b + width * normal
    sides = np.array([[ends[0], ends[1]], [a, ends[0]], [b, ends[1]]])
    clearance = world.segments_clearance(sides[:, 0], sides[:, 1])
    inside = all(world.in_bounds(p) for p in ends)
    return clearance, inside


@pytest.mark.parametrize("world_name", WORLDS)
@pytest.mark.parametrize("controller", ["decomposition", "direct"])
def test_corridor_is_the_free_space_beside_the_edge(planned, world_name, controller):
    plan, robot, world = planned[world_name]
    order = order_from_plan(plan, controller, robot=robot,
                            nodes_at_waypoints=nodes_at_waypoints(controller),
                            world=world, order_id="o")
    limit = world.clearance - 1e-9
    for edge in order["edges"]:
        a, b = (np.array([p["x"], p["y"]]) for p in edge["trajectory"]["controlPoints"])
        left = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
        edge_ok = world.segments_clearance(a[None], b[None])[0] >= limit
        if "corridor" not in edge:  # under 1 mm on a side (tests/test_vda5050_documents.py)
            assert edge["edgeDescription"].startswith("no corridor")
            continue
        for side, normal in (("leftWidth", left), ("rightWidth", -left)):
            width = edge["corridor"][side]
            if not edge_ok:
                assert width == 0.0
                continue
            for w in np.linspace(0.0, width, 6):
                clearance, inside = _offset_clearances(world, a, b, normal, w)
                assert np.all(clearance >= limit) and inside
            clearance, inside = _offset_clearances(world, a, b, normal, width + 2e-3)
            assert np.any(clearance < limit) or not inside, (side, width)


def test_a_taut_path_has_no_corridor_where_a_side_has_no_room(planned):
    """A taut side leaves no room for a node's positive deviation: such an edge has no
    corridor, and its description names that one side (the other is open)."""
    plan, robot, world = planned["disc"]
    assert plan["path"]["min_clearance"] == pytest.approx(world.clearance, abs=1e-9)
    order = order_from_plan(plan, "direct", robot=robot, world=world, order_id="o")
    notes = [e["edgeDescription"] for e in order["edges"] if "corridor" not in e]
    assert notes and all(note.startswith("no corridor") and
                         ("left" in note) != ("right" in note) for note in notes)


def test_order_ids_are_stable_across_identical_plans(planned):
    request = request_of(WORLDS["gap"])
    again = pipeline.run(request)
    plan, robot, world = planned["gap"]
    assert again["id"] != plan["id"]
    for controller in CONTROLLERS:
        first, second = (order_from_plan(p, controller, robot=robot,
                                         nodes_at_waypoints=nodes_at_waypoints(controller),
                                         world=world,
                                         order_id="job-1", timestamp=WHEN)
                         for p in (plan, again))
        assert first == second
        assert first["nodes"][1]["nodeId"] == "job-1-n1"
        assert first["edges"][0]["edgeId"] == "job-1-e0"


def test_order_without_a_world_needs_the_heading_and_has_no_corridor(planned):
    plan, robot, world = planned["polygons"]
    with pytest.raises(MecaplanError) as error:
        order_from_plan(plan, "direct", robot=robot, order_id="o")
    assert error.value.field == "heading"
    order = order_from_plan(plan, "direct", robot=robot, heading=world.heading, order_id="o")
    jsonschema.validate(order, ORDER_SCHEMA)
    assert all("corridor" not in e for e in order["edges"])
    without = plan | {"controllers": {k: v for k, v in plan["controllers"].items()
                                      if k != "optimal"}}
    with pytest.raises(MecaplanError) as error:
        order_from_plan(without, "optimal", robot=robot, world=world, order_id="o")
    assert error.value.code == "UNKNOWN_CONTROLLER"


# --- VDA 5050 factsheets -----------------------------------------------------------------

def robot_of(robot_in: dict) -> Robot:
    request = PlanRequest.model_validate({"start": {"x": 0, "y": 0}, "goal": {"x": 1, "y": 0},
                                          "robot": robot_in})
    return convert.build_robot(request)


@pytest.mark.parametrize("robot", [
    Robot(),
    Robot(wheel_radius=0.0762, half_length=0.3, half_width=0.22, max_wheel_speed=20.3,
          max_wheel_accel=41.7),
    Robot(wheel_radius=0.03, half_length=0.1, half_width=0.1, max_wheel_speed=13.3,
          max_wheel_accel=27.1, footprint=Footprint.polygon(
              [[-0.4, -0.25], [0.4, -0.25], [0.4, 0.25], [-0.4, 0.25]])),
])
def test_factsheet_round_trip_gives_the_same_robot(robot):
    factsheet = factsheet_from_robot(robot)
    back = robot_of(robot_from_factsheet(factsheet))
    if robot.footprint is not None:  # the same outline, which now says it came from the box
        assert back.footprint.source == "factsheet.physicalParameters length x width"
        back = dataclasses.replace(back, footprint=dataclasses.replace(
            back.footprint, source=robot.footprint.source))
    assert back == robot


def test_factsheet_box_larger_than_the_body_becomes_the_outline():
    factsheet = factsheet_from_robot(Robot())
    factsheet["physicalParameters"] |= {"length": 0.8, "width": 0.5}
    robot = robot_of(robot_from_factsheet(factsheet))
    assert robot.outline.kind == "polygon"
    assert robot.outline.shape().bounds == pytest.approx((-0.4, -0.25, 0.4, 0.25))


@pytest.mark.parametrize(("change", "code", "field"), [
    (lambda f: f["typeSpecification"].update(agvKinematic="DIFF"), "UNSUPPORTED_KINEMATICS",
     "factsheet.typeSpecification.agvKinematic"),
    (lambda f: f["agvGeometry"]["wheelDefinitions"][0].update(type="DRIVE"),
     "UNSUPPORTED_KINEMATICS", "factsheet.agvGeometry.wheelDefinitions"),
    (lambda f: f["physicalParameters"].pop("speedMax"), "INVALID_FACTSHEET",
     "factsheet.physicalParameters.speedMax"),
    (lambda f: f["physicalParameters"].update(speedMax=0.0), "INVALID_FACTSHEET",
     "factsheet.physicalParameters.speedMax"),
    (lambda f: f["physicalParameters"].update(accelerationMax="fast"), "INVALID_FACTSHEET",
     "factsheet.physicalParameters.accelerationMax"),
    (lambda f: f.pop("agvGeometry"), "INVALID_FACTSHEET", "factsheet.agvGeometry"),
    (lambda f: f["agvGeometry"].pop("wheelDefinitions"), "INVALID_FACTSHEET",
     "factsheet.agvGeometry.wheelDefinitions"),
    (lambda f: f["agvGeometry"]["wheelDefinitions"][3]["position"].update(x=0.5),
     "INVALID_FACTSHEET", "factsheet.agvGeometry.wheelDefinitions.3.position"),
    (lambda f: f["physicalParameters"].update(length=0.2), "INVALID_FACTSHEET",
     "factsheet.physicalParameters.length"),
])
def test_factsheet_that_cannot_give_the_robot_is_refused_naming_the_field(change, code, field):
    factsheet = factsheet_from_robot(Robot())
    change(factsheet)
    with pytest.raises(MecaplanError) as error:
        robot_from_factsheet(factsheet)
    assert (error.value.code, error.value.field) == (code, field)


# --- ROS map_server maps -------------------------------------------------------------------

FREE_PX, OCCUPIED_PX, UNKNOWN_PX = 0, 255, 128  # with negate 1: white is occupied


def made_grid() -> np.ndarray:
    """Cell states, row 0 at the top as in the image: walls, a closed room with a free hole
    inside, a rack, unknown cells and single occupied cells."""
    grid = np.full((30, 40), FREE_PX, dtype=np.uint8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = OCCUPIED_PX
    grid[5:15, 5:15] = OCCUPIED_PX
    grid[8:12, 8:12] = FREE_PX  # a hole: free space enclosed by the room's walls
    grid[20:27, 22:24] = OCCUPIED_PX
    grid[3:6, 30:36] = UNKNOWN_PX
    grid[18, 10] = grid[25, 5] = grid[12, 33] = OCCUPIED_PX
    return grid



def pgm(pixels: np.ndarray, ascii_: bool = False) -> bytes:
    h, w = pixels.shape
    if ascii_:
        body = "\n".join(" ".join(str(v) for v in row) for row in pixels)
        return f"P2\n# made by the test\n{w} {h}\n255\n{body}\n".encode()
    return f"P5\n# made by the test\n{w} {h}\n255\n".encode() + pixels.tobytes()


def map_yaml(**fields) -> str:
    values = {"image": "test.pgm", "resolution": 0.1, "origin": "[-1.0, -0.5, 0.0]",
              "negate": 1, "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}
    values |= fields
    return "# map_server map\n" + "".join(f"{k}: {v}\n" for k, v in values.items())


def cell_centres(shape, resolution, origin) -> np.ndarray:
    """Map-frame centres of every cell, in image order (row 0 at the top)."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    gx, gy = (cols + 0.5) * resolution, (h - 1 - rows + 0.5) * resolution
    c, s = math.cos(origin[2]), math.sin(origin[2])
    return np.stack([origin[0] + c * gx - s * gy, origin[1] + s * gx + c * gy], axis=-1)


def covered(obstacles, points: np.ndarray) -> np.ndarray:
    shapes = shapely.union_all([
        shapely.box(*o.min, *o.max) if isinstance(o, ros_map.Rectangle)
        else shapely.Polygon(o.points) for o in obstacles])
    return shapely.contains_xy(shapes, points[..., 0], points[..., 1])


@pytest.mark.parametrize("ascii_", [False, True])
@pytest.mark.parametrize("yaw", [0.0, 0.7])
@pytest.mark.parametrize("unknown_is_occupied", [True, False])
def test_map_free_space_matches_the_grid_cell_by_cell(ascii_, yaw, unknown_is_occupied):
    grid = made_grid()
    obstacles = ros_map.obstacles_from_map_server(
        map_yaml(origin=f"[-1.0, -0.5, {yaw}]"), pgm(grid, ascii_),
        unknown_is_occupied=unknown_is_occupied)
    blocked = (grid == OCCUPIED_PX) | (unknown_is_occupied & (grid == UNKNOWN_PX))
    centres = cell_centres(grid.shape, 0.1, (-1.0, -0.5, yaw))
    np.testing.assert_array_equal(covered(obstacles, centres), blocked)
    assert len(obstacles) < blocked.sum() / 4  # merged, not one piece per cell
    World((-5.0, -5.0), (5.0, 5.0), obstacles)  # every piece is a valid obstacle


def test_map_without_negate_and_in_scale_mode():
    grid = 255 - made_grid()  # black occupied, as map_server writes maps
    cells = ros_map.occupancy_map(map_yaml(negate=0, mode="scale"), pgm(grid)).cells
    image_order = np.flipud(cells)
    assert np.all(image_order[grid == 0] == ros_map.OCCUPIED)
    assert np.all(image_order[grid == 255] == ros_map.FREE)
    assert np.all((image_order[grid == 127] > 0) & (image_order[grid == 127] < 100))


def test_map_in_raw_mode_and_16_bit():
    grid = np.array([[0, 50, 100], [101, 255, 7]], dtype=np.uint8)
    cells = ros_map.occupancy_map(map_yaml(mode="raw"), pgm(grid)).cells
    np.testing.assert_array_equal(np.flipud(cells), [[0, 50, 100], [-1, -1, 7]])
    wide = made_grid().astype(">u2") * 257  # the same shades at maxval 65535
    header = f"P5\n{wide.shape[1]} {wide.shape[0]}\n65535\n".encode()
    assert ros_map.obstacles_from_map_server(map_yaml(), header + wide.tobytes()) == (
        ros_map.obstacles_from_map_server(map_yaml(), pgm(made_grid())))


def test_png_map_reads_like_the_pgm():
    from PIL import Image

    grid = made_grid()
    buffer = io.BytesIO()
    Image.fromarray(grid, mode="L").save(buffer, format="PNG")
    from_png = ros_map.obstacles_from_map_server(map_yaml(image="test.png"), buffer.getvalue())
    assert from_png == ros_map.obstacles_from_map_server(map_yaml(), pgm(grid))


def test_a_plan_on_a_map_keeps_the_exact_clearance_from_its_cells():
    grid = made_grid()
    yaml_text, image = map_yaml(), pgm(grid)
    occupancy = ros_map.occupancy_map(yaml_text, image)
    obstacles = ros_map.obstacles_from_grid(occupancy)
    lo, hi = occupancy.bounds
    request = request_of({
        "start": {"x": 0.0, "y": 0.2}, "goal": {"x": 2.2, "y": 0.0}, "clearance": 0.05,
        "robot": {"footprint": {"type": "circle", "radius": 0.08}},
        "controllers": ["direct"], "bounds": {"min": list(lo), "max": list(hi)},
        "obstacles": [{"type": "rectangle", "min": list(o.min), "max": list(o.max)}
                      for o in obstacles]})
    plan = pipeline.run(request)
    # Independently of the obstacles: the disc against the grid's own occupied cells.
    cells = [shapely.box(x - 0.05, y - 0.05, x + 0.05, y + 0.05) for x, y in
             cell_centres(grid.shape, 0.1, (-1.0, -0.5, 0.0))[grid != FREE_PX]]
    walls = shapely.union_all(cells)
    path = shapely.LineString(plan["path"]["waypoints"])
    assert path.distance(walls) - 0.08 >= 0.05 - 1e-9
    robot = convert.build_robot(request)
    order = order_from_plan(plan, "direct", robot=robot,
                            world=convert.build_world(request, robot), order_id="m")
    jsonschema.validate(order, ORDER_SCHEMA)
    for edge in order["edges"]:  # the corridor is free of the grid's cells too
        a, b = (np.array([p["x"], p["y"]]) for p in edge["trajectory"]["controlPoints"])
        left = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
        band = shapely.Polygon([a - edge["corridor"]["rightWidth"] * left,
                                b - edge["corridor"]["rightWidth"] * left,
                                b + edge["corridor"]["leftWidth"] * left,
                                a + edge["corridor"]["leftWidth"] * left])
        assert band.distance(walls) - 0.08 >= 0.05 - 1e-9


@pytest.mark.parametrize(("yaml_text", "image", "code", "field"), [
    (map_yaml(), b"P7\n4 4\n255\n" + bytes(16), "INVALID_MAP", "image"),
    (map_yaml(), b"P5\nfour 4\n255\n" + bytes(16), "INVALID_MAP", "image"),
    (map_yaml(), b"P5\n4 4\n255\n" + bytes(10), "INVALID_MAP", "image"),
    (map_yaml(), b"P5\n4 4\n255\n" + bytes(20), "INVALID_MAP", "image"),  # a wrong width
    (map_yaml(), b"P2\n2 2\n255\n0 1 2 3 4 5\n", "INVALID_MAP", "image"),
    (map_yaml(), b"P2\n2 2\n255\n0 1 x 3\n", "INVALID_MAP", "image"),
    (map_yaml(), b"P2\n2 2\n255\n0 1 2\n", "INVALID_MAP", "image"),
    (map_yaml(), b"P2\n2 2\n255\n0 1 2 256\n", "INVALID_MAP", "image"),
    (map_yaml(), b"P5\n100000 100000\n255\n", "MAP_TOO_LARGE", "image"),
    (map_yaml(), b"P5\n3000 3000\n255\n", "MAP_TOO_LARGE", "image"),
    (map_yaml(), b"GIF89a not a map", "INVALID_MAP", "image"),
    (map_yaml(), b"\x89PNG\r\n\x1a\n broken", "INVALID_MAP", "image"),
    (map_yaml(), b"P5\n4 4\n255\n" + bytes(ros_map.MAX_IMAGE_BYTES), "MAP_TOO_LARGE", "image"),
    (map_yaml(image="../../etc/passwd"), b"", "INVALID_MAP", "yaml.image"),
    (map_yaml(image="/srv/maps/hall.pgm"), b"", "INVALID_MAP", "yaml.image"),
    (map_yaml(image="http://example.invalid/m.pgm"), b"", "INVALID_MAP", "yaml.image"),
    (map_yaml(mode="fancy"), pgm(made_grid()), "INVALID_MAP", "yaml.mode"),
    (map_yaml(resolution=-0.1), pgm(made_grid()), "INVALID_MAP", "yaml.resolution"),
    (map_yaml(origin="[1.0, 2.0]"), pgm(made_grid()), "INVALID_MAP", "yaml.origin"),
    (map_yaml(free_thresh=0.9), pgm(made_grid()), "INVALID_MAP", "yaml.free_thresh"),
    ("image: a.pgm\nresolution:\n  nested: 1\n", b"", "INVALID_MAP", "yaml.resolution"),
    ("resolution: 0.05\norigin: [0, 0, 0]\n", b"", "INVALID_MAP", "yaml.image"),
    ("image: a.pgm\n" + "x" * ros_map.MAX_YAML_BYTES, b"", "MAP_TOO_LARGE", "yaml"),
])
def test_bad_maps_are_refused_naming_the_field(yaml_text, image, code, field):
    with pytest.raises(MecaplanError) as error:
        ros_map.obstacles_from_map_server(yaml_text, image)
    assert (error.value.code, error.value.field) == (code, field)


def test_too_many_pieces_is_refused(monkeypatch):
    monkeypatch.setattr(ros_map, "MAX_OBSTACLES", 3)
    with pytest.raises(MecaplanError) as error:
        ros_map.obstacles_from_map_server(map_yaml(), pgm(made_grid()))
    assert error.value.code == "MAP_TOO_COMPLEX"


# --- nav_msgs paths and trajectories -------------------------------------------------------

@pytest.mark.parametrize("world_name", ["gap", "polygons"])
@pytest.mark.parametrize("controller", [*CONTROLLERS, "path"])
def test_nav_msgs_path_follows_the_controllers_motion(planned, world_name, controller):
    plan, robot, world = planned[world_name]
    path = nav_msgs_path(plan, controller, robot=robot,
                         nodes_at_waypoints=nodes_at_waypoints(controller),
                         heading=world.heading)
    assert path["header"]["frame_id"] == "map"
    xy = np.array([[p["pose"]["position"]["x"], p["pose"]["position"]["y"]]
                   for p in path["poses"]])
    if controller in ROUNDING:  # its own track: points of its motion, to the schedule's end
        motion = rolled(plan, controller, robot, world.heading)
        assert np.max(np.min(np.linalg.norm(xy[:, None] - motion[None], axis=2), axis=1)) < 1e-9
        end = plan["controllers"][controller]["metrics"]["end_point"]
        assert np.linalg.norm(xy[-1] - end) < 1e-9
    else:
        np.testing.assert_allclose(xy, without_straight_runs(expected_nodes(plan, controller)),
                                   atol=2e-6)
    for pose in path["poses"]:
        q = pose["pose"]["orientation"]
        assert math.hypot(q["z"], q["w"]) == pytest.approx(1.0) and q["w"] >= 0
        assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(wrapped(world.heading))


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_trajectory_samples_the_schedule_at_the_rate(planned, controller):
    plan, robot, world = planned["disc"]
    rate = 25.0
    samples = trajectory(plan, controller, rate, robot=robot,
                         nodes_at_waypoints=nodes_at_waypoints(controller),
                         heading=world.heading)["points"]
    times = np.array([p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9
                      for p in samples])
    duration = plan["controllers"][controller]["metrics"]["duration_s"]
    np.testing.assert_allclose(np.diff(times)[:-1], 1 / rate, atol=1e-9)
    assert times[-1] == pytest.approx(duration, abs=1e-9)
    assert np.diff(times)[-1] <= 1 / rate + 1e-12
    xy = np.array([[p["pose"]["position"]["x"], p["pose"]["position"]["y"]] for p in samples])
    np.testing.assert_allclose(xy[-1], plan["controllers"][controller]["metrics"]["end_point"],
                               atol=1e-9)
    velocity = np.array([[p["velocity"]["linear"]["x"], p["velocity"]["linear"]["y"]]
                         for p in samples])
    assert np.all(np.hypot(*velocity.T) <= robot.max_speed * (1 + 1e-9))
    assert np.all(velocity[-1] == 0.0)
    # Against the schedule's own integration: position at the interval start plus its
    # constant world velocity times the time since; the body twist turned to the heading.
    schedule = schedule_of(plan, controller, world.heading)
    roll = rollout(schedule, robot)
    held = np.minimum(np.searchsorted(schedule.times, times, side="right") - 1,
                      len(schedule.speeds) - 1)
    expected = (roll.positions[held]
                + roll.world_velocities[held] * (times - schedule.times[held])[:, None])
    np.testing.assert_allclose(xy, expected, atol=1e-9)
    turned = velocity @ kinematics.rotation(world.heading).T
    inside = np.min(np.abs(times[:-1, None] - schedule.times[None, :]), axis=1) > 1e-6
    np.testing.assert_allclose(turned[:-1][inside], roll.world_velocities[held[:-1]][inside],
                               atol=1e-12)  # at a boundary the twist switches: either side
    accel = np.array([[p["acceleration"]["linear"]["x"], p["acceleration"]["linear"]["y"]]
                      for p in samples])
    assert np.max(np.abs(accel)) <= robot.wheel_radius * robot.max_wheel_accel * 1.5


def test_trajectory_refuses_rates_and_lengths_out_of_bounds(planned, monkeypatch):
    from service.formats import nav_path

    plan, robot, world = planned["disc"]
    for rate in (0.0, -1.0, 1e6, float("nan")):
        with pytest.raises(MecaplanError) as error:
            trajectory(plan, "direct", rate, robot=robot, heading=world.heading)
        assert error.value.field == "rate_hz"
    monkeypatch.setattr(nav_path, "MAX_SAMPLES", 10)
    with pytest.raises(MecaplanError) as error:
        trajectory(plan, "direct", 100.0, robot=robot, heading=world.heading)
    assert error.value.code == "TRAJECTORY_TOO_LONG"
    with pytest.raises(MecaplanError) as error:
        trajectory(plan, "path", 10.0, robot=robot, heading=world.heading)
    assert error.value.code == "NO_SCHEDULE"


def test_map_server_yaml_as_pyyaml_writes_it_and_with_a_bom_is_read_as_the_flat_form():
    """Block lists (PyYAML's safe_dump writes origin so) and a UTF-8 BOM were refused as not
    'key: value' (outsider probe); both are map_server YAML."""
    flat = ros_map.parse_yaml(map_yaml())
    block = "".join(f"{k}:\n" + "".join(f"- {v}\n" for v in value) if isinstance(value, list)
                    else f"{k}: {value}\n" for k, value in flat.items())
    assert "origin:\n- " in block
    assert ros_map.parse_yaml(block) == flat
    assert ros_map.parse_yaml("\ufeff" + map_yaml()) == flat


def test_a_pgm_ending_in_a_line_break_is_read():
    """A final line break after the raster is no data; more bytes are refused (a header width
    smaller than the data's was stored sheared: outsider probe)."""
    image = pgm(made_grid())
    cells = ros_map.occupancy_map(map_yaml(), image).cells
    assert np.array_equal(ros_map.occupancy_map(map_yaml(), image + b"\n").cells, cells)
