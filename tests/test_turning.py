"""The turning robot (issue 22): the free-heading optimum with the real body in the NLP, its
certified clearance, its final heading and fallback, the rotation's drive calibration, and the
MPC following a turning reference in MuJoCo."""

import math

import httpx
import numpy as np
import pytest
import shapely

from bench.optimal import bearing_case
from planners.control import base as schedule
from planners.control.base import Goal
from planners.control.metrics import TURN_SAMPLE_M, measure
from planners.control.mpc import MpcController
from planners.control.optimal import RAISED, TURN_SAMPLES, OptimalController, _least_vertices
from planners.geometry.polyline import Polyline
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.paths.global_path import plan
from planners.robot import kinematics
from planners.robot.body import Robot
from sim.calibration import GAIN_RANGE, calibration
from sim.closed_loop import closed_loop
from sim.validate import validate
from tests.support.geometry import twist_step
from tests.test_optimal import ARC_ERROR

ROBOT = Robot()
CLEARANCE = 0.05
DENSE_M = 2e-4  # the independent check's sampling: no point of the body moves more between


def aisle(half_width: float, length: float = 3.0) -> tuple[World, Polyline]:
    """A straight aisle at 45 degrees, walls `half_width` from its centre line, and the path
    along that line. The body at heading 0 reaches 0.315 m across it, its disc 0.325 m."""
    along, across = np.array([1.0, 1.0]) / math.sqrt(2), np.array([-1.0, 1.0]) / math.sqrt(2)
    walls = []
    for side in (1, -1):
        inner = side * half_width * across
        outer = side * (half_width + 0.2) * across
        ends = (-0.5 * along, (length + 0.5) * along)
        walls.append(PolygonObstacle(tuple(map(tuple, [ends[0] + inner, ends[1] + inner,
                                                       ends[1] + outer, ends[0] + outer]))))
    world = World((-1.5, -1.5), (3.5, 3.5), tuple(walls), ROBOT.outline, CLEARANCE)
    return world, Polyline(np.array([[0.0, 0.0], length * along]))


# 2 cm wider than the held body needs, 3 mm too narrow for the disc that holds it at any yaw.
AISLE, AISLE_PATH = aisle(0.315 + CLEARANCE + 0.007)


