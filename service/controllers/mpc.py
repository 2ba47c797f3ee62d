"""The CasADi MPC tracker in the service: its request section, its loop's cost, its solves.

What `mpc.reference` may name is a capability in the registry (plugins that are `trackable`),
so its enum and default come from there, not from a list here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, create_model

from planners.control.mpc import (
    CLOSED_LOOP,
    DEFAULT_SPEED_FRACTION,
    SETTLE_STEPS,
    SPEED_FRACTION_RANGE,
    MpcController,
    MpcSettings,
    SolveStats,
)
from service.controllers.base import ControllerPlugin, Work, legs_at_rest
from service.controllers.wire import Body, Strict, described

# One MPC step (QP by daqp plus the Python around it): 0.87 ms measured through pipeline.run on
# 190- and 495-step runs. Settling may add up to MpcController's 400 steps (SETTLE_STEPS); it
# took 10-20 on bench/budget.py's calibration set, so a quarter of the cap is counted (a run
# that uses all of it costs 0.36 s more than counted). Validated, it runs again in closed loop
# (counted whatever validation.mode: an upper bound), settling up to 60 steps.
MPC_STEP_S = 1.2e-3
MPC_SETTLE_STEPS = SETTLE_STEPS // 4


class SolveTime(Body):
    median: float = described("ms")
    p95: float = described("ms")


class IterationStats(Body):
    median: float
    max: int


class LimitActiveSteps(Body):
    speed: int = described("steps with a wheel at its speed limit")
    acceleration: int = described("steps with a wheel at its acceleration limit")
    any: int = described("steps with either")


class ReferenceSolve(Body):
    fallback: bool = described("true: optimal fell back, so direct's motion is tracked")
    reason: str | None = described("why it fell back")
    duration_s: float = described("s: the optimal motion's duration before slowing")


@dataclass(frozen=True)
class MpcWork:
    reference: str
    speed_fraction: float


@functools.cache
def _models(references: tuple[str, ...]) -> tuple[type, type]:
    """The request section and the settings answer for these trackable controllers (built once
    per registry content, so the schema has one of each)."""
    first = references[0]
    refs = Literal[references]

    class MpcIn(Strict):
        reference: refs = Field(first, description=(
            "the motion the MPC tracks: direct's (legs rest to rest at the diamond limit) or "
            "optimal's minimum-time motion as the optimal section asks for it (turning with "
            "optimal.heading free; its fallback to direct reported under "
            "metrics.mpc.reference_solve)"))
        speed_fraction: Annotated[float, Field(allow_inf_nan=False, ge=SPEED_FRACTION_RANGE[0],
                                               le=SPEED_FRACTION_RANGE[1], description=(
            "0.5-1: the reference is slowed in time by this, so it runs at this share of the "
            "wheel speed limit and its square of the acceleration limit, the rest left for "
            "feedback; reported in metrics.mpc"))] = DEFAULT_SPEED_FRACTION

    settings = create_model(
        "MpcSettingsOut", __base__=Body, __module__=__name__,
        __doc__="What the MPC tracked and how; never hidden, so two answers compare.",
        reference=(refs, described("the motion tracked")),
        speed_fraction=(float, described("of the wheel limits the reference is slowed to (time "
                                         "scaled: speeds x f, accelerations x f^2)")),
        reference_duration_s=(float, described(
            "s: the tracked reference's duration, slowed by speed_fraction")),
        horizon=(int, described("steps of the prediction horizon")),
        dt_s=(float, described("s: the control period")),
        reference_solve=(ReferenceSolve | None, described(
            "the optimal reference's solve; null for direct")))
    return MpcIn, settings


class MpcPlugin(ControllerPlugin):
    name = MpcController.name
    section = "mpc"
    default = True
    color = "#7570b3"
    export_help = MpcController.name

    def options(self, registry):
        return _models(registry.trackable())[0]

    def build(self, request, robot, registry):
        # The tracked controller as the request configures it (optimal's heading included).
        tracked = registry.get(request.mpc.reference).build(request, robot, registry)
        return MpcController(reference=tracked,
                             speed_fraction=request.mpc.speed_fraction)

    def work_options(self, options, max_wheel_speed, distance):
        return MpcWork(options.reference, options.speed_fraction)

    def least_duration(self, work: Work, own: MpcWork) -> float:
        """The reference slowed in time by the fraction."""
        return legs_at_rest(work, own.speed_fraction, own.speed_fraction ** 2)

    def intervals(self, work: Work, own: MpcWork, duration: float) -> float:
        return duration / MpcSettings().dt + MPC_SETTLE_STEPS

    def compute_s(self, work: Work, own: MpcWork, duration: float, registry) -> float:
        seconds = (duration / MpcSettings().dt + MPC_SETTLE_STEPS) * MPC_STEP_S
        if work.validate:
            seconds += (duration / MpcSettings().dt + CLOSED_LOOP["settle_steps"]) * MPC_STEP_S
        return seconds + registry.get(own.reference).reference_s(work)

    def metrics_fields(self, registry):
        settings = _models(registry.trackable())[1]
        return {
            "solve_time_ms": (SolveTime | None, described("mpc: per QP solve", default=None)),
            "iterations": (IterationStats | None, described(
                "mpc: solver iterations per step; null for solvers that do not count them "
                "(daqp)", default=None)),
            "steps": (int | None, described("mpc: control steps", default=None)),
            "failed_solves": (int | None, described("mpc: steps whose QP failed",
                                                    default=None)),
            "wheel_limit_active_steps": (LimitActiveSteps | None, described(
                "mpc: steps of its model run with a wheel constraint active", default=None)),
            "mpc": (settings | None, described("mpc: what it tracked, at what fraction",
                                               default=None)),
        }

    def metrics(self, motion) -> dict:
        stats = motion.stats
        note = stats.reference_solve
        return solve_metrics(stats.solves) | {
            "mpc": {"reference": stats.reference, "speed_fraction": stats.speed_fraction,
                    "reference_duration_s": stats.reference_duration_s,
                    "horizon": stats.horizon, "dt_s": stats.dt_s,
                    "reference_solve": None if note is None else {
                        "fallback": note.fallback, "reason": note.reason,
                        "duration_s": note.duration_s}},
        }


def solve_metrics(solves: SolveStats) -> dict:
    """The loop's solves as its metrics fields: time per solve, iterations, steps, failures and
    the steps with a wheel at a limit."""
    times = np.array(solves.solve_times_ms) if solves.solve_times_ms else np.zeros(1)
    iterations = None
    if solves.iterations:
        iterations = {"median": float(np.median(solves.iterations)),
                      "max": int(max(solves.iterations))}
    return {
        "solve_time_ms": {"median": float(np.median(times)),
                          "p95": float(np.percentile(times, 95))},
        "iterations": iterations,
        "steps": len(solves.solve_times_ms),
        "failed_solves": solves.failures,
        "wheel_limit_active_steps": {"speed": solves.speed_active,
                                     "acceleration": solves.accel_active,
                                     "any": solves.any_active},
    }
