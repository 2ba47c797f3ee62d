import gc
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
import psutil
import pytest
import shapely

from planners import paper
from planners.errors import MecaplanError, PlanningError
from planners.geometry.obstacles import merge
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.paths.global_path import ALGORITHMS, plan
from service.contract.plan_request import PLAN_EXAMPLE, PlanRequest
from service.planning import pipeline
from service.planning.convert import build_robot, build_world

CASE = World((-1.0, -2.0), (4.0, 2.0), (Circle(tuple(paper.CASE_OBSTACLE), 0.0),), 0.0,
             paper.CLEARANCE)


def test_case_study_keeps_the_clearance_and_is_near_the_true_optimum():
    path = plan(CASE, paper.CASE_START, paper.CASE_GOAL)
    optimum = paper.case_study_optimum()
    assert optimum == pytest.approx(1.5814, abs=5e-4)
    assert path.min_clearance >= paper.CLEARANCE - 1e-6
    assert path.length <= optimum * 1.002
    assert path.length >= optimum * (1 - 1e-9)


def test_clear_straight_line_is_returned_as_is():
    path = plan(World((-1, -1), (3, 3)), (0, 0), (2, 2))
    assert path.planner == "straight" and len(path.polyline.points) == 2


@pytest.mark.parametrize("start,goal,code", [
    ((0.8, 0.0), (1.5, -0.5), "START_OCCUPIED"),
    ((0.0, 0.0), (0.7, 0.1), "GOAL_OCCUPIED"),
    ((-5.0, 0.0), (1.5, -0.5), "START_OUTSIDE_BOUNDS"),
    ((0.0, 0.0), (1.5, 9.0), "GOAL_OUTSIDE_BOUNDS"),
])
def test_endpoint_errors_are_checked_before_planning(start, goal, code):
    with pytest.raises(PlanningError) as info:
        plan(CASE, start, goal)
    assert info.value.code == code


def test_no_valid_path_when_the_goal_is_walled_in():
    walls = (Rectangle((2.0, -2.0), (2.2, 2.0)),)
    with pytest.raises(PlanningError) as info:
        plan(World((-1, -2), (4, 2), walls, 0.1, 0.05), (0, 0), (3, 0), "rrtconnect")
    assert info.value.code == "NO_VALID_PATH"


MAZE = World((0, 0), (6, 4), (
    Rectangle((1.0, 0.0), (1.4, 2.8)), Rectangle((2.6, 1.2), (3.0, 4.0)),
    Circle((4.5, 2.0), 0.5), PolygonObstacle(((4.2, 0.0), (5.0, 0.0), (4.6, 0.8))),
), 0.15, 0.1)


@pytest.mark.parametrize("algorithm", ["auto", *ALGORITHMS])
def test_every_algorithm_returns_an_exactly_clear_path(algorithm):
    path = plan(MAZE, (0.3, 0.3), (5.6, 3.6), algorithm, seed=4)
    pts = path.polyline.points
    assert np.allclose(pts[0], (0.3, 0.3)) and np.allclose(pts[-1], (5.6, 3.6))
    assert MAZE.polyline_clearance(pts) >= MAZE.clearance - 1e-6
    assert path.min_clearance == pytest.approx(MAZE.polyline_clearance(pts))


@pytest.mark.parametrize("algorithm", ["rrtconnect", "rrtstar", "bitstar", "aorrtc", "auto"])
def test_same_seed_same_path(algorithm):
    first = plan(MAZE, (0.3, 0.3), (5.6, 3.6), algorithm, seed=11)
    again = plan(MAZE, (0.3, 0.3), (5.6, 3.6), algorithm, seed=11)
    assert np.array_equal(first.polyline.points, again.polyline.points)


def test_auto_is_shorter_than_plain_rrtconnect():
    auto = plan(MAZE, (0.3, 0.3), (5.6, 3.6), "auto", seed=2)
    rough = plan(MAZE, (0.3, 0.3), (5.6, 3.6), "rrtconnect", seed=2)
    assert auto.length < rough.length


def test_resident_memory_does_not_grow_across_plans():
    process = psutil.Process()
    for seed in range(50):  # warm-up: allocator pools and lazily built OMPL internals
        plan(MAZE, (0.3, 0.3), (5.6, 3.6), "rrtconnect", seed=seed)
    gc.collect()
    before = process.memory_info().rss
    for seed in range(500):
        plan(MAZE, (0.3, 0.3), (5.6, 3.6), "rrtconnect", seed=seed)
    gc.collect()
    assert process.memory_info().rss - before < 20 * 2**20


