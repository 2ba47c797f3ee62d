import math

import mujoco
import numpy as np
import pytest
import shapely

from bench.sim_speed import comb_points
from planners import paper
from planners.control.base import WheelSchedule, rollout
from planners.control.decomposition import DecompositionController
from planners.control.direct import DirectController
from planners.geometry.polyline import Polyline
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.robot.body import ROLLERS, Robot
from planners.robot.kinematics import WHEEL_ORDER, inverse
from service.planning import render
from sim import clearance, neighbourhood
from sim.calibration import Calibration
from sim.closed_loop import validate_motion
from sim.model import (
    MAX_OBSTACLE_BODIES,
    THIN_PIECE_M,
    chassis_height,
    compiled,
    obstacle_geoms,
    robot_geoms,
)
from sim.validate import TOLERANCES, judge, validate

ROBOT = Robot()
OPEN = World((-1.0, -1.0), (2.0, 2.0))


@pytest.mark.parametrize("name", list(paper.TABLE3_DESTINATIONS))
def test_table3_destinations_are_reached_with_the_decomposition(name):
    goal = np.array(paper.TABLE3_DESTINATIONS[name])
    path = Polyline(np.array([(0.0, 0.0), goal]))
    result = validate(DecompositionController(5, 10.0).schedule(path, ROBOT), OPEN, ROBOT, path)
    assert result.final_position_error_m <= 0.02
    theoretical = math.degrees(math.atan2(goal[1], goal[0]))
    assert abs(result.achieved_beta_deg[0] - theoretical) <= 1.0
    assert result.collisions == 0 and result.reason is None
    assert result.yaw_drift_rad < math.radians(1)
    assert result.energy_j > 0


def test_lateral_motion_goes_left_and_the_trajectory_is_downsampled():
    path = Polyline(np.array([(0.0, 0.0), (0.0, 0.6)]))
    result = validate(DirectController().schedule(path, ROBOT), OPEN, ROBOT, path)
    assert result.passed
    assert result.trajectory[-1, 2] == pytest.approx(0.6, abs=0.02)
    assert len(result.trajectory) <= 300
    assert np.all(np.diff(result.trajectory[:, 0]) > 0)


def test_driving_through_an_obstacle_is_a_collision():
    wall = World((-1.0, -1.0), (2.0, 2.0), (Rectangle((0.6, -0.5), (0.7, 0.5)),))
    path = Polyline(np.array([(0.0, 0.0), (1.2, 0.0)]))
    result = validate(DirectController().schedule(path, ROBOT), wall, ROBOT, path)
    assert result.collisions >= 1 and not result.passed
    assert "collision" in result.reason


def test_a_footprint_chosen_too_small_is_caught_by_the_real_chassis():
    # A point robot may pass 5 cm from the box; the real chassis (0.235 m half length) cannot.
    box = World((-1.0, -1.0), (2.0, 2.0), (Rectangle((0.4, 0.05), (0.8, 0.4)),), 0.0, 0.05)
    path = Polyline(np.array([(0.0, -0.05), (1.2, -0.05)]))
    assert box.polyline_clearance(path.points) >= box.clearance
    result = validate(DirectController().schedule(path, ROBOT), box, ROBOT, path)
    assert result.collisions >= 1 and not result.passed


def test_unstable_physics_is_a_failed_validation_not_an_exception():
    wild = WheelSchedule(times=np.array([0.0, 0.5, 1.0]),
                         speeds=np.array([[4e4, -4e4, 4e4, -4e4], [-4e4, 4e4, 4e4, -4e4]]),
                         start=np.zeros(2))
    path = Polyline(np.array([(0.0, 0.0), (1.0, 0.0)]))
    result = validate(wild, World((-50.0, -50.0), (50.0, 50.0)), ROBOT, path)
    assert not result.passed and result.reason


def test_model_is_generated_from_the_robot_and_reused():
    assert compiled(ROBOT, OPEN) is compiled(ROBOT, World((-1.0, -1.0), (2.0, 2.0)))
    big = Robot(wheel_radius=0.1, half_length=0.4, half_width=0.3)
    model = compiled(big, OPEN)
    assert model.nu == 4 and model.body("front_left_hub").pos[0] == pytest.approx(0.4)
    path = Polyline(np.array([(0.0, 0.0), (0.8, 0.3)]))
    result = validate(DirectController().schedule(path, big), OPEN, big, path)
    assert result.final_position_error_m < 0.02


