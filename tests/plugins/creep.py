"""A trivial fifth controller, registered by naming this module in MECAPLAN_PLUGINS.

`creep` drives each leg as `direct` does, at a share of the wheel limits: the least a
controller can be. Nothing outside this file names it; the registry tests
(tests/test_registry.py) find it in every part of the service.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Annotated

from pydantic import Field

from planners.control.base import Goal, Motion
from planners.control.direct import DirectController
from service.controllers.base import ControllerPlugin, legs_at_rest
from service.controllers.registry import REGISTRY
from service.controllers.wire import Body, Strict, described

NAME = "creep"


@dataclass(frozen=True)
class CreepController:
    """Inverse kinematics along each leg at `share` of the wheel speed and acceleration."""

    share: float
    name = NAME

    def motion(self, path, robot, world, goal: Goal | None = None) -> Motion:
        slow = replace(robot, max_wheel_speed=robot.max_wheel_speed * self.share,
                       max_wheel_accel=robot.max_wheel_accel * self.share)
        return Motion(DirectController().schedule(path, slow, world.heading), path.points,
                      stats=self.share)


class CreepIn(Strict):
    share: Annotated[float, Field(ge=0.05, le=1.0, description="of the wheel limits")] = 0.5


class CreepStats(Body):
    share: float = described("of the wheel limits it drove at")


@dataclass(frozen=True)
class CreepWork:
    share: float


class CreepPlugin(ControllerPlugin):
    name = NAME
    section = NAME
    color = "#123456"
    export_help = NAME
    budget_fields = {"share": f"{NAME}.share"}

    def options(self, registry):
        return CreepIn

    def build(self, request, robot, registry):
        return CreepController(getattr(request, NAME).share)

    def work_options(self, options, max_wheel_speed, distance):
        return CreepWork(options.share)

    def least_duration(self, work, own):
        return legs_at_rest(work, own.share, own.share)

    def metrics_fields(self, registry):
        return {NAME: (CreepStats | None, described("creep: its share", default=None))}

    def metrics(self, motion):
        return {NAME: {"share": motion.stats}}


REGISTRY.register(CreepPlugin())