def random_world(seed: int) -> World:
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(8):
        x, y = rng.uniform(1.0, 5.0), rng.uniform(0.5, 3.5)
        if rng.random() < 0.5:
            obstacles.append(Circle((x, y), float(rng.uniform(0.0, 0.4))))
        else:
            w, h = rng.uniform(0.1, 0.8, size=2)
            obstacles.append(Rectangle((x, y), (x + w, y + h)))
    return World((0, 0), (6, 4), tuple(obstacles), 0.1, 0.1)


@pytest.mark.parametrize("seed", range(5))
def test_auto_paths_keep_the_clearance_by_an_independent_measure(seed):
    world = random_world(seed)
    if not (world.is_free((0.2, 0.2)) and world.is_free((5.8, 3.8))):
        pytest.skip("start or goal blocked in this world")
    path = plan(world, (0.2, 0.2), (5.8, 3.8), "auto", seed=seed)
    line = shapely.LineString(path.polyline.points)
    for obstacle in world.obstacles:
        if isinstance(obstacle, Circle):
            gap = line.distance(shapely.Point(obstacle.center)) - obstacle.radius
        else:
            gap = line.distance(shapely.box(*obstacle.min, *obstacle.max))
        assert gap >= world.clearance - 1e-6


POINT_ROBOT_CASE = (Circle(tuple(paper.CASE_OBSTACLE), 0.0),)


@pytest.mark.parametrize("half", [2.0, 50.0, 100.0, 1000.0, 1e4])
def test_auto_case_study_length_does_not_depend_on_the_bounds(half):
    world = World((-half, -half), (half, half), POINT_ROBOT_CASE, 0.0, paper.CLEARANCE)
    path = plan(world, paper.CASE_START, paper.CASE_GOAL)
    assert round(path.length, 4) == 1.5814
    assert path.min_clearance >= paper.CLEARANCE - 1e-6


def test_auto_gives_the_same_path_at_every_scale_of_bounds():
    paths = [plan(World((-h, -h), (h, h), POINT_ROBOT_CASE, 0.0, paper.CLEARANCE),
                  paper.CASE_START, paper.CASE_GOAL).polyline.points for h in (3.0, 1e4)]
    assert paths[0].tobytes() == paths[1].tobytes()


def dense_world(seed: int, count: int) -> World:
    rng = np.random.default_rng(seed)
    circles = []
    while len(circles) < count:
        c = rng.uniform(0.0, 6.0, size=2)
        if min(np.linalg.norm(c - (0.3, 0.3)), np.linalg.norm(c - (5.7, 5.7))) > 0.8:
            circles.append(Circle((float(c[0]), float(c[1])), float(rng.uniform(0.05, 0.2))))
    return World((0.0, 0.0), (6.0, 6.0), tuple(circles), 0.1, 0.05)


def test_auto_is_within_one_percent_of_the_best_named_planner_on_a_dense_world():
    world = dense_world(3, 60)
    named = [plan(world, (0.3, 0.3), (5.7, 5.7), algorithm, seed=1, iterations=1500).length
             for algorithm in ("rrtstar", "informedrrtstar", "bitstar")]
    auto = plan(world, (0.3, 0.3), (5.7, 5.7), "auto", seed=1, iterations=1500)
    assert auto.length <= 1.01 * min(named)


def test_iterations_are_the_budget_that_stops_a_planner():
    few = plan(MAZE, (0.3, 0.3), (5.6, 3.6), "rrtstar", seed=3, iterations=300)
    many = plan(MAZE, (0.3, 0.3), (5.6, 3.6), "rrtstar", seed=3, iterations=3000)
    again = plan(MAZE, (0.3, 0.3), (5.6, 3.6), "rrtstar", seed=3, iterations=300)
    assert few.polyline.points.tobytes() == again.polyline.points.tobytes()
    assert many.length < few.length


def test_passing_the_deadline_is_a_timeout_not_another_path():
    with pytest.raises(MecaplanError) as info:
        plan(MAZE, (0.3, 0.3), (5.6, 3.6), "rrtstar", time_limit=1e-3, seed=3,
             iterations=100000)
    assert info.value.code == "TIMEOUT" and info.value.field == "planner.time_limit"


@contextmanager
def cpu_hogs(count: int):
    hogs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(count)]
    try:
        time.sleep(0.5)
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


DETERMINISM = ["auto", "rrtconnect", "rrtstar", "informedrrtstar", "bitstar", "aorrtc", "fmt"]


def test_same_request_same_path_bytes_under_cpu_load():
    idle = {a: plan(MAZE, (0.3, 0.3), (5.6, 3.6), a, seed=7).polyline.points.tobytes()
            for a in DETERMINISM}
    with cpu_hogs(2):
        busy = {a: plan(MAZE, (0.3, 0.3), (5.6, 3.6), a, seed=7).polyline.points.tobytes()
                for a in DETERMINISM}
    assert busy == idle


