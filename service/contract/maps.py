"""Request bodies of PUT /v1/maps/{id}: a ROS map_server grid, GeoJSON, or obstacles."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from service.contract.plan_request import Obstacle, Strict
from service.formats import ros_map

MAX_MAP_OBSTACLES = ros_map.MAX_OBSTACLES  # pieces after conversion, whatever the format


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
