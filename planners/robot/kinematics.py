"""The one place the mecanum sign convention lives: inverse and forward kinematics.

Convention as ros2_controllers' mecanum_drive_controller, k = half_length + half_width:
FL = (vx - vy - k wz)/r, FR = (vx + vy + k wz)/r, RL = (vx + vy - k wz)/r, RR = (vx - vy + k wz)/r.
"""

from __future__ import annotations

import numpy as np

from planners.robot.body import Robot

WHEEL_ORDER = ("front_left", "front_right", "rear_left", "rear_right")


def _ik_matrix(robot: Robot) -> np.ndarray:
    k = robot.k
    return np.array([[1.0, -1.0, -k], [1.0, 1.0, k], [1.0, 1.0, -k], [1.0, -1.0, k]]) / (
        robot.wheel_radius
    )


def inverse(robot: Robot, body_velocity: np.ndarray) -> np.ndarray:
    """Body velocities (..., 3) as (vx, vy, wz) -> wheel speeds (..., 4) in WHEEL_ORDER, rad/s."""
    return np.asarray(body_velocity, dtype=float) @ _ik_matrix(robot).T


def forward(robot: Robot, wheel_speeds: np.ndarray) -> np.ndarray:
    """Wheel speeds (..., 4) in WHEEL_ORDER -> body velocities (..., 3), the exact inverse of IK."""
    r, k = robot.wheel_radius, robot.k
    fk = (r / 4.0) * np.array(
        [[1.0, 1.0, 1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-1.0 / k, 1.0 / k, -1.0 / k, 1.0 / k]]
    )
    return np.asarray(wheel_speeds, dtype=float) @ fk.T


def rotation(theta: float) -> np.ndarray:
    """2x2 rotation from the body frame to the world frame at heading theta."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])
