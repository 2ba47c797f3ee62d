"""auto's exact planner (planners/paths/tangent_graph.py) against the independent reference.

The reference is service/study/worlds.py's tangent visibility graph over the configuration-space
obstacles polygonised *outside* their true outline (so its path is feasible and at most
REFERENCE_EXCESS longer than the true optimum); its source is pinned here, and the planner may
not import it.
"""

import ast
import hashlib
import inspect
from pathlib import Path

import httpx
import numpy as np
import pytest

from planners.errors import MecaplanError, PlanningError
from planners.geometry.footprint import Footprint
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.paths.global_path import plan
from planners.paths.tangent_graph import LENGTH_TARGET
from planners.robot.body import Robot
from service.study import worlds

ROOT = Path(__file__).resolve().parent.parent
# The reference's arcs are chords of circles grown by 1 / cos(pi / (4 x 32)): its path is at
# most that much longer than the true geodesic.
REFERENCE_EXCESS = 1 / np.cos(np.pi / (4 * worlds.SEGMENTS_PER_QUARTER)) - 1

BOUNDS = ((0.0, 0.0), (10.0, 10.0))
OBSTACLES = {
    "circles": (Circle((3.0, 3.2), 0.8), Circle((6.2, 5.0), 0.6), Circle((4.0, 7.0), 0.5),
                Circle((7.5, 8.0), 0.4)),
    "rectangles": (Rectangle((2.0, 1.0), (3.0, 6.0)), Rectangle((4.5, 4.0), (8.0, 4.8)),
                   Rectangle((6.0, 6.5), (7.0, 9.5))),
    "convex": (PolygonObstacle(((3.0, 2.0), (5.0, 2.5), (5.5, 4.5), (4.0, 5.5), (2.5, 4.0))),
               PolygonObstacle(((6.0, 6.0), (8.5, 6.5), (7.0, 8.0))),
               Circle((5.0, 8.0), 0.3)),
    "concave": (PolygonObstacle(((2.0, 2.0), (6.0, 2.0), (6.0, 2.6), (2.6, 2.6), (2.6, 6.0),
                                 (2.0, 6.0))),
                PolygonObstacle(((5.0, 5.0), (8.0, 5.0), (8.0, 8.0), (7.4, 8.0), (7.4, 5.6),
                                 (5.6, 5.6), (5.6, 8.0), (5.0, 8.0))),
                Rectangle((3.5, 7.5), (4.5, 8.5))),
}
FOOTPRINTS = {"body": Robot().outline, "disc": Footprint.circle(0.2),
              "polygon": Footprint.polygon(((0.3, 0.0), (0.0, 0.2), (-0.2, 0.1), (-0.2, -0.15)))}
START, GOAL = (1.0, 1.0), (9.0, 9.0)


def test_the_reference_is_pinned():
    source = "".join(inspect.getsource(f) for f in (worlds.free_region, worlds._convex_corners,
                                                     worlds.shortest_path_length))
    digest = hashlib.sha256(source.encode()).hexdigest()
    assert digest == "2640519f5d185abbdf817b8efd28f5ddb9b055d92c67e2c4cfefea06074c1542"
    assert worlds.SEGMENTS_PER_QUARTER == 32


def test_the_planner_does_not_import_the_reference():
    for path in (ROOT / "planners").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom | ast.Import):
                names = [node.module or ""] if isinstance(node, ast.ImportFrom) else [
                    a.name for a in node.names]
                assert not any(n.startswith("service") or "worlds" in n for n in names), path


@pytest.mark.parametrize("footprint", sorted(FOOTPRINTS))
@pytest.mark.parametrize("kind", sorted(OBSTACLES))
def test_auto_is_the_exact_geodesic_by_the_reference(kind, footprint):
    world = World(*BOUNDS, OBSTACLES[kind], FOOTPRINTS[footprint], 0.1)
    assert not world.segment_clear(START, GOAL)
    reference = worlds.shortest_path_length(world, START, GOAL)
    path = plan(world, START, GOAL)
    assert path.planner == "auto:tangent"
    # the geodesic is the true optimum: not above the (feasible) reference, and not below it
    # by more than the reference's own excess
    assert path.optimum_length <= reference * (1 + 1e-9)
    assert path.optimum_length >= reference * (1 - REFERENCE_EXCESS)
    assert path.optimum_length <= path.length <= path.optimum_length * LENGTH_TARGET * (1 + 1e-12)
    assert path.min_clearance >= world.clearance - 1e-9
    assert np.all(path.polyline.points >= BOUNDS[0]) and np.all(path.polyline.points <= BOUNDS[1])


