"""Maps as stored resources: PUT /v1/maps/{id} adds a version, GET lists and reads them.

A map is uploaded as a ROS map_server YAML and its PGM or PNG (base64), as GeoJSON polygons or
as mecaplan obstacles, and converted once, at upload, into exact obstacles
(service/formats/ros_map.py, geojson.py; planners/obstacles.py merges the others), which are
stored as a new version (service/store.py) owned by the API key, as plans are. A refused upload
writes nothing. A plan request naming a map gets it through `resolve`: the version's MapData,
from an LRU of this process, travels to the worker with the request.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import json
from collections import OrderedDict
from datetime import UTC, datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Body, Path, Request
from fastapi.responses import JSONResponse, Response
from pydantic import Field

from planners.errors import MecaplanError
from planners.footprint import POINT
from planners.obstacles import merge
from planners.world import World, bounding_box
from service import pipeline
from service.app import ANY_ROUTE, StrictJsonRoute, declared, problem
from service.formats import geojson, ros_map
from service.guard import MAX_MAP_BODY_BYTES
from service.map_data import MapData, map_data, obstacle_json
from service.responses import MapVersionInfo, MapVersionObstacles, MapVersions
from service.schemas import MAP_ID_PATTERN, Obstacle, PlanRequest, Strict
from service.store import MapVersion

MAX_MAP_OBSTACLES = ros_map.MAX_OBSTACLES  # pieces after conversion, whatever the format
CACHED_MAPS = 16  # MapData kept in this process, by version uid
router = APIRouter(route_class=StrictJsonRoute)
_cache: OrderedDict[str, MapData] = OrderedDict()


class RosMapIn(Strict):
    format: Literal["ros"]
    yaml: Annotated[str, Field(max_length=ros_map.MAX_YAML_BYTES, description=(
        "the map_server YAML; its `image` is the file name of the image sent here"))]
    image_base64: str = Field(description=(
        f"the PGM (P5 or P2) or PNG, base64; at most {ros_map.MAX_IMAGE_BYTES} bytes, "
        f"{ros_map.MAX_PIXELS} pixels, {ros_map.MAX_SIDE_PX} a side"))
    unknown_is_occupied: bool = Field(True, description=(
        "unknown cells (and scale mode's uncertain ones) are kept out of, as occupied"))


class GeoJsonMapIn(Strict):
    format: Literal["geojson"]
    geojson: dict = Field(description=(
        "a Polygon, MultiPolygon, Feature, FeatureCollection or GeometryCollection in the map "
        "frame (metres); holes are kept"))


class ObstaclesMapIn(Strict):
    format: Literal["obstacles"]
    obstacles: Annotated[list[Obstacle], Field(min_length=1, max_length=MAX_MAP_OBSTACLES)]


MapUpload = Annotated[RosMapIn | GeoJsonMapIn | ObstaclesMapIn, Field(discriminator="format")]

UPLOAD_RESPONSES = ANY_ROUTE | declared(
    (413, f"PAYLOAD_TOO_LARGE: body over {MAX_MAP_BODY_BYTES} bytes; MAP_TOO_LARGE: an image "
          f"over {ros_map.MAX_IMAGE_BYTES} bytes or {ros_map.MAX_PIXELS} pixels"),
    (422, "INVALID_REQUEST, INVALID_MAP (naming the YAML key, the image or the GeoJSON part), "
          f"MAP_TOO_COMPLEX (over {MAX_MAP_OBSTACLES} obstacle pieces)"),
    (401, "UNAUTHORIZED"), (429, "TOO_MANY_REQUESTS"))
READ_RESPONSES = ANY_ROUTE | declared(
    (404, "NOT_FOUND: no such map (or version) for this API key"),
    (422, "INVALID_REQUEST: a malformed id"), (401, "UNAUTHORIZED"), (429, "TOO_MANY_REQUESTS"))
MapIdPath = Annotated[str, Path(pattern=MAP_ID_PATTERN)]


def _owner(http: Request) -> str:
    return getattr(http.state, "key_id", "")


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
            grid = ros_map.occupancy_map(upload.yaml, image)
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
            given = geojson.obstacles_from_geojson(upload.geojson, MAX_MAP_OBSTACLES)
        else:
            given = pipeline.obstacles_of(upload.obstacles)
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


def _version(found: MapVersion) -> dict:
    return {"id": found.map_id, "version": found.version, "format": found.format,
            "created": datetime.fromtimestamp(found.created, UTC).isoformat(), **found.summary}


@router.put("/v1/maps/{map_id}", status_code=201, responses=UPLOAD_RESPONSES | {
    201: {"model": MapVersionInfo, "description": "the version stored"}})
async def put_map(map_id: MapIdPath, http: Request, upload: Annotated[MapUpload, Body(
        openapi_examples={"obstacles": {"summary": "Two racks", "value": {
            "format": "obstacles", "obstacles": [
                {"type": "rectangle", "min": [1.0, 0.0], "max": [5.0, 1.0]},
                {"type": "rectangle", "min": [1.0, 3.0], "max": [5.0, 4.0]}]}}})]):
    """Stores a new version of the map, converted once into exact obstacles: a ROS
    map_server grid's occupied (and, by default, unknown) cells merged into rectangles, with
    the origin at the lower-left pixel and its yaw applied; GeoJSON polygons (holes kept); or
    mecaplan obstacles (overlaps merged). Answers the version, 201, with its `Location`."""
    try:
        obstacles, summary = await asyncio.to_thread(convert, upload)
    except MecaplanError as error:
        return problem(error.code, error.detail, [{"field": error.field or "body",
                                                   "message": error.detail}])
    stored = await asyncio.to_thread(http.app.state.fleet.store.put_map, _owner(http), map_id,
                                     upload.format, summary, json.dumps(obstacle_json(obstacles)))
    return JSONResponse(_version(stored), status_code=201,
                        headers={"Location": f"/v1/maps/{map_id}/versions/{stored.version}"})


@router.get("/v1/maps/{map_id}", responses=READ_RESPONSES | {
    200: {"model": MapVersions, "description": "the map's versions"}})
async def list_versions(map_id: MapIdPath, http: Request):
    """The map's versions, oldest first, without their obstacles."""
    found = await asyncio.to_thread(http.app.state.fleet.store.map_versions, _owner(http),
                                    map_id)
    if not found:
        return problem("NOT_FOUND", f"no map {map_id} for this API key")
    return {"id": map_id, "latest": found[-1].version, "versions": [_version(v) for v in found]}


