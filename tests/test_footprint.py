"""The body outline and configuration-space clearance, checked against shapely on the outline."""

import math

import numpy as np
import pytest
import shapely

from planners.errors import InvalidParameter
from planners.geometry.footprint import Footprint
from planners.geometry.world import Circle, PolygonObstacle, Rectangle, World
from planners.robot.body import Robot

OBSTACLES = (Circle((0.75, 0.0), 0.0), Circle((2.0, 1.0), 0.3), Rectangle((1.0, -1.5), (1.6, -0.9)),
             PolygonObstacle(((2.4, -1.0), (3.4, -1.0), (3.4, -0.7), (2.7, -0.7), (2.7, 0.3),
                              (2.4, 0.3))))


def independent_clearance(footprint: Footprint, heading: float, a, b) -> float:
    """Distance from the outline swept along a->b to the obstacles: the outline is drawn with
    fine chords and swept as the hull of its two end poses per convex part."""
    swept = []
    for part in footprint.parts:
        one = Footprint(footprint.kind, (part,))
        swept.append(shapely.union_all([one.shape((*a, heading), 256),
                                        one.shape((*b, heading), 256)]).convex_hull)
    body = shapely.union_all(swept)
    solid = [shapely.Point(o.center).buffer(o.radius, 256) if isinstance(o, Circle) and o.radius
             else shapely.Point(o.center) if isinstance(o, Circle)
             else shapely.box(*o.min, *o.max) if isinstance(o, Rectangle)
             else shapely.Polygon(o.points) for o in OBSTACLES]
    return float(min(shapely.distance(body, s) for s in solid))


TRIANGLE = Footprint.polygon([(0.3, 0.0), (-0.2, 0.25), (-0.2, -0.25)])
U_SHAPE = [(-0.3, -0.2), (0.3, -0.2), (0.3, 0.2), (0.1, 0.2), (0.1, 0.0), (-0.1, 0.0),
           (-0.1, 0.2), (-0.3, 0.2)]


@pytest.mark.parametrize("footprint", [Robot().outline, Footprint.circle(0.2), TRIANGLE,
                                       Footprint.polygon(U_SHAPE)],
                         ids=["body", "circle", "triangle", "non-convex"])
@pytest.mark.parametrize("heading", [0.0, 0.6, -2.0])
def test_configuration_space_clearance_is_the_body_distance(footprint, heading):
    world = World((-1.0, -3.0), (5.0, 3.0), OBSTACLES, footprint, 0.1, heading)
    rng = np.random.default_rng(11)
    a = rng.uniform((-0.5, -2.5), (4.5, 2.5), size=(60, 2))
    b = a + rng.normal(0.0, 0.6, size=(60, 2))
    exact = world.segments_clearance(a, b)
    for p, q, d in zip(a, b, exact, strict=True):
        reference = independent_clearance(footprint, heading, p, q)
        if reference > 0:
            assert d == pytest.approx(reference, abs=2e-5)  # the chords lie 2e-5 inside arcs
        else:
            assert d <= 1e-9
    scalar = np.array([world.segment_clear(p, q) for p, q in zip(a, b, strict=True)])
    assert np.array_equal(scalar, world.segments_clear(a, b))
    assert 0.1 < scalar.mean() < 0.95


def test_heading_turns_the_body():
    wall = (Rectangle((0.3, -1.0), (0.4, 1.0)),)
    along = World((-1, -1), (1, 1), wall, Robot().outline, 0.0, 0.0)
    across = World((-1, -1), (1, 1), wall, Robot().outline, 0.0, math.pi / 2)
    front = 0.3 - Robot().outline.shape().bounds[2]
    assert along.segments_clearance([(0, 0)], [(0, 0)])[0] == pytest.approx(front)
    assert across.segments_clearance([(0, 0)], [(0, 0)])[0] == pytest.approx(0.3 - 0.175)


def test_a_non_convex_polygon_is_its_exact_convex_parts_not_its_hull():
    footprint = Footprint.polygon(U_SHAPE)
    parts = [shapely.Polygon(p.core) for p in footprint.parts]
    assert len(parts) > 1 and all(p.area == pytest.approx(p.convex_hull.area) for p in parts)
    assert shapely.union_all(parts).symmetric_difference(shapely.Polygon(U_SHAPE)).area < 1e-12
    assert sum(p.area for p in parts) == pytest.approx(shapely.Polygon(U_SHAPE).area)  # no overlap
    assert {tuple(c) for p in footprint.parts for c in p.core} <= set(U_SHAPE)


@pytest.mark.parametrize("points", [[(0, 0), (1, 1), (2, 2)], [(0, 0), (1, 1), (1, 0), (0, 1)],
                                    [(0, 0), (math.nan, 0), (0, 1)]])
def test_bad_footprint_polygons_are_refused(points):
    with pytest.raises(InvalidParameter) as info:
        Footprint.polygon(points)
    assert info.value.field == "footprint.points"
