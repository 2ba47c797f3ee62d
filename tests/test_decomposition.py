import math

import numpy as np
import pytest
import shapely

from planners.control import base as schedule
from planners.control.decomposition import (
    AkansieParameters,
    DecompositionController,
    Staircase,
)
from planners.control.metrics import measure
from planners.errors import InvalidParameter, MecaplanError
from planners.geometry.footprint import Footprint
from planners.geometry.polyline import Polyline
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.paths.global_path import plan
from planners.robot.body import Robot
from service.controllers.decomposition import leg_payload

ROBOT = Robot()


def end_of(sched):
    return schedule.rollout(sched, ROBOT).positions[-1]


@pytest.mark.parametrize("goal", [(0.6, 0.2), (-0.6, 0.2), (-0.6, -0.2), (0.6, -0.2)])
def test_every_quadrant_reaches_its_goal(goal):
    stair = Staircase.from_coordinates((0.1, -0.3), np.add((0.1, -0.3), goal), 5, 10.0)
    assert math.copysign(1, stair.step.c) == math.copysign(1, goal[0])
    assert math.copysign(1, stair.step.b) == math.copysign(1, goal[1])
    sched = stair.schedule(ROBOT)
    assert len(sched.speeds) == 10
    assert np.allclose(end_of(sched), stair.end, atol=1e-9)


def test_step_times_follow_c_and_b_at_constant_speed():
    stair = Staircase.from_coordinates((0, 0), (0.6, 0.2), 5, 8.0)
    dt = stair.schedule(ROBOT).durations
    r = ROBOT.wheel_radius
    assert np.allclose(dt[0::2], 0.12 / (r * 8.0)) and np.allclose(dt[1::2], 0.04 / (r * 8.0))
    assert np.allclose(np.abs(stair.schedule(ROBOT).speeds), 8.0)


@pytest.mark.parametrize("beta", [0.0, 90.0, -90.0, 180.0])
def test_axis_aligned_legs_have_one_interval_per_step(beta):
    stair = Staircase.from_parameters(AkansieParameters(beta, 10.0, 4, 1.0))
    sched = stair.schedule(ROBOT)
    assert len(sched.speeds) == 4 and np.all(sched.durations > 0)
    expected = [math.cos(math.radians(beta)), math.sin(math.radians(beta))]
    assert np.allclose(end_of(sched), expected, atol=1e-9)


def test_parameter_mode_equals_coordinate_mode():
    by_coords = Staircase.from_coordinates((0, 0), (0.2, 0.4), 5, 10.0)
    p = by_coords.parameters
    by_params = Staircase.from_parameters(AkansieParameters(p.beta_deg, p.s, p.n, p.d))
    assert np.allclose(by_params.corners, by_coords.corners, atol=1e-12)


def test_very_short_leg():
    stair = Staircase.from_coordinates((0, 0), (1e-6, 2e-6), 3, 10.0)
    assert np.allclose(end_of(stair.schedule(ROBOT)), (1e-6, 2e-6), atol=1e-12)


def test_heading_turns_the_staircase_with_the_robot():
    stair = Staircase.from_coordinates((0, 0), (1.0, 1.0), 4, 10.0, heading=math.pi / 4)
    assert stair.step.b == 0.0  # along the robot's own x axis: a single move per step
    assert np.allclose(end_of(stair.schedule(ROBOT)), (1.0, 1.0), atol=1e-9)


@pytest.mark.parametrize("kwargs,field", [
    (dict(beta_deg=10.0, s=10.0, n=0, d=1.0), "n"),
    (dict(beta_deg=10.0, s=10.0, n=2.5, d=1.0), "n"),
    (dict(beta_deg=10.0, s=10.0, n=True, d=1.0), "n"),
    (dict(beta_deg=10.0, s=0.0, n=2, d=1.0), "s"),
    (dict(beta_deg=10.0, s=10.0, n=2, d=-1.0), "d"),
    (dict(beta_deg=math.nan, s=10.0, n=2, d=1.0), "beta"),
    (dict(beta_deg=10.0, s=math.inf, n=2, d=1.0), "s"),
    (dict(beta_deg=10.0, s=10.0, n=2, d=math.nan), "d"),
])
def test_bad_parameters_name_the_parameter(kwargs, field):
    with pytest.raises(InvalidParameter) as info:
        AkansieParameters(**kwargs)
    assert info.value.field == field


def test_wheel_speed_above_the_robot_cap_is_rejected():
    stair = Staircase.from_coordinates((0, 0), (1, 1), 2, ROBOT.max_wheel_speed + 1)
    with pytest.raises(InvalidParameter) as info:
        stair.schedule(ROBOT)
    assert info.value.field == "s"


