"""World, start, goal -> Polyline, with OMPL; every returned leg is exactly clear.

OMPL facts this module is built around (see DESIGN.md): solve() holds the GIL, so the service
runs it in worker processes; states read from a path are views, so floats are copied out at
once; callbacks capture only the World (capturing `si` or `ss` leaks them); `bool(status)` is
true for approximate solutions, so we ask for an exact one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from planners.errors import InvalidParameter, MecaplanError, PlanningError
from planners.geometry.polyline import Polyline, path_length
from planners.geometry.world import World
from planners.paths.grid_route import cell_size, grid_routes
from planners.paths.tangent_graph import Unmended, geodesic, prepared
from planners.paths.tightening import shortcut, tighten
from planners.paths.vertex_merge import merge_vertices

ou.setLogLevel(ou.LOG_NONE)

ALGORITHMS = {
    "rrtconnect": og.RRTConnect,
    "rrtstar": og.RRTstar,
    "informedrrtstar": og.InformedRRTstar,
    "bitstar": og.BITstar,
    "aorrtc": og.AORRTC,
    "prmstar": og.PRMstar,
    "fmt": og.FMT,
}
OPTIMIZING = {"rrtstar", "informedrrtstar", "bitstar", "aorrtc", "prmstar", "fmt"}
# Planners stop after an iteration budget only (one termination check is about one sampling
# iteration), so a seed gives one path on any machine under any load. Defaults: at most about
# 0.3 s on the test maze on this machine kind; FMT* stops at its own sample count first; for
# auto the budget is the searches of its tangent graph (planners/paths/tangent_graph.py: one,
# and one more each time the polyline round the geodesic had to be mended).
DEFAULT_ITERATIONS = {"auto": 20, "rrtconnect": 5000, "rrtstar": 2500,
                      "informedrrtstar": 2000, "bitstar": 15000, "aorrtc": 5000,
                      "fmt": 100000, "prmstar": 0}
# PRM* checks motions in a second thread that needs the GIL solve() holds: a Python termination
# callback would deadlock it, so it gets OMPL's own timer for this long (capped by the deadline)
# and is the one planner whose path depends on machine speed.
TIMED_IN_CPP = {"prmstar": 0.5}
SIMPLIFY_CHECKS = 2000  # termination checks OMPL's path simplifier may spend (a count, not a clock)
DEFAULT_TIME_LIMIT_S = 10.0  # the deadline: passing it is a TIMEOUT, never a different answer
# Above this many obstacle pieces auto picks the route on a grid of the free space
# (planners/paths/grid_route.py) and tightens it, instead of the exact tangent graph, whose
# tangents grow with the square of the core vertices, unless the world's tangent graph is
# already built (a stored map's, cached per worker: service/planning/pipeline.py). The grid
# may miss a passage narrower than a few cells: then NO_VALID_PATH says so.
GRID_ABOVE_PIECES = 500
ROUTE_PULLED_SLACK = 1.02


@dataclass(frozen=True)
class PlannedPath:
    polyline: Polyline
    min_clearance: float
    planner: str
    planning_time_s: float
    # The exact shortest path's length where auto found it (never above the polyline's); None
    # when no geodesic was computed (a named OMPL planner, the grid route, a fallback).
    optimum_length: float | None = None

    @property
    def length(self) -> float:
        return self.polyline.length


class ExactMotionValidator(ob.MotionValidator):
    """One exact segment test per edge, against the inflated obstacles (no discretisation)."""

    def __init__(self, si, world: World):
        super().__init__(si)
        self._world = world

    def checkMotion(self, s1, s2, *last_valid):  # noqa: N802 (OMPL's name)
        a, b = (s1[0], s1[1]), (s2[0], s2[1])
        return self._world.segment_clear(a, b)


def _state_checker(world: World):
    def valid(state) -> bool:
        point = (state[0], state[1])
        return world.segment_clear(point, point)

    return valid


def check_endpoints(world: World, start, goal) -> None:
    """The errors that are known before planning, in Nav2's vocabulary."""
    for name, point in (("start", start), ("goal", goal)):
        if not world.in_bounds(point):
            raise PlanningError(f"{name} ({point[0]:g}, {point[1]:g}) is outside the bounds "
                                f"{world.bounds_min} - {world.bounds_max}", name,
                                f"{name.upper()}_OUTSIDE_BOUNDS")
        if not world.segment_clear(point, point):
            gap = float(world.segments_clearance(point, point)[0])
            where = ("overlaps an obstacle" if gap <= 0.0 else
                     f"is {gap:.3f} m from an obstacle, closer than the clearance "
                     f"({world.clearance:g} m)")
            raise PlanningError(
                f"{name} ({point[0]:g}, {point[1]:g}): the robot's {world.footprint.kind} "
                f"footprint there {where}", name, f"{name.upper()}_OCCUPIED")


