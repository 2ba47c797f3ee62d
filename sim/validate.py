"""Run a WheelSchedule open loop on the roller model and judge what the robot actually did.

The wheels get the schedule through velocity actuators (the paper's simple wheel PID at constant
speed) behind the robot's drive calibration (sim/calibration.py); nothing closes the loop on
position here (sim/closed_loop.py drives a controller's feedback policy through the same Run).
A disturbance (sim/disturbance.py) may change the model, push the chassis or add wheel noise.
The body's clearance is MuJoCo's distance between its geoms and the obstacles'
(sim/clearance.py), read every chunk of steps over the whole run. Unstable physics is a failed
validation with a reason, never an exception.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from planners.control.base import WheelSchedule, downsample, rollout
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot.body import Robot
from planners.robot.kinematics import WHEEL_ORDER, forward
from sim import clearance as body_clearance
from sim.calibration import Calibration, calibration
from sim.disturbance import NONE, Disturbance
from sim.model import TIMESTEP, chassis_height, compiled, robot_geoms

# Physics steps between reads of contacts, clearance, stability and energy: at most 10 ms
# (Tolerances.clearance_m rests on it), 8 ms at sim/model.py's 4 ms step.
CHUNK = int(0.010 / TIMESTEP)
SETTLE_S = 0.3  # wheels at rest before the schedule, so the springs take the load
STOP_S = 0.5  # wheels at rest after it, so the robot comes to a stop
TIP_COS = math.cos(math.radians(20))  # chassis tilted more than this: tipped over
LIFT_M = 0.05  # chassis more than this above its rest height: left the floor


@dataclass(frozen=True)
class Tolerances:
    """What `passed` allows, the same for every controller and every run, never tuned to results.

    clearance_m: the accuracy of the measurement, not of the robot. The distance is read every
      10 ms; at the top speed (0.8 m/s) the body moves 8 mm between reads, so the true least
      distance is at most 4 mm below the least read (heading straight at an obstacle; second
      order, far less, when passing alongside it, which is where minima along a clear path
      are). The model's wheels lie inside the planned outline by at most 0.5 mm. So 5 mm: any
      larger loss of clearance is what the robot did, open-loop drift included.
    yaw_drift_rad: one degree. Every controller holds the heading, and the model drifts by
      under 0.02 degrees on 15 m benchmark paths; a degree (5 mm at the body's far corner) is a
      real turn (a collision's spin, a slipping wheel), not noise.
    final_share, final_cap_m: as v1, the end may miss the goal by 2 % of the path length and
      never by more than 5 cm. Calibrated (sim/calibration.py), 10 m runs end within 2 mm
      straight ahead and 3 cm on the diagonal, where the rollers bias the direction by 0.17
      degrees (bench/sim.py).
    final_floor_m: but always by 2 mm, that straight-ahead accuracy and the closed loop's goal
      tolerance (planners/control/mpc.py CLOSED_LOOP): 2 % alone asked a 1.4 um move to end
      within 28 nm, far below the model's own accuracy.
    """

    clearance_m: float = 0.005
    yaw_drift_rad: float = math.radians(1.0)
    final_share: float = 0.02
    final_cap_m: float = 0.05
    final_floor_m: float = 0.002

    def final_error_m(self, path_length: float) -> float:
        return max(min(self.final_share * path_length, self.final_cap_m), self.final_floor_m)


TOLERANCES = Tolerances()


@dataclass(frozen=True)
class Failure:
    """One criterion `passed` needs that the run did not meet."""

    criterion: str  # "stability", "contact", "clearance", "final_error", "yaw_drift" or
    # "neighbourhood" (sim/neighbourhood.py)
    measured: float | None  # None for stability, which has no number
    threshold: float | None
    unit: str | None
    text: str


@dataclass(frozen=True)
class SimResult:
    passed: bool
    reason: str | None  # the first failure's text (v1)
    failures: tuple[Failure, ...]  # every criterion missed, in the order `judge` checks them
    final_position_error_m: float
    max_deviation_m: float
    yaw_drift_rad: float
    min_clearance_m: float  # body to obstacle geoms over the run; < 0 overlapping, inf: none
    requested_clearance_m: float
    collisions: int
    achieved_beta_deg: tuple[float, ...]
    energy_j: float
    trajectory: np.ndarray  # (rows, 4): t, x, y, theta
    sim_time_s: float
    wall_time_s: float
    drive: Calibration  # the drive calibration the run used
    tolerances: Tolerances = TOLERANCES
    mode: str = "open_loop"  # "open_loop": the schedule replayed; "closed_loop": its feedback
    disturbance: dict | None = None  # as requested; None: undisturbed
    applied: WheelSchedule | None = None  # closed loop: the wheel commands it actually sent


def _yaw(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _instability(qpos: np.ndarray, chassis_xmat: np.ndarray, chassis_xpos: np.ndarray,
                 rest_z: float) -> str | None:
    """Why the physics is no longer to be trusted, from views into the run's MjData."""
    if not np.isfinite(qpos).all():
        return "physics diverged (NaN state)"
    if chassis_xmat[8] < TIP_COS:
        return "robot tipped over"
    if chassis_xpos[2] > rest_z + LIFT_M:
        return "robot left the floor"
    return None


def _obstacles_touched(data: mujoco.MjData, robot_geom, obstacle_geom) -> set[int]:
    """Obstacle geoms in contact with any robot geom right now. Most chunks have only the
    rollers' floor contacts: one look at the contacts' geoms says so."""
    if data.ncon == 0:
        return set()
    pairs = data.contact.geom[: data.ncon]
    if not obstacle_geom[pairs].any():
        return set()
    hit = (robot_geom[pairs[:, 0]] & obstacle_geom[pairs[:, 1]]) | (
        robot_geom[pairs[:, 1]] & obstacle_geom[pairs[:, 0]])
    return {int(g) for g in pairs[hit].ravel() if obstacle_geom[g]}


def achieved_directions(path: Polyline, xy: np.ndarray) -> tuple[float, ...]:
    """Per leg, the direction travelled between the trajectory points nearest its two ends."""
    at, betas = 0, []
    indices = [0]
    for vertex in path.points[1:]:
        rest = xy[at:]
        at += int(np.argmin(np.linalg.norm(rest - vertex, axis=1)))
        indices.append(at)
    for i, j in zip(indices[:-1], indices[1:], strict=True):
        d = xy[j] - xy[i]
        betas.append(math.degrees(math.atan2(d[1], d[0])))
    return tuple(betas)


def judge(instability: str | None, collisions: int, clearance: float, requested: float,
          final_error: float, path_length: float, drift: float,
          tolerances: Tolerances = TOLERANCES) -> tuple[Failure, ...]:
    """Every criterion of `passed` that the measured run misses, with value and threshold."""
    failures = []
    if instability is not None:
        failures.append(Failure("stability", None, None, None, instability))
    if collisions:
        failures.append(Failure("contact", float(collisions), 0.0, "contacts",
                                f"{collisions} collision(s) with obstacles"))
    least = requested - tolerances.clearance_m
    if clearance < least:
        failures.append(Failure("clearance", clearance, least, "m",
                                f"clearance {clearance:.3f} m < {least:.3f} m"))
    limit = tolerances.final_error_m(path_length)
    if final_error > limit:
        failures.append(Failure("final_error", final_error, limit, "m",
                                f"final error {final_error * 1e3:.2f} mm > "
                                f"{limit * 1e3:.2f} mm"))
    if drift > tolerances.yaw_drift_rad:
        failures.append(Failure("yaw_drift", drift, tolerances.yaw_drift_rad, "rad",
                                f"yaw drift {drift:.4f} rad > {tolerances.yaw_drift_rad:.4f} rad"))
    return tuple(failures)


class Run:
    """One simulated drive: the model (with its disturbance) at the start pose, stepped in
    chunks of constant command by `drive`, with what `judge` needs read every chunk."""

    def __init__(self, schedule: WheelSchedule, world: World, robot: Robot,
                 wheel_phase_rad: float = 0.0, drive: Calibration | None = None,
                 disturbance: Disturbance = NONE):
        self.began = time.perf_counter()
        self.robot, self.world, self.disturbance = robot, world, disturbance
        model = disturbance.model(compiled(robot, world))
        data = mujoco.MjData(model)
        mujoco.mj_resetData(model, data)
        self.rest_z = chassis_height(robot)
        data.qpos[:3] = [schedule.start[0], schedule.start[1], self.rest_z]
        half = schedule.heading / 2
        data.qpos[3:7] = [math.cos(half), 0.0, 0.0, math.sin(half)]
        for name in WHEEL_ORDER:
            data.qpos[model.jnt_qposadr[model.joint(name).id]] = wheel_phase_rad
        mujoco.mj_forward(model, data)
        self.model, self.data = model, data
        self.actuators = np.array([model.actuator(name).id for name in WHEEL_ORDER], np.intp)
        self.wheel_dofs = np.array([model.jnt_dofadr[model.joint(name).id]
                                    for name in WHEEL_ORDER], np.intp)
        self.chassis = model.body("chassis").id
        self.robot_geom = robot_geoms(model)
        probe = body_clearance.scene_probe(robot, world)
        self.obstacle_geom = np.zeros(model.ngeom, dtype=bool)
        self.obstacle_geom[probe.obstacle_geoms] = True
        self.clearance = body_clearance.Tracker(model, probe)
        self.drive = calibration(robot) if drive is None else drive
        self.settle_steps = int(round(SETTLE_S / TIMESTEP))
        self.step = 0
        self.samples = []  # (t, x, y, yaw) after every chunk once the schedule has started
        self.energy, self.collisions, self.reason = 0.0, 0, None

    @property
    def t(self) -> float:
        """Seconds since the schedule started (negative while settling)."""
        return (self.step - self.settle_steps) * TIMESTEP

    def chassis_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured pose (x, y, yaw) of the chassis and its velocity (vx, vy, wz) in the
        world frame as the wheel encoders give it (the forward kinematics of the wheels'
        measured speeds, as a real base measures it): under a push the chassis slides while the
        wheels hold their speed, and feedback that took the sliding velocity as the wheels'
        would first command the wheels along with the push."""
        pos = self.data.xpos[self.chassis]
        yaw = _yaw(self.data.xquat[self.chassis])
        vx, vy, wz = forward(self.robot, self.data.qvel[self.wheel_dofs])
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([pos[0], pos[1], yaw]), np.array([c * vx - s * vy, s * vx + c * vy, wz])

    def drive_plan(self, plan) -> None:
        """Step through `plan`, (physics steps, wheel speeds) pairs after the settling ones; it
        may be a generator that reads chassis_state() as it goes. Stops at an instability."""
        model, data, disturbance = self.model, self.data, self.disturbance
        settle = [(self.settle_steps, np.zeros(4))]
        stop = [(int(round(STOP_S / TIMESTEP)), np.zeros(4))]
        touching = set()
        self.clearance.update(data)
        # Views into data (its memory, for its life), so that a chunk's reads cost no lookups;
        # each chunk's yaw, read after its steps, is the next chunk's yaw before them.
        qpos, qvel, ctrl, torque = data.qpos, data.qvel, data.ctrl, data.actuator_force
        pos, quat = data.xpos[self.chassis], data.xquat[self.chassis]
        turn, push = data.xmat[self.chassis], data.xfrc_applied[self.chassis]
        actuators, wheels = self.actuators, self.wheel_dofs
        yaw, pushed = _yaw(quat), True
        for remaining, command in itertools.chain(settle, plan, stop):
            calibrated = self.drive.command(command, self.robot)
            moving = bool(np.any(command))  # wheel noise only then: at rest the drive holds
            while remaining > 0 and self.reason is None:
                noise = disturbance.noise(self.t) if moving else None
                ctrl[actuators] = calibrated if noise is None else self.drive.command(
                    command + noise, self.robot)
                force = disturbance.force(self.t, yaw)
                if force is not None or pushed:  # cleared once after a push, then left clear
                    push[:3] = 0.0 if force is None else force
                    pushed = force is not None
                chunk = min(CHUNK, remaining)
                mujoco.mj_step(model, data, nstep=chunk)
                remaining -= chunk
                self.step += chunk
                self.reason = _instability(qpos, turn, pos, self.rest_z)
                self.energy += float(np.abs(torque[actuators] * qvel[wheels]).sum()
                                     ) * chunk * TIMESTEP
                now = _obstacles_touched(data, self.robot_geom, self.obstacle_geom)
                self.collisions += len(now - touching)
                touching = now
                yaw = _yaw(quat)
                if self.reason is None:
                    self.clearance.update(data)
                if self.t >= 0 and self.reason is None:
                    self.samples.append((self.t, pos[0], pos[1], yaw))
            if self.reason is not None:
                break

    def result(self, schedule: WheelSchedule, path: Polyline, mode: str = "open_loop",
               applied: WheelSchedule | None = None) -> SimResult:
        """Judge the run against `world.clearance`, the goal and the heading `schedule` drives."""
        trajectory = np.array(self.samples).reshape(-1, 4)
        if len(trajectory) == 0:
            trajectory = np.array([[0.0, *schedule.start, schedule.heading]])
        xy = trajectory[:, 1:3]
        final_error = float(np.linalg.norm(xy[-1] - path.points[-1]))
        # Against the heading the schedule itself drives at each instant (held: its start
        # heading; a turning motion: its own integrated yaw), so turning on purpose is not drift.
        roll = rollout(schedule, self.robot)
        planned = np.interp(trajectory[:, 0], schedule.times, roll.headings)
        drift = float(np.max(np.abs(np.angle(np.exp(1j * (trajectory[:, 3] - planned))))))
        least = self.clearance.least
        failures = judge(self.reason, self.collisions, least, self.world.clearance, final_error,
                         path.length, drift)
        return SimResult(
            passed=not failures,
            reason=failures[0].text if failures else None,
            failures=failures,
            final_position_error_m=final_error,
            max_deviation_m=float(np.max(path.distance(xy))),
            yaw_drift_rad=drift,
            min_clearance_m=least,
            requested_clearance_m=self.world.clearance,
            collisions=self.collisions,
            achieved_beta_deg=achieved_directions(path, xy),
            energy_j=self.energy,
            trajectory=downsample(trajectory),
            sim_time_s=self.step * TIMESTEP,
            wall_time_s=time.perf_counter() - self.began,
            drive=self.drive,
            mode=mode,
            disturbance=self.disturbance.payload(),
            applied=applied,
        )


def validate(schedule: WheelSchedule, world: World, robot: Robot, path: Polyline,
             wheel_phase_rad: float = 0.0, drive: Calibration | None = None,
             disturbance: Disturbance = NONE) -> SimResult:
    """Drive `schedule` open loop from its start pose and judge it against `world.clearance`,
    the clearance requested; `wheel_phase_rad` turns every wheel (and so which roller touches
    the floor) before the start; `drive` replaces the robot's measured calibration
    (`Calibration(1.0, 0.0)`: none, to see the raw model); `disturbance` (sim/disturbance.py)
    changes the model or pushes the robot."""
    run = Run(schedule, world, robot, wheel_phase_rad, drive, disturbance)
    boundaries = np.round(schedule.times / TIMESTEP).astype(int)
    run.drive_plan([(int(b - a), w) for a, b, w in
                    zip(boundaries[:-1], boundaries[1:], schedule.speeds, strict=True) if b > a])
    return run.result(schedule, path)
