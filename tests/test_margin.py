"""The execution margin where the start and goal allow it (issue 20 item 5), over HTTP.

A disc robot (radius 0.1 m) next to one circular obstacle (radius 0.1 m): the clearance of a
point is its distance to the obstacle's centre less 0.2 m, computed here with shapely, apart
from the planner's own geometry.
"""

from __future__ import annotations

import httpx
import pytest
from shapely.geometry import LineString, Point

CENTRE, RADII = (0.0, 0.31), 0.1 + 0.1
CLEARANCE, MARGIN = 0.1, 0.02


def _plan(url, start, goal):
    body = {"start": {"x": start[0], "y": start[1]}, "goal": {"x": goal[0], "y": goal[1]},
            "robot": {"footprint": {"type": "circle", "radius": 0.1}},
            "obstacles": [{"type": "circle", "center": list(CENTRE), "radius": 0.1}],
            "clearance": CLEARANCE, "execution_margin": MARGIN,
            "controllers": ["direct"], "validate": False}
    return httpx.post(f"{url}/v1/plans", json=body, timeout=120)


def _clearance(points) -> float:
    shape = Point(points[0]) if len(points) == 1 else LineString(points)
    return shape.distance(Point(CENTRE)) - RADII


def _split(points, length):
    """The polyline's first `length` metres and the rest (both as point lists)."""
    walked, head = 0.0, [points[0]]
    for a, b in zip(points, points[1:], strict=False):
        step = Point(a).distance(Point(b))
        if walked + step >= length - 1e-12:
            t = (length - walked) / step
            cut = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
            return [*head, cut], [cut, *points[points.index(b):]]
        head.append(b)
        walked += step
    return head, [points[-1]]


@pytest.mark.parametrize("end", ["start", "goal"])
def test_an_end_keeping_the_clearance_but_not_the_margin_is_served(url, end):
    near, far = (0.0, 0.0), (2.0, 0.0)  # near keeps 0.11 m: C but not C + margin
    reply = _plan(url, near, far) if end == "start" else _plan(url, far, near)
    assert reply.status_code == 200, reply.text
    path = reply.json()["path"]
    points = [tuple(p) for p in path["waypoints"]]
    if end == "goal":
        points = points[::-1]
    [relaxed] = path["margin_relaxed"]
    assert relaxed["at"] == end and relaxed["length_m"] > 0
    own = _clearance([near])
    stretch, rest = _split(points, relaxed["length_m"])
    assert relaxed["min_clearance_m"] >= own - 1e-9
    assert _clearance(stretch) >= own - 1e-9  # never closer than the end's own clearance
    assert abs(_clearance(stretch) - relaxed["min_clearance_m"]) < 1e-6
    assert _clearance(rest) >= CLEARANCE + MARGIN - 1e-6  # the margin everywhere else


def test_an_end_keeping_the_margin_relaxes_nothing(url):
    reply = _plan(url, (0.0, -0.1), (2.0, 0.0))
    assert reply.status_code == 200, reply.text
    path = reply.json()["path"]
    assert path["margin_relaxed"] == []
    assert _clearance([tuple(p) for p in path["waypoints"]]) >= CLEARANCE + MARGIN - 1e-6


@pytest.mark.parametrize("end", ["start", "goal"])
def test_an_end_closer_than_the_clearance_is_occupied_naming_the_clearance(url, end):
    near, far = (0.0, 0.02), (2.0, 0.0)  # 0.09 m from the obstacle
    reply = _plan(url, near, far) if end == "start" else _plan(url, far, near)
    assert reply.status_code == 422
    problem = reply.json()
    assert problem["code"] == f"{end.upper()}_OCCUPIED"
    assert [e["field"] for e in problem["errors"]] == [end]
    assert f"({CLEARANCE:g} m)" in problem["detail"]
    assert f"{CLEARANCE + MARGIN:g}" not in problem["detail"]


def test_a_passage_only_the_margin_closes_is_refused_naming_the_margin(url):
    """A 0.57 m gap between two walls: the disc (0.1 m) keeps C = 0.1 m through it but not
    C + 0.1 m, so the plan is disconnected only because of the margin, and says so."""
    walls = [{"type": "rectangle", "min": [1.5, 0.285], "max": [2.5, 2.0]},
             {"type": "rectangle", "min": [1.5, -2.0], "max": [2.5, -0.285]}]
    body = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 0.0},
            "bounds": {"min": [-1.0, -2.0], "max": [5.0, 2.0]}, "obstacles": walls,
            "robot": {"footprint": {"type": "circle", "radius": 0.1}}, "clearance": CLEARANCE,
            "controllers": ["direct"], "validate": False}
    refused = httpx.post(f"{url}/v1/plans", json=body | {"execution_margin": 0.1}, timeout=120)
    assert refused.status_code == 422, refused.text
    problem = refused.json()
    assert problem["code"] == "NO_VALID_PATH" and problem["reason"] == "disconnected"
    assert [e["field"] for e in problem["errors"]] == ["execution_margin"]
    served = httpx.post(f"{url}/v1/plans", json=body | {"execution_margin": 0.0}, timeout=120)
    assert served.status_code == 200, served.text
    walled = body | {"obstacles": [*walls, {"type": "rectangle", "min": [1.5, -0.3],
                                            "max": [2.5, 0.3]}]}
    closed = httpx.post(f"{url}/v1/plans", json=walled | {"execution_margin": 0.1}, timeout=120)
    assert closed.status_code == 422 and closed.json()["reason"] == "disconnected"
    assert [e["field"] for e in closed.json()["errors"]] == ["goal"]  # the margin is not why
