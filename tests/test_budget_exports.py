"""An order's estimate follows its corridors' work (issue 20, item 2): the band pieces of its
edges' tracks and the obstacle pieces its corridor tests reach, on the real planner and the
real corridor bands (service/formats/vda5050.py Bands)."""

from __future__ import annotations

import math

import numpy as np

from service.contract.plan_request import PlanRequest
from service.formats import vda5050
from service.planning import budget, exports, pipeline
from service.planning.convert import build_robot, build_world

BOUNDS = {"min": [-6.0, -6.0], "max": [10.0, 8.0]}
BASE = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 1.6}, "bounds": BOUNDS,
        "obstacles": [{"type": "circle", "center": [2.0, 0.8], "radius": 0.1}],
        "decomposition": {"segments": 30}, "controllers": ["decomposition"], "validate": False}


def beside(count: int) -> list[dict]:
    """`count` small circles at least 2 m off the straight line, within the bounds."""
    rng, out = np.random.default_rng(3), []
    while len(out) < count:
        x, y = rng.uniform([-5.5, -5.5], [9.5, 7.5])
        if abs(1.6 * x - 4.0 * y) / math.hypot(1.6, 4.0) > 2.0:
            out.append({"type": "circle", "center": [float(x), float(y)], "radius": 0.05})
    return out


def _bands(plan: dict, robot, world) -> tuple:
    """The decomposition order's bands and edge ends, as exports.order_s reads them."""
    route = exports.order_route(plan, "decomposition", robot, world)
    return route.bands, route.motion.points[route.kept[1:]]


def _order_s(plan: dict, request: PlanRequest) -> float:
    robot = build_robot(request)
    world = build_world(request, robot)
    return exports.order_s(exports.order_route(plan, "decomposition", robot, world), request,
                           world)


def test_the_corridor_tests_reach_more_pieces_among_more_obstacles():
    request = PlanRequest.model_validate(BASE)
    plan = pipeline.run(request)
    crowded = PlanRequest.model_validate(BASE | {"obstacles": BASE["obstacles"] + beside(200)})
    robot = build_robot(request)
    bands, ends = _bands(plan, robot, build_world(request, robot))
    few = budget.corridor_reach(build_world(request, robot), bands, ends)
    many = budget.corridor_reach(build_world(crowded, robot), bands, ends)
    assert 0.0 < few < many
    empty = PlanRequest.model_validate(BASE | {"obstacles": []})
    assert budget.corridor_reach(build_world(empty, robot), bands, ends) == 0.0
    assert _order_s(plan, request) < _order_s(plan, crowded)


def test_an_order_is_estimated_above_the_path_of_the_same_plan():
    """The order measures corridors; the nav_msgs path of the same nodes only writes poses."""
    request = PlanRequest.model_validate(BASE)
    plan = pipeline.run(request)
    order = _order_s(plan, request)
    poses = exports.poses_of(plan, "decomposition", "path")
    assert order > budget.export_s("path", poses)


def test_a_turning_edge_is_estimated_against_the_pieces_of_its_swept_body():
    """A turning edge's corridor is tested against the body swept over its headings: as many
    configuration-space pieces per obstacle piece as the sweep has steps, counted so."""
    request = PlanRequest.model_validate(BASE)
    plan = pipeline.run(request)
    robot = build_robot(request)
    world = build_world(request, robot)
    steps = vda5050.sweep_steps(world, 0.0, vda5050.MAX_EDGE_TURN_RAD)
    assert steps > 1
    assert len(vda5050.swept_world(world, 0.0, vda5050.MAX_EDGE_TURN_RAD).radii) \
        == steps * len(world.radii)
    bands, ends = _bands(plan, robot, world)
    held = budget.corridor_reach(world, bands, ends)
    turning = np.ones(len(ends))
    turning[0] = steps
    assert held < budget.corridor_reach(world, bands, ends, turning) \
        < budget.corridor_reach(world, bands, ends, np.full(len(ends), steps))
