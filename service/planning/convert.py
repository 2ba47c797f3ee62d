"""The one conversion of a validated plan request into the domain's values.

Robot, obstacles and World come from here for the pipeline, exports and map uploads alike, so
a request means the same thing wherever it is read. A stored map's World is cached per worker
(`map_world`): its obstacles are decomposed and grown once per footprint and heading.
"""

from __future__ import annotations

from collections import OrderedDict

from planners.errors import InvalidParameter, MecaplanError
from planners.geometry.footprint import Footprint
from planners.geometry.obstacles import merge
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World, bounding_box
from planners.geometry.world import Obstacle as PlanarObstacle
from planners.robot.body import Robot
from service.contract.plan_request import Obstacle, PlanRequest, RobotIn
from service.planning.map_data import MapData

BOUNDS_MARGIN_M = 1.0
# Worlds of stored maps this worker keeps, per map version, footprint and heading (the grown
# union and the route grid hang off each, per clearance): bench/warehouse.py's map with the
# body footprint: its first plan request took 4.1 s (World, grid, plan), World and grid 129 MB RSS.
MAP_WORLDS = 2
_map_worlds: OrderedDict = OrderedDict()


def build_robot(request: PlanRequest) -> Robot:
    """The Robot with the footprint the request names (the body itself by default)."""
    return robot_of(request.robot)


def robot_of(spec: RobotIn) -> Robot:
    """The Robot a robot description names (a request's, or a vehicle's robot file)."""
    footprint = None
    if spec.footprint_radius is not None:
        footprint = Footprint.circle(spec.footprint_radius)
    elif spec.footprint is not None and spec.footprint.type == "circle":
        footprint = Footprint.circle(spec.footprint.radius)
    elif spec.footprint is not None and spec.footprint.type == "polygon":
        footprint = Footprint.polygon(spec.footprint.points, spec.footprint.source or "request")
    try:
        return Robot(**spec.model_dump(exclude={"footprint", "footprint_radius"}),
                     footprint=footprint)
    except InvalidParameter as error:  # values each in range that make no base together
        raise InvalidParameter(error.detail, f"robot.{error.field}") from error


def obstacles_of(items: list[Obstacle]) -> tuple[PlanarObstacle, ...]:
    """The request's (or a map upload's) obstacles as the planners' values."""
    return tuple(Circle(tuple(o.center), o.radius) if o.type == "circle"
                 else PolygonObstacle(tuple(tuple(p) for p in o.points)) if o.type == "polygon"
                 else Rectangle(tuple(o.min), tuple(o.max)) for o in items)


def build_world(request: PlanRequest, robot: Robot, map_data: MapData | None = None) -> World:
    """The World of the request for the robot's outline at the held heading, its obstacles
    merged first (planners/geometry/obstacles.py) and laid over the map's, if it names one; a
    malformed obstacle is named by its index in the request."""
    obstacles = obstacles_of(request.obstacles)
    merged = merge(obstacles)
    start, goal = (request.start.x, request.start.y), (request.goal.x, request.goal.y)
    margin = BOUNDS_MARGIN_M + robot.outline.reach + request.clearance
    if request.bounds is not None:
        lo, hi = tuple(request.bounds.min), tuple(request.bounds.max)
    elif map_data is not None and map_data.bounds is not None:
        lo, hi = map_data.bounds
    else:
        lo, hi = bounding_box([start, goal, *(map_data.extent if map_data is not None
                                              and map_data.extent is not None else ())],
                              obstacles, margin)
    try:
        if map_data is None:
            return World(lo, hi, merged.obstacles, robot.outline, request.clearance,
                         request.start.theta)
        return map_world(map_data, robot.outline, request.start.theta).with_clearance(
            request.clearance).with_obstacles(merged.obstacles, lo, hi)
    except MecaplanError as error:
        if error.field and error.field.startswith("obstacles."):
            index = merged.origins[int(error.field.split(".")[1])]
            error.field = f"obstacles.{index}"
            error.detail = f"obstacle {index}: " + error.detail.split(": ", 1)[-1]
        raise


def map_world(map_data: MapData, footprint: Footprint, heading: float) -> World:
    """The map's obstacles as a World for this body and heading, from this worker's cache (a
    round body's World, and the planning graph kept with it, serve every heading)."""
    key = (map_data.uid, footprint, 0.0 if footprint.round else heading)
    if key in _map_worlds:
        _map_worlds.move_to_end(key)
        return _map_worlds[key].at_heading(heading)
    obstacles = map_data.obstacles()
    lo, hi = map_data.bounds or bounding_box([], obstacles, 1.0)
    world = World(lo, hi, obstacles, footprint, 0.0, key[2])
    _map_worlds[key] = world
    while len(_map_worlds) > MAP_WORLDS:
        _map_worlds.popitem(last=False)
    return world.at_heading(heading)