@router.get("/v1/maps/{map_id}/versions/{version}", responses=READ_RESPONSES | {
    200: {"model": MapVersionObstacles, "description": "the version with its obstacles"}})
async def get_version(map_id: MapIdPath, version: Annotated[int, Path(ge=1, le=2**31 - 1)],
                      http: Request):
    """One version with its obstacles, as a plan request's `obstacles` would give them."""
    found = await asyncio.to_thread(http.app.state.fleet.store.get_map, _owner(http), map_id,
                                    version)
    if found is None:
        return problem("NOT_FOUND", f"no version {version} of map {map_id} for this API key")
    # The stored obstacles are JSON already: spliced in, not parsed and written again.
    head = {k: v for k, v in _version(found).items() if k != "obstacles"}  # not the count
    return Response(json.dumps(head)[:-1] + ', "obstacles": ' + found.obstacles + "}",
                    media_type="application/json")


async def resolve(http: Request, request: PlanRequest) -> MapData | Response | None:
    """The stored map the plan request names (None if none), or the 422 MAP_NOT_FOUND."""
    if request.map is None:
        return None
    store, owner, ref = http.app.state.fleet.store, _owner(http), request.map
    head = await asyncio.to_thread(store.get_map, owner, ref.id, ref.version, False)
    if head is None:
        field = "map.id" if ref.version is None or not await asyncio.to_thread(
            store.map_versions, owner, ref.id) else "map.version"
        detail = (f"no map {ref.id} for this API key" if field == "map.id"
                  else f"map {ref.id} has no version {ref.version}")
        return problem("MAP_NOT_FOUND", detail, [{"field": field, "message": detail}])
    if head.uid in _cache:
        _cache.move_to_end(head.uid)
        return _cache[head.uid]
    full = await asyncio.to_thread(store.get_map, owner, ref.id, head.version)
    data = await asyncio.to_thread(map_data, full.map_id, full.version, full.uid, full.summary,
                                   full.obstacles)
    _cache[head.uid] = data
    while len(_cache) > CACHED_MAPS:
        _cache.popitem(last=False)
    return data
