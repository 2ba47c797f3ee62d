"""Stored maps' planning graphs shared by a host's workers (service/planning/graph_files.py).

In process: a graph read from its file is the graph built (every array, and the same plans);
its name follows what it is made of; a file that cannot be read is built and written again;
only MAX_FILES are kept. Over HTTP, through a real uvicorn: the first plan on a stored map
writes the graph, and a fresh service on the same data directory (fresh workers) reads it
instead of building it, to the same answer.
"""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from planners.geometry.footprint import Footprint
from planners.geometry.world import Circle, Rectangle, World
from planners.paths import tangent_graph
from planners.paths.global_path import plan
from planners.robot.body import Robot
from service.fleet.settings import FleetSettings
from service.planning import graph_files
from tests.support.server import serve

BODY = Robot().outline
RACKS = tuple(Rectangle((1.0 + 1.5 * i, 0.8 + 1.4 * j), (1.9 + 1.5 * i, 1.5 + 1.4 * j))
              for i in range(6) for j in range(4)) + (Circle((5.0, 0.4), 0.1),)
QUERIES = [((0.3, 0.3), (9.5, 6.2)), ((9.6, 0.3), (0.4, 6.3)), ((0.5, 3.25), (9.95, 3.25))]


def world(clearance: float = 0.12, footprint: Footprint = BODY, heading: float = 0.0,
          obstacles=RACKS) -> World:
    return World((0.0, 0.0), (10.5, 7.0), obstacles, footprint, clearance, heading)


@pytest.fixture
def directory(tmp_path):
    graph_files.use(tmp_path)
    yield tmp_path
    graph_files.use(None)


def paths(w: World) -> list[np.ndarray]:
    return [plan(w, np.array(a), np.array(b), "auto").polyline.points for a, b in QUERIES]


def test_a_graph_read_from_its_file_is_the_graph_built(directory):
    built = world()
    graph_files.prepare(built)
    assert len(list(directory.glob("*.npz"))) == 1
    fresh = world()
    assert graph_files.stored(fresh) and not tangent_graph.prepared(fresh)
    graph_files.prepare(fresh)
    assert tangent_graph.prepared(fresh)
    for name, array in tangent_graph.kept(built).items():
        np.testing.assert_array_equal(tangent_graph.kept(fresh)[name], array, err_msg=name)
    for a, b in zip(paths(built), paths(fresh), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_graph_is_named_by_what_it_is_made_of(directory):
    name = graph_files.digest(world())
    assert graph_files.digest(world()) == name
    others = [world(clearance=0.15), world(footprint=Footprint.circle(0.3)),
              world(heading=0.5), world(obstacles=RACKS[1:])]
    assert len({graph_files.digest(w) for w in others} | {name}) == len(others) + 1


def test_a_file_that_cannot_be_read_is_built_and_written_again(directory):
    graph_files.prepare(world())
    (stored,) = directory.glob("*.npz")
    stored.write_bytes(stored.read_bytes()[:1000])
    broken = world()
    graph_files.prepare(broken)
    assert tangent_graph.prepared(broken)
    (rewritten,) = directory.glob("*.npz")
    assert rewritten.stat().st_size > 1000
    again = world()
    graph_files.prepare(again)
    for a, b in zip(paths(broken), paths(again), strict=True):
        np.testing.assert_array_equal(a, b)


def test_only_the_most_recently_used_files_are_kept(directory, monkeypatch):
    monkeypatch.setattr(graph_files, "MAX_FILES", 2)
    worlds = [world(clearance=c) for c in (0.10, 0.11, 0.12)]
    for w in worlds:
        graph_files.prepare(w)
    names = {p.stem for p in directory.glob("*.npz")}
    assert names == {graph_files.digest(w) for w in worlds[1:]}


def test_fresh_workers_read_the_graph_the_first_plan_on_a_map_wrote(tmp_path):
    """The map's graph is written by the worker that built it, and a service started again on
    the same data directory (its workers fresh) plans on it without building it: the file is
    the same one (a build would have written a new file in its place)."""
    settings = FleetSettings(data_dir=str(tmp_path))
    obstacles = [{"type": "rectangle", "min": list(r.min), "max": list(r.max)}
                 for r in RACKS[:-1]]
    body = {"start": {"x": 0.3, "y": 0.3}, "goal": {"x": 9.5, "y": 6.2}, "clearance": 0.1,
            "bounds": {"min": [0.0, 0.0], "max": [10.5, 7.0]}, "map": {"id": "racks"},
            "validate": False, "controllers": ["direct"]}
    graphs = tmp_path / "graphs"
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (url, _):
        stored = httpx.put(f"{url}/v1/maps/racks", json={"format": "obstacles",
                                                         "obstacles": obstacles}, timeout=30)
        assert stored.status_code == 201, stored.text
        first = httpx.post(f"{url}/v1/plans", json=body, timeout=120)
        assert first.status_code == 200, first.text
    (written,) = graphs.glob("*.npz")
    inode = written.stat().st_ino
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (url, _):
        again = httpx.post(f"{url}/v1/plans", json=body, timeout=120)
        assert again.status_code == 200, again.text
    assert [p.stat().st_ino for p in graphs.glob("*.npz")] == [inode]
    assert first.json()["path"]["planner"] == again.json()["path"]["planner"] == "auto:tangent"
    assert again.json()["path"]["waypoints"] == first.json()["path"]["waypoints"]