def test_a_schedule_breaching_the_clearance_without_contact_fails_on_clearance():
    # The body reaches 0.175 m to the side (rollers at 0.15 m, radius 0.025 m); the box starts
    # at 0.225 m, so the robot passes 5 cm from it when 25 cm are requested.
    box = World((-1.0, -1.0), (2.0, 2.0), (Rectangle((0.5, 0.225), (1.0, 0.6)),),
                ROBOT.outline, 0.25)
    path = Polyline(np.array([(0.0, 0.0), (1.5, 0.0)]))
    assert box.polyline_clearance(path.points) == pytest.approx(0.05)
    result = validate(DirectController().schedule(path, ROBOT), box, ROBOT, path)
    assert result.collisions == 0 and not result.passed
    assert [f.criterion for f in result.failures] == ["clearance"]
    failure = render.validation(result)["failures"][0]
    assert failure["measured"] == pytest.approx(0.05, abs=0.002)
    assert failure["threshold"] == pytest.approx(0.25 - TOLERANCES.clearance_m)
    assert failure["unit"] == "m" and result.reason == failure["text"]
    assert result.min_clearance_m == pytest.approx(0.05, abs=0.002)


def test_a_clean_run_passes_with_no_failures_and_measures_the_body_not_the_centre():
    box = World((-1.0, -1.0), (2.0, 2.0), (Rectangle((0.5, 0.4), (1.0, 0.6)),),
                ROBOT.outline, 0.2)
    path = Polyline(np.array([(0.0, 0.0), (1.5, 0.0)]))
    result = validate(DirectController().schedule(path, ROBOT), box, ROBOT, path)
    assert result.passed and result.failures == () and result.reason is None
    payload = render.validation(result)
    assert payload["failures"] == [] and payload["tolerances"]["clearance_m"] > 0
    # 0.225 m from the body's side; the centre passes 0.4 m from the box
    assert result.min_clearance_m == pytest.approx(0.225, abs=0.002)


AT_REST_POSES = [(0.0, 0.0, 0.0), (0.1, -0.2, 0.7), (-0.3, 0.1, 2.0), (0.2, 0.3, -1.2)]
OBSTACLES = {"box": Rectangle((0.5, -0.3), (0.9, 0.2)), "cylinder": Circle((-0.6, 0.5), 0.15),
             "point": Circle((0.1, -0.55), 0.0)}


@pytest.mark.parametrize("pose", AT_REST_POSES)
@pytest.mark.parametrize("kind", list(OBSTACLES))
def test_at_rest_mujocos_body_distance_is_the_exact_distance_from_the_outline(kind, pose):
    x, y, heading = pose
    world = World((-2.0, -2.0), (2.0, 2.0), (OBSTACLES[kind],), ROBOT.outline, 0.0, heading)
    exact = float(world.segments_clearance([(x, y)], [(x, y)])[0])
    at_rest = WheelSchedule(times=np.array([0.0]), speeds=np.zeros((0, 4)),
                            start=np.array([x, y]), heading=heading)
    path = Polyline(np.array([(x, y), (x + 1e-3, y)]))
    result = validate(at_rest, world, ROBOT, path)
    assert result.collisions == 0
    assert result.min_clearance_m == pytest.approx(exact, abs=0.002)


def test_the_rounded_roller_ends_lie_inside_the_outline_by_at_most_half_a_millimetre():
    # Ahead of the front wheels, the nearest roller is at 90 degrees at phase 0 (the outline's
    # round end) and half a pitch off it at phase pi / ROLLERS (0.48 mm short of it).
    ahead = World((-2.0, -2.0), (2.0, 2.0), (Rectangle((0.4, 0.1), (0.6, 0.2)),), ROBOT.outline)
    exact = float(ahead.segments_clearance([(0.0, 0.0)], [(0.0, 0.0)])[0])
    at_rest = WheelSchedule(times=np.array([0.0]), speeds=np.zeros((0, 4)), start=np.zeros(2))
    path = Polyline(np.array([(0.0, 0.0), (1e-3, 0.0)]))
    for phase, most in ((0.0, 1e-4), (math.pi / ROLLERS, 5e-4)):
        measured = validate(at_rest, ahead, ROBOT, path, wheel_phase_rad=phase).min_clearance_m
        assert -1e-4 <= measured - exact <= most


