"""Stored maps: an upload converted into exact obstacles, and a plan's map resolved.

A map is uploaded as a ROS map_server YAML and its PGM or PNG (base64), as GeoJSON polygons or
as mecaplan obstacles, and converted once, at upload, into exact obstacles
(service/formats/ros_map.py, geojson.py; planners/geometry/obstacles.py merges the others),
which are stored as a new version (service/fleet/store.py) owned by the API key, as plans are.
A plan request naming a map gets it through `resolve`: the version's head (names and summary,
never its obstacles) checked here, and a StoredMap sent to the worker, which reads and parses
the obstacles itself (`StoreReader`; service/planning/map_data.py `load`): the API process does
no geometry and its work does not grow with the map.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from sqlalchemy import create_engine, select

from planners.errors import MecaplanError
from service.contract.plan_request import MapRef
from service.fleet.store import Store
from service.fleet.store import maps as maps_table
from service.planning.map_data import StoredMap

_engines: dict = {}  # this process's engine per database URL (a worker's reads)


@dataclass(frozen=True)
class StoreReader:
    """Reads a version's obstacles JSON from the database at `url`, in the process that calls
    it (a worker): pickled with the job as its URL alone."""

    url: str

    def __call__(self, uid: str) -> str:
        if self.url not in _engines:
            sqlite = self.url.startswith("sqlite")
            _engines[self.url] = create_engine(
                self.url, connect_args={"timeout": 30} if sqlite else {},
                pool_pre_ping=not sqlite)
        with _engines[self.url].connect() as conn:
            text = conn.scalar(select(maps_table.c.obstacles).where(maps_table.c.uid == uid))
        if text is None:  # versions are never deleted: a store the worker cannot see
            raise MecaplanError(f"map version {uid} is not in the store", "map",
                                code="MAP_NOT_FOUND")
        return text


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


async def resolve(store: Store, owner: str, ref: MapRef | None) -> StoredMap | None:
    """The stored map a plan request names (None if none), as the worker reads it; MecaplanError
    MAP_NOT_FOUND naming map.id or map.version otherwise."""
    if ref is None:
        return None
    head = await _head(store, owner, ref)
    url = store.engine.url.render_as_string(hide_password=False)
    return StoredMap(head.map_id, head.version, head.uid, head.summary, StoreReader(url))
