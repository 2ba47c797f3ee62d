"""Work is estimated and bounded before and during a request (issue 9, item 1)."""

from dataclasses import replace

import httpx
import numpy as np
import pytest
from pydantic import ValidationError

from planners.errors import MecaplanError
from service.contract.plan_request import PLAN_EXAMPLE, PlanRequest
from service.fleet.settings import FleetSettings
from service.planning import budget, pipeline
from service.planning.budget import DEFAULT_WORK_BUDGET_S
from service.planning.convert import build_robot, build_world
from tests.support.server import serve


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
    # max_step_m, not the "auto" segments it forces, drives it (the field named was
    # decomposition.segments, which the request left at auto: outsider probe)
    ({"decomposition": {"max_step_m": 0.01}, "goal": {"x": 40.0, "y": 12.0}, "obstacles": [],
      "controllers": ["decomposition"]}, "decomposition.max_step_m"),
])
def test_too_much_work_is_refused_at_once_naming_the_field(change, field):
    """At once: before any planning starts, which the refusal states (how long the refusal
    takes is bench/budget.py's to measure: this asserted under 2 s of wall time, which the
    1000-circle World's build alone passed on a slow, busy machine)."""
    with pytest.raises(MecaplanError) as info:
        pipeline.run(request(**change))
    assert info.value.code == "WORK_TOO_LARGE"
    assert info.value.field == field
    assert "(before planning)" in info.value.detail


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


def comb(x0: float, y0: float, teeth: int = 249, down: bool = True) -> dict:
    """A 4 m comb of `teeth` 0.3 m teeth, 4 * teeth + 4 vertices (bench/budget.py's)."""
    pitch, s = 4.0 / teeth, -1.0 if down else 1.0
    points = [(x0, y0 - 0.1 * s)]
    for i in range(teeth):
        a = x0 + i * pitch
        points += [(a, y0 + 0.3 * s), (a + pitch / 2, y0 + 0.3 * s), (a + pitch / 2, y0),
                   (a + pitch, y0)]
    points[-1] = (x0 + 4.0, y0 + 0.3 * s)
    points.append((x0 + 4.0, y0 - 0.1 * s))
    return {"type": "polygon", "points": [list(p) for p in (points if down else points[::-1])]}