def test_judge_lists_every_failed_criterion_with_value_and_threshold():
    failures = judge(None, 2, 0.221, 0.25, 0.3, 10.0, 0.05)
    assert [f.criterion for f in failures] == ["contact", "clearance", "final_error",
                                               "yaw_drift"]
    by_name = {f.criterion: f for f in failures}
    assert by_name["clearance"].measured == 0.221
    assert by_name["clearance"].threshold == pytest.approx(0.25 - TOLERANCES.clearance_m)
    assert by_name["final_error"].threshold == TOLERANCES.final_cap_m
    assert by_name["yaw_drift"].threshold == TOLERANCES.yaw_drift_rad
    assert judge(None, 0, 0.248, 0.25, 0.01, 10.0, 0.001) == ()


def test_a_tiny_move_may_end_within_the_floor_and_the_text_reads_its_figures():
    """Session 37's outsider probe: a move to (1e-6, 1e-6) had a final-error threshold of 2 %
    of 1.4 um, 28 nm, and its failure read "final error 0.000 m > 0.000 m"."""
    assert TOLERANCES.final_error_m(math.hypot(1e-6, 1e-6)) == TOLERANCES.final_floor_m
    assert judge(None, 0, 0.25, 0.25, 0.0015, math.hypot(1e-6, 1e-6), 0.0) == ()
    (missed,) = judge(None, 0, 0.25, 0.25, 0.00234, 0.01, 0.0)
    assert missed.text == "final error 2.34 mm > 2.00 mm"


def test_the_drive_calibration_removes_the_travel_shortfall():
    path = Polyline(np.array([(0.0, 0.0), (1.5, 0.0)]))
    schedule = DirectController().schedule(path, ROBOT)
    raw = validate(schedule, OPEN, ROBOT, path, drive=Calibration(1.0, 0.0))
    calibrated = validate(schedule, OPEN, ROBOT, path)
    assert raw.trajectory[-1, 1] < 1.5 * 0.995  # the model's soft contact: about 0.6 % short
    assert calibrated.trajectory[-1, 1] == pytest.approx(1.5, abs=1.5e-3)


def test_the_payload_keeps_the_v1_keys():
    path = Polyline(np.array([(0.0, 0.0), (0.3, 0.0)]))
    payload = render.validation(validate(DirectController().schedule(path, ROBOT), OPEN, ROBOT,
                                         path))
    v1 = {"simulator", "passed", "reason", "final_position_error_m", "max_deviation_m",
          "yaw_drift_rad", "min_clearance_m", "collisions", "achieved_beta_deg", "energy_j",
          "trajectory", "sim_time_s", "wall_time_s"}
    assert v1 <= payload.keys()
    added = {"failures", "tolerances", "requested_clearance_m", "drive_calibration"}
    assert added <= payload.keys()


def test_many_pieces_share_a_few_static_bodies_and_keep_their_places():
    """Structure: a comb's 996 pieces and 200 posts strewn over 40 m sit in at most
    MAX_OBSTACLE_BODIES static bodies (one per obstacle made MuJoCo's broad phase the cost),
    every geom where its piece is; and a run into the comb still collides."""
    comb = PolygonObstacle(tuple(comb_points(0.5, 0.9)))
    posts = tuple(Circle(tuple(c), 0.05) for c in
                  np.random.default_rng(5).uniform((-20.0, 3.0), (20.0, 20.0), (200, 2)))
    world = World((-21.0, -2.0), (21.0, 21.0), (comb, *posts), ROBOT.outline, 0.05)
    model = compiled(ROBOT, world)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids, _ = obstacle_geoms(model, world)
    polygons = [piece.polygon for piece in world.pieces if piece.polygon is not None]
    assert len(ids) == len(world.circles) + len(polygons) > 1000
    bodies = set(model.geom_bodyid[ids])
    assert 0 not in bodies and len(bodies) <= MAX_OBSTACLE_BODIES
    assert not robot_geoms(model)[ids].any()
    for k, geom in enumerate(ids):  # each geom where its obstacle is
        place, turn = data.geom_xpos[geom], data.geom_xmat[geom].reshape(3, 3)
        if k < len(world.circles):
            np.testing.assert_allclose(place[:2], world.circles[k, :2], atol=1e-12)
            continue
        mesh = model.geom_dataid[geom]
        first, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        corners = (model.mesh_vert[first:first + count] @ turn.T + place)[:, :2]
        bounds = np.array(polygons[k - len(world.circles)].bounds)  # a thin one widened
        np.testing.assert_allclose(np.r_[corners.min(axis=0), corners.max(axis=0)], bounds,
                                   atol=THIN_PIECE_M)
    path = Polyline(np.array([(2.0, -0.5), (2.0, 1.5)]))  # straight through the teeth
    result = validate(DirectController().schedule(path, ROBOT), world, ROBOT, path)
    assert result.collisions > 0 and not result.passed


