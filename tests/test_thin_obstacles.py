"""Thin obstacles over HTTP (issue 20, item 6): a rectangle with a 1e-9 m side, a 2 m x 1e-9 m
wall, a sliver triangle, a 1e-9 m square, a thin piece among many (the simulated
neighbourhood) are planned and validated in MuJoCo (a piece thinner than sim/model.py's
THIN_PIECE_M is simulated as a thin box); a degenerate polygon is 422 naming the obstacle.
Never a 500."""

from __future__ import annotations

import httpx
import pytest

from bench.budget import comb
from sim.model import THIN_PIECE_M

BASE = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5}, "clearance": 0.1,
        "validate": True, "planner": {"algorithm": "rrtconnect", "seed": 3}}
MANY = [{"type": "circle", "center": [5.0 + 0.5 * i, 5.0], "radius": 0.1} for i in range(70)]
THIN = {
    "a 1e-9 m side": [{"type": "rectangle", "min": [0.7, -0.5], "max": [0.7 + 1e-9, 0.5]}],
    "a 2 m x 1e-9 m wall": [{"type": "rectangle", "min": [0.0, 0.6],
                             "max": [2.0, 0.6 + 1e-9]}],
    "a sliver triangle": [{"type": "polygon", "points": [[0.7, -0.5], [0.8, 0.5],
                                                         [0.75, 1e-7]]}],
    "a 1e-9 m square": [{"type": "rectangle", "min": [0.7, 0.2], "max": [0.7 + 1e-9,
                                                                        0.2 + 1e-9]}],
    "thin among many": MANY + [{"type": "rectangle", "min": [0.7, 0.3],
                                "max": [0.7 + 1e-9, 0.3 + 1e-6]}],
}


@pytest.mark.parametrize("name", list(THIN))
def test_a_thin_obstacle_is_planned_and_simulated(url, name):
    answer = httpx.post(f"{url}/v1/plans", json=BASE | {"obstacles": THIN[name]}, timeout=120)
    assert answer.status_code == 200, answer.text
    for controller, result in answer.json()["controllers"].items():
        validation = result["validation"]
        assert validation["passed"], (controller, validation["failures"])
        # the box adds at most half of THIN_PIECE_M beside the piece
        assert result["metrics"]["min_clearance_m"] >= BASE["clearance"] - THIN_PIECE_M


@pytest.mark.parametrize("points", [
    [[0.7, 0.2], [0.8, 0.2], [0.9, 0.2 + 1e-12]],  # collinear but for 1e-12
    [[0.7, 0.2], [0.8, 0.2], [0.9, 0.2]],  # collinear
    [[0.7, 0.2], [0.7, 0.2], [0.7, 0.2]],  # one point
])
def test_a_degenerate_polygon_is_422_naming_it(url, points):
    obstacles = [{"type": "circle", "center": [3.0, 3.0], "radius": 0.1},
                 {"type": "polygon", "points": points}]
    answer = httpx.post(f"{url}/v1/plans", json=BASE | {"obstacles": obstacles}, timeout=60)
    assert answer.status_code == 422, answer.text
    assert answer.json()["errors"][0]["field"] == "obstacles.1"
    assert "obstacle 1" in answer.json()["detail"]


def test_thousands_of_pieces_near_the_path_are_simulated_not_a_500(url):
    """About 4000 pieces within the simulated neighbourhood once overflowed MuJoCo's default
    arena in its broad phase (a FatalError, so a 500): the arena now grows with the pieces."""
    combs = [comb(x, y, down=y < 0) for x in (-2.0, 2.05) for y in (0.45, -0.45)]
    body = {"start": {"x": -0.2, "y": 0.0}, "goal": {"x": 0.2, "y": 0.0}, "obstacles": combs,
            "clearance": 0.02, "robot": {"footprint": {"type": "circle", "radius": 0.05}},
            "controllers": ["direct"]}
    answer = httpx.post(f"{url}/v1/plans", json=body, timeout=120)
    assert answer.status_code == 200, answer.text
    assert answer.json()["controllers"]["direct"]["validation"]["passed"]