def comb_corridor(count: int, teeth: int = 249) -> dict:
    """Combs in pairs on both sides of a clear corridor along y = 0, teeth towards it."""
    return {"start": {"x": -0.8, "y": 0.0}, "goal": {"x": (count + 1) // 2 * 4.2 + 0.6, "y": 0.0},
            "obstacles": [comb(k // 2 * 4.2, 0.95 if k % 2 == 0 else -0.95, teeth, k % 2 == 0)
                          for k in range(count)]}


def estimate(body: dict) -> tuple[float, object]:
    """The estimate the pipeline checks on the World before planning, and its Work."""
    req = PlanRequest.model_validate(body)
    robot = build_robot(req)
    work = pipeline.work_of(req, robot, build_world(req, robot))
    return budget.total_s(work), work


def test_the_estimate_grows_with_the_pieces_and_vertices_the_simulation_holds():
    # More teeth near the path: more pieces in MuJoCo's neighbourhood, a larger estimate.
    few, few_work = estimate(comb_corridor(1, teeth=40))
    many, many_work = estimate(comb_corridor(1, teeth=200))
    assert many_work.near_pieces > few_work.near_pieces > 64
    assert many_work.near_vertices > few_work.near_vertices
    assert many > few
    # The same comb beyond the neighbourhood (sim/neighbourhood.py: more than 2 m from the
    # path in a world of over 64 pieces) is not simulated: it costs less than beside the path.
    near_body = comb_corridor(1, teeth=200)
    far_body = near_body | {"obstacles": [comb(0.0, 6.0, teeth=200)]}
    far, far_work = estimate(far_body)
    assert far_work.pieces == many_work.pieces and far_work.near_pieces == 0
    assert far < many
    # Without validation the simulated pieces cost nothing.
    bare, _ = estimate(near_body | {"validate": False})
    assert bare < many
    # Planning round pieces costs more when the straight line is blocked (tightening).
    assert budget.planning_s(replace(many_work, search=True)) > budget.planning_s(many_work)


def test_the_schedules_cost_more_with_more_simulated_pieces():
    _, work = estimate(comb_corridor(1))
    assert budget.simulation_s(replace(work, near_pieces=2000), 5.0)[0] > budget.simulation_s(
        replace(work, near_pieces=1000), 5.0)[0] > budget.simulation_s(
        replace(work, near_pieces=0), 5.0)[0]
    assert budget.compile_s(replace(work, near_vertices=4 * work.near_vertices)) > \
        budget.compile_s(work)


@pytest.mark.parametrize("count", [10, 20])
def test_a_comb_request_is_refused_before_planning_naming_the_obstacles(count):
    # Issue 20: ten combs of 1000 vertices (133 kB) were served after 50.8 s; twelve ran into
    # the deadline. The estimate from the request alone sees them, before the World is built.
    req = PlanRequest.model_validate(comb_corridor(count))
    early = pipeline.work_of(req, build_robot(req))
    assert early.near_pieces >= count * 990
    with pytest.raises(MecaplanError) as info:
        pipeline.run(req)
    assert info.value.code == "WORK_TOO_LARGE"
    assert info.value.field == "obstacles"
    assert "before planning" in str(info.value)


def test_a_comb_corridor_planned_only_is_served():
    # The same combs cost little without the simulation: the straight line is clear.
    out = pipeline.run(PlanRequest.model_validate(
        comb_corridor(10) | {"validate": False, "controllers": ["direct"]}))
    assert out["path"]["planner"] == "straight"


def test_the_readme_example_is_within_the_budget():
    seconds, work = estimate(PLAN_EXAMPLE)
    assert seconds <= DEFAULT_WORK_BUDGET_S / 5
    assert work.near_pieces == work.pieces == 1
    assert all(c["validation"]["passed"] for c in pipeline.run(request())["controllers"].values())


def test_the_estimate_before_the_world_counts_what_the_world_will_hold():
    # Read off the request (convex polygons one piece, others their triangles), it equals the
    # World's own count where no obstacles merge.
    body = comb_corridor(2) | {"obstacles": [*comb_corridor(2)["obstacles"],
                                             {"type": "circle", "center": [3.0, 5.0],
                                              "radius": 0.2},
                                             {"type": "polygon",
                                              "points": [[0, 4], [1, 4], [1, 5], [0, 5]]}]}
    req = PlanRequest.model_validate(body)
    robot = build_robot(req)
    early, late = pipeline.work_of(req, robot), pipeline.work_of(req, robot,
                                                                 build_world(req, robot))
    assert early.pieces == late.pieces
    assert early.near_pieces >= late.near_pieces


def test_an_export_over_the_budget_is_refused_naming_the_controller(tmp_path):
    """An order of a long staircase is estimated before any corridor is measured (its nodes,
    as kept, its tracks' bands and the pieces they reach) and refused when that passes the
    worker's budget; the same plan's order for a controller with few nodes is served. The
    plan is made by a service with the default budget and read from the same store by one
    whose budget the order passes (the order costs less than planning it)."""
    body = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 1.6},
            "obstacles": [{"type": "circle", "center": [2.0, 0.8], "radius": 0.1}],
            "decomposition": {"segments": 1000}, "controllers": ["decomposition", "direct"],
            "validate": False}
    store = FleetSettings(data_dir=str(tmp_path))
    with serve(workers=1, fleet_settings=store) as (url, _):
        plan = httpx.post(f"{url}/v1/plans", json=body, timeout=120)
        assert plan.status_code == 200, plan.text
    with serve(workers=1, work_budget_s=0.3, fleet_settings=store) as (url, _):
        order = f"{url}/v1/plans/{plan.json()['id']}/vda5050/order"
        refused = httpx.get(order, params={"controller": "decomposition"}, timeout=120)
        assert refused.status_code == 422, refused.text
        problem = refused.json()
        assert problem["code"] == "WORK_TOO_LARGE"
        assert [e["field"] for e in problem["errors"]] == ["controller"]
        assert httpx.get(order, params={"controller": "direct"}, timeout=120).status_code == 200
