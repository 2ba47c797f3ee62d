"""The seam a controller plugs into the service by, as a Nav2 controller plugs into Nav2.

A plugin owns everything the service knows of one controller: its request section (a pydantic
model under its `section` key), how it is built from the request, its work estimate, the
points its exports pass, and the fields it adds to the metrics. service/controllers/registry.py
lists the plugins; every other part of the service asks the registry and never names a
controller. The domain controller itself (planners/control/) knows nothing of the service.

`Work` is what a work estimate sees of a request (service/planning/budget.py sums it): the
task, the robot, and each controller's own resolved options (`own`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from planners.robot.motion_profile import RAMP_STEP_S, rest_to_rest_time

if TYPE_CHECKING:
    from pydantic import BaseModel

    from planners.control.base import Controller, Motion
    from planners.robot.body import Robot


class Registry(Protocol):
    """What a plugin may ask of the registry (service/controllers/registry.py) about the
    others: a plugin by name, and which ones another controller may track."""

    def get(self, name: str) -> ControllerPlugin: ...

    def trackable(self) -> tuple[str, ...]: ...


@dataclass(frozen=True)
class Work:
    """What the estimate depends on; one value per request field that can drive it."""

    distance: float  # straight line before planning, the path's length after
    legs: int
    pieces: int  # convex obstacle pieces (before the World exists: vertices as an upper bound)
    vertices: int
    algorithm: str
    iterations: int | None
    wheel_radius: float
    max_wheel_speed: float
    max_wheel_accel: float
    controllers: tuple[str, ...]
    validate: bool
    own: tuple[tuple[str, Any], ...] = ()  # (controller, its plugin's resolved options)
    planned: bool = False  # planning is done: its cost is spent, not estimated
    obstacles_field: str = "obstacles"  # where the pieces come from: "map" when it names one
    # What MuJoCo will hold (sim/neighbourhood.py): every piece of a world of up to 64, else
    # those near the straight line (before planning) or the path (after); None: `pieces`.
    near_pieces: int | None = None
    near_vertices: int = 0  # their polygon vertices (a circle counts 1)
    # Planning searches: not when auto takes the clear straight line, and not counted before the
    # World exists (that check weighs building it and the schedules; the next one, the search).
    search: bool = True
    # auto on a stored map (service/planning/pipeline.py map_graph): None the grid route (or no
    # map), 0 the worker keeps the map's planning graph, else the configuration-space pieces
    # this request builds it over.
    map_graph: int | None = None
    # The cells of auto's grid route (planners/paths/grid_route.py) over the World's bounds: 0
    # where auto takes the tangent graph, or before the World exists.
    grid_cells: int = 0

    def of(self, controller: str) -> Any:
        """The controller's own options, as its plugin resolved them (None: it has none)."""
        return dict(self.own).get(controller)


def legs_at_rest(work: Work, speed_scale: float = 1.0, accel_scale: float = 1.0) -> float:
    """A lower bound on following the path leg by leg from rest to rest, fastest direction on
    every leg (at the wheel cap, scaled)."""
    leg = work.distance / max(work.legs, 1)
    speed = work.wheel_radius * work.max_wheel_speed * speed_scale
    accel = work.wheel_radius * work.max_wheel_accel * accel_scale
    return work.legs * rest_to_rest_time(leg, speed, accel)


class ControllerPlugin:
    """One controller in the service. Subclasses set the class attributes and override what
    differs; the defaults describe a controller with no options that drives the legs."""

    name: ClassVar[str]
    section: ClassVar[str | None] = None  # the request's key for its options
    default: ClassVar[bool] = False  # among the controllers a request runs by default
    trackable: ClassVar[bool] = False  # another controller (the MPC) may track its motion
    nodes_are_waypoints: ClassVar[bool] = False  # exports pass its waypoints, not the path's
    study_reference: ClassVar[bool] = False  # the study compares every other controller with it
    color: ClassVar[str] = "#555555"  # the viewer's colour of its motion
    corners: ClassVar[str | None] = None  # the viewer draws its waypoints, dashed, by this name
    export_help: ClassVar[str]  # how the export's `controller` parameter describes it
    request_fields: ClassVar[dict[str, str]] = {}  # domain parameter -> request field
    budget_fields: ClassVar[dict[str, str]] = {}  # attribute of its Work options -> request field

    def options(self, registry: Registry) -> type[BaseModel] | None:
        """The pydantic model of its request section (None: it has none)."""
        return None

    def turning_sections(self) -> dict | None:
        """The request sections that make its motion end at goal.theta (None: its motion
        holds the start heading)."""
        return None

    def cross_field_errors(self, request: Any) -> list[dict]:
        """Limits that tie its options to other request fields."""
        return []

    def build(self, request: Any, robot: Robot, registry: Registry) -> Controller:
        """The domain controller for this request."""
        raise NotImplementedError

    def work_options(self, options: Any, max_wheel_speed: float, distance: float) -> Any:
        """Its options as the estimate needs them, resolved against the robot and the distance
        (the request's, and the defaults' for comparison)."""
        return None

    def least_duration(self, work: Work, own: Any) -> float:
        """A lower bound on its schedule's duration."""
        return legs_at_rest(work)

    def intervals(self, work: Work, own: Any, duration: float) -> float:
        """Schedule intervals: ramps cut into RAMP_STEP_S pieces, a few per move."""
        return duration / RAMP_STEP_S + 3 * work.legs

    def compute_s(self, work: Work, own: Any, duration: float, registry: Registry) -> float:
        """Worker seconds beyond building and measuring its intervals (solves, loops)."""
        return 0.0

    def reference_s(self, work: Work) -> float:
        """Worker seconds of its motion when another controller tracks it."""
        return 0.0

    def metrics_fields(self, registry: Registry) -> dict[str, tuple[Any, Any]]:
        """The fields it adds to the answer's Metrics: name -> (annotation, pydantic Field)."""
        return {}

    def metrics(self, motion: Motion) -> dict:
        """Its own statistics (motion.stats) rendered as those fields."""
        return {}

    def legs(self, motion: Motion) -> list[dict] | None:
        """The answer's legs when its motion defines them (the staircase's), else None."""
        return None
