import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from bench.optimal import aisle_case
from bench.worlds import random_world
from planners.control import base as schedule
from planners.control.direct import DirectController
from planners.control.metrics import measure
from planners.control.optimal import (
    EXACT_IPOPT,
    OptimalController,
    _leg_rows,
    corridor,
)
from planners.geometry.footprint import Footprint
from planners.geometry.polyline import Polyline
from planners.geometry.world import Circle, Rectangle, World
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.motion_profile import rest_to_rest_time
from tests.support.geometry import twist_step

ROBOT = Robot()
CORNER = Polyline(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]))
BOX = Rectangle((0.6, 0.4), (1.6, 1.6))  # inside the corner: the blend must not cut it
WORLD = World((-1.0, -1.0), (4.0, 4.0), (BOX,), ROBOT.outline, 0.05)
DIAGONAL = Polyline(np.array([[0.0, 0.0], [math.sqrt(2.0), math.sqrt(2.0)]]))
ARC_ERROR = 1e-5  # the body's discs as 256-gons lie inside them by at most this


def swept_clearance(sched: schedule.WheelSchedule, world: World) -> float:
    """Independent of the world's configuration space: each convex body part at both ends of
    every (straight, heading held) move, their hull is what it sweeps; distance to the box."""
    roll = schedule.rollout(sched, ROBOT)
    box = shapely.box(*BOX.min, *BOX.max)
    best = math.inf
    for part in ROBOT.outline.parts:
        single = type(ROBOT.outline)("part", (part,))
        shapes = [single.shape((x, y, world.heading), quad_segs=64) for x, y in roll.positions]
        for a, b in zip(shapes[:-1], shapes[1:], strict=True):
            best = min(best, shapely.union(a, b).convex_hull.distance(box))
    return best


def test_optimal_blends_a_corner_faster_than_direct_and_keeps_the_body_clear():
    sched, stats = OptimalController().run(CORNER, ROBOT, 0.0, WORLD)
    direct = DirectController().schedule(CORNER, ROBOT, 0.0)
    assert not stats.fallback and stats.reason is None
    assert sched.duration <= direct.duration and sched.duration < 0.95 * direct.duration
    metrics = measure(sched, ROBOT, CORNER, WORLD)
    assert np.allclose(metrics.end_point, CORNER.points[-1], atol=1e-5)
    assert metrics.keeps_clearance
    assert swept_clearance(sched, WORLD) >= WORLD.clearance - ARC_ERROR
    assert metrics.peak_wheel_speed <= ROBOT.max_wheel_speed * (1 + 1e-6)
    assert metrics.peak_wheel_accel <= ROBOT.max_wheel_accel * (1 + 1e-6)


def test_a_box_nearer_the_corner_costs_time_and_the_clearance_still_holds():
    loose = OptimalController().run(CORNER, ROBOT, 0.0, WORLD)[0]
    tight_world = World((-1.0, -1.0), (4.0, 4.0), (Rectangle((0.6, 0.25), (1.64, 1.6)),),
                        ROBOT.outline, 0.05)
    tight, stats = OptimalController().run(CORNER, ROBOT, 0.0, tight_world)
    assert not stats.fallback
    assert tight.duration > loose.duration
    assert measure(tight, ROBOT, CORNER, tight_world).keeps_clearance


def test_free_heading_turns_on_a_diagonal_leg_and_beats_held():
    held, held_stats = OptimalController().run(DIAGONAL, ROBOT, 0.0)
    free, free_stats = OptimalController("free").run(DIAGONAL, ROBOT, 0.0)
    assert not free_stats.fallback and free_stats.heading == "free"
    assert free.duration < held.duration - 0.1
    roll = schedule.rollout(free, ROBOT)
    assert np.max(np.abs(roll.headings)) > math.radians(10)  # it did turn
    assert roll.headings[-1] == pytest.approx(0.0, abs=1e-6)  # and turned back
    assert np.allclose(roll.positions[-1], DIAGONAL.points[-1], atol=1e-5)
    assert np.max(np.abs(free.speeds)) <= ROBOT.max_wheel_speed * (1 + 1e-6)


