"""Work is estimated and bounded before and during a request (issue 9, item 1)."""

import time

import numpy as np
import pytest
from pydantic import ValidationError

from planners.errors import MecaplanError
from service.contract.plan_request import PLAN_EXAMPLE, PlanRequest
from service.planning import pipeline
from service.planning.budget import DEFAULT_WORK_BUDGET_S


def request(**change) -> PlanRequest:
    return PlanRequest.model_validate({**PLAN_EXAMPLE, **change})


@pytest.mark.parametrize("section,field,value", [
    ("robot", "wheel_radius", 1e-6), ("robot", "max_wheel_accel", 1e-300),
    ("robot", "half_length", 5e-324), ("decomposition", "wheel_speed", 5e-324),
    ("robot", "wheel_radius", 1e-4), ("robot", "max_wheel_speed", 1e5),
])
def test_unphysical_parameters_are_refused_by_the_schema(section, field, value):
    with pytest.raises(ValidationError) as info:
        request(**{section: {field: value}})
    assert info.value.errors()[0]["loc"][:2] == (section, field)


def far_apart_circles(count: int) -> list[dict]:
    rng = np.random.default_rng(0)
    centres = rng.uniform(2.0, 60.0, size=(count, 2))
    return [{"type": "circle", "center": c.tolist(), "radius": 0.1} for c in centres]


@pytest.mark.parametrize("change,field", [
    ({"robot": {"wheel_radius": 0.01}, "goal": {"x": 20.0, "y": 0.0}}, "robot.wheel_radius"),
    # (the README example at 0.1 rad/s^2 is about 6 s of work since MuJoCo's 4 ms steps:
    # allowed; 30 m at it is not)
    ({"robot": {"max_wheel_accel": 0.1}, "goal": {"x": 30.0, "y": 0.0}, "obstacles": []},
     "robot.max_wheel_accel"),
    ({"goal": {"x": 1e4, "y": 0.0}}, "goal"),
    ({"goal": {"x": 60.0, "y": 60.0}, "obstacles": far_apart_circles(1000),
      "planner": {"algorithm": "rrtstar"}, "validate": False, "controllers": ["direct"]},
     "obstacles"),  # (auto routes 1000 pieces on its grid, well within the budget)
    ({"planner": {"algorithm": "rrtstar", "iterations": 1_000_000}}, "planner.iterations"),
    ({"decomposition": {"segments": 1000, "wheel_speed": 0.1}, "goal": {"x": 3.0, "y": -1.0}},
     "decomposition.wheel_speed"),  # (the README example's 1.6 m at this is 10 s: allowed)
])
def test_too_much_work_is_refused_at_once_naming_the_field(change, field):
    began = time.perf_counter()
    with pytest.raises(MecaplanError) as info:
        pipeline.run(request(**change))
    assert info.value.code == "WORK_TOO_LARGE"
    assert info.value.field == field
    assert time.perf_counter() - began < 2.0


def test_the_budget_is_the_callers():
    small = request()
    pipeline.run(small, DEFAULT_WORK_BUDGET_S)
    with pytest.raises(MecaplanError) as info:
        pipeline.run(small, 0.05)
    assert info.value.code == "WORK_TOO_LARGE"


def warehouse() -> list[dict]:
    """100 m x 50 m, 300 racks of 3 m x 1.2 m in 12 rows, 2.7 m aisles, 0.9 m cross gaps."""
    return [{"type": "rectangle", "min": [2 + col * 3.9, 3 + row * 3.9],
             "max": [5 + col * 3.9, 4.2 + row * 3.9]} for row in range(12) for col in range(25)]


def test_a_warehouse_map_and_a_realistic_path_fit_the_default_budget():
    plan_only = request(obstacles=warehouse(), goal={"x": 99.0, "y": 49.0},
                        bounds={"min": [0, 0], "max": [100, 50]}, validate=False,
                        controllers=["direct"])
    assert pipeline.run(plan_only)["path"]["length"] > 110.0
    full = request(obstacles=warehouse(), goal={"x": 6.0, "y": 2.5},
                   bounds={"min": [0, 0], "max": [100, 50]})
    out = pipeline.run(full)
    assert all(c["validation"] is not None for c in out["controllers"].values())