def test_polyline_becomes_one_continuous_schedule():
    path = Polyline(np.array([[0, 0], [1.0, 0.5], [1.5, -0.5], [0.2, -0.1]]))
    controller = DecompositionController(segments=3, wheel_speed=12.0, ramped=False)
    sched = controller.schedule(path, ROBOT)
    roll = schedule.rollout(sched, ROBOT)
    assert np.allclose(roll.positions[-1], path.points[-1], atol=1e-9)
    corners = controller.waypoints(path)
    assert np.allclose(roll.positions, corners, atol=1e-9)
    metrics = measure(sched, ROBOT, path)
    # the staircase's corners are d sin(2 beta) / (2n) off each leg; the worst leg sets the max
    worst = max(
        abs(math.sin(2 * math.atan2(b[1] - a[1], b[0] - a[0]))) * np.linalg.norm(b - a) / 6
        for a, b in path.legs
    )
    assert metrics.max_deviation_m == pytest.approx(worst, rel=1e-6)
    assert metrics.direction_changes == 3 * 2 * 3 - 1


def test_ramped_staircase_keeps_the_corners_and_the_acceleration_limit():
    path = Polyline(np.array([[0, 0], [0.6, 0.2], [0.1, 0.7]]))
    ideal = DecompositionController(5, 12.0, ramped=False)
    ramped = DecompositionController(5, 12.0, ramped=True)
    sched = ramped.schedule(path, ROBOT)
    roll = schedule.rollout(sched, ROBOT)
    assert np.allclose(roll.positions[-1], path.points[-1], atol=1e-9)
    # every corner of the ideal staircase is passed through, and it takes longer
    corners = ideal.waypoints(path)
    assert np.all(np.min(np.linalg.norm(roll.positions[None] - corners[:, None], axis=2),
                         axis=1) < 1e-9)
    assert sched.duration > ideal.schedule(path, ROBOT).duration
    assert np.max(np.abs(sched.speeds)) <= 12.0 + 1e-9
    steps = np.abs(np.diff(sched.speeds, axis=0, prepend=0, append=0))
    halves = 0.5 * (np.concatenate([[0], sched.durations]) + np.concatenate([sched.durations, [0]]))
    assert np.max(steps / halves[:, None]) <= ROBOT.max_wheel_accel * (1 + 1e-6)


# --- segments="auto": the staircase keeps the body's clearance by construction ---------------

def obstacle_shape(obstacle):
    """An obstacle as an exact GEOS core and a radius (circles: centre point and radius)."""
    if isinstance(obstacle, Circle):
        return shapely.Point(obstacle.center), obstacle.radius
    if isinstance(obstacle, Rectangle):
        return shapely.box(*obstacle.min, *obstacle.max), 0.0
    return shapely.Polygon(obstacle.points), 0.0


def swept_clearance(footprint, heading, obstacles, a, b) -> float:
    """Least distance from the body to the obstacles while it translates from a to b, in the
    work space: each convex part sweeps the hull of its core at both ends, grown by its radius
    (exact, no polygonised arcs), against each obstacle as given (not its convex pieces)."""
    best = math.inf
    for part in footprint.parts:
        core = part.turned(heading)
        swept = shapely.MultiPoint(np.vstack([core + a, core + b])).convex_hull
        for obstacle in obstacles:
            shape, radius = obstacle_shape(obstacle)
            best = min(best, shapely.distance(swept, shape) - part.radius - radius)
    return best


def driven_clearance(controller, path, world) -> float:
    """The least clearance along what the wheels drive: the rollout of the ideal schedule, one
    straight move per interval."""
    stairs = controller.staircases(path, world.heading, world)
    ideal = DecompositionController(controller.segments, controller.wheel_speed, ramped=False,
                                    max_step_m=controller.max_step_m)
    points = schedule.rollout(ideal.schedule_of(stairs, ROBOT), ROBOT).positions
    assert np.allclose(points[-1], path.points[-1], atol=1e-9)
    return min(swept_clearance(world.footprint, world.heading, world.obstacles, p, q)
               for p, q in zip(points[:-1], points[1:], strict=True))


def hugging_world(seed: int, heading: float) -> World:
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(7):
        x, y = rng.uniform((1.0, 0.6), (5.0, 3.4))
        if rng.random() < 0.5:
            obstacles.append(Circle((x, y), float(rng.uniform(0.05, 0.4))))
        else:
            w, h = rng.uniform(0.1, 0.7, size=2)
            obstacles.append(Rectangle((x, y), (x + w, y + h)))
    return World((0, 0), (6, 4), tuple(obstacles), ROBOT.outline, 0.05, heading)


