import math

import numpy as np
import pytest

from planners.errors import InvalidParameter
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.kinematics import WHEEL_ORDER


def test_wheel_order_is_explicit():
    assert WHEEL_ORDER == ("front_left", "front_right", "rear_left", "rear_right")


def test_pure_forward_gives_four_equal_speeds():
    wheels = kinematics.inverse(Robot(), [0.3, 0.0, 0.0])
    assert np.allclose(wheels, wheels[0]) and wheels[0] > 0


def test_pure_left_gives_minus_plus_plus_minus():
    wheels = kinematics.inverse(Robot(), [0.0, 0.3, 0.0])
    assert list(np.sign(wheels)) == [-1, 1, 1, -1]
    assert np.allclose(np.abs(wheels), abs(wheels[0]))


def test_pure_spin_counter_clockwise():
    wheels = kinematics.inverse(Robot(), [0.0, 0.0, 1.0])
    assert list(np.sign(wheels)) == [-1, 1, -1, 1]
    assert np.allclose(kinematics.forward(Robot(), wheels), [0.0, 0.0, 1.0])


def test_forward_inverts_inverse_on_random_twists():
    robot = Robot(wheel_radius=0.07, half_length=0.3, half_width=0.2)
    twists = np.random.default_rng(7).normal(size=(200, 3))
    assert np.allclose(kinematics.forward(robot, kinematics.inverse(robot, twists)), twists)


@pytest.mark.parametrize("field,value", [
    ("wheel_radius", 0.0), ("half_length", -1.0), ("half_width", math.nan),
    ("max_wheel_speed", math.inf), ("max_wheel_accel", 0.0),
    ("wheel_radius", "big"),
])
def test_robot_rejects_bad_geometry_naming_the_field(field, value):
    with pytest.raises(InvalidParameter) as info:
        Robot(**{field: value})
    assert info.value.field == field and field in str(info.value)


def test_the_default_outline_is_the_simulated_body():
    outline = Robot().outline.shape()
    lo_x, lo_y, hi_x, hi_y = outline.bounds  # the chassis with its roller wheels, 0.57 x 0.35
    assert hi_x - lo_x == pytest.approx(0.5703, abs=1e-4) and hi_y - lo_y == pytest.approx(0.35)
    assert Robot().outline.kind == "body"