def test_merge_drops_duplicates_and_contained_circles_and_unites_overlaps_exactly():
    square, shifted = Rectangle((1.0, 1.0), (2.0, 2.0)), Rectangle((1.5, 1.5), (3.0, 3.0))
    bowtie = PolygonObstacle(((0.0, 0.0), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0)))
    merged = merge((Circle((0.75, 0.0), 0.0),) * 300 + (
        square, shifted, square, Circle((5.0, 5.0), 1.0), Circle((5.1, 5.0), 0.5), bowtie))
    circles = [o for o in merged.obstacles if isinstance(o, Circle)]
    assert circles == [Circle((0.75, 0.0), 0.0), Circle((5.0, 5.0), 1.0)]
    union = [o for o in merged.obstacles if isinstance(o, PolygonObstacle) and o != bowtie]
    assert len(union) == 1
    exact = shapely.union_all([shapely.box(1, 1, 2, 2), shapely.box(1.5, 1.5, 3, 3)])
    assert shapely.Polygon(union[0].points).symmetric_difference(exact).area == 0.0
    assert bowtie in merged.obstacles  # malformed: left for World to name
    assert merged.origins[merged.obstacles.index(bowtie)] == 305


def test_merge_keeps_a_ring_of_obstacles_that_encloses_free_space():
    ring = (Rectangle((0, 0), (3, 1)), Rectangle((0, 2), (3, 3)), Rectangle((0, 0), (1, 3)),
            Rectangle((2, 0), (3, 3)))
    assert set(merge(ring).obstacles) == set(ring)


def test_300_repeated_obstacles_are_planned_as_one():
    """300 copies of one obstacle cost what one does: the World holds the one's pieces (this
    asserted an answer within 2 s of wall time, which is a machine's speed, not the merge)."""
    body = {**PLAN_EXAMPLE, "obstacles": PLAN_EXAMPLE["obstacles"] * 300,
            "controllers": ["decomposition"], "validate": False}
    one = {**body, "obstacles": body["obstacles"][:1]}
    single = pipeline.run(PlanRequest.model_validate(one))
    out = pipeline.run(PlanRequest.model_validate(body))
    assert out["path"]["waypoints"] == single["path"]["waypoints"]  # merged to the one obstacle
    worlds = []
    for each in (one, body):
        request = PlanRequest.model_validate(each)
        worlds.append(build_world(request, build_robot(request)))
    assert len(worlds[1].radii) == len(worlds[0].radii)


def racks_of_slats(gap_low: float) -> tuple:
    """Four racks, each 160 touching slats (640 pieces: auto routes on its grid), in two rows;
    the lower row's gap is at x = `gap_low`, the upper row's at x = 9."""
    slats = []
    for y0, gaps in ((2.0, (gap_low,)), (6.0, (9.0,))):
        edges = [0.5, *[g + s for g in gaps for s in (-0.8, 0.8)], 19.5]
        for x0, x1 in zip(edges[::2], edges[1::2], strict=True):
            xs = np.linspace(x0, x1, 161)
            slats += [Rectangle((float(a), y0), (float(b), y0 + 1.5))
                      for a, b in zip(xs[:-1], xs[1:], strict=True)]
    return tuple(slats)


@pytest.mark.parametrize("gap_low", [3.0, 15.0])
def test_auto_on_a_large_world_takes_the_best_aisle_with_exact_clearance(gap_low):
    from planners.paths.global_path import GRID_ABOVE_PIECES
    from service.study.worlds import shortest_path_length

    world = World((0.0, 0.0), (20.0, 10.0), racks_of_slats(gap_low), 0.2, 0.1)
    assert len(world.pieces) > GRID_ABOVE_PIECES
    start, goal = (10.0, 0.8), (4.0, 9.2)
    path = plan(world, start, goal)
    assert path.planner == "auto:grid+tighten"
    slabs = shapely.union_all([shapely.box(*o.min, *o.max) for o in world.obstacles])
    assert shapely.LineString(path.polyline.points).distance(slabs) - 0.2 >= 0.1 - 1e-9
    best = shortest_path_length(World((0.0, 0.0), (20.0, 10.0), racks(slabs), 0.2, 0.1),
                                start, goal)
    assert best <= path.length <= 1.01 * best
    grids = {key: value for key, value in world.memo.items() if key[0] == "grid"}
    again = plan(world.with_clearance(0.1), start, goal)  # the grid is kept, not rebuilt
    np.testing.assert_array_equal(again.polyline.points, path.polyline.points)
    assert len(grids) == 1 and all(world.memo[key] is grid for key, grid in grids.items())


def racks(union) -> tuple:
    """The union of slats as whole racks (the reference's visibility graph is quadratic)."""
    return tuple(Rectangle(tuple(g.bounds[:2]), tuple(g.bounds[2:])) for g in union.geoms)