def dense_clearance(sched: schedule.WheelSchedule, world: World) -> float:
    """Independent of the controller and the metrics: the outline as a fine polygon at poses
    integrated in closed form (each interval a constant twist), no point of the body moving
    more than DENSE_M between two."""
    roll = schedule.rollout(sched, ROBOT)
    twists = kinematics.forward(ROBOT, sched.speeds)
    travel = np.hypot(twists[:, 0], twists[:, 1]) + np.abs(twists[:, 2]) * ROBOT.outline.reach
    poses = []
    for (x, y), yaw, (vx, vy, wz), step, moved in zip(roll.positions, roll.headings, twists,
                                                      sched.durations, travel * sched.durations,
                                                      strict=False):
        tau = np.linspace(0.0, step, int(np.ceil(moved / DENSE_M)) + 1)
        dx, dy = twist_step(vx, vy, wz, tau)
        poses.append(np.column_stack([x + math.cos(yaw) * dx - math.sin(yaw) * dy,
                                      y + math.sin(yaw) * dx + math.cos(yaw) * dy, yaw + wz * tau]))
    poses = np.vstack(poses)
    outline = np.asarray(ROBOT.outline.shape(quad_segs=64).exterior.coords)
    walls = shapely.union_all([shapely.Polygon(o.points) for o in world.obstacles])
    least = math.inf
    for chunk in np.array_split(poses, max(1, len(poses) // 2000)):
        c, s = np.cos(chunk[:, 2])[:, None], np.sin(chunk[:, 2])[:, None]
        ring = np.stack([c * outline[:, 0] - s * outline[:, 1] + chunk[:, 0:1],
                         s * outline[:, 0] + c * outline[:, 1] + chunk[:, 1:2]], axis=2)
        least = min(least, float(np.min(shapely.distance(shapely.polygons(ring), walls))))
    return least


@pytest.fixture(scope="module")
def aisle_runs():
    held = OptimalController().run(AISLE_PATH, ROBOT, 0.0, AISLE)
    free = OptimalController("free").run(AISLE_PATH, ROBOT, 0.0, AISLE)
    return held, free


def test_in_an_aisle_too_narrow_for_the_disc_the_real_body_turns_and_is_faster(aisle_runs):
    (held, held_stats), (free, stats) = aisle_runs
    assert stats.heading == "free" and not stats.fallback and stats.heading_reason is None
    assert free.duration < held.duration
    roll = schedule.rollout(free, ROBOT)
    assert np.max(np.abs(roll.headings)) > math.radians(10)  # it turned in the aisle
    assert roll.headings[-1] == pytest.approx(0.0, abs=1e-6)  # and back to the start heading
    assert np.allclose(roll.positions[-1], AISLE_PATH.points[-1], atol=1e-5)
    assert np.max(np.abs(free.speeds)) <= ROBOT.max_wheel_speed * (1 + 1e-6)


def test_the_certified_clearance_is_within_a_millimetre_below_the_truth(aisle_runs):
    _, (free, stats) = aisle_runs
    truth = dense_clearance(free, AISLE)  # within DENSE_M / 2 above the true least distance
    bound = stats.min_clearance_m
    assert bound >= CLEARANCE  # enforced in the NLP, kept at every instant
    assert bound <= truth + ARC_ERROR
    assert truth - 0.5 * DENSE_M <= bound + 0.5 * TURN_SAMPLE_M + ARC_ERROR
    metrics = measure(free, ROBOT, AISLE_PATH, AISLE)  # the metrics certify it the same way
    assert metrics.min_clearance_m == pytest.approx(bound) and metrics.keeps_clearance


def test_a_free_final_heading_ends_where_it_says_and_no_slower():
    sched, stats = OptimalController("free", final_heading="free").run(AISLE_PATH, ROBOT, 0.0,
                                                                       AISLE)
    back, _ = OptimalController("free").run(AISLE_PATH, ROBOT, 0.0, AISLE)
    end = schedule.rollout(sched, ROBOT).headings[-1]
    assert stats.final_heading == "free" and stats.heading == "free"
    assert end == pytest.approx(stats.final_heading_rad, abs=1e-9)
    assert abs(end) > math.radians(10)  # it stays turned: lined up with the aisle
    assert sched.duration <= back.duration
    assert measure(sched, ROBOT, AISLE_PATH, AISLE).keeps_clearance


def test_the_held_optimum_is_returned_and_flagged_when_turning_is_not_faster():
    along_x = Polyline(np.array([[0.0, 0.0], [2.0, 0.0]]))  # a body axis already lines up
    held, held_stats = OptimalController().run(along_x, ROBOT, 0.0)
    sched, stats = OptimalController("free").run(along_x, ROBOT, 0.0)
    assert stats.heading == "held" and stats.heading_reason.startswith("not faster")
    assert sched.duration == held.duration
    assert np.max(np.abs(schedule.rollout(sched, ROBOT).headings)) <= 1e-12  # rounding


def test_the_drive_calibrates_its_rotation():
    drive = calibration(ROBOT)
    assert GAIN_RANGE[0] <= drive.turn_gain <= GAIN_RANGE[1]
    assert (drive.turn_gain, drive.turn_loss) != (1.0, 0.0)


def test_a_turn_of_more_than_45_degrees_passes_in_mujoco_open_and_closed_loop():
    """The optimum turning to a goal heading past 45 degrees, driven open loop, and the MPC
    following it (its reference heading at each time) open and closed loop."""
    path = Polyline(np.array([[0.0, 0.0], [2.0, 1.0]]))
    world = World((-1.0, -1.0), (3.5, 2.5), (), ROBOT.outline, CLEARANCE)
    goal = Goal(2.0, 1.0, 0.9)
    optimal = OptimalController("free").motion(path, ROBOT, world, goal)
    tracked = MpcController(reference=OptimalController("free")).motion(path, ROBOT, world,
                                                                        goal)
    for motion in (optimal, tracked):
        roll = schedule.rollout(motion.schedule, ROBOT)
        assert roll.headings[-1] == pytest.approx(0.9, abs=1e-3) and 0.9 > math.radians(45)
    runs = [validate(optimal.schedule, world, ROBOT, path),
            validate(tracked.schedule, world, ROBOT, path),
            closed_loop(tracked.feedback(), tracked.schedule, world, ROBOT, path)]
    for run in runs:
        assert run.passed, run.failures
        assert run.yaw_drift_rad <= math.radians(1.0)
    assert runs[2].mode == "closed_loop"


def test_a_turn_round_an_obstacle_ramps_its_wheels_and_passes_open_loop():
    """The README's case study turning to 1 rad round its obstacle (57 degrees): held at one
    constant twist per interval, the wheels stepped by up to alpha h between intervals, past
    what the motors follow, and the yaw trailed by 0.024 rad, over the 1-degree tolerance."""
    world = World((-1.0, -1.5), (2.5, 1.0), (Circle((0.75, 0.0), 0.0),), ROBOT.outline, 0.27)
    path = plan(world, (0.0, 0.0), (1.5, -0.5)).polyline
    motion = OptimalController("free").motion(path, ROBOT, world, Goal(1.5, -0.5, 1.0))
    assert motion.stats.heading == "free"
    run = validate(motion.schedule, world, ROBOT, path)
    assert run.passed, run.failures
    assert run.yaw_drift_rad <= 0.5 * math.radians(1.0)


def test_final_heading_free_is_refused_with_a_goal_heading_or_a_held_heading(url):
    base = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.0, "y": 1.0, "theta": 0.3},
            "controllers": ["optimal"], "validate": False}
    for optimal in ({"heading": "free", "final_heading": "free"}, {"final_heading": "free"}):
        reply = httpx.post(f"{url}/v1/plans", json=base | {"optimal": optimal}, timeout=120)
        assert reply.status_code == 422
        assert "optimal.final_heading" in [e["field"] for e in reply.json()["errors"]]