def test_the_clearance_broadphase_never_skips_the_nearest_pair():
    obstacles = tuple(OBSTACLES.values()) + (Rectangle((-1.0, -1.2), (-0.4, -0.9)),)
    world = World((-2.0, -2.0), (2.0, 2.0), obstacles, ROBOT.outline, 0.0)
    model = compiled(ROBOT, world)
    data = mujoco.MjData(model)
    ids, points = obstacle_geoms(model, world)
    tracker = clearance.Tracker(model, clearance.probe(model, ids, points))
    brute = math.inf
    for x, y, heading in [(0.0, 0.0, 0.0), (-0.2, -0.3, 0.4), (-0.1, 0.05, 1.0),
                          (0.15, -0.1, 2.5), (0.0, 0.1, 0.0)]:
        data.qpos[:3] = [x, y, chassis_height(ROBOT)]
        data.qpos[3:7] = [math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)]
        mujoco.mj_forward(model, data)
        tracker.update(data)
        pairs = [mujoco.mj_geomDistance(model, data, int(g), int(o), math.inf, None)
                 + (clearance.POINT_OBSTACLE_RADIUS if point else 0.0)
                 for o, point in zip(ids, points, strict=True)
                 for g in tracker.p.robot_geoms]
        brute = min(brute, *pairs)
        assert tracker.least == pytest.approx(brute, abs=1e-12)


def test_the_clearance_tracker_bounding_reads_in_batches_misses_nothing():
    # Driven and turning past a box, a circle, a point and a triangle piece, the tracker (which
    # bounds its reads in batches and asks only the pairs its bounds allow) keeps the least of
    # every pair at every read: asked at every read, and asked once after all of them.
    obstacles = tuple(OBSTACLES.values()) + (PolygonObstacle(((-0.9, -0.9), (-0.3, -1.0),
                                                              (-0.5, -0.6), (-0.62, -0.8))),)
    world = World((-2.0, -2.0), (2.0, 2.0), obstacles, ROBOT.outline, 0.0)
    model = compiled(ROBOT, world)
    data = mujoco.MjData(model)
    data.qpos[:3] = [-0.1, -0.2, chassis_height(ROBOT)]
    mujoco.mj_forward(model, data)
    ids, points = obstacle_geoms(model, world)
    tracker = clearance.Tracker(model, clearance.probe(model, ids, points))
    batched = clearance.Tracker(model, clearance.probe(model, ids, points))
    offsets = np.where(points, clearance.POINT_OBSTACLE_RADIUS, 0.0)
    brute, reads = math.inf, 0
    for twist in ([0.3, 0.0, 1.5], [-0.2, 0.25, -2.0], [0.0, -0.3, 0.8]):
        data.ctrl[[model.actuator(n).id for n in WHEEL_ORDER]] = inverse(ROBOT, np.array(twist))
        for _ in range(150):
            mujoco.mj_step(model, data, nstep=2)
            tracker.update(data)
            batched.update(data)
            reads += 1
            brute = min(brute, *(mujoco.mj_geomDistance(model, data, int(g), int(o), math.inf,
                                                        None) + offset
                                 for o, offset in zip(ids, offsets, strict=True)
                                 for g in tracker.p.robot_geoms))
            assert tracker.least == pytest.approx(brute, abs=1e-12)
    assert reads > 2 * clearance.BATCH  # several whole batches and a part
    assert batched.least == pytest.approx(brute, abs=1e-12)


