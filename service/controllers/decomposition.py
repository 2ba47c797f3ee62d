"""The paper's triangle decomposition in the service: its request section, work and legs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import Field

from planners import paper
from planners.control.decomposition import (
    DecompositionController,
    Staircase,
    beta_deg,
    least_steps,
    step_of,
)
from planners.robot.motion_profile import RAMP_STEP_S, rest_to_rest_time
from service.controllers.base import ControllerPlugin, Work
from service.controllers.wire import COORDINATE_LIMIT_M, Strict

TABLE3_WHEEL_SPEED = 10.0  # rad/s, as in planners.paper.table3


class DecompositionIn(Strict):
    segments: Annotated[int, Field(ge=1, le=1000)] | Literal["auto"] = Field("auto", description=(
        "the paper's n on every leg, each step x first as in the paper (it may break the "
        "clearance: metrics.keeps_clearance says), or \"auto\": per leg the fewest steps, each "
        "x or y first, that keep the clearance exactly (422 STAIRCASE_BLOCKED naming the leg "
        "when none within the work budget does)"))
    max_step_m: Annotated[float | None, Field(allow_inf_nan=False, ge=0.01, le=COORDINATE_LIMIT_M,
                                              description=(
        "m, 0.01-1e4: the paper's other entry, a step length: caps each step, "
        "n >= ceil(d / max_step_m)"))] = None
    wheel_speed: Annotated[float | None, Field(allow_inf_nan=False, ge=0.1, le=200.0, description=(
        "rad/s, 0.1-200 and at most robot.max_wheel_speed: the staircase's one wheel speed; "
        "default robot.max_wheel_speed, the cap every controller runs at, so durations compare "
        "fairly"))] = None
    ramped: bool = Field(True, description="rest-to-rest moves within max_wheel_accel; false: "
                                           "the paper's instant speed switches")


@dataclass(frozen=True)
class DecompositionWork:
    """The staircase's options as its work estimate needs them."""

    wheel_speed: float  # the one wheel speed, resolved against the robot
    segments: int | None  # n when fixed; None: "auto"
    ramped: bool
    max_step_m: float | None = None  # what "auto"'s least n follows (None: 1 a leg)

    def steps(self, distance: float) -> int:
        """n when fixed, else the least "auto" can choose over `distance` (max_step_m, not
        segments, is then what drives it: the budget names the field that does)."""
        return self.segments if self.segments is not None else least_steps(distance,
                                                                            self.max_step_m)


def leg_payload(stair: Staircase) -> dict:
    """A leg as the response gives it: the v1 fields (start, end, length, beta_deg and the step
    a, b, c in world axes; segments, now this leg's n), the move order of each step, and beta,
    b and c in the robot frame the staircase runs in."""
    world_step = step_of(stair.end - stair.start, stair.parameters.n)
    return {"start": stair.start.tolist(), "end": stair.end.tolist(),
            "length": stair.parameters.d, "beta_deg": beta_deg(stair.end - stair.start),
            "segments": stair.parameters.n,
            "a": world_step.a, "b": world_step.b, "c": world_step.c,
            "move_orders": list(stair.orders),
            "robot_frame": {"beta_deg": stair.parameters.beta_deg, "b": stair.step.b,
                            "c": stair.step.c}}


class DecompositionPlugin(ControllerPlugin):
    name = DecompositionController.name
    section = "decomposition"
    default = True
    nodes_are_waypoints = True  # the staircase corners: the paper's method node by node
    study_reference = True  # the paper's controller, compared with every other
    color = "#d95f02"
    corners = "staircase"
    export_help = "decomposition (the staircase corners)"
    request_fields = {"n": "decomposition.segments", "max_step_m": "decomposition.max_step_m",
                      "s": "decomposition.wheel_speed"}
    budget_fields = {"wheel_speed": "decomposition.wheel_speed",
                     "segments": "decomposition.segments",
                     "max_step_m": "decomposition.max_step_m"}

    def options(self, registry):
        return DecompositionIn

    def cross_field_errors(self, request) -> list[dict]:
        spec = request.decomposition
        if (spec.wheel_speed or 0.0) > request.robot.max_wheel_speed:
            return [{"field": "decomposition.wheel_speed",
                     "message": f"{spec.wheel_speed} exceeds robot.max_wheel_speed "
                                f"{request.robot.max_wheel_speed}"}]
        return []

    def build(self, request, robot, registry):
        spec = request.decomposition
        return DecompositionController(spec.segments, spec.wheel_speed or robot.max_wheel_speed,
                                       spec.ramped, spec.max_step_m)

    def work_options(self, options, max_wheel_speed, distance):
        """With segments "auto" the staircase's n is not known before planning: 1 (or what
        max_step_m forces) is its least; the check after the schedule uses the real duration."""
        return DecompositionWork(options.wheel_speed or max_wheel_speed,
                                 None if options.segments == "auto" else options.segments,
                                 options.ramped, options.max_step_m)

    def least_duration(self, work: Work, own: DecompositionWork) -> float:
        """2n moves per leg whose lengths sum to >= the leg, each rest to rest when ramped."""
        segments = own.steps(work.distance)
        step = work.distance / max(work.legs, 1) / segments
        speed = work.wheel_radius * own.wheel_speed
        if not own.ramped:
            return work.distance / speed
        accel = work.wheel_radius * work.max_wheel_accel
        return work.legs * segments * rest_to_rest_time(step, speed, accel)

    def intervals(self, work: Work, own: DecompositionWork, duration: float) -> float:
        return duration / RAMP_STEP_S + 3 * (2 * own.steps(work.distance) * work.legs)

    def legs(self, motion) -> list[dict]:
        return [leg_payload(stair) for stair in motion.legs]


def table3_options() -> dict:
    """The request part that runs the staircase as the paper's Table 3 does: its n and wheel
    speed (planners/paper.py), for the viewer's and the study's Table 3 requests."""
    return {DecompositionPlugin.section: {"segments": paper.TABLE3_SEGMENTS,
                                          "wheel_speed": TABLE3_WHEEL_SPEED}}