def test_the_service_reports_the_turning_solve(url):
    body = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": 1.5},
            "controllers": ["optimal", "mpc"], "validate": False,
            "optimal": {"heading": "free", "final_heading": "free"},
            "mpc": {"reference": "optimal"}}
    reply = httpx.post(f"{url}/v1/plans", json=body, timeout=300)
    assert reply.status_code == 200, reply.text
    controllers = reply.json()["controllers"]
    stats = controllers["optimal"]["metrics"]["optimal"]
    assert stats["heading"] == "free" and stats["final_heading"] == "free"
    assert stats["heading_reason"] is None and stats["warm_start"] in ("held", "legs")
    # the MPC follows the turning optimum, not the held one
    mpc = controllers["mpc"]["metrics"]["mpc"]
    assert mpc["reference_solve"]["duration_s"] == pytest.approx(stats["duration_s"])


# bench/optimal.py's bearings world 1122 on the path plan(..., "auto") gave it (19 legs)
BEARINGS_1122 = np.array([
    [6.214535455485507, 7.984811193806507],
    [5.764769738739996, 6.597160908187595],
    [5.735672873569002, 6.566477302147337],
    [3.9516667375144072, 5.373995119778064],
    [3.0650986178281894, 5.1501809850186175],
    [2.9994023647439345, 5.121414456494798],
    [2.908893927691927, 5.062353724263951],
    [2.8201415860002506, 4.948411393356923],
    [2.773220280606014, 4.811816283530899],
    [2.773220280606014, 4.403025538758252],
    [2.7855048522413868, 4.330912246268545],
    [2.809725079737868, 4.261886032161226],
    [2.845193041718907, 4.197907431622591],
    [2.8909013500733445, 4.140793613668033],
    [2.9455517625609864, 4.092166768521538],
    [3.0075920564790066, 4.053408032931528],
    [3.421746378863801, 3.8833240407425205],
    [4.135707012424675, 3.163612000849862],
    [4.149798499792857, 3.126949852847041],
    [4.562291753844274, 0.5665842661379501]])


def test_a_turning_motion_just_short_of_the_clearance_is_raised_not_dropped():
    """Its turning optimum, from either warm start, came 0.8 mm inside the clearance by its
    certified bound (the arc bound of the NLP is for an interval's twist held; the twist
    ramps), so the held optimum was returned, flagged. Solved once more from itself with its
    rows raised by the shortfall, it turns, keeps the clearance by its certified bound and is
    faster than the held optimum."""
    world = bearing_case(1122, ROBOT)[0]
    path = Polyline(BEARINGS_1122)
    _, held = OptimalController().run(path, ROBOT, 0.0, world)
    _, free = OptimalController("free").run(path, ROBOT, 0.0, world)
    assert free.heading == "free", free.heading_reason
    assert free.solver.endswith(RAISED)
    assert free.min_clearance_m >= world.clearance
    assert free.duration_s < held.duration_s


