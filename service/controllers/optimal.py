"""The minimum-time motion in the service: its request section, its NLP's cost, its solve."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from planners.control.optimal import OptimalController
from service.controllers.base import ControllerPlugin
from service.controllers.wire import Body, Strict, described

# The optimal controller's NLP (planners/control/optimal.py, bench/optimal.py): IPOPT took
# 0.7-1.5 s on 8-leg paths and up to 2.5 s at its 300-iteration cap, so about 0.3 s per leg
# at worst.
OPTIMAL_S_PER_LEG = 0.3


class OptimalIn(Strict):
    heading: Literal["held", "free"] = Field("held", description=(
        "held: the body keeps the start heading; free: it may turn when that is faster (ending "
        "at goal.theta, else the start heading), its clearance then a stated lower bound"))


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


class OptimalPlugin(ControllerPlugin):
    name = OptimalController.name
    section = "optimal"
    trackable = True
    color = "#e7298a"
    export_help = "optimal (held heading)"

    def options(self, registry):
        return OptimalIn

    def build(self, request, robot, registry):
        return OptimalController(request.optimal.heading)

    def reference(self):
        return OptimalController()  # the held heading: what the MPC tracks

    def reference_s(self, work) -> float:
        return OPTIMAL_S_PER_LEG * work.legs  # never slower than direct: the same bound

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