def test_free_heading_ends_at_the_goal_heading():
    sched, stats = OptimalController("free", goal_heading=0.5).run(DIAGONAL, ROBOT, 0.0)
    assert not stats.fallback
    assert schedule.rollout(sched, ROBOT).headings[-1] == pytest.approx(0.5, abs=1e-6)


def poses_along(sched: schedule.WheelSchedule, per_interval: int) -> np.ndarray:
    """(x, y, yaw) at evenly spread times within every interval: each runs at a constant body
    twist, so the reference point moves on a circular arc, integrated here in closed form."""
    roll = schedule.rollout(sched, ROBOT)
    twists = kinematics.forward(ROBOT, sched.speeds)
    poses = []
    for (x, y), yaw, (vx, vy, wz), step in zip(roll.positions, roll.headings, twists,
                                               sched.durations, strict=False):
        for tau in np.linspace(0.0, step, per_interval, endpoint=False):
            dx, dy = twist_step(vx, vy, wz, tau)
            c, s = math.cos(yaw), math.sin(yaw)
            poses.append((x + c * dx - s * dy, y + s * dx + c * dy, yaw + wz * tau))
    return np.array(poses + [(*roll.positions[-1], roll.headings[-1])])


def test_free_heading_keeps_the_turned_body_clear_and_its_bound_is_one():
    side_box = Rectangle((1.0, -0.3), (1.6, 0.2))
    world = World((-1.0, -1.0), (3.0, 3.0), (side_box,), ROBOT.outline, 0.05)
    sched, stats = OptimalController("free").run(DIAGONAL, ROBOT, 0.0, world)
    assert not stats.fallback and stats.heading == "free"
    box = shapely.box(*side_box.min, *side_box.max)
    least = min(ROBOT.outline.shape(tuple(pose), quad_segs=64).distance(box)
                for pose in poses_along(sched, 20))
    assert least >= world.clearance
    assert stats.min_clearance_m <= least + ARC_ERROR  # a lower bound of the true clearance


def test_a_held_heading_asked_to_end_at_another_heading_says_it_keeps_the_start_heading():
    """goal.theta is for free-heading motion; held, it cannot be reached, and the answer says
    so rather than leave final_heading "goal" to read as if it were."""
    sched, stats = OptimalController(goal_heading=1.0).run(CORNER, ROBOT, 0.0, WORLD)
    assert stats.heading == "held" and abs(stats.final_heading_rad) < 1e-9
    assert "goal.theta" in stats.heading_reason and "free-heading" in stats.heading_reason
    assert OptimalController(goal_heading=2 * math.pi).run(CORNER, ROBOT, 0.0, WORLD)[
        1].heading_reason is None  # the start heading itself, a turn later


def test_fallback_is_flagged_and_is_direct_when_the_solver_cannot_finish():
    sched, stats = OptimalController(max_iter=1).run(CORNER, ROBOT, 0.0, WORLD)
    direct = DirectController().schedule(CORNER, ROBOT, 0.0)
    assert stats.fallback and stats.reason.startswith("solver")
    assert np.array_equal(sched.times, direct.times)
    assert np.array_equal(sched.speeds, direct.speeds)
    assert stats.duration_s == direct.duration



@pytest.mark.parametrize("end", [(3.0, 0.0), (2.0, 2.0), (1.0, -3.0), (0.3, 0.0), (15.0, 0.0)])
def test_a_straight_leg_is_driven_at_the_least_time_and_is_not_called_a_fallback(end):
    """On one leg nothing beats the rest-to-rest profile over the robot-frame L1 distance, so
    the optimum is that profile: the shrunk limits of the NLP only approach it, and that is no
    failure to report."""
    leg = Polyline(np.array([[0.0, 0.0], end]))
    sched, stats = OptimalController().run(leg, ROBOT, 0.0)
    bound = rest_to_rest_time(float(np.sum(np.abs(leg.points[-1]))), ROBOT.max_speed,
                              ROBOT.wheel_radius * ROBOT.max_wheel_accel)
    assert not stats.fallback and stats.reason is None
    assert sched.duration == pytest.approx(bound, rel=1e-9)
    assert np.allclose(schedule.rollout(sched, ROBOT).positions[-1], leg.points[-1], atol=1e-9)