def test_the_vertex_rows_left_out_are_implied_at_every_heading_in_range():
    """A part's row n . (p + R(theta) q) >= offset is kept only for the vertices q that can be
    the part's least term at a heading in range: densely between the samples too, the least
    over the kept vertices is the least over all (so the rows left out cannot bind)."""
    rng, dropped = np.random.default_rng(5), 0
    for _ in range(200):
        core = rng.uniform(-0.3, 0.3, (int(rng.integers(2, 7)), 2))
        angle = rng.uniform(0.0, 2 * math.pi)
        n = np.array([math.cos(angle), math.sin(angle)])
        low = rng.uniform(-math.pi, math.pi)
        angles = low + np.linspace(0.0, rng.uniform(0.1, math.pi / 2), TURN_SAMPLES)
        kept = _least_vertices(core, n, angles)
        dense = np.linspace(angles[0], angles[-1], 20 * TURN_SAMPLES)
        c, s = np.cos(dense)[:, None], np.sin(dense)[:, None]  # (headings, vertices) below
        turned = (c * core[:, 0] - s * core[:, 1]) * n[0] + (s * core[:, 0] + c * core[:, 1]) * n[1]
        assert np.allclose(turned[:, kept].min(axis=1), turned.min(axis=1), atol=1e-12)
        dropped += len(core) - len(kept)
    assert dropped > 200  # and rows are left out


# An outsider's world (session 38): its path, planned at the clearance and the default 2 cm
# execution margin, passes between a circle and a rectangle with about 1 cm to spare.
SQUEEZE = World((-1.0, -1.0), (7.0, 5.0), (
    Circle((1.5, 1.0), 0.4), Rectangle((2.6, 1.5), (3.4, 2.5)), Circle((4.5, 3.0), 0.45),
    Rectangle((0.5, 2.0), (1.5, 3.0)), Rectangle((3.5, 0.0), (4.5, 0.8)),
    Circle((2.2, -0.3), 0.35), Circle((5.5, 2.0), 0.4), Rectangle((1.8, 3.5), (3.0, 4.2))),
    ROBOT.outline, 0.12)
SQUEEZE_PATH = np.array([
    [0.0, 0.0],
    [0.7995923403359925, 1.4817902445854934],
    [0.9181989433955381, 1.597715842350138],
    [1.0287764083465856, 1.6541599555794577],
    [1.1070161400993466, 1.6801723393406252],
    [1.1882785248369394, 1.6941195455283062],
    [1.7807278331406702, 1.7053642366117456],
    [1.8151338018928151, 1.7146467039693973],
    [1.8462687634788462, 1.7319830545962105],
    [1.8722801043787571, 1.7563417292442298],
    [1.891620080212279, 1.7862733215970972],
    [2.2126704106484554, 2.7262889721471657],
    [2.2551306440303183, 2.7717223107869433],
    [3.331983516415541, 3.2228790562292753],
    [3.947689334649336, 3.6735146077929044],
    [4.083755612446589, 3.7288409528771136],
    [6.0, 4.0]])


def test_a_path_taut_through_a_gap_turns_with_the_least_bulge_there():
    """The turning NLP's rows were raised by a fixed 4 mm for the arcs' bulge: in a gap the
    held path passes with less to spare than twice that, it was Infeasible_Problem_Detected
    from both warm starts and the held optimum was returned. Each node's allowance is now the
    bulge of its own intervals' arcs, small where the body passes straight: it turns, keeps
    the clearance by its certified bound and is faster than the held optimum."""
    path = Polyline(SQUEEZE_PATH)
    assert np.min(SQUEEZE.segments_clearance(path.points[:-1], path.points[1:])) < 0.1201
    _, held = OptimalController().run(path, ROBOT, 0.0, SQUEEZE)
    _, free = OptimalController("free").run(path, ROBOT, 0.0, SQUEEZE)
    assert free.heading == "free", free.heading_reason
    assert free.min_clearance_m >= SQUEEZE.clearance
    assert free.duration_s < held.duration_s
