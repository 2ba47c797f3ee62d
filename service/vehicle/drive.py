"""The vehicle's body in MuJoCo and the MPC that drives it along the released chain.

The body is the validation's simulated chassis (sim/validate.Run: the roller model, its drive
calibration, the measured pose and encoder velocity), stepped here one control period at a
time for as long as the vehicle runs, among the obstacles of its map file if it has one (it
collides with them as the body would; it does not plan around them). Vehicles do not see or
collide with each other. The tracker is the MPC's (planners/control/mpc.Tracker) on the
chain's timed reference (track.py), its heading included: where an edge turns, the MPC
follows the turning heading over its horizon, in closed loop on the measured pose; a new
reference (an order update, a pause, a cancel) starts from where the old reference is now, at
its speed, so the wheels never see a jump. The drive ends when the reference has ended and
the body, at its goal within the closed loop's tolerance, has braked to rest (`_landed`).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from planners.control.base import WheelSchedule
from planners.control.mpc import CLOSED_LOOP, MpcSettings, Tracker, wheel_map
from planners.geometry.world import World, bounding_box
from planners.robot import kinematics
from planners.robot.body import Robot
from service.vehicle.track import Chain, Track
from sim.model import TIMESTEP
from sim.validate import SETTLE_S, Run

ARENA_M = 1000.0  # the floor around the start and the obstacles; the body has no bounds
# The MPC's weights but a stiffer position: measured on a 1 m leg into a 90 degree corner at
# 0.76 m/s (the servos lag their commands), the default 200 per m^2 overshot each stop by
# 12 mm, 1000 by 5.9, 2000 by 3.9, 5000 by 2.3 and 20000 by 1.2 mm, each settling sooner
# (4.32 s, 4.03 s, 3.84 s for a 3.75 s reference). 5000 left the final stop's overshoot at
# 1.6-2.0 mm, at the 2 mm goal tolerance, so an order often took four more periods to settle
# (bench/vehicle.py: gap 1.108x its schedule at 5000, 1.074x at 20000; 40000 gains nothing
# more). The heading likewise: at the default 1000 per rad^2 (a corner of the body moved by
# k theta weighed at a third of a position error), a turning `optimal` order overshot its
# goal heading by 0.47 degrees, past the tolerance, and stood 0.20 s correcting it; at 10000
# 0.06 s (bench/turning_export.py), the held orders' times unchanged (bench/vehicle.py, five
# seeds). Across the path a position error weighs 60000 per m^2 more: out of a sharp corner
# the reference speeds up at the MPC's share of the wheels' acceleration, and a body still
# moving sideways from the corner used every wheel on catching up along the path, drifting
# out at 0.07 m/s (32 mm off a 24 mm corridor: tests/test_vehicle_updates.py); with it the
# body keeps at least 11 mm of every corridor there (20000: 1.6 mm), bench/vehicle.py's
# times the same or up to 1 % shorter. The planner's closed-loop validation keeps the defaults.
SETTINGS = MpcSettings(position_weight=20000.0, heading_weight=10000.0, lateral_weight=60000.0)
PERIOD_STEPS = max(1, round(SETTINGS.dt / TIMESTEP))
PERIOD_S = PERIOD_STEPS * TIMESTEP
GOAL_M = CLOSED_LOOP["goal_tolerance"]  # the closed loop's goal tolerance, at the corners too
REST = CLOSED_LOOP["rest_speed"]  # rad/s on every wheel: at rest


class Body:
    """The simulated chassis, stepped one control period at a time."""

    def __init__(self, robot: Robot, pose: np.ndarray, obstacles: tuple = ()):
        """A chassis put down at `pose` (x, y, theta) and settled at rest: initPosition puts
        down a new one (a chassis moved, its joints' velocities zeroed, kept its springs and
        rollers as they were and crept 3 mm in 4 s after a move)."""
        self.obstacles = obstacles
        lo, hi = bounding_box([np.asarray(pose[:2])], obstacles, ARENA_M)
        world = World(lo, hi, obstacles)
        start = WheelSchedule(times=np.zeros(1), speeds=np.zeros((0, 4)), start=pose[:2],
                              heading=float(pose[2]))
        self.robot, self.run = robot, Run(start, world, robot)
        mujoco.mj_step(self.run.model, self.run.data, nstep=round(SETTLE_S / TIMESTEP))

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The pose (x, y, theta) and velocity (vx, vy, wz), world frame."""
        return self.run.chassis_state()

    def step(self, wheels: np.ndarray) -> None:
        """Hold `wheels` (rad/s, WHEEL_ORDER) for one control period."""
        run = self.run
        run.data.ctrl[run.actuators] = run.drive.command(np.asarray(wheels, float), self.robot)
        mujoco.mj_step(run.model, run.data, nstep=PERIOD_STEPS)