def test_auto_keeps_the_body_clearance_on_paths_that_hug_obstacles():
    """Paths planned for the real body touch the grown obstacles; the paper's n = 5 x first
    cuts into the clearance on some of these legs, "auto" never does (measured independently
    on the driven motion)."""
    auto, paper = DecompositionController("auto"), DecompositionController(5)
    worlds = paper_breaks = 0
    for seed in range(12):
        world = hugging_world(seed, 0.5 * (seed % 2))
        if not (world.is_free((0.4, 0.4)) and world.is_free((5.6, 3.6))):
            continue
        path = plan(world, (0.4, 0.4), (5.6, 3.6), "auto", seed=seed).polyline
        worlds += 1
        assert driven_clearance(auto, path, world) >= world.clearance - 1e-6
        paper_breaks += driven_clearance(paper, path, world) < world.clearance - 1e-6
    assert worlds >= 6 and paper_breaks >= 1


C = 0.1
POINT_ROBOT = Footprint.circle(0.0)


def wall(p, q, t0, t1, side: float, gap: float = C + 1e-6, depth: float = 0.5):
    """A thin wall along the leg p -> q from fraction t0 to t1, `gap` off it on one side (+1:
    left of the direction of travel, -1: right)."""
    p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    u = (q - p) / np.linalg.norm(q - p)
    normal = side * np.array([-u[1], u[0]])
    near = [p + t * (q - p) + gap * normal for t in (t0, t1)]
    far = [x + depth * normal for x in near[::-1]]
    return PolygonObstacle(tuple(map(tuple, near + far)))


def squeezed(p, q, split: float) -> World:
    """Walls touching the leg p -> q from the left up to split - 0.04 of it and from the right
    beyond split + 0.04: an S-bend a straight leg threads."""
    walls = (wall(p, q, 0.0, split - 0.04, +1), wall(p, q, split + 0.04, 1.0, -1))
    return World((-2, -2), (5, 4), walls, POINT_ROBOT, C)


def every_order_blocked(path, world, n) -> bool:
    """Whether some step of the n-step staircase breaks the clearance both x first and y first
    (so no choice of orders passes with n steps), by the independent measure."""
    (p, q), = path.legs
    for i in range(n):
        a, b = p + (q - p) * i / n, p + (q - p) * (i + 1) / n
        routes = [(a, (b[0], a[1]), b), (a, (a[0], b[1]), b)]
        gaps = [min(swept_clearance(world.footprint, 0.0, world.obstacles, u, v)
                    for u, v in zip(route[:-1], route[1:], strict=True)) for route in routes]
        if max(gaps) < C - 1e-6:
            return True
    return False


def test_a_squeezed_leg_passes_with_an_order_per_step_where_x_first_breaks():
    path = Polyline(np.array([[0.0, 0.0], [3.0, 1.0]]))
    world = squeezed(*path.legs[0], split=0.4)  # the fifth steps meet in the gap at 0.4
    auto = DecompositionController("auto", max_step_m=path.length / 5)
    paper = DecompositionController(5)
    assert driven_clearance(paper, path, world) < C - 1e-3
    (stair,) = auto.staircases(path, 0.0, world)
    assert stair.parameters.n == 5 and set(stair.orders) == {"xy", "yx"}
    assert driven_clearance(auto, path, world) >= C - 1e-6


def test_a_leg_squeezed_closer_gets_more_steps_and_no_fewer_would_pass():
    path = Polyline(np.array([[0.0, 0.0], [3.0, 1.0]]))
    world = squeezed(*path.legs[0], split=0.37)
    (stair,) = DecompositionController("auto").staircases(path, 0.0, world)
    n = stair.parameters.n
    assert n > 2
    assert driven_clearance(DecompositionController("auto"), path, world) >= C - 1e-6
    assert all(every_order_blocked(path, world, fewer) for fewer in range(1, n))


def test_a_leg_no_staircase_can_pass_is_blocked_and_named():
    # the second leg runs down a diagonal corridor exactly as wide as the clearance allows
    path = Polyline(np.array([[-1.0, 0.0], [0.0, 0.0], [2.0, 2.0]]))
    p, q = path.legs[1]
    walls = (wall(p, q, 0.1, 1.0, +1, gap=C), wall(p, q, 0.1, 1.0, -1, gap=C))
    world = World((-2, -2), (4, 4), walls, POINT_ROBOT, C)
    assert world.segments_clear(path.points[:-1], path.points[1:]).all()
    with pytest.raises(MecaplanError) as info:
        DecompositionController("auto", max_steps_per_leg=64).staircases(path, 0.0, world)
    assert info.value.code == "STAIRCASE_BLOCKED" and info.value.field == "legs.1"


def test_a_step_cap_over_the_budget_is_blocked():
    path = Polyline(np.array([[0.0, 0.0], [1.0, 0.5]]))
    world = World((-2, -2), (4, 4), (), POINT_ROBOT, C)
    controller = DecompositionController("auto", max_step_m=0.01, max_steps_per_leg=100)
    with pytest.raises(MecaplanError) as info:
        controller.staircases(path, 0.0, world)
    assert info.value.code == "STAIRCASE_BLOCKED" and info.value.field == "legs.0"


