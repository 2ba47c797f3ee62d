"""The execution margin where the start and goal allow it.

A path keeps the clearance C asked for plus an execution margin m (room for the controller's
tracking error). A start (goal) that keeps C but not C + m is not refused: the path leaves it
along a short straight stretch on which the body never comes closer than the start's own
clearance, to the first point that keeps C + m, and is planned with C + m from there (the same at
the goal). `Relaxed` says where, so that the answer can show it (`path.margin_relaxed`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.errors import PlanningError
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.paths.global_path import DEFAULT_TIME_LIMIT_S, PlannedPath, check_endpoints, plan

# The escape stretch is searched on rings round the point: ESCAPE_DIRECTIONS bearings, rings
# ESCAPE_STEP_M apart near the point and ESCAPE_GROWTH of their radius further out (the stretch is
# at most that much longer than needed), out to ESCAPE_REACH times the clearance plus margin.
ESCAPE_DIRECTIONS = 72
ESCAPE_STEP_M = 1e-3
ESCAPE_GROWTH = 0.02
ESCAPE_REACH = 4.0


@dataclass(frozen=True)
class Relaxed:
    """A stretch at the start or goal that keeps less than C + m: its length and the least
    clearance on it (never below the endpoint's own)."""

    at: str
    length_m: float
    min_clearance_m: float


@dataclass(frozen=True)
class MarginPath:
    path: PlannedPath
    relaxed: tuple[Relaxed, ...]


def _escape(world: World, point: np.ndarray, toward: np.ndarray, own: float,
            margin: float) -> np.ndarray | None:
    """The nearest point keeping world.clearance + margin reachable from `point` along a
    straight stretch that keeps `own` (ties go to the point nearer `toward`); None if none is
    within reach."""
    full = world.with_clearance(world.clearance + margin)
    kept = world.with_clearance(max(own - 1e-9, 0.0))
    bearings = np.linspace(0.0, 2 * math.pi, ESCAPE_DIRECTIONS, endpoint=False)
    directions = np.column_stack([np.cos(bearings), np.sin(bearings)])
    reach = ESCAPE_REACH * (margin + world.clearance) + ESCAPE_STEP_M
    radius = 0.0
    while radius < reach:
        radius += max(ESCAPE_STEP_M, ESCAPE_GROWTH * radius)
        candidates = point + radius * directions
        inside = np.all((candidates >= world.bounds_min) & (candidates <= world.bounds_max), 1)
        ok = inside & full.segments_clear(candidates, candidates)
        if not ok.any():
            continue
        ok[ok] = kept.segments_clear(np.repeat(point[None], ok.sum(), 0), candidates[ok])
        if ok.any():
            chosen = candidates[ok]
            return chosen[np.argmin(np.linalg.norm(chosen - toward, axis=1))]
    return None


def plan_keeping_margin(world: World, margin: float, start, goal, algorithm: str = "auto",
                        time_limit: float = DEFAULT_TIME_LIMIT_S, seed: int = 1,
                        iterations: int | None = None) -> MarginPath:
    """Plan with world.clearance + margin, relaxed only at a start or goal that does not keep it.

    START/GOAL_OCCUPIED only when the endpoint is closer than world.clearance (C itself)."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    check_endpoints(world, start, goal)
    full = world.with_clearance(world.clearance + margin)
    options = {"algorithm": algorithm, "time_limit": time_limit, "seed": seed,
               "iterations": iterations}
    own = {name: float(world.segments_clearance(p, p)[0]) for name, p in
           (("start", start), ("goal", goal))}
    short = [name for name in own if own[name] < full.clearance - 1e-9]
    if not short or margin == 0.0:
        return MarginPath(_planned(world, full, start, goal, options), ())
    ends = {"start": start, "goal": goal}
    escapes = {name: _escape(world, ends[name], ends["goal" if name == "start" else "start"],
                             own[name], margin) for name in short}
    if any(point is None for point in escapes.values()):
        return _straight(world, start, goal, own, short, margin)
    inner_start = escapes.get("start", start)
    inner_goal = escapes.get("goal", goal)
    inner = _planned(world, full, inner_start, inner_goal, options)
    points = inner.polyline.points
    if "start" in escapes:
        points = np.vstack([start, points])
    if "goal" in escapes:
        points = np.vstack([points, goal])
    polyline = Polyline(points)
    relaxed = tuple(
        Relaxed(name, float(np.linalg.norm(escapes[name] - ends[name])),
                float(world.segments_clearance(ends[name], escapes[name])[0]))
        for name in ("start", "goal") if name in escapes)
    return MarginPath(PlannedPath(polyline, world.polyline_clearance(points), inner.planner,
                                  inner.planning_time_s), relaxed)


def _planned(world: World, full: World, start, goal, options: dict) -> PlannedPath:
    """plan() with C + m (`full`). Start and goal proven apart there but joined with C alone
    are refused naming execution_margin: the margin closed the passage, and lowering it is what
    helps."""
    try:
        return plan(full, start, goal, **options)
    except PlanningError as error:
        if error.reason != "disconnected" or full.clearance == world.clearance:
            raise
        try:
            plan(world, start, goal, **options)
        except PlanningError:
            raise error from None
        raise PlanningError(
            f"{error.detail}; with the clearance of {world.clearance:g} m alone they are "
            f"joined: the execution margin of {full.clearance - world.clearance:g} m on top of "
            "it closes the passage (a smaller execution_margin plans through it)",
            "execution_margin", "NO_VALID_PATH", reason="disconnected") from error


def _straight(world: World, start, goal, own: dict, short: list, margin: float) -> MarginPath:
    """Where no point keeping C + m can be reached: the straight line, if it keeps the
    endpoints' least own clearance (both in one narrow place), else NO_VALID_PATH."""
    least = min(own[name] for name in short)
    if world.with_clearance(max(least - 1e-9, 0.0)).segment_clear(start, goal):
        polyline = Polyline(np.vstack([start, goal]))
        clearance = float(world.segments_clearance(start, goal)[0])
        return MarginPath(PlannedPath(polyline, clearance, "straight", 0.0), tuple(
            Relaxed(name, polyline.length, clearance) for name in short))
    name = short[0]
    raise PlanningError(
        f"no point keeping the clearance plus the execution margin "
        f"({world.clearance + margin:g} m) can be reached from the {name} without coming "
        f"closer than its own clearance ({own[name]:.4f} m)", name, "NO_VALID_PATH")
