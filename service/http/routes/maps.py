"""PUT /v1/maps/{id} adds a version of a map; GET lists its versions and reads one.

The conversion runs in a worker of the pool (service/planning/map_upload.py); a refused upload
writes nothing.
"""

from __future__ import annotations

import asyncio
import json
from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Body, Path, Request
from fastapi.responses import JSONResponse, Response

from service.contract.answers import MapVersionInfo, MapVersionObstacles, MapVersions
from service.contract.maps import MAX_MAP_OBSTACLES, MapUpload
from service.contract.plan_request import MAP_ID_PATTERN
from service.fleet.store import MapVersion
from service.formats import ros_map
from service.http.deps import StrictJsonRoute, WorkerBodyRoute, owner
from service.http.guard import MAX_MAP_BODY_BYTES
from service.http.problems import ANY_ROUTE, POOL_ERRORS, declared, pool_problem, problem
from service.planning.pool import (
    DomainFailure,
)

router = APIRouter(route_class=StrictJsonRoute)
uploads = APIRouter(route_class=WorkerBodyRoute)  # PUT: the body is read in a worker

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


def _version(found: MapVersion) -> dict:
    return {"id": found.map_id, "version": found.version, "format": found.format,
            "created": datetime.fromtimestamp(found.created, UTC).isoformat(), **found.summary}


@uploads.put("/v1/maps/{map_id}", status_code=201, responses=UPLOAD_RESPONSES | {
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
    # `upload` arrives as the path of the body's file (WorkerBodyRoute): its strict JSON
    # check, its validation against the model above and its conversion all run in a worker, so
    # a large or hostile upload costs a worker, never this process, its memory or its loop.
    pool = http.app.state.pool
    try:
        converted = await pool.convert_map(upload)
    except POOL_ERRORS as error:
        return pool_problem(error, http, pool, "map conversion")
    if isinstance(converted, DomainFailure):
        return problem(converted.code, converted.detail, converted.problem_errors())
    form, obstacles, summary = converted
    stored = await asyncio.to_thread(http.app.state.fleet.store.put_map, owner(http), map_id,
                                     form, summary, obstacles)
    return JSONResponse(_version(stored), status_code=201,
                        headers={"Location": f"/v1/maps/{map_id}/versions/{stored.version}"})


@router.get("/v1/maps/{map_id}", responses=READ_RESPONSES | {
    200: {"model": MapVersions, "description": "the map's versions"}})
async def list_versions(map_id: MapIdPath, http: Request):
    """The map's versions, oldest first, without their obstacles."""
    found = await asyncio.to_thread(http.app.state.fleet.store.map_versions, owner(http),
                                    map_id)
    if not found:
        return problem("NOT_FOUND", f"no map {map_id} for this API key",
                       [{"field": "path.map_id", "message": "not stored for this API key"}])
    return {"id": map_id, "latest": found[-1].version, "versions": [_version(v) for v in found]}


@router.get("/v1/maps/{map_id}/versions/{version}", responses=READ_RESPONSES | {
    200: {"model": MapVersionObstacles, "description": "the version with its obstacles"}})
async def get_version(map_id: MapIdPath, version: Annotated[int, Path(ge=1, le=2**31 - 1)],
                      http: Request):
    """One version with its obstacles, as a plan request's `obstacles` would give them."""
    found = await asyncio.to_thread(http.app.state.fleet.store.get_map, owner(http), map_id,
                                    version)
    if found is None:
        return problem("NOT_FOUND", f"no version {version} of map {map_id} for this API key",
                       [{"field": "path.version", "message": "not stored for this map"}])
    # The stored obstacles are JSON already: spliced in, not parsed and written again.
    head = {k: v for k, v in _version(found).items() if k != "obstacles"}  # not the count
    return Response(json.dumps(head)[:-1] + ', "obstacles": ' + found.obstacles + "}",
                    media_type="application/json")
