"""Run a controller's feedback policy on the simulated chassis and judge it as open loop is.

Every period of the policy the chassis pose (position and yaw) and velocity are read from
MuJoCo and handed to the policy (planners/schedule.FeedbackPolicy); the wheel speeds it answers
become the wheel commands, through the same drive calibration, until it says it is done. The
commands actually sent come back as a WheelSchedule beside the judged run; the planned schedule
is the policy's run on its own model and gives the heading the run is judged against.
"""

from __future__ import annotations

import numpy as np

from planners.kinematics import Robot
from planners.polyline import Polyline
from planners.schedule import FeedbackPolicy, WheelSchedule
from planners.world import World
from sim.calibration import Calibration
from sim.disturbance import NONE, Disturbance
from sim.model import TIMESTEP
from sim.validate import Run, SimResult


def _policy_plan(run: Run, policy: FeedbackPolicy, applied: list):
    """(physics steps, wheels) per period, each from the state measured at its start."""
    steps = max(1, int(round(policy.period_s / TIMESTEP)))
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
    period = max(1, int(round(policy.period_s / TIMESTEP))) * TIMESTEP
    sent = WheelSchedule(times=period * np.arange(len(applied) + 1),
                         speeds=np.array(applied).reshape(-1, 4), start=planned.start,
                         heading=planned.heading)
    return run.result(planned, path, "closed_loop", sent)
