"""The minimum-time motion in the service: its request section, its NLP's cost, its solve."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from pydantic import Field

from planners.control.optimal import OptimalController
from service.controllers.base import ControllerPlugin, Work, legs_at_rest
from service.controllers.wire import Body, Strict, described

# The optimal controller's held NLP (planners/control/optimal.py, bench/optimal.py): posed on
# velocity changes, fatrop's solves fit 0.023-0.040 s of CPU per leg at the median and at most
# 0.072-0.083 (builds included; suite seeds 100-212, bearings 1003-1019, aisles 2000-2011,
# session 37), so 0.15 s per leg, with room for a slower machine. (Posed on accelerations,
# IPOPT had taken 0.7-1.5 s on 8-leg paths and 0.3 s per leg was the estimate.)
OPTIMAL_S_PER_LEG = 0.15
# Turning, the held solve and then the turning NLP, whose intervals grow with the motion's
# duration (one per FREE_INTERVAL_S of direct's time per leg, at least two a leg):
# bench/optimal.py's budget fit (CPU time of the held run and of the free run, builds
# included, idle) gave 0.05-0.08 s per second of legs_at_rest for the turning part, at most
# 0.07-0.19, on suite seeds 100-212 and 301-329, random bearings 1003-1041 and 1101-1142 and
# aisle worlds 2000-2019 and 2100-2119 (session 38); at 0.25 the free run took at most 0.58 of
# the estimate, with room for a slower machine. (Session 37, at least four intervals
# a leg: 0.11-0.15, at most 0.25-0.47, on a busy machine; the estimate was 0.4.)
TURNING_S_PER_S = 0.25


@dataclass(frozen=True)
class OptimalWork:
    heading: str


class OptimalIn(Strict):
    heading: Literal["held", "free"] = Field("held", description=(
        "held: the body keeps the start heading; free: it may turn when that is faster (the "
        "locally fastest motion around the path planned for the held heading, the real body "
        "keeping the clearance at every instant, its metrics.min_clearance_m a certified lower "
        "bound within 1 mm of the truth), else the held optimum, flagged in "
        "metrics.optimal.heading_reason"))
    final_heading: Literal["goal", "free"] = Field("goal", description=(
        "with heading free: goal ends at goal.theta (absent: the start heading); free ends at "
        "whatever heading is fastest (ties toward the start heading), reported in "
        "metrics.optimal.final_heading_rad; needs heading free and no goal.theta"))


class OptimalStats(Body):
    """What the optimal controller's solve did, and whether direct's motion is returned."""

    solver: str = described("the solver whose answer this is (or the last one tried)")
    heading: Literal["held", "free"] = described("what made the returned motion")
    intervals: int = described("time intervals of the discretisation")
    regions: int = described("convex regions of the corridor")
    iterations: int | None
    solve_time_ms: float = described("ms")
    build_time_ms: float = described("ms; 0 when the solver came from the cache")
    status: str = described("the solver's return status")
    fallback: bool = described("true: the returned motion is direct's (see reason)")
    reason: str | None = described("why it fell back")
    duration_s: float = described("s: of the returned motion")
    direct_duration_s: float = described("s: direct's, for comparison")
    min_clearance_m: float | None = described("m: of the returned motion (a lower bound when it "
                                       "turns); null without obstacles")
    # Added after v1 (issue 22): optional, so that a plan stored before still answers as its
    # schema says (they are always given now).
    final_heading: Literal["goal", "free"] | None = described(
        "the final heading asked for", default=None)
    final_heading_rad: float | None = described("rad: where the returned motion ends",
                                                default=None)
    heading_reason: str | None = described(
        "heading free but the held optimum returned: why (the turning solve failed, or was "
        "not faster); heading held while goal.theta names another heading: that goal.theta "
        "is for free-heading motion; null otherwise", default=None)
    warm_start: str | None = described(
        "what the returned motion was solved from: direct (held), held or legs (turning: the "
        "held optimum with the heading held, or lined up with each leg)", default=None)


class OptimalPlugin(ControllerPlugin):
    name = OptimalController.name
    section = "optimal"
    trackable = True
    color = "#e7298a"
    export_help = "optimal (held heading)"

    def options(self, registry):
        return OptimalIn

    def cross_field_errors(self, request) -> list[dict]:
        spec = request.optimal
        if spec.final_heading == "free" and spec.heading != "free":
            return [{"field": "optimal.final_heading",
                     "message": "final_heading free needs optimal.heading free"}]
        if spec.final_heading == "free" and request.goal.theta is not None:
            return [{"field": "optimal.final_heading",
                     "message": "final_heading free leaves the heading open: goal.theta is "
                                "given"}]
        return []

    def build(self, request, robot, registry):
        return OptimalController(request.optimal.heading,
                                 final_heading=request.optimal.final_heading)

    budget_fields = {"heading": "optimal.heading"}

    def turning_sections(self) -> dict:
        return {self.section: {"heading": "free"}}

    def work_options(self, options, max_wheel_speed, distance):
        return OptimalWork(options.heading)

    def reference_s(self, work: Work) -> float:
        """The held solve per leg; turning, the turning NLP per second of the least duration
        (never slower than direct: direct's bound)."""
        seconds = OPTIMAL_S_PER_LEG * work.legs
        own = work.of(self.name)
        if own is not None and own.heading == "free":
            seconds += TURNING_S_PER_S * legs_at_rest(work)
        return seconds

    def compute_s(self, work, own, duration, registry) -> float:
        return self.reference_s(work)

    def metrics_fields(self, registry):
        return {"optimal": (OptimalStats | None,
                            described("optimal: the solve", default=None))}

    def metrics(self, motion) -> dict:
        """As JSON: an unbounded clearance (no obstacles) is null, as in the metrics."""
        stats = motion.stats
        values = {name: getattr(stats, name) for name in stats.__dataclass_fields__}
        return {"optimal": {name: None if isinstance(value, float) and not math.isfinite(value)
                            else value for name, value in values.items()}}
