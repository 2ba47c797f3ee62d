"""A stored map's exact planning graph, cached per worker (planners/paths/tangent_graph.py,
service/planning/pipeline.py's map_graph): obstacles added to it extend it to the same answer
as a graph built afresh on the union, and a goal the map walls in is refused as disconnected
without a sampling planner."""

import json
import time

import numpy as np
import pytest

from planners.errors import MecaplanError, PlanningError
from planners.geometry.world import PolygonObstacle, Rectangle, World
from planners.paths import tangent_graph
from planners.paths.global_path import plan
from planners.robot.body import Robot
from service.contract.plan_request import PlanRequest
from service.controllers.registry import REGISTRY
from service.planning import convert, pipeline
from service.planning.map_data import map_data

BOUNDS = ((0.0, 0.0), (26.0, 18.0))
RACKS = tuple(Rectangle((2 + c * 3.9, 3 + r * 3.9), (5 + c * 3.9, 4.2 + r * 3.9))
              for r in range(4) for c in range(6))
ADDED = (Rectangle((6.0, 5.0), (6.8, 6.0)), Rectangle((13.0, 9.0), (14.0, 9.6)),
         Rectangle((9.5, 13.5), (10.2, 14.4)))
# the last round the end of a rack: its path is over FIRST_LIMIT times the straight line
PAIRS = (((0.5, 0.5), (25.0, 17.0)), ((1.0, 16.0), (24.0, 2.0)), ((12.0, 0.6), (12.5, 17.4)),
         ((3.5, 2.5), (3.5, 4.7)))
WALLS = ((10.0, 5.0, 13.0, 5.4), (10.0, 6.8, 13.0, 7.2), (10.0, 5.0, 10.4, 7.2),
         (12.6, 5.0, 13.0, 7.2))  # a box round (11.7, 6.1), between two rows of racks


@pytest.mark.parametrize("raster_from", [tangent_graph.RASTER_FROM, 0],
                         ids=["default", "raster-always"])
@pytest.mark.parametrize("footprint", [0.3, Robot().outline], ids=["disc", "body"])
def test_added_obstacles_extend_the_cached_graph_to_a_fresh_builds_answer(
        footprint, raster_from, monkeypatch):
    # raster-always: a request's own tangents are screened on the map's raster first, as on a
    # large map
    monkeypatch.setattr(tangent_graph, "RASTER_FROM", raster_from)
    base = World(*BOUNDS, RACKS, footprint, 0.1)
    cached = tangent_graph.static_graph(base)
    joined = base.with_obstacles(ADDED)
    fresh = World(*BOUNDS, RACKS + ADDED, footprint, 0.1)
    extended = tangent_graph.static_graph(joined)
    # the extension starts from the cached graph: its circles first, in order
    count = len(cached.circles.radius)
    assert np.array_equal(extended.circles.centre[:count], cached.circles.centre)
    assert len(extended.circles.radius) > count
    assert tangent_graph.static_graph(base) is cached
    detour = []
    for start, goal in PAIRS:
        on_map = plan(joined, start, goal)
        afresh = plan(fresh, start, goal)
        detour.append(afresh.optimum_length / np.hypot(*np.subtract(goal, start)))
        assert on_map.planner == afresh.planner == "auto:tangent"
        assert on_map.optimum_length == pytest.approx(afresh.optimum_length, rel=0, abs=1e-9)
        assert on_map.min_clearance >= joined.clearance - 1e-9
        assert on_map.optimum_length <= on_map.length
    # a query takes the added tangents of paths up to FIRST_LIMIT times the straight line
    # first: one pair's path is longer, so its graph took more
    assert max(detour) > tangent_graph.FIRST_LIMIT