@pytest.mark.parametrize("seed", range(6))
def test_optimum_length_is_never_above_the_returned_length_on_bench_worlds(seed):
    case = worlds.suite(1, first_seed=seed * 7, footprint=Robot().outline)[0]
    path = plan(case.world, case.start, case.goal)
    assert path.optimum_length <= path.length
    assert path.optimum_length <= case.optimum * (1 + 1e-9)
    assert path.min_clearance >= case.world.clearance - 1e-9


WALLED = (Rectangle((6.0, 4.0), (8.0, 4.3)), Rectangle((6.0, 5.7), (8.0, 6.0)),
          Rectangle((6.0, 4.0), (6.3, 6.0)), Rectangle((7.7, 4.0), (8.0, 6.0)))


def test_a_walled_in_goal_is_refused_as_disconnected_without_sampling(no_sampling):
    world = World(*BOUNDS, WALLED, Robot().outline, 0.1)
    with pytest.raises(PlanningError) as info:
        plan(world, (1.0, 1.0), (7.0, 5.0))
    assert info.value.code == "NO_VALID_PATH" and info.value.reason == "disconnected"
    assert no_sampling == []


# A wall across y = 5 with a 0.5 m gap: the body (0.57 m long, 0.35 m wide) passes it only
# turned a quarter.
SLOT = (Rectangle((0.0, 4.9), (4.75, 5.1)), Rectangle((5.25, 4.9), (10.0, 5.1)))


def test_disconnected_says_it_is_the_free_space_of_the_held_heading(no_sampling):
    """Session 37's outsider probe: "different components of the free space" read as false
    when only a turned body fits the passage (with "heading": "free" too, the path is planned
    for the held heading); the detail now says whose free space it is."""
    held = World(*BOUNDS, SLOT, Robot().outline, 0.05)
    with pytest.raises(PlanningError) as info:
        plan(held, (5.0, 2.0), (5.0, 8.0))
    assert info.value.reason == "disconnected" and no_sampling == []
    assert "body held at its heading (0 rad" in info.value.detail
    assert "only a turned body fits is not searched" in info.value.detail
    turned = plan(held.at_heading(np.pi / 2), (5.0, 2.0), (5.0, 8.0))
    assert turned.polyline.length == pytest.approx(6.0)


def test_a_search_that_runs_out_says_budget():
    world = World(*BOUNDS, WALLED, 0.1, 0.05)
    with pytest.raises(PlanningError) as info:
        plan(world, (1.0, 1.0), (7.0, 5.0), "rrtconnect", iterations=200)
    assert info.value.code == "NO_VALID_PATH" and info.value.reason == "budget"
    assert "within 200 iterations" in info.value.detail


def test_prm_star_runs_out_of_time_not_of_iterations_and_says_so():
    """PRM* runs on OMPL's own timer and counts no iterations (its default budget is 0)."""
    world = World(*BOUNDS, WALLED, 0.1, 0.05)
    with pytest.raises(PlanningError) as info:
        plan(world, (1.0, 1.0), (7.0, 5.0), "prmstar")
    assert info.value.reason == "budget"
    assert "iterations" not in info.value.detail and "timer" in info.value.detail


def test_the_problem_says_disconnected_over_http(url):
    body = {"start": {"x": 1.0, "y": 1.0}, "goal": {"x": 7.0, "y": 5.0},
            "bounds": {"min": [0, 0], "max": [10, 10]},
            "obstacles": [{"type": "rectangle", "min": list(r.min), "max": list(r.max)}
                          for r in WALLED],
            "controllers": ["decomposition"], "validate": False}
    reply = httpx.post(f"{url}/v1/plans", json=body, timeout=60)
    assert reply.status_code == 422
    problem = reply.json()
    assert problem["code"] == "NO_VALID_PATH" and problem["reason"] == "disconnected"


def test_the_answer_carries_the_optimum(url):
    body = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
            "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
            "clearance": 0.25, "controllers": ["decomposition"], "validate": False}
    reply = httpx.post(f"{url}/v1/plans", json=body, timeout=60)
    assert reply.status_code == 200
    path = reply.json()["path"]
    assert path["planner"] == "auto:tangent"
    assert path["optimum_length_m"] <= path["length"]


def test_prm_star_stopped_by_a_deadline_shorter_than_its_timer_is_a_timeout():
    """time_limit under OMPL's own 0.5 s timer: PRM* stops at the deadline, so a search that
    finds nothing is a TIMEOUT naming planner.time_limit, as every other planner's (it said
    NO_VALID_PATH "within 0.5 s of OMPL's own timer", a timer that never ran out)."""
    world = World(*BOUNDS, WALLED, 0.1, 0.05)
    with pytest.raises(MecaplanError) as info:
        plan(world, (1.0, 1.0), (7.0, 5.0), "prmstar", time_limit=0.001)
    assert info.value.code == "TIMEOUT" and info.value.field == "planner.time_limit"