def test_the_clearance_tracker_beside_a_comb_misses_nothing():
    # Driven along a small comb's teeth and turning by them, nearly parallel pairs at nearly
    # the same distance everywhere: the tracker's rectangle, outline and box bounds rule out
    # all but a few pairs, and its least is still the least of every pair at every read.
    comb = PolygonObstacle(tuple(comb_points(-0.4, -0.55, width=0.8, teeth=8, down=True)))
    world = World((-2.0, -2.0), (2.0, 2.0), (comb, Circle((0.6, 0.5), 0.0)), ROBOT.outline, 0.0)
    model = compiled(ROBOT, world)
    data = mujoco.MjData(model)
    data.qpos[:3] = [-0.3, 0.0, chassis_height(ROBOT)]
    mujoco.mj_forward(model, data)
    ids, points = obstacle_geoms(model, world)
    tracker = clearance.Tracker(model, clearance.probe(model, ids, points))
    offsets = np.where(points, clearance.POINT_OBSTACLE_RADIUS, 0.0)
    brute = math.inf
    for twist in ([0.25, 0.0, 0.0], [0.0, -0.08, 0.6], [-0.2, 0.0, -0.6]):
        data.ctrl[[model.actuator(n).id for n in WHEEL_ORDER]] = inverse(ROBOT, np.array(twist))
        for _ in range(60):
            mujoco.mj_step(model, data, nstep=2)
            tracker.update(data)
            brute = min(brute, *(mujoco.mj_geomDistance(model, data, int(g), int(o), math.inf,
                                                        None) + offset
                                 for o, offset in zip(ids, offsets, strict=True)
                                 for g in tracker.p.robot_geoms))
    assert len(ids) > 30 and 0.0 < brute < 0.3
    assert tracker.least == pytest.approx(brute, abs=1e-12)


def test_on_a_large_world_only_the_obstacles_near_the_path_are_simulated_with_the_same_result():
    # 200 posts 3-10 m off a 1.5 m run, and the box it passes 5 cm from (as above).
    far = tuple(Circle((x, y), 0.05) for x in np.linspace(-4.0, 6.0, 20)
                for y in np.linspace(3.0, 10.0, 10))
    world = World((-5.0, -5.0), (7.0, 11.0), (Rectangle((0.5, 0.225), (1.0, 0.6)), *far),
                  ROBOT.outline, 0.25)
    path = Polyline(np.array([(0.0, 0.0), (1.5, 0.0)]))
    simulated = neighbourhood.near(world, path.points)
    assert len(world.pieces) > neighbourhood.SIMULATE_ALL_UP_TO
    # Kept: every piece whose core the centre could reach within the clearance from NEAR_M off
    # the path; the far posts (3 m and more, beyond 2 m plus the body's reach) are not.
    line = shapely.LineString(path.points)
    reach = neighbourhood.NEAR_M + world.max_radius + world.clearance
    expected = {i // len(world.footprint.parts) for i, core in enumerate(world.cores)
                if shapely.distance(line, core) <= reach}
    assert len(simulated.pieces) == len(expected) < len(world.pieces)
    motion = DirectController().motion(path, ROBOT, world)
    whole = validate(motion.schedule, world, ROBOT, path)
    near = validate_motion(motion, world, ROBOT, path)
    assert not near.passed and [f.criterion for f in near.failures] == ["clearance"]
    assert near.min_clearance_m == pytest.approx(whole.min_clearance_m, abs=1e-9)
    assert near.final_position_error_m == pytest.approx(whole.final_position_error_m, abs=1e-9)


def test_a_turn_with_a_trace_of_travel_turns_as_scheduled():
    # The drive calibration corrects the travel for its loss; a turn in place with 0.5 mm/s of
    # travel must not have its turn rate multiplied by that correction (it was, 2.5x here).
    wheels = inverse(ROBOT, np.array([0.0005, 0.0, 0.5]))
    schedule = WheelSchedule(np.array([0.0, 0.3, 1.7, 2.0]),
                             np.array([wheels * 0.5, wheels, wheels * 0.5]), np.zeros(2), 0.0)
    planned = rollout(schedule, ROBOT)
    result = validate(schedule, World((-2.0, -2.0), (2.0, 2.0)), ROBOT,
                      Polyline(np.array([(0.0, 0.0), (0.01, 0.0)])))
    assert planned.headings[-1] == pytest.approx(0.85)
    assert result.trajectory[-1, 3] == pytest.approx(planned.headings[-1], abs=0.02)
    assert np.linalg.norm(result.trajectory[-1, 1:3] - planned.positions[-1]) < 0.01


def test_a_robot_the_model_cannot_drive_at_cruise_says_its_calibration_fitted_nothing():
    """A robot of 0.3 m wheels at the default 16 rad/s (4.8 m/s) fits no calibration; its
    identity gain and loss read as a measurement (outsider probe: validation failing by
    0.78 m with drive_calibration 1, 0, 1, 0)."""
    from sim.calibration import calibration
    fast = calibration(Robot(wheel_radius=0.3, half_length=0.5, half_width=0.4))
    assert not fast.fitted and (fast.gain, fast.loss) == (1.0, 0.0)
    default = calibration(Robot())
    assert default.fitted and default.turn_fitted and default.gain != 1.0
