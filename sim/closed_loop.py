"""Run a controller's feedback policy on the simulated chassis and judge it as open loop is.

Every period of the policy the chassis pose (position and yaw) and velocity are read from
MuJoCo and handed to the policy (planners/schedule.FeedbackPolicy); the wheel speeds it answers
become the wheel commands, through the same drive calibration, until it says it is done. The
commands actually sent come back as a WheelSchedule beside the judged run; the planned schedule
is the policy's run on its own model and gives the heading the run is judged against.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from planners.control.base import FeedbackPolicy, Motion, WheelSchedule
from planners.errors import InvalidParameter
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot.body import Robot
from sim import neighbourhood
from sim.calibration import Calibration
from sim.disturbance import NONE, Disturbance, from_spec
from sim.model import TIMESTEP
from sim.validate import Failure, Run, SimResult, validate


def _period_steps(policy: FeedbackPolicy) -> int:
    """Physics steps per control period (at least one)."""
    return max(1, int(round(policy.period_s / TIMESTEP)))


def _policy_plan(run: Run, policy: FeedbackPolicy, applied: list):
    """(physics steps, wheels) per period, each from the state measured at its start."""
    steps = _period_steps(policy)
    period = steps * TIMESTEP
    while (wheels := policy(len(applied) * period, *run.chassis_state())) is not None:
        wheels = np.asarray(wheels, dtype=float)
        applied.append(wheels)
        yield steps, wheels


def closed_loop(policy: FeedbackPolicy, planned: WheelSchedule, world: World, robot: Robot,
                path: Polyline, drive: Calibration | None = None,
                disturbance: Disturbance = NONE) -> SimResult:
    """Drive `policy` from `planned`'s start pose; the result holds the commands applied."""
    run = Run(planned, world, robot, drive=drive, disturbance=disturbance)
    applied: list[np.ndarray] = []
    run.drive_plan(_policy_plan(run, policy, applied))
    sent = WheelSchedule(times=_period_steps(policy) * TIMESTEP * np.arange(len(applied) + 1),
                         speeds=np.array(applied).reshape(-1, 4), start=planned.start,
                         heading=planned.heading)
    return run.result(planned, path, "closed_loop", sent)


def validate_motion(motion: Motion, world: World, robot: Robot, path: Polyline,
                    mode: str | None = None, disturbance: dict | None = None) -> SimResult:
    """Validate a controller's motion: closed loop when it has a feedback policy (or `mode`
    says so), else its schedule replayed; `disturbance` as sim/disturbance.from_spec reads it.
    Closed loop for a motion without feedback is refused, naming validation.mode."""
    mode = mode or ("open_loop" if motion.feedback is None else "closed_loop")
    disturbed = from_spec(disturbance)
    if mode == "closed_loop" and motion.feedback is None:
        raise InvalidParameter("validation.mode closed_loop needs a controller with a feedback "
                               "policy (mpc); the others can only be replayed open loop",
                               "validation.mode")
    simulated = neighbourhood.near(world, path.points)
    if mode == "open_loop":
        result = validate(motion.schedule, simulated, robot, path, disturbance=disturbed)
    else:
        result = closed_loop(motion.feedback(), motion.schedule, simulated, robot, path,
                             disturbance=disturbed)
    if simulated is world or result.max_deviation_m <= neighbourhood.NEAR_M:
        return result
    strayed = Failure("neighbourhood", result.max_deviation_m, neighbourhood.NEAR_M, "m",
                      f"strayed {result.max_deviation_m:.2f} m from the path, beyond the "
                      f"{neighbourhood.NEAR_M} m whose obstacles were simulated")
    return replace(result, passed=False, reason=result.reason or strayed.text,
                   failures=(*result.failures, strayed))