@pytest.mark.parametrize("segments", ["auto", 3])
def test_max_step_caps_every_step(segments):
    world = hugging_world(2, 0.0)
    path = plan(world, (0.4, 0.4), (5.6, 3.6), "auto", seed=2).polyline
    stairs = DecompositionController(segments, max_step_m=0.3).staircases(path, 0.0, world)
    for stair in stairs:
        assert stair.step.a <= 0.3 * (1 + 1e-12)
        assert stair.parameters.n >= (3 if segments == 3 else 1)


def test_explicit_n_is_the_papers_staircase():
    path = Polyline(np.array([[0.0, 0.0], [3.0, 1.0]]))
    world = squeezed(*path.legs[0], split=0.4)
    (stair,) = DecompositionController(5).staircases(path, 0.0, world)
    assert stair.parameters.n == 5 and set(stair.orders) == {"xy"}


def test_auto_needs_the_world_and_its_heading():
    path = Polyline(np.array([[0.0, 0.0], [1.0, 0.5]]))
    with pytest.raises(InvalidParameter) as info:
        DecompositionController("auto").schedule(path, ROBOT)
    assert info.value.field == "n"
    world = World((-2, -2), (4, 4), (), POINT_ROBOT, C, heading=0.3)
    with pytest.raises(InvalidParameter) as info:
        DecompositionController("auto").schedule(path, ROBOT, 0.0, world)
    assert info.value.field == "heading"


@pytest.mark.parametrize("kwargs,field", [
    (dict(segments="five"), "n"), (dict(segments=0), "n"),
    (dict(segments=10, max_steps_per_leg=5), "n"), (dict(max_step_m=0.0), "max_step_m"),
    (dict(max_steps_per_leg=0), "max_steps_per_leg"),
])
def test_bad_controller_parameters_name_the_parameter(kwargs, field):
    with pytest.raises(InvalidParameter) as info:
        DecompositionController(**kwargs)
    assert info.value.field == field


def test_y_first_steps_are_driven_y_first():
    orders = ("yx", "xy", "yx")
    stair = Staircase.from_coordinates((0, 0), (0.6, 0.3), 3, 10.0, orders=orders)
    roll = schedule.rollout(stair.schedule(ROBOT), ROBOT).positions
    assert np.allclose(roll, stair.corners, atol=1e-12)
    assert np.allclose(roll[1], (0.0, 0.1)) and np.allclose(roll[3], (0.4, 0.1))
    ramped = schedule.rollout(stair.schedule(ROBOT, ramped=True), ROBOT).positions
    assert np.all(np.min(np.linalg.norm(ramped[None] - stair.corners[:, None], axis=2),
                         axis=1) < 1e-9)
    with pytest.raises(InvalidParameter):
        Staircase.from_coordinates((0, 0), (0.6, 0.3), 3, 10.0, orders=("xy", "yx"))


def test_leg_payload_keeps_v1_in_world_axes_and_adds_the_robot_frame():
    heading = math.pi / 6
    stair = Staircase.from_coordinates((1.0, 2.0), (2.0, 2.5), 4, 10.0, heading,
                                       ("xy", "yx", "yx", "xy"))
    leg = leg_payload(stair)
    world_step = np.array([1.0, 0.5]) / 4
    assert leg["start"] == [1.0, 2.0] and leg["end"] == [2.0, 2.5] and leg["segments"] == 4
    assert leg["length"] == pytest.approx(math.hypot(1.0, 0.5))
    assert leg["beta_deg"] == pytest.approx(math.degrees(math.atan2(0.5, 1.0)))
    assert (leg["c"], leg["b"]) == pytest.approx(tuple(world_step))
    assert leg["a"] == pytest.approx(np.linalg.norm(world_step))
    assert leg["move_orders"] == ["xy", "yx", "yx", "xy"]
    robot = leg["robot_frame"]
    assert robot["beta_deg"] == pytest.approx(leg["beta_deg"] - 30.0)
    turned = np.array([[math.cos(heading), -math.sin(heading)],
                       [math.sin(heading), math.cos(heading)]]) @ (robot["c"], robot["b"])
    assert turned == pytest.approx(world_step)


def test_auto_keeps_the_corners_inside_the_bounds():
    # turned 45 degrees, a leg along the world x axis zigzags across a 0.4 m strip
    world = World((-0.1, 0.3), (2.1, 0.7), (), POINT_ROBOT, 0.0, heading=math.pi / 4)
    path = Polyline(np.array([[0.0, 0.5], [2.0, 0.5]]))
    (stair,) = DecompositionController("auto").staircases(path, math.pi / 4, world)
    assert stair.parameters.n > 1
    assert np.all((stair.corners >= world.bounds_min) & (stair.corners <= world.bounds_max))
