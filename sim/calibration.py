"""Odometry calibration of the simulated drive, done once per robot as a real base's is.

Uncalibrated, the model travels short of what its wheel commands say: 0.56 % at 16 rad/s and
1.1 % at 2 rad/s straight ahead (about 0.04 % more sideways). The wheels turn at their command
(the servo's steady error is 0.04 %); the loss is in the soft contact, where the rollers sink
about 0.3 mm into the floor (a shorter rolling radius: a loss in proportion) and creep under the
rolling resistance (a loss in speed that does not grow with speed). So the robot's speed is
gain |v| - loss for a commanded body speed |v|, and the drive is calibrated the way a base's
odometry is given a scale and an offset: two constant-speed runs straight ahead, at a quarter
of and at the robot's top wheel speed (at most TOP_WHEEL_SPEED), fit gain and loss, and every
interval's wheel speeds are then sent scaled by (|v| + loss) / (gain |v|). Scaling all four
wheels alike keeps every direction (a per-wheel offset would turn a wheel meant to stand
still). The planners keep the nominal wheel radius; the calibration is the simulated robot's,
as a real one's lives in its drive. The fit is of whatever model sim/model.py builds: at its
4 ms PGS step it gives gain 0.99523 and loss 0.746 mm/s against 0.99531 and 0.760 at 2 ms
with Newton, and calibrated 8-10 m runs end as close (bench/sim.py).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from planners.robot.body import Robot
from planners.robot.kinematics import WHEEL_ORDER, forward, inverse
from sim.model import TIMESTEP, chassis_height, compiled

SETTLE_S = 0.3  # at rest first, so the springs take the load
SPIN_UP_S = 0.5  # to cruising speed (about 0.2 s at the torque limit from rest to 16 rad/s)
MEASURE_S = 1.0  # cruising; at a quarter of 16 rad/s that is ten roller pitches
# Measured at most at this wheel speed (the default top speed): faster, the spin-up at the
# motor's torque limit outlasts SPIN_UP_S. A faster robot's commands extrapolate the fit.
TOP_WHEEL_SPEED = 16.0
# A fit outside these is not a calibration (a robot the model cannot drive at cruise, e.g. far
# from the sizes it was tuned for): the drive is then left as it is, and the payload says so.
GAIN_RANGE = (0.9, 1.1)
MOVING_M_S = 1e-6  # below this the travel has no direction to correct: a turn in place


@dataclass(frozen=True)
class Calibration:
    """Robot speed = gain x commanded - loss; Calibration(1.0, 0.0) drives the raw model."""

    gain: float  # travelled / commanded, in the limit of high speed
    loss: float  # m/s of commanded body speed that moves nothing

    def command(self, speeds: np.ndarray, robot: Robot) -> np.ndarray:
        """The wheel commands (4,) that make the robot move as `speeds` say. The loss is a
        speed of travel, so only the twist's travel is corrected for it; its turn rate is
        scaled by the gain alone. (Scaling all four wheels by the travel's factor, as this
        did, multiplied a turn in place with a trace of travel by up to thousands: a turning
        optimal motion spun 1 rad off in MuJoCo.) With the heading held, the two agree."""
        twist = forward(robot, speeds)
        speed = float(np.hypot(twist[0], twist[1]))
        travel = (speed + self.loss) / (self.gain * speed) if speed > MOVING_M_S else 1 / self.gain
        return inverse(robot, np.array([twist[0] * travel, twist[1] * travel,
                                        twist[2] / self.gain]))


def _travel_ratio(robot: Robot, speed: float) -> float:
    """Distance travelled straight ahead at body speed `speed` over what the commands say."""
    model = compiled(robot)
    data = mujoco.MjData(model)
    data.qpos[2] = chassis_height(robot)
    mujoco.mj_forward(model, data)
    chassis = model.body("chassis").id
    mujoco.mj_step(model, data, nstep=round(SETTLE_S / TIMESTEP))
    data.ctrl[[model.actuator(name).id for name in WHEEL_ORDER]] = inverse(
        robot, np.array([speed, 0.0, 0.0]))
    mujoco.mj_step(model, data, nstep=round(SPIN_UP_S / TIMESTEP))
    start = float(data.xpos[chassis][0])
    steps = round(MEASURE_S / TIMESTEP)
    mujoco.mj_step(model, data, nstep=steps)
    return (float(data.xpos[chassis][0]) - start) / (speed * steps * TIMESTEP)


@functools.lru_cache(maxsize=8)
def _calibrate(robot: Robot) -> Calibration:
    fast = robot.wheel_radius * min(robot.max_wheel_speed, TOP_WHEEL_SPEED)
    slow = fast / 4
    # travelled / commanded = gain - loss / v at each speed: two equations, two unknowns
    ratio_slow, ratio_fast = _travel_ratio(robot, slow), _travel_ratio(robot, fast)
    loss = (ratio_fast - ratio_slow) / (1 / slow - 1 / fast)
    gain = ratio_fast + loss / fast
    if not (np.isfinite(loss) and GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]
            and abs(loss) <= (1 - GAIN_RANGE[0]) * fast):
        return Calibration(1.0, 0.0)
    return Calibration(gain=gain, loss=loss)


def calibration(robot: Robot) -> Calibration:
    """The drive calibration of this robot's body (its planning footprint plays no part)."""
    return _calibrate(dataclasses.replace(robot, footprint=None))