def test_on_open_floor_a_monotone_corner_takes_the_least_time_any_motion_can():
    """With the heading held no motion covers the L1 distance |d|_1 faster than a rest-to-rest
    profile at r w_max and r alpha (the wheel diamond's limits along the sign direction);
    on a monotone path without obstacles the blend can reach that bound, and direct cannot."""
    sched, stats = OptimalController().run(CORNER, ROBOT, 0.0)
    speed, accel = ROBOT.max_speed, ROBOT.wheel_radius * ROBOT.max_wheel_accel
    bound = rest_to_rest_time(float(np.sum(np.abs(CORNER.points[-1] - CORNER.points[0]))),
                              speed, accel)
    assert not stats.fallback
    assert sched.duration >= bound * (1 - 1e-9)
    assert sched.duration <= bound * 1.001 < 0.95 * stats.direct_duration_s


def test_a_leg_that_crosses_between_two_obstacles_is_split_and_still_blended():
    """The middle leg touches one disc at its start and the other, on the opposite side, at its
    end: its separating half-planes leave a region of zero width, so the leg is cut in thirds;
    the motion must still be faster than direct and keep the clearance."""
    robot = Robot(footprint=Footprint.circle(0.3))
    reach = 0.4 + 0.3 + 0.05  # disc radius + robot radius + clearance: the leg grazes both
    world = World((-3.0, -3.0), (5.0, 3.0), (Circle((0.0, reach), 0.4),
                                             Circle((2.0, -reach), 0.4)), robot.outline, 0.05)
    path = Polyline(np.array([[-2.0, -1.0], [0.0, 0.0], [2.0, 0.0], [4.0, 1.0]]))
    assert np.all(world.segments_clear(path.points[:-1], path.points[1:]))
    _, region = _leg_rows(world, path.points[1], path.points[2])
    assert region.area < 1e-9  # the premise: the unsplit middle region has no width
    assert len(corridor(world, path).points) > len(path.points)
    sched, stats = OptimalController().run(path, robot, 0.0, world)
    assert not stats.fallback, stats.reason
    assert sched.duration < 0.95 * stats.direct_duration_s
    metrics = measure(sched, robot, path, world)
    assert metrics.keeps_clearance
    assert np.allclose(metrics.end_point, path.points[-1], atol=1e-5)


def test_a_taut_path_keeps_its_optimum_though_ipopt_relaxes_its_bounds():
    """Bench suite world 3 on its frozen polyline (taut: corners on the rows), by IPOPT (auto's
    fatrop keeps the clearance there itself): IPOPT's answer comes back 1e-8 m inside the
    clearance, and the optimum was refused for direct's (world 109 did so before the
    velocity-change form). Solved once more without bound relaxation it keeps the exact
    clearance and beats direct."""
    frozen = json.loads((Path(__file__).parents[1] / "bench" / "frozen"
                         / "optimal_polylines.json").read_text())
    world = random_world(np.random.default_rng(3), ROBOT.outline)
    path = Polyline(np.array(frozen["suite:3"]["points"]))
    sched, stats = OptimalController(solver="ipopt").run(path, ROBOT, 0.0, world)
    assert not stats.fallback, stats.reason
    assert stats.solver == EXACT_IPOPT
    assert stats.duration_s < stats.direct_duration_s
    clearance = measure(sched, ROBOT, path, world).min_clearance_m
    assert clearance >= world.clearance - 1e-9


@pytest.mark.parametrize("solver", ["auto", "ipopt"])
def test_a_held_solve_that_stalled_on_collapsed_intervals_converges(solver):
    """bench/optimal.py's aisle world 8 on the path the planner gave it: posed on each
    interval's acceleration, IPOPT from direct's motion stopped at its iteration cap (the
    optimum fell back to direct, 18 % slower) and fatrop failed; posed on the velocity change,
    both converge."""
    world, _, _ = aisle_case(8, ROBOT)
    path = Polyline(np.array([
        [2.7392516732146177, 1.5142904971022595], [3.1878971398388725, 1.225],
        [4.677635669378718, 1.225], [4.741123372229782, 1.2679834136385473],
        [5.831966903504399, 3.9951172114924582], [5.856178214446555, 4.024784285522527],
        [7.247271750898637, 4.940837776129947], [7.275710035150748, 4.984455014384323],
        [7.677984264894453, 7.36946311366883]]))
    sched, stats = OptimalController(solver=solver).run(path, ROBOT, 0.0, world)
    assert not stats.fallback, stats.reason
    assert stats.solver.startswith("fatrop" if solver == "auto" else "ipopt")
    assert stats.iterations <= 100
    assert stats.duration_s < 0.9 * stats.direct_duration_s
    assert measure(sched, ROBOT, path, world).min_clearance_m >= world.clearance - 1e-9


