"""A map upload converted into exact obstacles, in a worker of the pool.

A ROS map_server grid's occupied (and, by default, unknown) cells merged into rectangles
(service/formats/ros_map.py), GeoJSON polygons with their holes (geojson.py), or obstacles with
their overlaps merged (planners/geometry/obstacles.py); the pieces the World makes of them are
what the limit counts. It runs in a worker (service/planning/pool.py, the `map` job), from the
body as sent (its strict JSON check and validation too), so a large or hostile upload costs a
worker under the deadline, never the API process or its event loop. Before the conversion proper
(a grid's cover, the merge and the World's pieces) its estimate in worker seconds is checked
against the worker's budget (service/planning/budget.py `conversion_s`, from the pixels and the
outline's corners of a grid, or the obstacles and their vertices), and refused with
WORK_TOO_LARGE naming the field that carries them.
"""

from __future__ import annotations

import base64
import binascii
import json
import math

from pydantic import TypeAdapter, ValidationError

from planners.errors import MecaplanError
from planners.geometry import rings
from planners.geometry.footprint import POINT
from planners.geometry.obstacles import merge
from planners.geometry.world import Circle, Rectangle, World, bounding_box
from service.contract import strictjson
from service.contract.maps import (
    MAX_MAP_OBSTACLES,
    GeoJsonMapIn,
    MapUpload,
    ObstaclesMapIn,
    RosMapIn,
)
from service.contract.problems import validation_errors
from service.controllers.wire import COORDINATE_LIMIT_M
from service.formats import geojson, ros_map
from service.formats.obstacles import obstacle_json
from service.planning import budget
from service.planning.convert import obstacles_of

UPLOAD = TypeAdapter(MapUpload)


def read_upload(body: bytes, work_budget_s: float = math.inf) -> tuple[str, str, dict]:
    """The upload's body, as the client sent it, checked as strict JSON, validated and
    converted: its format, its obstacles as the stored JSON text, and the summary stored with
    them. A body
    the contract refuses raises MecaplanError with every field at fault, as the API's own
    validation would answer it (service/contract/problems.py `validation_errors`)."""
    bad = strictjson.check(body)
    if bad is not None:
        raise MecaplanError(bad.message, bad.field)
    try:
        upload = UPLOAD.validate_json(body)
    except ValidationError as error:
        code, detail, fields = validation_errors(error.errors())
        raise MecaplanError(detail, fields[0]["field"], code, tuple(fields)) from None
    obstacles, summary = convert(upload, work_budget_s, len(body))
    return upload.format, json.dumps([obstacle_json(o) for o in obstacles]), summary


def convert(upload: RosMapIn | GeoJsonMapIn | ObstaclesMapIn, work_budget_s: float = math.inf,
            size: int = 0) -> tuple[tuple, dict]:
    """The upload's obstacles and the summary stored with them; MecaplanError naming the
    request field otherwise (WORK_TOO_LARGE before the conversion proper if its estimate,
    `size` bytes of body read, exceeds `work_budget_s`)."""
    if isinstance(upload, RosMapIn):
        try:
            # line breaks allowed (GNU base64 wraps at 76 columns), any other stray byte not
            image = base64.b64decode("".join(upload.image_base64.split()), validate=True)
        except (binascii.Error, ValueError) as error:
            raise MecaplanError(f"image_base64 is not base64: {error}", "image_base64",
                                code="INVALID_MAP") from error
        try:
            grid = ros_map.occupancy_map(upload.yaml, image, COORDINATE_LIMIT_M)
            budget.check_conversion(grid_s(grid, upload.unknown_is_occupied, size),
                                    work_budget_s, "image_base64")
            obstacles = ros_map.obstacles_from_grid(grid, upload.unknown_is_occupied)
        except MecaplanError as error:
            error.field = "image_base64" if error.field == "image" else error.field
            raise
        height, width = grid.cells.shape
        summary = {"bounds": [list(b) for b in grid.bounds],
                   "grid": {"width": width, "height": height,
                            "resolution": grid.meta.resolution, "origin": list(grid.meta.origin),
                            "mode": grid.meta.mode, "negate": grid.meta.negate,
                            "unknown_is_occupied": upload.unknown_is_occupied}}
    else:
        if isinstance(upload, GeoJsonMapIn):
            given = geojson.obstacles_from_geojson(upload.geojson, MAX_MAP_OBSTACLES,
                                                   coordinate_limit_m=COORDINATE_LIMIT_M)
        else:
            given = obstacles_of(upload.obstacles)
        budget.check_conversion(obstacles_s(given, size), work_budget_s, upload.format)
        merged = merge(given)
        obstacles = merged.obstacles
        pieces = world_pieces(obstacles)
        if pieces > MAX_MAP_OBSTACLES:
            raise MecaplanError(f"the map makes {pieces} obstacle pieces, over the limit of "
                                f"{MAX_MAP_OBSTACLES}", upload.format, code="MAP_TOO_COMPLEX")
        lo, hi = bounding_box([], obstacles, 0.0)
        try:  # the World names a malformed obstacle
            World(lo, (hi[0] + 1.0, hi[1] + 1.0), obstacles, POINT)
        except MecaplanError as error:
            index = merged.origins[int(error.field.split(".")[1])]
            where = f"obstacles.{index}" if isinstance(upload, ObstaclesMapIn) else "geojson"
            raise MecaplanError(error.detail, where, code="INVALID_MAP") from error
        summary = {"bounds": None}
    lo, hi = bounding_box([], obstacles, 0.0) if obstacles else (None, None)
    summary |= {"obstacles": len(obstacles),
                "extent": None if lo is None else [list(lo), list(hi)]}
    return obstacles, summary


def world_pieces(obstacles: tuple) -> int:
    """The convex pieces a World cuts merged obstacles into (planners/geometry/world.py: one
    for a circle, a rectangle or a convex polygon, else the n - 2 constrained Delaunay
    triangles of a polygon without holes), counted without building it: the limit's count."""
    counts, convex = _polygon_rings(obstacles)
    return len(obstacles) - len(counts) + int(rings.pieces(counts, convex).sum())


def _polygon_rings(obstacles: tuple):
    """rings.convex_rings of the obstacles that are polygons (vertices, convex per polygon)."""
    return rings.convex_rings([o.points for o in obstacles
                               if not isinstance(o, Circle | Rectangle)])


def grid_s(grid: ros_map.OccupancyMap, unknown_is_occupied: bool, size: int = 0) -> float:
    """The estimate of a grid's conversion: its pixels and its blocked cells' outline corners
    (ros_map.py's cover takes one rectangle per corner), counted in one pass over the pixels."""
    mask = ros_map.blocked(grid, unknown_is_occupied)
    return budget.conversion_s(size, pixels=mask.size, corners=4 * ros_map.least_pieces(mask))


def obstacles_s(obstacles: tuple, size: int = 0) -> float:
    """The estimate of merging the obstacles and decomposing them into the World's pieces:
    their count, their polygons' vertices and those of concave polygons (triangulated)."""
    counts, convex = _polygon_rings(obstacles)
    vertices, concave = int(counts.sum()), int(counts[~convex].sum())
    return budget.conversion_s(size, obstacles=len(obstacles), vertices=vertices,
                               concave=concave)
