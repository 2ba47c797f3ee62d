"""A CasADi MPC tracker at a stated fraction of the wheel limits, heading included, that can run
in closed loop on a measured state.

At every step the QP is posed in the body frame at the measured heading theta0: the state is
the position (x, y) relative to the body and the heading turned since, the input the body
acceleration (ax, ay, az) with the yaw rate a state, so a disturbance that turns the body is
corrected. The wheels are w = M (vx, vy, wz), M the inverse kinematics. The reference carries
a heading at every time (held: constant; a turning optimal motion: its own); over the horizon
the body is taken to turn as the reference does (linearised about theta0 + theta_r(t + i dt) -
theta_r(t)), so step i's body velocity is turned into the frame by that angle. Positions and
velocities are then linear in the accelerations over the horizon, so each step is a small
dense QP

    min  sum_k q |p_k - r_k|^2 + q_l (n_k . (p_k - r_k))^2 + q_h psi_k^2
               + q_v (|v_k - rv_k|^2 + k^2 wz_k^2) + r_a |a_k|^2
    s.t. |M v_k| <= max_wheel_speed,   |M a_k| <= max_wheel_accel        (wheelwise)

with k the wheels' lever arm (a yaw rate weighs as the wheel speed it takes) and n_k the normal
to the reference's direction of travel (q_l, `lateral_weight`, is 0 but for the simulated
vehicle, which must keep an order's corridors: service/vehicle/drive.py).
Where the reference holds its heading the QP's matrices are constant: built once per robot and
settings; where it turns, or a lateral weight follows its direction, the position maps or
weights and the Hessian are rebuilt per step from the reference over the horizon (bench/mpc.py
compares the step times of the turning case). The QP is solved by
CasADi's conic interface (daqp by default, chosen by measurement in bench/mpc.py), warm-started
from the shifted last solution. The reference is another controller's motion (`direct`, the
default, or `optimal`'s, turning when its heading is free), slowed in time by
`speed_fraction`: its speeds at that fraction of the limits, its accelerations at its square,
leaving the rest for feedback.
Planning runs the loop on the model itself to give the schedule; `policy` gives the same loop
for the simulator to run on the measured chassis (sim/closed_loop.py). There the first step's
wheel acceleration is bounded from the last command rather than the measured wheel speed: the
servos lag their command while accelerating, and bounding from the lagging speed made the loop
accelerate less than the reference (16 cm behind on a 10 m path, against 12 mm this way).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planners.control.base import (
    Controller,
    Goal,
    Motion,
    SolveNote,
    WheelSchedule,
    downsample,
    rollout,
    twist_displacement,
)
from planners.control.direct import DirectController
from planners.control.optimal import OptimalController
from planners.errors import InvalidParameter
from planners.geometry.polyline import Polyline
from planners.geometry.world import World, bounding_box
from planners.robot import kinematics
from planners.robot.body import Robot

GOAL_TOLERANCE_M = 5e-4
REST_WHEEL_SPEED = 0.02  # rad/s: below this on every wheel the robot counts as stopped
SETTLE_STEPS = 400  # steps allowed after the reference has arrived
ACTIVE = 1e-3  # a wheel within this share of its limit counts as at the limit
SPEED_FRACTION_RANGE = (0.5, 1.0)
DEFAULT_SPEED_FRACTION = 0.95
DIMS = 3  # x, y, heading
# In closed loop the measured state never settles to the model's 0.5 mm: done within 2 mm with
# every wheel under 0.2 rad/s (1 cm/s), or after 3 s past the reference's end.
CLOSED_LOOP = {"goal_tolerance": 2e-3, "rest_speed": 0.2, "settle_steps": 60}


@dataclass(frozen=True)
class MpcSettings:
    """The QP's shape and weights (what its cached solver depends on)."""

    horizon: int = 15
    dt: float = 0.05
    position_weight: float = 200.0
    heading_weight: float = 1000.0  # per rad^2, against position_weight's per m^2
    lateral_weight: float = 0.0  # per m^2 more across the reference's direction of travel
    velocity_weight: float = 2.0
    accel_weight: float = 0.01
    solver: str = "daqp"
    max_iter: int = 1000  # iteration cap for qrqp and osqp (daqp has its own)


