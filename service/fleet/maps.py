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
from collections import OrderedDict

from planners.errors import MecaplanError
from service.contract.plan_request import MapRef
from service.fleet.store import Store
from service.planning.map_data import MapData, map_data

CACHED_MAPS = 16  # MapData kept in this process, by version uid
_cache: OrderedDict[str, MapData] = OrderedDict()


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
