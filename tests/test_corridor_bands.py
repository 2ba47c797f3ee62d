"""A band's widest width (service/formats/bands.py Bands.widest, in closed form) is where the
exact test of every band piece against every configuration-space piece (GEOS distances) turns
from clear to not, on the real planner's staircase among real circles, for the held and the
swept body; and each first contact is where GEOS's distance reaches the reach."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from planners.geometry.world import CLEAR_TOLERANCE
from service.contract.plan_request import PlanRequest
from service.formats import bands as band_geometry
from service.formats import vda5050
from service.formats.motion import motion_of
from service.planning import exports, pipeline
from service.planning.convert import build_robot, build_world
from tests.test_budget_exports import BASE, beside


def every_pair(world, bands: band_geometry.Bands, width: np.ndarray) -> np.ndarray:
    """Per track: every band piece in bounds and at the clearance from every piece."""
    w = width[bands.owner]
    take = bands.segment | (w > 0.0)
    corners = bands.base[take] + w[take, None, None] * bands.offset[take]
    shapes = np.array([shapely.LineString(c[:2]) if s == 0.0 else shapely.Polygon(c)
                       for c, s in zip(corners, w[take], strict=True)], dtype=object)
    gaps = shapely.distance(shapes[:, None], world.cores[None, :]) - world.radii[None, :]
    fine = np.all(gaps >= world.clearance - CLEAR_TOLERANCE, axis=1) & np.all(
        (corners >= world.bounds_min) & (corners <= world.bounds_max), axis=(1, 2))
    out = np.ones(bands.count, dtype=bool)
    np.logical_and.at(out, bands.owner[take], fine)
    return out


@pytest.fixture(scope="module")
def staircase():
    crowded = PlanRequest.model_validate(BASE | {"obstacles": BASE["obstacles"] + beside(150)})
    plan = pipeline.run(PlanRequest.model_validate(BASE))
    robot = build_robot(crowded)
    motion = motion_of(plan, "decomposition", robot, 0.0,
                       exports.nodes_at_waypoints("decomposition"))
    kept = vda5050.kept_nodes(motion.points)
    curves = vda5050.trajectories([motion.piece(a, b)
                                   for a, b in zip(kept[:-1], kept[1:], strict=True)])
    # and tracks that bend, for the wedges: the staircase's first stairs, an arc round the circle
    turn = np.linspace(-2.5, 0.5, 16)
    arc = np.array([2.0, 0.8]) + 0.9 * np.stack([np.cos(turn), np.sin(turn)], axis=1)
    bands = band_geometry.Bands.of([vda5050.sampled(c) for c in curves]
                                   + [np.asarray(motion.points[:16]), arc])
    return build_world(crowded, robot), bands


@pytest.fixture(params=[False, True], ids=["held", "swept"])
def held_or_swept(staircase, request):
    """(world, bands): the staircase's World for the held body, or for the body swept over a
    quarter radian."""
    world, bands = staircase
    if request.param:
        world = vda5050.swept_world(world, 0.0, 0.25)
    return world, bands


def test_a_band_is_clear_exactly_up_to_its_widest(held_or_swept):
    world, bands = held_or_swept
    rng = np.random.default_rng(0)
    answers = set()
    for side in (bands, bands.mirrored()):
        widest = side.widest(world)
        for scale in (0.02, 0.3, 2.0, 12.0):
            width = scale * rng.uniform(0.5, 1.5, side.count)
            got = width <= widest
            assert np.array_equal(got, every_pair(world, side, width))
            answers.update(got.tolist())
    assert answers == {True, False}  # both answers were met


def test_corridor_widths_are_the_widest_whole_millimetre(held_or_swept):
    """Each side's corridor is exact: its band keeps the clearance at the width found and
    not one step (1 mm) wider, by the test of every pair."""
    world, bands = held_or_swept
    clear = bands.clear_tracks(world)
    for side in (bands, bands.mirrored()):
        width = np.array(vda5050.corridor_widths(side.widest(world)))
        assert np.all(every_pair(world, side, width)[clear])
        wider = width + vda5050.CORRIDOR_RESOLUTION_M
        assert not np.any(every_pair(world, side, wider)[clear])
        assert np.all(width[~clear] == 0.0) and np.any(width[clear] > 0.1)


def test_a_first_contact_is_where_the_distance_reaches_the_reach(staircase):
    """Against points, segments and polygons' edges of random sizes placed round the band
    pieces: at the first contact GEOS's distance from the piece to the segment is the reach
    (to 1e-9 m), a micrometre narrower it is more; a piece that never meets its capsule is
    farther than the reach at 100 m."""
    _, bands = staircase
    rng = np.random.default_rng(2)
    count = 600
    piece = np.r_[rng.choice(np.flatnonzero(bands.segment), count // 2),
                  rng.choice(np.flatnonzero(~bands.segment), count // 2)]  # rectangles, wedges
    base, offset = bands.base[piece], bands.offset[piece]
    out = offset.mean(axis=1) * rng.uniform(-0.5, 4.0, count)[:, None]  # mostly ahead of it
    centre = base.mean(axis=1) + out + rng.normal(0.0, 0.1, (count, 2))
    half = rng.normal(0.0, 0.2, (count, 2)) * (rng.random(count) < 0.7)[:, None]  # some points
    p, q = centre - half, centre + half
    reach = rng.uniform(0.01, 0.2, count)
    contact = band_geometry.first_contact(base, offset, p, q, reach)

    def gap(width: np.ndarray) -> np.ndarray:
        corners = base + width[:, None, None] * offset
        segments = [shapely.LineString([a, b]) if np.any(a != b) else shapely.Point(a)
                    for a, b in zip(p, q, strict=True)]
        return shapely.distance(shapely.polygons(corners), np.array(segments, dtype=object))

    start = gap(np.full(count, 1e-12)) > reach  # the piece of (almost) no width clear of it
    met = start & np.isfinite(contact) & (contact > 1e-6)
    assert met[:count // 2].sum() > 100 and met[count // 2:].sum() > 100
    assert (start & ~np.isfinite(contact)).sum() > 20
    assert np.allclose(gap(np.where(met, contact, 1.0))[met], reach[met], atol=1e-9)
    assert np.all(gap(np.where(met, contact - 1e-6, 1.0))[met] > reach[met])
    never = start & ~np.isfinite(contact)
    assert np.all(gap(np.full(count, 100.0))[never] > reach[never])


def test_a_band_starting_inside_a_cores_disc_is_measured_on_the_core():
    """The body's parts round a point obstacle, a track passing under them within their
    bounding discs (which the search uses to skip cores): its band ends where the exact
    distance says, not at the next core."""
    request = PlanRequest.model_validate(BASE | {
        "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
        "clearance": 0.25})
    world = build_world(request, build_robot(request))
    bands = band_geometry.Bands.of([np.array([[-0.013013, -0.450009], [1.5, -0.450009]])])
    widest = bands.widest(world)
    assert 0.0 < widest[0] < 0.3
    assert every_pair(world, bands, widest - 1e-9) and not every_pair(world, bands, widest + 1e-6)