class Driver:
    """The MPC on one timed reference along a chain; `retarget` swaps in a new one."""

    def __init__(self, robot: Robot, chain: Chain, s0: float = 0.0, v0: float = 0.0):
        self.robot, self.chain = robot, chain
        self.wheel_map = wheel_map(robot)
        self.progress = 0  # the chain step the vehicle is on (it only grows)
        self.tracker: Tracker | None = None
        self.steering = False  # whether the tracker gave the wheels their last command
        self.retarget(s0, v0)

    def retarget(self, s0: float, v0: float, end: float | None = None,
                 chain: Chain | None = None) -> None:
        """A new reference from arc length `s0` at speed `v0` to rest at `end` (default: the
        chain's end), along `chain` if given (an update's). While the tracker is steering it
        goes on along the new reference (Tracker.follow): a fresh one would restart the closed
        loop from the lagged measured velocity."""
        if chain is not None:
            self.chain = chain
        self.braking = end is not None  # a reference that stops short of the chain's end
        route = self.chain if end is None else _cut(self.chain, end)
        self.track: Track = route.timed(s0, v0)
        self.t = 0.0
        self.done = len(self.track.starts) == 0  # nothing to drive (an edge of no length)
        if self.done:
            return
        if self.steering:
            self.tracker.follow(self.track.reference())
        else:
            self.tracker = Tracker(self.robot, SETTINGS, self.track.reference(), **CLOSED_LOOP)

    def reference(self) -> tuple[float, float]:
        """(arc length, speed) of the reference now."""
        return self.track.at(self.t)

    def wheels(self, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The wheel speeds for the next period; zeros once the reference is done, and while
        the body, its reference ended, is at the goal (braking onto it, see `_landed`)."""
        command, self.steering = None, False
        if not self.done and not self._landed(pose):
            command = self.tracker(self.t, pose, velocity)
            self.done = command is None
            self.steering = not self.done
        elif not self.done:
            spinning = self._wheel_speeds(pose, velocity)
            self.done = bool(np.max(np.abs(spinning)) <= REST)
            # towards zero at the wheels' acceleration limit
            command = np.sign(spinning) * np.maximum(
                np.abs(spinning) - self.robot.max_wheel_accel * PERIOD_S, 0.0)
        self.t += PERIOD_S
        return np.zeros(4) if command is None or self.done else command

    def _landed(self, pose: np.ndarray) -> bool:
        """The reference has ended and the body is at its goal within the closed loop's
        tolerance (GOAL_M, the heading within the angle that moves the wheels' corners by as
        much). From there the vehicle brakes its wheels to zero at their acceleration limit
        rather than let the MPC settle it:
        the MPC keeps correcting a heading error far inside the tolerance, and that wobble
        kept a wheel over REST for three or four more periods (bench/vehicle.py). The order
        finishes once the wheels are at rest there; a body that leaves the tolerance while
        braking is tracked again."""
        ref = self.tracker.ref
        turned = abs(math.remainder(float(pose[2]) - ref.goal_heading, 2 * math.pi))
        return bool(self.t >= self.track.duration
                    and np.linalg.norm(pose[:2] - ref.goal) <= GOAL_M
                    and turned * self.robot.k <= GOAL_M)

    def _wheel_speeds(self, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The wheel speeds of the measured velocity (world frame)."""
        return self.wheel_map @ np.r_[kinematics.rotation(-float(pose[2])) @ velocity[:2],
                                      velocity[2]]


def _cut(chain: Chain, end: float) -> Chain:
    """The chain up to arc length `end` (where a braking vehicle comes to rest)."""
    k = int(np.searchsorted(chain.s, end, side="left"))
    k = min(max(k, 1), len(chain.s) - 1)
    share = min(max((end - chain.s[k - 1]) / max(chain.s[k] - chain.s[k - 1], 1e-12), 0.0), 1.0)
    last = chain.points[k - 1] + share * (chain.points[k] - chain.points[k - 1])
    points = np.vstack([chain.points[:k], last])
    s = np.r_[chain.s[:k], min(end, chain.s[k])]
    return Chain(points, s, chain.edge_of[:k], chain.edges, chain.node_s, chain.speed_cap[:k],
                 chain.accel_cap[:k], np.r_[chain.vertex_cap[:k], 0.0],
                 np.r_[chain.headings[:k], chain.headings[k - 1] + share * (
                     chain.headings[k] - chain.headings[k - 1])],
                 spin_rate=None if chain.spin_rate is None else chain.spin_rate[:k],
                 spin_accel=chain.spin_accel)


def braking_distance(chain: Chain, s: float, v: float) -> float:
    """How far past `s` the reference needs to come to rest from speed `v`."""
    i = int(np.clip(np.searchsorted(chain.s, s, side="right") - 1, 0, len(chain.accel_cap) - 1))
    return v * v / (2 * float(chain.accel_cap[i]))