def test_every_corridor_region_keeps_the_clearance_where_the_path_is_far_from_the_origin():
    """Bench suite world 1024 on the path the planner gave it: a half-plane was drawn as a
    square too small for a region 10 m out on the diagonal (its size bounded the corners'
    coordinates, not their distances), so the cut lost the leg's region and dropped the row of
    the piece the leg touches; the optimum came 2 cm inside the clearance there and fell back
    to direct, 23 % slower."""
    world = random_world(np.random.default_rng(1024), ROBOT.outline)
    path = Polyline(np.array([
        [0.7583835697810272, 1.0058762927776996], [3.219279772068516, 3.000774231513591],
        [4.088151961186747, 3.156351249530183], [5.49814463084757, 3.9141194440219276],
        [7.839596233752731, 6.270710785533636], [7.896147622477644, 6.40786255102023],
        [7.896147622477644, 6.854765140899558], [7.743759034285472, 7.232314779126269],
        [7.743759034285472, 7.569631901394141], [7.846871204137933, 8.058390151805714],
        [7.869920814794569, 8.095601528494276], [9.055033905598671, 9.033656825867421]]))
    lanes = corridor(world, path)
    along, across = np.meshgrid(np.linspace(-0.5, 0.5, 41), np.linspace(-0.5, 0.5, 401))
    for j, width in enumerate(lanes.widths):
        a, b = lanes.points[j], lanes.points[j + 1]
        unit = (b - a) / np.linalg.norm(b - a)
        t = along.ravel() * (1.0 + np.linalg.norm(b - a)) + 0.5 * np.linalg.norm(b - a)
        points = a + t[:, None] * unit + across.ravel()[:, None] * np.array([-unit[1], unit[0]])
        inside = np.all(points @ lanes.normals[j, :width].T >= lanes.offsets[j, :width], axis=1)
        assert inside.any(), j
        gaps = world.segments_clearance(points[inside], points[inside])
        assert gaps.min() >= world.clearance - 1e-9, (j, points[inside][np.argmin(gaps)])
    stats = OptimalController().run(path, ROBOT, 0.0, world)[1]
    assert not stats.fallback, stats.reason


def test_legs_of_a_warehouse_aisle_are_driven_at_their_optimum():
    """Two 20 m legs round a block: with four intervals per leg of at most H_MAX_HELD each,
    no leg of more than about 15 s could be driven (Infeasible_Problem_Detected, then direct);
    intervals now follow the leg's time."""
    path = Polyline(np.array([[1.0, 1.0], [21.0, 1.0], [21.0, 21.0]]))
    world = World((0.0, 0.0), (25.0, 25.0), (Rectangle((3.0, 3.0), (19.0, 19.0)),),
                  ROBOT.outline, 0.1)
    sched, stats = OptimalController().run(path, ROBOT, 0.0, world)
    assert not stats.fallback, stats.reason
    assert stats.duration_s < stats.direct_duration_s
    assert measure(sched, ROBOT, path, world).min_clearance_m >= world.clearance - 1e-9


def test_free_heading_warm_starts_from_a_held_optimum_with_more_intervals_on_a_long_leg():
    """An 11 m leg takes more than HELD_LEG_S with direct, so the held optimum has eight
    intervals there: the turning warm starts resample it by its own counts (they assumed four a
    region, and the zip of regions raised)."""
    path = Polyline(np.array([[1.0, 1.0], [12.0, 1.0], [12.0, 4.0]]))
    sched, stats = OptimalController(heading_mode="free").run(path, ROBOT, 0.0, None)
    assert not stats.fallback, stats.reason
    assert stats.heading == "free", stats.heading_reason
    assert stats.duration_s < stats.direct_duration_s