@dataclass(frozen=True)
class SolveStats:
    solve_times_ms: tuple[float, ...]
    iterations: tuple[int, ...]  # empty when the solver does not count them (daqp)
    failures: int
    speed_active: int = 0  # steps on which some wheel ran at its speed limit
    accel_active: int = 0  # steps on which some wheel accelerated at its limit
    any_active: int = 0


def wheel_map(robot: Robot) -> np.ndarray:
    """M (4 x 3): wheel speeds per unit body twist (vx, vy, wz)."""
    return kinematics.inverse(robot, np.eye(DIMS)).T


@dataclass(frozen=True)
class Condensed:
    """The horizon's linear maps: v_{1..N} = Vv v0 + Sv a, p_{1..N} = p0 + Tp v0 + Sp a, with
    the heading held over the horizon (a turning reference's Sp and Tp are per step)."""

    Sv: np.ndarray
    Vv: np.ndarray
    Sp: np.ndarray
    Tp: np.ndarray
    Qp: np.ndarray  # per-coordinate weights over the horizon (diagonal)
    Qv: np.ndarray
    H_dm: ca.DM
    A_dm: ca.DM  # constraint rows: wheel speeds at interval ends, then wheel accelerations
    solver: ca.Function
    H_rest: np.ndarray  # the Hessian's part that does not turn (velocities, inputs), halved


def position_maps(turns: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Sp, Tp) for a horizon whose step i moves at the body velocity turned by turns[i] into
    the frame of the first step: p_{k+1} = p_0 + dt sum_{i<=k} R_i (v_i + dt a_i / 2), with
    v_i = v_0 + dt sum_{j<i} a_j. All turns zero give the constant maps."""
    n = len(turns)
    blocks = np.zeros((n, DIMS, DIMS))
    blocks[:, 0, 0] = blocks[:, 1, 1] = np.cos(turns)
    blocks[:, 1, 0], blocks[:, 0, 1] = np.sin(turns), -np.sin(turns)
    blocks[:, 2, 2] = 1.0
    # turned[k, i] = R_i for i <= k: the sum over the steps so far, each at its own turn
    turned = np.kron(np.tril(np.ones((n, n))), np.ones((DIMS, DIMS))) * np.tile(
        np.hstack(list(blocks)), (n, 1))
    strict = np.kron(np.tril(np.ones((n, n)), -1), np.eye(DIMS))
    sp = (dt * turned) @ (dt * strict) + 0.5 * dt * dt * turned
    return sp, dt * (turned @ np.kron(np.ones((n, 1)), np.eye(DIMS)))


@functools.lru_cache(maxsize=16)
def condensed(robot: Robot, settings: MpcSettings) -> Condensed:
    """Build the QP's constant parts and its solver once per robot and settings."""
    n, dt = settings.horizon, settings.dt
    eye = np.eye(DIMS)
    lower = np.tril(np.ones((n, n)))  # v_{k+1} = v0 + dt sum_{j<=k} a_j
    sv = dt * np.kron(lower, eye)
    vv = np.kron(np.ones((n, 1)), eye)
    sp, tp = position_maps(np.zeros(n), dt)
    qp_w = np.tile([settings.position_weight] * 2 + [settings.heading_weight], n)
    qv_w = np.tile(settings.velocity_weight * np.array([1.0, 1.0, robot.k ** 2]), n)
    m = np.kron(np.eye(n), wheel_map(robot))
    a = np.vstack([m @ sv, m])
    velocities, inputs = sv.T @ (qv_w[:, None] * sv), settings.accel_weight * np.eye(DIMS * n)
    h = 2.0 * (sp.T @ (qp_w[:, None] * sp) + velocities + inputs)
    options = {"error_on_fail": False}
    if settings.solver == "qrqp":
        options.update(print_iter=False, print_header=False, print_info=False,
                       max_iter=settings.max_iter)
    elif settings.solver == "osqp":
        options["osqp"] = {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7,
                           "max_iter": settings.max_iter}
        options["warm_start_primal"] = True
    h_dm, a_dm = ca.DM(h), ca.DM(a)  # converted once, passed as they are at every step
    solver = ca.conic("mpc", settings.solver, {"h": h_dm.sparsity(), "a": a_dm.sparsity()},
                      options)
    return Condensed(sv, vv, sp, tp, qp_w, qv_w, h_dm, a_dm, solver, velocities + inputs)


