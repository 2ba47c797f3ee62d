"""A corridor band test answers as the exact test of every band piece against every
configuration-space piece would (service/formats/vda5050.py Bands.clear, which skips the
pieces out of reach (Near) and refuses a track from one pair), on the real planner's
staircase among real circles, for the held and the swept body."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from planners.geometry.world import CLEAR_TOLERANCE
from service.contract.plan_request import PlanRequest
from service.formats import vda5050
from service.formats.motion import motion_of
from service.planning import exports, pipeline
from service.planning.convert import build_robot, build_world
from tests.test_budget_exports import BASE, beside


def every_pair(world, bands: vda5050.Bands, width: np.ndarray) -> np.ndarray:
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
    bands = vda5050.Bands.of([vda5050.sampled(c) for c in curves])
    return build_world(crowded, robot), bands


@pytest.fixture(params=[False, True], ids=["held", "swept"])
def held_or_swept(staircase, request):
    """(world, bands, Near): the staircase's World for the held body, or for the body swept
    over a quarter radian."""
    world, bands = staircase
    if request.param:
        world = vda5050.swept_world(world, 0.0, 0.25)
    return world, bands, vda5050.Near.of(world)


def test_band_tests_answer_as_every_pair_would(held_or_swept):
    world, bands, near = held_or_swept
    rng = np.random.default_rng(0)
    answers = set()
    for side in (bands, bands.mirrored()):
        for scale in (0.0, 0.02, 0.2, 1.0, 3.0, 12.0):
            width = scale * rng.uniform(0.5, 1.5, side.count)
            got = side.clear(near, width)
            assert np.array_equal(got, every_pair(world, side, width))
            answers.update(got.tolist())
    assert answers == {True, False}  # both answers were met


def test_the_room_a_band_test_proves_holds(held_or_swept):
    """Bands.test's room: a clear band stays clear that much wider, a refused one stays
    refused that much narrower, by the test of every pair; and the tests do prove room,
    both ways."""
    world, bands, near = held_or_swept
    rng = np.random.default_rng(1)
    proved = set()
    for side in (bands, bands.mirrored()):
        for scale in (0.02, 0.2, 1.0, 3.0):
            width = scale * rng.uniform(0.5, 1.5, side.count)
            reach = rng.uniform(0.0, 0.1, side.count)
            ok, room = side.test(near, width, reach=reach)
            assert np.all(room >= 0) and np.all(room[ok] <= reach[ok])
            wider = np.where(ok, width + room, width)
            assert np.all(every_pair(world, side, wider)[ok])
            narrower = width - room
            shown = ~ok & (room > 0)
            assert not np.any(every_pair(world, side, narrower)[shown])
            proved.update({"wider"} if np.any(room[ok] > 0) else set())
            proved.update({"narrower"} if np.any(shown) else set())
    assert proved == {"wider", "narrower"}


def test_corridor_widths_are_the_widest_whole_millimetre(held_or_swept):
    """Each side's corridor is exact: its band keeps the clearance at the width found and
    not one step (1 mm) wider, by the test of every pair."""
    world, bands, near = held_or_swept
    clear = bands.clear(near, np.zeros(bands.count))
    sure = bands.sure_width(world)
    for side in (bands, bands.mirrored()):
        width = vda5050.corridor_widths(near, side, sure, clear)
        assert np.all(every_pair(world, side, width)[clear])
        wider = width + vda5050.CORRIDOR_RESOLUTION_M
        assert not np.any(every_pair(world, side, wider)[clear])
        assert np.all(width[~clear] == 0.0) and np.any(width[clear] > 0.1)
