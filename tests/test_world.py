import math

import numpy as np
import pytest

from planners.errors import InvalidParameter
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World, bounding_box
from planners.robot.body import Robot


def world(*obstacles, footprint=0.0, clearance=0.25):
    return World((-1.0, -2.0), (4.0, 2.0), obstacles, footprint, clearance)


@pytest.mark.parametrize("obstacle,fragment", [
    (Circle((0, 0), -0.1), "radius"),
    (Circle((math.nan, 0), 0.1), "finite"),
    (PolygonObstacle(((0, 0), (2, 2), (2, 0), (0, 1))), "not simple"),
    (PolygonObstacle(((0, 0), (1, 1), (2, 2))), "degenerate"),
    (PolygonObstacle(((0, 0), (1, 1))), ">= 3"),
    (Rectangle((1, 1), (0, 2)), "min must be < max"),
    (Rectangle((0, 0), (1, math.inf)), "finite"),
])
def test_bad_geometry_names_the_obstacle(obstacle, fragment):
    with pytest.raises(InvalidParameter) as info:
        world(Circle((3, 1), 0.1), obstacle)
    assert info.value.field == "obstacles.1" and fragment in str(info.value)


def test_polygon_of_either_winding_is_accepted():
    cw = world(PolygonObstacle(((0, 0), (0, 1), (1, 1), (1, 0))))
    ccw = world(PolygonObstacle(((0, 0), (1, 0), (1, 1), (0, 1))))
    assert cw.segments_clearance([(2, 0.5)], [(2, 0.5)])[0] == pytest.approx(1.0)
    assert ccw.segments_clearance([(2, 0.5)], [(2, 0.5)])[0] == pytest.approx(1.0)


def test_segment_clearance_is_exact_not_sampled():
    w = world(Circle((0.75, 0.0), 0.0))
    # the paper's straight line A-B passes 0.75 sin(atan(1/3)) from the point obstacle
    assert w.segments_clearance([(0, 0)], [(1.5, -0.5)])[0] == pytest.approx(
        0.75 * math.sin(math.atan(1 / 3)), abs=1e-12)
    assert not w.segment_clear((0, 0), (1.5, -0.5))


def test_scalar_and_vector_clearance_agree_on_mixed_obstacles():
    w = world(Circle((0.5, 0.5), 0.2), Rectangle((2, -1), (2.5, 0.5)),
              PolygonObstacle(((0, -1.5), (1, -1.5), (1, -1.2), (0.3, -1.2), (0.3, -0.5),
                               (0, -0.5))), footprint=0.1, clearance=0.1)
    rng = np.random.default_rng(3)
    a = rng.uniform(-1, 4, size=(500, 2))
    b = a + rng.normal(0, 0.7, size=(500, 2))
    scalar = np.array([w.segment_clear(p, q) for p, q in zip(a, b, strict=True)])
    assert np.array_equal(scalar, w.segments_clear(a, b))
    assert 0.2 < scalar.mean() < 0.9


def test_point_queries_and_bounds():
    w = world(Rectangle((0, 0), (1, 1)), footprint=0.1, clearance=0.1)
    assert not w.is_free((1.1, 0.5)) and w.is_free((1.21, 0.5))
    assert not w.is_free((5.0, 0.0))


def test_non_convex_polygon_pieces_cover_it():
    ell = PolygonObstacle(((0, 0), (2, 0), (2, 0.5), (0.5, 0.5), (0.5, 2), (0, 2)))
    pieces = world(ell).pieces
    assert len(pieces) >= 2
    assert sum(p.polygon.area for p in pieces) == pytest.approx(world(ell).polygons[0].area)


def test_default_bounds_enclose_everything():
    lo, hi = bounding_box([(0, 0), (1.5, -0.5)], (Circle((0.75, 0), 0.3),), 1.0)
    assert lo == pytest.approx((-1.0, -1.5)) and hi == pytest.approx((2.5, 1.3))


def test_obstacles_added_to_a_world_measure_as_one_world_of_all_of_them():
    from planners.geometry.footprint import Footprint

    body = Footprint.polygon([(-0.3, -0.2), (0.3, -0.2), (0.3, 0.2), (-0.3, 0.2)])
    base = (Rectangle((1.0, 1.0), (2.0, 1.5)), Circle((4.0, 0.0), 0.4),
            PolygonObstacle(((0.0, 3.0), (2.0, 3.0), (2.0, 4.0), (1.0, 3.3), (0.0, 4.0))))
    extra = (Circle((2.5, 2.5), 0.3), Rectangle((-1.0, -1.0), (-0.5, 0.5)))
    world = World((-2.0, -2.0), (6.0, 6.0), base, body, 0.1, 0.4)
    joined = world.with_clearance(0.2).with_obstacles(extra, (-3.0, -3.0), (7.0, 7.0))
    whole = World((-3.0, -3.0), (7.0, 7.0), base + extra, body, 0.2, 0.4)
    rng = np.random.default_rng(3)
    starts, ends = rng.uniform(-3, 7, size=(400, 2)), rng.uniform(-3, 7, size=(400, 2))
    np.testing.assert_allclose(joined.segments_clearance(starts, ends),
                               whole.segments_clearance(starts, ends), rtol=0, atol=1e-12)
    assert [joined.segment_clear(a, b) for a, b in zip(starts, ends, strict=True)] == [
        whole.segment_clear(a, b) for a, b in zip(starts, ends, strict=True)]
    assert (joined.bounds_min, joined.clearance, joined.base.obstacles) == ((-3.0, -3.0), 0.2,
                                                                            base)
    assert world.with_obstacles(()) is world
    with pytest.raises(InvalidParameter) as error:
        world.with_obstacles((Rectangle((1.0, 1.0), (0.0, 2.0)),))
    assert error.value.field == "obstacles.0"


def test_a_world_answers_for_another_heading_as_one_built_at_it():
    body = Robot().outline
    obstacles = (Circle((1.0, 0.8), 0.2), Rectangle((2.0, -1.0), (2.5, 0.3)))
    held = World((-1.0, -2.0), (4.0, 2.0), obstacles, body, 0.1, 0.0)
    turned = held.at_heading(0.7)
    built = World((-1.0, -2.0), (4.0, 2.0), obstacles, body, 0.1, 0.7)
    starts, ends = np.array([[0.0, 0.0], [0.0, -1.0]]), np.array([[3.5, 1.5], [3.5, -1.5]])
    assert turned.heading == 0.7 and turned.clearance == held.clearance
    assert np.array_equal(turned.segments_clearance(starts, ends),
                          built.segments_clearance(starts, ends))
    assert not np.array_equal(turned.segments_clearance(starts, ends),
                              held.segments_clearance(starts, ends))  # the body turned
    assert held.at_heading(0.7).cores is turned.cores  # grown once per heading
    assert held.at_heading(0.0) is held
