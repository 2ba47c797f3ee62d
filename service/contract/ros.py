"""The ROS answers of GET /v1/plans/{id}/path: nav_msgs/Path and ROS 2 Rolling's Trajectory."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Time(BaseModel):
    sec: int
    nanosec: int


class Header(BaseModel):
    stamp: Time
    frame_id: str


class Vector3(BaseModel):
    x: float
    y: float
    z: float


class Quaternion(Vector3):
    w: float


class Pose(BaseModel):
    # geometry_msgs/Pose, titled RosPose: the request's Pose (x, y, theta) is another model,
    # and generated clients name their classes by title
    model_config = ConfigDict(title="RosPose")

    position: Vector3
    orientation: Quaternion


class PoseStamped(BaseModel):
    header: Header
    pose: Pose


class NavPath(BaseModel):
    """nav_msgs/Path."""

    header: Header
    poses: list[PoseStamped]


class Twist(BaseModel):
    linear: Vector3
    angular: Vector3


class TrajectoryPoint(BaseModel):
    """ROS 2 Rolling nav_msgs/TrajectoryPoint: twist and acceleration in the body frame."""

    time_from_start: Time
    pose: Pose
    velocity: Twist
    acceleration: Twist


class Trajectory(BaseModel):
    """ROS 2 Rolling nav_msgs/Trajectory."""

    header: Header
    points: list[TrajectoryPoint]