@pytest.mark.parametrize("footprint", [0.3, Robot().outline], ids=["disc", "body"])
def test_the_map_tangents_marked_blocked_are_those_the_added_pieces_break_exactly(footprint):
    # the boxes' screens (box overlap, the segment's own axis) keep every tangent the exact
    # test refuses: a turned triangle and a long thin wall among the added pieces
    added = ADDED + (PolygonObstacle(((15.0, 2.0), (18.5, 5.5), (14.0, 6.5))),
                     Rectangle((1.0, 8.3), (25.0, 8.4)))
    base = World(*BOUNDS, RACKS, footprint, 0.1)
    cached = tangent_graph.static_graph(base)
    before = np.frombuffer(bytes(cached.state), dtype=np.uint8).copy()
    extended = tangent_graph.static_graph(base.with_obstacles(added))
    after = np.frombuffer(bytes(extended.state), dtype=np.uint8)
    t = cached.tangents
    broken = ~World(*BOUNDS, added, footprint, 0.1).segments_clear(t.pa, t.pb)
    assert broken.sum() > 100
    assert np.array_equal((after == 2) & (before != 2), broken & (before != 2))
    assert np.array_equal(after[before == 2], before[before == 2])


@pytest.mark.parametrize("footprint", [0.3, Robot().outline], ids=["disc", "body"])
def test_arcs_screened_on_the_map_before_boxes_are_added_on_its_paths_give_a_fresh_builds_answer(
        footprint):
    # the map's searches screen its arcs first; the boxes then sit across the paths they found
    base = World(*BOUNDS, RACKS, footprint, 0.1)
    boxes = []
    for start, goal in PAIRS:
        points = plan(base, start, goal).polyline.points
        longest = int(np.argmax(np.linalg.norm(np.diff(points, axis=0), axis=1)))
        for at in ((points[longest] + points[longest + 1]) / 2, points[1]):  # a corner: an arc
            boxes.append(Rectangle(tuple(at - 0.25), tuple(at + 0.25)))
    assert tangent_graph.static_graph(base).checked
    joined = base.with_obstacles(tuple(boxes))
    fresh = World(*BOUNDS, RACKS + tuple(boxes), footprint, 0.1)
    extended = tangent_graph.static_graph(joined)
    inherited = dict(extended.checked)  # from the map's searches: each as a fresh screen says
    assert inherited
    extended.checked.clear()
    for circle in {int(extended.circle[u]) for u in inherited}:
        extended.check_circle(circle)
    assert {u: extended.checked[u] for u in inherited} == inherited
    for start, goal in PAIRS:
        on_map, afresh = plan(joined, start, goal), plan(fresh, start, goal)
        assert on_map.planner == afresh.planner == "auto:tangent"
        assert on_map.optimum_length == pytest.approx(afresh.optimum_length, rel=0, abs=1e-9)
        assert on_map.min_clearance >= joined.clearance - 1e-9


def _map(name: str, rectangles) -> object:
    items = [{"type": "rectangle", "min": list(r[:2]), "max": list(r[2:])} for r in rectangles]
    return map_data(name, 1, f"{name}-1", {"bounds": [list(BOUNDS[0]), list(BOUNDS[1])]},
                    json.dumps(items))


def _request(goal, obstacles=()) -> PlanRequest:
    return PlanRequest.model_validate({
        "start": {"x": 0.5, "y": 0.5}, "goal": {"x": goal[0], "y": goal[1]},
        "map": {"id": "m"}, "validate": False, "controllers": [REGISTRY.defaults()[0]],
        "robot": {"footprint": {"type": "circle", "radius": 0.2}},
        "obstacles": [{"type": "rectangle", "min": list(r[:2]), "max": list(r[2:])}
                      for r in obstacles]})


def test_a_goal_the_cached_map_walls_in_is_refused_as_disconnected(no_sampling):
    racks = [(r.min[0], r.min[1], r.max[0], r.max[1]) for r in RACKS]
    stored = _map("walled", racks + list(WALLS))
    request = _request((25.0, 17.0))
    answer = pipeline.run(request, map_data=stored)  # builds the map's graph
    assert answer["path"]["planner"] == "auto:tangent"
    world = convert.map_world(stored, convert.build_robot(request).outline, 0.0)
    assert any(key[0] == "tangent graph" for key in world.memo if isinstance(key, tuple))
    with pytest.raises(PlanningError) as info:
        pipeline.run(_request((11.7, 6.1)), map_data=stored)
    assert info.value.code == "NO_VALID_PATH" and info.value.reason == "disconnected"
    assert no_sampling == []


