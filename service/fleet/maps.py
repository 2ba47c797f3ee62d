"""Stored maps: an upload converted into exact obstacles, and a plan's map resolved.

A map is uploaded as a ROS map_server YAML and its PGM or PNG (base64), as GeoJSON polygons or
as mecaplan obstacles, and converted once, at upload, into exact obstacles
(service/formats/ros_map.py, geojson.py; planners/geometry/obstacles.py merges the others),
which are stored as a new version (service/fleet/store.py) owned by the API key, as plans are.
A plan request naming a map gets it through `resolve`: the version's MapData, from an LRU of
this process, travels to the worker with the request.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
from collections import OrderedDict

from planners.errors import MecaplanError
from planners.geometry.footprint import POINT
from planners.geometry.obstacles import merge
from planners.geometry.world import World, bounding_box
from service.contract.maps import MAX_MAP_OBSTACLES, GeoJsonMapIn, ObstaclesMapIn, RosMapIn
from service.contract.plan_request import MapRef
from service.controllers.wire import COORDINATE_LIMIT_M
from service.fleet.store import Store
from service.formats import geojson, ros_map
from service.planning.convert import obstacles_of
from service.planning.map_data import MapData, map_data

CACHED_MAPS = 16  # MapData kept in this process, by version uid
_cache: OrderedDict[str, MapData] = OrderedDict()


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



async def _head(store: Store, owner: str, ref: MapRef):
    """The version `ref` names (the latest without a version), without its obstacles;
    MecaplanError MAP_NOT_FOUND naming map.id or map.version otherwise."""
    head = await asyncio.to_thread(store.get_map, owner, ref.id, ref.version, False)
    if head is None:
        field = "map.id" if ref.version is None or not await asyncio.to_thread(
            store.map_versions, owner, ref.id) else "map.version"
        detail = (f"no map {ref.id} for this API key" if field == "map.id"
                  else f"map {ref.id} has no version {ref.version}")
        raise MecaplanError(detail, field, code="MAP_NOT_FOUND")
    return head


async def pin(store: Store, owner: str, ref: MapRef) -> MapRef:
    """`ref` with its version: the one it names (which must exist) or the latest now (a job's
    item is run on the map as it was when the job was sent); MAP_NOT_FOUND as `resolve`."""
    head = await _head(store, owner, ref)
    return MapRef(id=ref.id, version=head.version)


async def resolve(store: Store, owner: str, ref: MapRef | None) -> MapData | None:
    """The stored map a plan request names (None if none); MecaplanError MAP_NOT_FOUND naming
    map.id or map.version otherwise."""
    if ref is None:
        return None
    head = await _head(store, owner, ref)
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