class Deadline:
    """The request's last guard: a wall-clock instant that, once passed, ends the request with
    TIMEOUT. It never shortens a search, so it cannot change an answer, only refuse one."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.at = time.perf_counter() + seconds

    def passed(self) -> bool:
        return time.perf_counter() > self.at

    def check(self) -> None:
        if self.passed():
            raise self.error()

    def error(self) -> MecaplanError:
        return MecaplanError(f"planning did not finish within planner.time_limit "
                             f"{self.seconds:g} s", "planner.time_limit", "TIMEOUT")


def _termination(iterations: int, deadline: Deadline) -> tuple[ob.PlannerTerminationCondition,
                                                                list[bool]]:
    """Stop after `iterations` checks; the flag records whether the deadline stopped it."""
    count, late = [0], [False]

    def done() -> bool:
        count[0] += 1
        if deadline.passed():
            late[0] = True
        return late[0] or count[0] > iterations

    return ob.PlannerTerminationCondition(done), late


def ompl_path(world: World, start, goal, algorithm: str, iterations: int, seed: int,
              deadline: Deadline, simplify: bool = True) -> np.ndarray | None:
    """One OMPL solve; the exact solution's waypoints as a copied array, or None.

    The planner stops after `iterations` termination checks (about one per sampling
    iteration), so the same seed gives the same path whatever the machine's speed or load;
    raises TIMEOUT if the deadline passes first.
    """
    ou.RNG.setSeed(int(seed))
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    for axis in range(2):
        bounds.setLow(axis, float(world.bounds_min[axis]))
        bounds.setHigh(axis, float(world.bounds_max[axis]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(_state_checker(world))
    si.setMotionValidator(ExactMotionValidator(si, world))
    si.setup()
    setup = og.SimpleSetup(si)
    start_state, goal_state = space.allocState(), space.allocState()
    for state, point in ((start_state, start), (goal_state, goal)):
        state[0], state[1] = float(point[0]), float(point[1])
    setup.setStartAndGoalStates(start_state, goal_state)
    if algorithm in OPTIMIZING:
        setup.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    setup.setPlanner(ALGORITHMS[algorithm](si))
    if algorithm in TIMED_IN_CPP:
        status = setup.solve(min(TIMED_IN_CPP[algorithm], deadline.seconds))
        if deadline.seconds < TIMED_IN_CPP[algorithm] and (
                status.getStatus() != ob.PlannerStatus.EXACT_SOLUTION):
            raise deadline.error()  # stopped by the deadline, not by its own timer
    else:
        condition, late = _termination(iterations, deadline)
        status = setup.solve(condition)
        if late[0]:
            raise deadline.error()
    if status.getStatus() != ob.PlannerStatus.EXACT_SOLUTION or not setup.haveExactSolutionPath():
        return None
    if simplify:
        condition, late = _termination(SIMPLIFY_CHECKS, deadline)
        setup.simplifySolution(condition)
        if late[0]:
            raise deadline.error()
    path = setup.getSolutionPath()
    return np.array([(path.getState(i)[0], path.getState(i)[1])
                     for i in range(path.getStateCount())], dtype=float)


def plan(world: World, start, goal, algorithm: str = "auto",
         time_limit: float = DEFAULT_TIME_LIMIT_S, seed: int = 1,
         iterations: int | None = None) -> PlannedPath:
    """Plan a path on which the body keeps world.clearance from every obstacle, exactly.

    `iterations` (default per algorithm, DEFAULT_ITERATIONS) is what stops the planner;
    `time_limit` is only a deadline, past which the request fails with TIMEOUT.
    """
    if algorithm != "auto" and algorithm not in ALGORITHMS:
        raise InvalidParameter(f"unknown algorithm {algorithm!r}", "algorithm")
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    check_endpoints(world, start, goal)
    if np.allclose(start, goal):
        raise InvalidParameter("start and goal are the same point", "goal")
    budget = DEFAULT_ITERATIONS[algorithm] if iterations is None else int(iterations)
    deadline = Deadline(time_limit)
    began = time.perf_counter()
    optimum = None
    if algorithm == "auto":
        points, used, optimum = _auto(world, start, goal, budget, seed, deadline)
    else:
        points = ompl_path(world, start, goal, algorithm, budget, seed, deadline)
        used = algorithm
    if points is None:
        spent = (f"{TIMED_IN_CPP[algorithm]:g} s of OMPL's own timer"  # it counts nothing
                 if algorithm in TIMED_IN_CPP else f"{budget} iterations")
        raise PlanningError(f"no exact path found within {spent}", "goal", "NO_VALID_PATH",
                            reason="budget")
    points = _drop_repeats(points)
    clearance = world.polyline_clearance(points)
    if clearance < world.clearance - 1e-6:  # the motion validator is exact; this is a guard
        raise PlanningError("planner returned a path that breaks the clearance", "goal",
                            "NO_VALID_PATH")
    polyline = Polyline(points)
    if optimum is not None:
        optimum = min(optimum, polyline.length)
    return PlannedPath(polyline, clearance, used, time.perf_counter() - began, optimum)


def _auto(world: World, start, goal, searches: int, seed: int, deadline: Deadline):
    """Straight line if clear; else the exact geodesic (planners/paths/tangent_graph.py) and
    the polyline round it, or on large worlds the grid route tightened. (points, planner name,
    optimum length or None.) Measured on bench/planning.py: see docs/benchmarks.md."""
    if world.segment_clear(start, goal):
        return np.array([start, goal]), "straight", float(np.linalg.norm(goal - start))
    if len(world.pieces) > GRID_ABOVE_PIECES and not prepared(world):
        routes = grid_routes(world, start, goal)
        if not routes:
            raise PlanningError(f"no route on the free-space grid of {len(world.pieces)} pieces "
                                f"(cells of {cell_size(world):.3g} m may close a narrower "
                                "passage; planner.algorithm rrtconnect searches it)", "goal",
                                "NO_VALID_PATH", reason="budget")
        # Tightening is the costly part: only routes whose string-pulled length is near the
        # shortest one's are tightened (a taut path is rarely 2 % shorter than its shortcut).
        pulled = [shortcut(world, route) for route in routes]
        short = [path_length(p) for p in pulled]
        taut = [merge_vertices(world, tighten(world, p, deadline.check))
                for p, length in zip(pulled, short, strict=True)
                if length <= ROUTE_PULLED_SLACK * min(short)]
        return min(taut, key=path_length), "auto:grid+tighten", None
    try:
        found = geodesic(world, start, goal, searches, deadline.check)
    except Unmended:
        proven = False
    else:
        if found is not None:
            return found.points, "auto:tangent", found.length
        proven = True
    if proven:
        raise PlanningError(
            "start and goal lie in different components of the free space of the body held at "
            f"its heading ({world.heading:g} rad, the start's): the exact tangent graph joins "
            "them by nothing (the path is planned for the held heading; a passage only a "
            "turned body fits is not searched)", "goal", "NO_VALID_PATH", reason="disconnected")
    # No proof: the polyline round the geodesic could not be mended. A sampling planner,
    # tightened, then has the last word.
    search = ompl_path(world, start, goal, "rrtconnect", DEFAULT_ITERATIONS["rrtconnect"], seed,
                       deadline)
    if search is None:
        return None, "auto", None
    taut = merge_vertices(world, tighten(world, search, deadline.check))
    return taut, "auto:rrtconnect+tighten", None


def _drop_repeats(points: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-12])
    return points[keep]