def test_walls_added_on_a_cached_map_refuse_the_goal_as_disconnected(no_sampling):
    stored = _map("open", [(r.min[0], r.min[1], r.max[0], r.max[1]) for r in RACKS])
    pipeline.run(_request((25.0, 17.0)), map_data=stored)
    with pytest.raises(PlanningError) as info:
        pipeline.run(_request((11.7, 6.1), WALLS), map_data=stored)
    assert info.value.code == "NO_VALID_PATH" and info.value.reason == "disconnected"
    assert no_sampling == []


def test_a_round_body_plans_at_any_heading_on_the_graph_one_heading_built():
    """A disc is the same at every heading: a plan from another start heading reuses the map
    graph the first plan built (and says its own heading), where a body's World is per
    heading."""
    stored = _map("headings", [(r.min[0], r.min[1], r.max[0], r.max[1]) for r in RACKS])
    first = pipeline.run(_request((25.0, 17.0)), map_data=stored)
    disc = convert.build_robot(_request((25.0, 17.0))).outline
    built = convert.map_world(stored, disc, 0.0).memo
    turned = PlanRequest.model_validate(_request((25.0, 17.0)).model_dump(mode="json") | {
        "start": {"x": 0.5, "y": 0.5, "theta": 0.7}})
    world = convert.map_world(stored, disc, 0.7)
    assert world.heading == 0.7 and world.memo is built
    second = pipeline.run(turned, map_data=stored)
    assert second["path"]["waypoints"] == first["path"]["waypoints"]
    assert len([key for key in built if isinstance(key, tuple) and key[0] == "tangent graph"]
               ) == 1
    body = Robot().outline
    assert convert.map_world(stored, body, 0.7).memo is not convert.map_world(
        stored, body, 0.0).memo


def test_the_estimate_counts_the_map_graph_build_on_the_first_plan_only(monkeypatch):
    """The work estimate knows whether this worker keeps the map's graph: the first plan
    builds it (its configuration-space pieces counted), the next only searches it, and a map
    past MAP_GRAPH_MAX_CORES keeps the grid route's estimate."""
    from dataclasses import replace

    from service.planning import budget
    stored = _map("estimate", [(r.min[0], r.min[1], r.max[0], r.max[1]) for r in RACKS])
    request = _request((25.0, 17.0))
    robot = convert.build_robot(request)
    world = convert.build_world(request, robot, stored)
    work = pipeline.work_of(request, robot, world)
    first = pipeline.map_graph(stored, robot, request)
    assert first == len(world.cores) > 0
    pipeline.run(request, map_data=stored)
    assert pipeline.map_graph(stored, robot, request) == 0
    assert budget.planning_s(replace(work, map_graph=first)) > budget.planning_s(
        replace(work, map_graph=0))
    monkeypatch.setattr(pipeline, "MAP_GRAPH_MAX_CORES", len(world.cores) - 1)
    assert pipeline.map_graph(stored, robot, request) is None


def test_a_graph_build_past_planner_time_limit_ends_in_timeout_and_caches_nothing():
    # 2500 scattered specks and a disc: the exact graph's pairs of exposed circles took over
    # 10 s to build (a 50 m map with 3000 took minutes and ran into the pool's deadline every
    # time); the build is planning, so planner.time_limit stops it with TIMEOUT
    rng = np.random.default_rng(3)
    specks = rng.uniform(0.5, 25.5, (2500, 2))
    specks = specks[(np.hypot(*(specks - (0.5, 0.5)).T) > 0.6)
                    & (np.hypot(*(specks - (10.0, 5.0)).T) > 0.6)]
    stored = _map("specks", [(x, y, x + 0.05, y + 0.05) for x, y in specks.tolist()]
                  + [(5.0, 0.0, 5.3, 10.0)])
    request = PlanRequest.model_validate(
        _request((10.0, 5.0)).model_dump(exclude_unset=True, by_alias=True)
        | {"clearance": 0.0, "planner": {"time_limit": 0.5}})
    began = time.perf_counter()
    with pytest.raises(MecaplanError) as info:
        pipeline.run(request, map_data=stored)
    assert info.value.code == "TIMEOUT" and info.value.field == "planner.time_limit"
    assert time.perf_counter() - began < 10 * 0.5
    world = pipeline.graph_world(stored, convert.build_robot(request), request)
    assert not tangent_graph.prepared(world)
