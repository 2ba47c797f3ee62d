"""A map upload converted into exact obstacles, in a worker of the pool.

A ROS map_server grid's occupied (and, by default, unknown) cells merged into rectangles
(service/formats/ros_map.py), GeoJSON polygons with their holes (geojson.py), or obstacles with
their overlaps merged (planners/geometry/obstacles.py); the pieces the World makes of them are
what the limit counts. It runs in a worker (service/planning/pool.py, the `map` job), from the
body as sent (its strict JSON check and validation too), so a large or hostile upload costs a
worker under the deadline, never the API process or its event loop.
"""

from __future__ import annotations

import base64
import binascii
import json

from pydantic import TypeAdapter, ValidationError

from planners.errors import MecaplanError
from planners.geometry.footprint import POINT
from planners.geometry.obstacles import merge
from planners.geometry.world import World, bounding_box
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
from service.planning.convert import obstacles_of

UPLOAD = TypeAdapter(MapUpload)


def read_upload(body: bytes) -> tuple[str, str, dict]:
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
    obstacles, summary = convert(upload)
    return upload.format, json.dumps([obstacle_json(o) for o in obstacles]), summary


def convert(upload: RosMapIn | GeoJsonMapIn | ObstaclesMapIn) -> tuple[tuple, dict]:
    """The upload's obstacles and the summary stored with them; MecaplanError naming the
    request field otherwise."""
    if isinstance(upload, RosMapIn):
        try:
            image = base64.b64decode(upload.image_base64, validate=True)
        except (binascii.Error, ValueError) as error:
            raise MecaplanError(f"image_base64 is not base64: {error}", "image_base64",
                                code="INVALID_MAP") from error
        try:
            grid = ros_map.occupancy_map(upload.yaml, image, COORDINATE_LIMIT_M)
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
        merged = merge(given)
        obstacles = merged.obstacles
        lo, hi = bounding_box([], obstacles, 0.0)
        try:  # the World names a malformed obstacle; its pieces are what the limit counts
            pieces = len(World(lo, (hi[0] + 1.0, hi[1] + 1.0), obstacles, POINT).pieces)
        except MecaplanError as error:
            index = merged.origins[int(error.field.split(".")[1])]
            where = f"obstacles.{index}" if isinstance(upload, ObstaclesMapIn) else "geojson"
            raise MecaplanError(error.detail, where, code="INVALID_MAP") from error
        if pieces > MAX_MAP_OBSTACLES:
            raise MecaplanError(f"the map makes {pieces} obstacle pieces, over the limit of "
                                f"{MAX_MAP_OBSTACLES}", upload.format, code="MAP_TOO_COMPLEX")
        summary = {"bounds": None}
    lo, hi = bounding_box([], obstacles, 0.0) if obstacles else (None, None)
    summary |= {"obstacles": len(obstacles),
                "extent": None if lo is None else [list(lo), list(hi)]}
    return obstacles, summary
