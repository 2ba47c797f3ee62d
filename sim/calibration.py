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

A turn loses in the same way, by another amount (the rollers slip sideways as the wheels sweep
round the centre): two turns in place, at a quarter of and at the top wheel speed, fit a turn
gain and loss alike, and the twist's turn rate is sent scaled by (|w| + loss) / (gain |w|).
Uncalibrated in rotation, a free-heading optimal motion ended 1.2 degrees off in MuJoCo.
"""

from __future__ import annotations

import dataclasses
import functools
import math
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
TURNING_RAD_S = 1e-3  # below this a turn rate is a trace (held heading: rounding), not a turn:
# scaled by the travel's gain as before, so a held-heading motion is driven as it was


@dataclass(frozen=True)
class Calibration:
    """Robot speed = gain x commanded - loss, turn rate = turn_gain x commanded - turn_loss;
    Calibration(1.0, 0.0) drives the raw model."""

    gain: float  # travelled / commanded, in the limit of high speed
    loss: float  # m/s of commanded body speed that moves nothing
    turn_gain: float = 1.0  # turned / commanded, in the limit of a fast turn
    turn_loss: float = 0.0  # rad/s of commanded turn rate that turns nothing
    fitted: bool = True  # False: the runs straight ahead fitted nothing (GAIN_RANGE), raw model
    turn_fitted: bool = True  # False: the turns in place fitted nothing, turns uncorrected

    def command(self, speeds: np.ndarray, robot: Robot) -> np.ndarray:
        """The wheel commands (4,) that make the robot move as `speeds` say: the twist's travel
        and its turn rate each corrected by their own fit. (Scaling all four wheels by the
        travel's factor, as this once did, multiplied a turn in place with a trace of travel
        by up to thousands.)"""
        twist = forward(robot, speeds)
        speed, rate = float(np.hypot(twist[0], twist[1])), abs(float(twist[2]))
        travel = (speed + self.loss) / (self.gain * speed) if speed > MOVING_M_S else 1 / self.gain
        turned = (twist[2] * (rate + self.turn_loss) / (self.turn_gain * rate)
                  if rate > TURNING_RAD_S else twist[2] / self.gain)
        return inverse(robot, np.array([twist[0] * travel, twist[1] * travel, turned]))


def _ratio(robot: Robot, twist: np.ndarray) -> float:
    """What the body does under a constant commanded twist (straight ahead, or a turn in
    place) over what the commands say: distance along x, or the angle turned."""
    model = compiled(robot)
    data = mujoco.MjData(model)
    data.qpos[2] = chassis_height(robot)
    mujoco.mj_forward(model, data)
    chassis = model.body("chassis").id
    mujoco.mj_step(model, data, nstep=round(SETTLE_S / TIMESTEP))
    data.ctrl[[model.actuator(name).id for name in WHEEL_ORDER]] = inverse(robot, twist)
    mujoco.mj_step(model, data, nstep=round(SPIN_UP_S / TIMESTEP))
    steps = round(MEASURE_S / TIMESTEP)
    if twist[2] == 0.0:
        start = float(data.xpos[chassis][0])
        mujoco.mj_step(model, data, nstep=steps)
        return (float(data.xpos[chassis][0]) - start) / (twist[0] * steps * TIMESTEP)

    def yaw() -> float:
        w, _, _, z = data.xquat[chassis]
        return 2.0 * math.atan2(z, w)

    turned, last = 0.0, yaw()
    for _ in range(steps):  # step by step, so the turn is unwrapped
        mujoco.mj_step(model, data)
        now = yaw()
        turned += math.remainder(now - last, 2 * math.pi)
        last = now
    return turned / (twist[2] * steps * TIMESTEP)


def _fit(slow: float, fast: float, ratio_slow: float, ratio_fast: float):
    """(gain, loss) from moved / commanded = gain - loss / speed at two speeds, or None when
    that is not a calibration."""
    loss = (ratio_fast - ratio_slow) / (1 / slow - 1 / fast)
    gain = ratio_fast + loss / fast
    if not (np.isfinite(loss) and GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]
            and abs(loss) <= (1 - GAIN_RANGE[0]) * fast):
        return None
    return gain, loss


@functools.lru_cache(maxsize=8)
def _calibrate(robot: Robot) -> Calibration:
    fast = robot.wheel_radius * min(robot.max_wheel_speed, TOP_WHEEL_SPEED)
    slow = fast / 4
    # moved / commanded = gain - loss / v at each speed: two equations, two unknowns
    travel = _fit(slow, fast, *(_ratio(robot, np.array([v, 0.0, 0.0])) for v in (slow, fast)))
    if travel is None:
        return Calibration(1.0, 0.0, fitted=False, turn_fitted=False)
    rates = (slow / robot.k, fast / robot.k)  # the same wheel speeds, turning in place
    turn = _fit(*rates, *(_ratio(robot, np.array([0.0, 0.0, w])) for w in rates))
    return Calibration(*travel, turn_fitted=False) if turn is None else Calibration(*travel,
                                                                                   *turn)


def calibration(robot: Robot) -> Calibration:
    """The drive calibration of this robot's body (its planning footprint plays no part)."""
    return _calibrate(dataclasses.replace(robot, footprint=None))
