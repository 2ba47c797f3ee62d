"""Suites: a name on the command line -> worlds, each a plan request in the API's own format.

Every request carries its planner seed, and the pipeline stops on iteration budgets, so the same
suite and seed give the same numbers. A world becomes one case per controller
(service/study/run.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planners import paper
from planners.robot.body import Robot
from service.contract.plan_request import PLAN_EXAMPLE, PlanRequest, cross_field_errors
from service.controllers.decomposition import table3_options
from service.formats.obstacles import obstacle_json
from service.study import worlds

MAZE_CELL_M, MAZE_WALL_M, MAZE_CELLS = 1.2, 0.1, 4
NARROW_CLEARANCE_M = 0.05
NARROW_SLACK_M = (0.01, 0.05)  # a passage is this much wider than body + clearance + margin


@dataclass(frozen=True)
class World:
    """One world of a suite: its id (stable across runs, the key of resuming) and its request."""

    id: str
    request: dict


class SuiteError(ValueError):
    """A suite name or file that cannot be turned into requests."""


def _rect(x0: float, y0: float, x1: float, y1: float) -> dict:
    return {"type": "rectangle", "min": [x0, y0], "max": [x1, y1]}


def paper_suite(seed: int) -> list[World]:
    """Table 3: each destination from the origin with the paper's n and 10 rad/s; and the case
    study (PLAN_EXAMPLE: the obstacle O, C = 0.25 m)."""
    out = [World(f"paper-{name}", {
        "start": {"x": 0.0, "y": 0.0}, "goal": {"x": goal[0], "y": goal[1]},
        **table3_options(), "planner": {"seed": seed}})
        for name, goal in paper.TABLE3_DESTINATIONS.items()]
    return [*out, World("paper-case-study", PLAN_EXAMPLE | {"planner": {"seed": seed}})]


def random_suite(count: int, seed: int) -> list[World]:
    """The bench worlds (service/study/worlds.py), the default body, clearance 0.1 m as bench/."""
    return [World(f"random-{case.seed:04d}", {
        "start": {"x": float(case.start[0]), "y": float(case.start[1])},
        "goal": {"x": float(case.goal[0]), "y": float(case.goal[1])},
        "obstacles": [obstacle_json(o) for o in case.world.obstacles],
        "bounds": {"min": list(case.world.bounds_min), "max": list(case.world.bounds_max)},
        "clearance": worlds.CLEARANCE, "planner": {"seed": seed}})
        for case in worlds.suite(count, seed, Robot().outline)]


def maze_walls(rng: np.random.Generator, cells: int) -> list[dict]:
    """A perfect maze on a cells x cells grid (randomised depth-first search): the walls left
    standing, as rectangles, the outer ones included."""
    open_ = set()
    seen, stack = {(0, 0)}, [(0, 0)]
    while stack:
        x, y = stack[-1]
        nxt = [(x + dx, y + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
               if 0 <= x + dx < cells and 0 <= y + dy < cells and (x + dx, y + dy) not in seen]
        if not nxt:
            stack.pop()
            continue
        cell = nxt[int(rng.integers(len(nxt)))]
        open_.add(frozenset({(x, y), cell}))
        seen.add(cell)
        stack.append(cell)
    c, h = MAZE_CELL_M, MAZE_WALL_M / 2
    walls = []
    for i in range(cells):
        for j in range(cells + 1):  # horizontal walls below row j, vertical left of column j
            if j in (0, cells) or frozenset({(i, j - 1), (i, j)}) not in open_:
                walls.append(_rect(i * c - h, j * c - h, (i + 1) * c + h, j * c + h))
            if j in (0, cells) or frozenset({(j - 1, i), (j, i)}) not in open_:
                walls.append(_rect(j * c - h, i * c - h, j * c + h, (i + 1) * c + h))
    return walls


def maze_suite(count: int, seed: int) -> list[World]:
    """Seeded 4 x 4 mazes of 1.2 m cells, from one corner cell to the opposite one."""
    near, far = 0.5 * MAZE_CELL_M, (MAZE_CELLS - 0.5) * MAZE_CELL_M
    out = []
    for k in range(count):
        out.append(World(f"maze-{seed + k:04d}", {
            "start": {"x": near, "y": near}, "goal": {"x": far, "y": far},
            "obstacles": maze_walls(np.random.default_rng(seed + k), MAZE_CELLS),
            "clearance": 0.1, "planner": {"seed": seed}}))
    return out


def narrow_suite(count: int, seed: int, walls: int = 2) -> list[World]:
    """Walls across a 6 m x 3 m room, each with one passage at a seeded height, only 1-5 cm
    wider than the body (0.35 m across its direction of travel) with its clearance and
    execution margin on both sides."""
    margin = 0.02  # the schema's default execution_margin
    half_width = Robot().outline.shape().bounds[3]  # 0.175 m: the body with its rollers
    out = []
    for k in range(count):
        rng = np.random.default_rng(seed + k)
        obstacles = []
        for w in range(walls):
            x = 6.0 * (w + 1) / (walls + 1)
            gap = 2 * (half_width + NARROW_CLEARANCE_M + margin) + rng.uniform(*NARROW_SLACK_M)
            y = float(rng.uniform(0.3 + gap / 2, 2.7 - gap / 2))
            obstacles += [_rect(x - 0.05, 0.0, x + 0.05, y - gap / 2),
                          _rect(x - 0.05, y + gap / 2, x + 0.05, 3.0)]
        out.append(World(f"narrow-{seed + k:04d}", {
            "start": {"x": 0.6, "y": 1.5}, "goal": {"x": 5.4, "y": float(rng.uniform(0.6, 2.4))},
            "obstacles": obstacles, "bounds": {"min": [0.0, 0.0], "max": [6.0, 3.0]},
            "clearance": NARROW_CLEARANCE_M, "planner": {"seed": seed}}))
    return out


def file_suite(path: Path, seed: int) -> list[World]:
    """A JSON file of requests in the API's format: a list (ids file-0000...) or an object of
    id -> request. A request without planner.seed gets the study's seed; its controllers are
    replaced by each case's one."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise SuiteError(f"{path}: {error}") from error
    items = data.items() if isinstance(data, dict) else (
        (f"file-{i:04d}", r) for i, r in enumerate(data)) if isinstance(data, list) else None
    if items is None:
        raise SuiteError(f"{path}: expected a list of requests or an object of id -> request")
    out = []
    for name, request in items:
        if not isinstance(request, dict):
            raise SuiteError(f"{path}: {name} is not a request object")
        planner = request.get("planner", {})
        if isinstance(planner, dict):  # anything else is left for validation to name
            request = request | {"planner": {"seed": seed} | planner}
        out.append(World(str(name), request))
    return out


def load(suite: str, seed: int = 1) -> list[World]:
    """The worlds of `suite` ("paper", "random:N", "maze:N", "narrow:N" or a JSON file), each
    request checked as POST /v1/plans checks it, so a bad one stops the study before it runs."""
    kind, _, count = suite.partition(":")
    makers = {"random": random_suite, "maze": maze_suite, "narrow": narrow_suite}
    if suite == "paper":
        out = paper_suite(seed)
    elif kind in makers:
        if not count.isdigit() or int(count) < 1:
            raise SuiteError(f"{suite}: expected {kind}:N with N a positive integer")
        out = makers[kind](int(count), seed)
    elif Path(suite).is_file():
        out = file_suite(Path(suite), seed)
    else:
        raise SuiteError(f"unknown suite {suite!r}: paper, random:N, maze:N, narrow:N or a "
                         "JSON file of requests")
    for world in out:
        try:
            errors = cross_field_errors(PlanRequest.model_validate(world.request))
        except ValueError as error:
            raise SuiteError(f"{world.id}: {error}") from error
        if errors:
            raise SuiteError(f"{world.id}: {errors[0]['message']}")
    if len({w.id for w in out}) != len(out):
        raise SuiteError(f"{suite}: world ids repeat")
    return out