REFERENCE_STEP_S = 0.02  # a turning interval of the reference is cut into pieces this long


@dataclass(frozen=True)
class Reference:
    """Position, velocity, heading and yaw rate along the reference motion as functions of time
    (world frame): pieces of constant velocity and yaw rate."""

    times: np.ndarray  # (K + 1,) piece boundaries
    starts: np.ndarray  # (K, 2) position at each piece start
    velocities: np.ndarray  # (K, 2) constant velocity of each piece
    source: str = DirectController.name
    note: SolveNote | None = None  # what the reference's own controller reported
    headings: np.ndarray | None = None  # (K,) at each piece start; None: all 0
    rates: np.ndarray | None = None  # (K,) yaw rate of each piece; None: all 0

    def __post_init__(self) -> None:
        for name in ("headings", "rates"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.zeros(len(self.starts)))

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def goal(self) -> np.ndarray:
        return self.starts[-1] + (self.times[-1] - self.times[-2]) * self.velocities[-1]

    @property
    def goal_heading(self) -> float:
        return float(self.headings[-1] + (self.times[-1] - self.times[-2]) * self.rates[-1])

    def at(self, t: np.ndarray):
        """(positions, velocities, headings, yaw rates) at the times t."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.starts) - 1)
        offset = t - self.times[i]
        moving = t < self.duration
        return (self.starts[i] + offset[:, None] * self.velocities[i],
                self.velocities[i] * moving[:, None], self.headings[i] + offset * self.rates[i],
                self.rates[i] * moving)


def slowed(schedule: WheelSchedule, robot: Robot, fraction: float, source: str,
           note: SolveNote | None = None) -> Reference:
    """A schedule's motion run `fraction` as fast: a held-heading interval is a straight move at
    constant velocity (its positions exact between the boundaries); a turning one is cut into
    REFERENCE_STEP_S pieces, each the chord between exact poses of its arc."""
    roll = rollout(schedule, robot)
    twist = kinematics.forward(robot, schedule.speeds)
    turning = np.abs(twist[:, 2]) > 1e-12
    counts = np.where(turning, np.ceil(schedule.durations / REFERENCE_STEP_S), 1).astype(int)
    which = np.repeat(np.arange(len(counts)), counts)
    share = np.concatenate([np.arange(c) for c in counts]) / counts[which]
    tau = share * schedule.durations[which]
    theta = roll.headings[which]
    c, s = np.cos(theta), np.sin(theta)
    local = twist_displacement(twist[which], tau)
    starts = roll.positions[which] + np.column_stack([c * local[:, 0] - s * local[:, 1],
                                                      s * local[:, 0] + c * local[:, 1]])
    times = np.append(schedule.times[which] + tau, schedule.duration)
    ends = np.vstack([starts[1:], roll.positions[-1]])
    velocities = np.where(turning[which, None], (ends - starts) / np.diff(times)[:, None],
                          roll.world_velocities[which])
    # The heading from the pieces that turn alone: a held one's rounding (1e-17 rad/s from the
    # forward kinematics) is no turn.
    rates = np.where(turning[which], twist[which, 2], 0.0)
    headings = schedule.heading + np.concatenate([[0.0], np.cumsum(rates * np.diff(times))[:-1]])
    return Reference(times / fraction, starts, velocities * fraction, source, note, headings,
                     rates * fraction)


class ConicStep:
    """One warm-started solve of the step QP with the cached CasADi conic solver.

    Called as step(g, lba, uba, guess, h) -> (x or None on failure, iterations or None); h is
    the step's Hessian (qp.H_dm while the reference holds its heading).
    """

    def __init__(self, qp: Condensed):
        self.qp = qp
        self.lam_x = np.zeros(qp.H_dm.size1())
        self.lam_a = np.zeros(qp.A_dm.size1())

    def __call__(self, g, lba, uba, guess, h):
        qp = self.qp
        sol = qp.solver(h=h, a=qp.A_dm, g=g, lba=lba, uba=uba, x0=guess,
                        lam_x0=self.lam_x, lam_a0=self.lam_a)
        stats = qp.solver.stats()
        iterations = stats["iter_count"] if stats.get("iter_count", -1) >= 0 else None
        x = np.array(sol["x"]).ravel()
        if not (stats.get("success", True) and np.all(np.isfinite(x))):
            return None, iterations
        self.lam_x, self.lam_a = np.array(sol["lam_x"]).ravel(), np.array(sol["lam_a"]).ravel()
        return x, iterations


class Tracker:
    """The MPC loop's state between steps: one QP per call, from the measured pose and velocity,
    and the solve statistics. Also the FeedbackPolicy the simulator runs (period_s = dt)."""

    def __init__(self, robot: Robot, settings: MpcSettings, ref: Reference,
                 step_solver=None, goal_tolerance: float = GOAL_TOLERANCE_M,
                 rest_speed: float = REST_WHEEL_SPEED, settle_steps: int = SETTLE_STEPS):
        self.robot, self.settings, self.ref = robot, settings, ref
        self.qp = condensed(robot, settings)
        self.solve = (step_solver or ConicStep)(self.qp)
        self.m = wheel_map(robot)
        self.period_s = settings.dt
        self.goal_tolerance, self.rest_speed = goal_tolerance, rest_speed
        self.settle_steps = settle_steps
        self.guess = np.zeros(DIMS * settings.horizon)
        self.last_end = None  # (world vx, vy, wz) the last step ended on, as commanded
        self.times, self.iters = [], []
        self.failures = self.speed_active = self.accel_active = self.any_active = 0

    def follow(self, ref: Reference) -> None:
        """Go on along `ref` (its clock from 0) without restarting the loop: the command
        last given stays the first step's base for the wheel acceleration and the plan its
        warm start. A fresh Tracker would count the first step's acceleration from the
        measured, servo-lagged velocity and re-command what the wheels were already given."""
        self.ref = ref

    def done(self, t: float, pose: np.ndarray, body_velocity: np.ndarray) -> bool:
        # Stopped by the clock it is given (the simulator's, which may hold a command for other
        # than dt: 12 steps of 4 ms), the reference's time plus settle_steps periods to settle.
        if t >= self.ref.duration + self.settle_steps * self.settings.dt - 1e-9:
            return True
        # The heading within the angle that moves the wheels' corners by the tolerance.
        turned = abs(math.remainder(float(pose[2]) - self.ref.goal_heading, 2 * math.pi))
        return bool(t >= self.ref.duration
                    and np.linalg.norm(pose[:2] - self.ref.goal) <= self.goal_tolerance
                    and turned * self.robot.k <= self.goal_tolerance
                    and np.max(np.abs(self.m @ body_velocity)) <= self.rest_speed)

    def step(self, t: float, pose: np.ndarray, velocity: np.ndarray):
        """(body twist to hold over the next dt, body twist at its end), both in the body frame
        at the measured heading; None when done."""
        cfg, qp, m = self.settings, self.qp, self.m
        n, dt = cfg.horizon, cfg.dt
        to_body = kinematics.rotation(-float(pose[2]))
        v = np.concatenate([to_body @ velocity[:2], [velocity[2]]])
        if self.done(t, pose, v):
            return None
        # A measured velocity past the wheel cap (wheels spun by a push) cannot be constrained
        # back in one step: start from its largest multiple the wheels can run.
        over = np.max(np.abs(self.m @ v)) / self.robot.max_wheel_speed
        if over > 1.0:
            v = v / over
        r, rv, rh, rw = self.ref.at(t + dt * np.arange(1, n + 1))
        now = float(self.ref.at(np.array([t]))[2][0])
        # Over the horizon the body turns as the reference does, from the measured heading.
        turns = self.ref.at(t + dt * (np.arange(n) + 0.5))[2] - now
        behind = float(pose[2]) - rh
        behind -= 2 * math.pi * np.round(behind / (2 * math.pi))
        target = np.column_stack([(r - pose[:2]) @ to_body.T, -behind])
        ahead = rh - now
        c, s = np.cos(ahead), np.sin(ahead)
        body_rv = rv @ to_body.T
        target_v = np.column_stack([c * body_rv[:, 0] + s * body_rv[:, 1],
                                    -s * body_rv[:, 0] + c * body_rv[:, 1], rw])
        turning = np.max(np.abs(turns)) > 1e-12
        weights = self._position_weights(body_rv)
        sp, tp = position_maps(turns, dt) if turning else (qp.Sp, qp.Tp)
        if turning or weights is not None:
            spread = qp.Qp[:, None] * sp if weights is None else weights @ sp
            hessian = ca.DM(2.0 * (sp.T @ spread + qp.H_rest))
        else:
            hessian = qp.H_dm
        free_p = tp @ v - target.ravel()
        free_v = qp.Vv @ v - target_v.ravel()
        weighed = qp.Qp * free_p if weights is None else weights @ free_p
        g = 2.0 * (sp.T @ weighed + qp.Sv.T @ (qp.Qv * free_v))
        alpha, w_max = self.robot.max_wheel_accel, self.robot.max_wheel_speed
        speed_now = np.tile(m @ v, n)
        lba = np.concatenate([-w_max - speed_now, np.full(4 * n, -alpha)])
        uba = np.concatenate([w_max - speed_now, np.full(4 * n, alpha)])
        if self.last_end is not None:
            # The first step's wheel acceleration counts from the command the wheels were last
            # given, not from the measured speed: servo lag is not a reason to accelerate less.
            last = np.concatenate([to_body @ self.last_end[:2], [self.last_end[2]]])
            lag = m @ (last - v) / dt
            lba[4 * n:4 * n + 4] += lag
            uba[4 * n:4 * n + 4] += lag
        began = time.perf_counter()
        x, iterations = self.solve(g, lba, uba, self.guess, hessian)
        self.times.append(1000.0 * (time.perf_counter() - began))
        if iterations is not None:
            self.iters.append(int(iterations))
        if x is None:  # keep driving the last good plan, shifted by one step
            self.failures += 1
            x = self.guess
        accel = x[:DIMS]
        end = v + dt * accel
        speed_hit = bool(np.max(np.abs(m @ end)) >= w_max * (1 - ACTIVE))
        accel_hit = bool(np.max(np.abs(m @ accel)) >= alpha * (1 - ACTIVE))
        self.speed_active += speed_hit
        self.accel_active += accel_hit
        self.any_active += speed_hit or accel_hit
        self.guess = np.concatenate([x[DIMS:], np.zeros(DIMS)])
        turn = kinematics.rotation(float(pose[2]))
        self.last_end = np.concatenate([turn @ end[:2], [end[2]]])
        return v + 0.5 * dt * accel, end

    def _position_weights(self, body_rv: np.ndarray) -> np.ndarray | None:
        """The horizon's position weights with lateral_weight added across the reference's
        direction of travel at each step (none where it is at rest), or None without one: a
        lag along the path only delays the body, a lateral error takes it out of a corridor."""
        extra = self.settings.lateral_weight
        if extra <= 0.0:
            return None
        speed = np.linalg.norm(body_rv, axis=1)
        normals = np.column_stack([-body_rv[:, 1], body_rv[:, 0]])
        normals /= np.maximum(speed, 1e-12)[:, None]
        weights = np.diag(self.qp.Qp)
        for k, normal in enumerate(normals):
            if speed[k] > 1e-9:
                weights[DIMS * k:DIMS * k + 2, DIMS * k:DIMS * k + 2] += extra * np.outer(normal,
                                                                                      normal)
        return weights

    def __call__(self, t: float, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray | None:
        """The FeedbackPolicy: wheel speeds for the next dt, from the measured state."""
        twists = self.step(t, np.asarray(pose, dtype=float), np.asarray(velocity, dtype=float))
        return None if twists is None else self.m @ twists[0]

    def stats(self) -> SolveStats:
        return SolveStats(tuple(self.times), tuple(self.iters), self.failures,
                          self.speed_active, self.accel_active, self.any_active)


# The controllers whose motion the MPC can track when named (the service passes the
# controller itself, from its registry).
TRACKABLE = {c.name: c for c in (DirectController(), OptimalController())}
OPEN_WORLD_MARGIN_M = 10.0  # around the path, for a reference planned without a World


@dataclass(frozen=True)
class MpcController:
    """Tracks `reference`'s motion at `speed_fraction` of the limits; see the module docstring.
    `reference` is a Controller, or the name of one in TRACKABLE."""

    settings: MpcSettings = MpcSettings()
    reference: str | Controller = DirectController.name
    speed_fraction: float = DEFAULT_SPEED_FRACTION
    name = "mpc"

    def __post_init__(self) -> None:
        if isinstance(self.reference, str):
            if self.reference not in TRACKABLE:
                raise InvalidParameter(f"mpc.reference must be one of {list(TRACKABLE)}",
                                       "mpc.reference")
            object.__setattr__(self, "reference", TRACKABLE[self.reference])
        low, high = SPEED_FRACTION_RANGE
        if not (isinstance(self.speed_fraction, int | float)
                and low <= self.speed_fraction <= high):
            raise InvalidParameter(f"mpc.speed_fraction must be in [{low}, {high}]",
                                   "mpc.speed_fraction")

    def tracked(self, path: Polyline, robot: Robot, heading: float,
                world: World | None = None, goal: Goal | None = None) -> Reference:
        """The reference controller's motion (with what its solve notes, such as optimal's
        fallback to direct), slowed by speed_fraction."""
        if world is None:
            world = World(*bounding_box(list(path.points), (), OPEN_WORLD_MARGIN_M),
                          heading=heading)
        motion = self.reference.motion(path, robot, world, goal)
        return slowed(motion.schedule, robot, self.speed_fraction, self.reference.name,
                      motion.note)

    def run(self, path: Polyline, robot: Robot, heading: float = 0.0, step_solver=None,
            world: World | None = None, ref: Reference | None = None):
        """(WheelSchedule, SolveStats) from running the loop on the model itself.
        `step_solver(qp)` builds another solver for the same QP (bench/mpc.py times Opti +
        IPOPT this way); default: ConicStep."""
        ref = self.tracked(path, robot, heading, world) if ref is None else ref
        tracker = Tracker(robot, self.settings, ref, step_solver)
        dt = self.settings.dt
        pose = np.array([*path.points[0], heading], dtype=float)
        velocity = np.zeros(3)
        wheels = []
        while (twists := tracker.step(len(wheels) * dt, pose, velocity)) is not None:
            mid, end = twists
            wheels.append(tracker.m @ mid)
            rot = kinematics.rotation(float(pose[2]))
            pose = pose + np.concatenate([rot @ twist_displacement(mid, dt), [dt * mid[2]]])
            velocity = np.concatenate([rot @ end[:2], [end[2]]])
        schedule = WheelSchedule(
            times=dt * np.arange(len(wheels) + 1), speeds=np.array(wheels).reshape(-1, 4),
            start=path.points[0], heading=heading,
        )
        return schedule, tracker.stats()

    def schedule(self, path: Polyline, robot: Robot, heading: float = 0.0) -> WheelSchedule:
        return self.run(path, robot, heading)[0]

    def policy(self, robot: Robot, ref: Reference, **limits) -> Tracker:
        """A fresh closed-loop run of the same loop, for the simulator."""
        return Tracker(robot, self.settings, ref, **limits)

    def motion(self, path: Polyline, robot: Robot, world: World,
               goal: Goal | None = None) -> Motion:
        """The controller protocol: the schedule from the loop on the model, its rollout, the
        solve statistics with the reference and fraction tracked, and the feedback policy."""
        ref = self.tracked(path, robot, world.heading, world, goal)
        schedule, stats = self.run(path, robot, world.heading, world=world, ref=ref)
        feedback = functools.partial(self.policy, robot, ref, **CLOSED_LOOP)
        return Motion(schedule, downsample(rollout(schedule, robot).positions),
                      MpcStats(stats, ref.source, self.speed_fraction, ref.duration,
                               self.settings.horizon, self.settings.dt, ref.note),
                      feedback=feedback)


@dataclass(frozen=True)
class MpcStats:
    """What the MPC did (its solves) and what it tracked, how: never hidden, so two answers
    compare."""

    solves: SolveStats
    reference: str
    speed_fraction: float
    reference_duration_s: float
    horizon: int
    dt_s: float
    reference_solve: SolveNote | None


def tracking_policy(motion: Motion, robot: Robot, settings: MpcSettings = MpcSettings(),
                    **limits) -> Tracker:
    """A feedback policy from a Motion alone (no request, no reference controller): the MPC
    tracking the motion's own schedule at its own pace, as a process that only holds an order
    runs it."""
    ref = slowed(motion.schedule, robot, 1.0, "motion")
    return Tracker(robot, settings, ref, **limits)
