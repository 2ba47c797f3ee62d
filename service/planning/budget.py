"""How many worker-seconds a request will take, estimated before each stage, and the refusal.

Work is estimated, not discovered (issue 9): from what is known before planning (straight-line
distance, wheel limits, obstacle pieces, the planner's iteration budget) and again after each
stage (the path's length and legs, each schedule's duration and interval count). The estimate
is a deterministic function of the request, never of the clock, so the same request is refused
or served whatever the load. Past the budget the request fails with WORK_TOO_LARGE, naming the
field whose change would cut the estimate most.

Constants were measured on this project's machine kind (2 cores) and are stated where defined;
they aim at "no schema-valid request occupies an idle worker for more than the budget". They are
CPU seconds of the machine they were fitted on. A deployment on a slower or faster machine sets
its own CPU seconds per fitted second, which `python -m bench.budget` measures: MECAPLAN_SIM_SCALE
(`mecaplan serve --sim-scale`) for the robot's own MuJoCo steps (its rollers' contacts and the
validation's bookkeeping each step), MECAPLAN_WORK_SCALE (`--work-scale`) for the rest (planning,
schedules, the obstacle pieces' share of the simulation, exports, map conversions), apart because
they do not slow down together (session 32: the robot's steps 5.4x their fit, the rest 1.5-1.7x).
The scales are read once per process, so an estimate stays a function of the request alone.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np

from planners.errors import MecaplanError
from planners.paths.global_path import DEFAULT_ITERATIONS, GRID_ABOVE_PIECES, TIMED_IN_CPP
from service.controllers.base import Work
from service.controllers.registry import REGISTRY
from service.formats.bands import GROWTH
from service.planning.scales import SCALES, scale_from
from sim.model import TIMESTEP
from sim.neighbourhood import SIMULATE_ALL_UP_TO

DEFAULT_WORK_BUDGET_S = 15.0
WORK_SCALE, SIM_SCALE = (scale_from(name, os.environ.get(name)) for name in SCALES)
SIM_EXTRA_S = 0.8  # settle before and stop after a schedule (sim/validate.py)
# MuJoCo steps (sim/model.py's TIMESTEP) per second of wall time: bench/sim.py gave 18000 at
# 2 ms steps (36x real time) on an idle machine, 16000-17000 at 4 ms (64-69x, CPU time); 6500-8700
# were measured through pipeline.run while other sessions loaded both cores.
# bench/budget.py measures CPU time, as the budget counts it: sim/validate.py's Run (contacts,
# clearance, samples every chunk) made 8600-13500 steps a CPU second on 1300- and 3200-step runs
# of an empty world, MuJoCo alone 16000 (60 us a step).
SIM_STEPS_PER_S = 10000.0
# Building, measuring and serialising one schedule interval (rollout, metrics, JSON).
INTERVAL_S = 3e-5
# Planner seconds per iteration: A + B x obstacle pieces, the larger of two measurements of
# each coefficient: every algorithm's default budget on random worlds of 10 and 200 pieces
# (20 m x 20 m, circles and squares), and a walled-in goal with 1 and 101 pieces (no path, so
# the whole budget runs).
PLANNER_S_PER_ITERATION = {  # (A, B)
    "rrtconnect": (3.2e-5, 1.3e-6), "rrtstar": (1e-4, 8e-6), "informedrrtstar": (8e-5, 9e-6),
    "bitstar": (8e-6, 3e-7), "aorrtc": (2.6e-5, 8e-7), "fmt": (3e-5, 5e-7),
}
# Beyond this many iterations the cost of one grows (larger trees, more rewiring): BIT* took
# 17.8 us per iteration at 200000 on the test maze against 7.6 at 5000, AORRTC passed the
# 10 s deadline at 100000; the estimate scales by sqrt(iterations / GROWTH_FROM) beyond it.
GROWTH_FROM = 5000
# auto's exact tangent graph (planners/paths/tangent_graph.py), with the body: `bench.planning
# --fit` (random circles and squares, 20 m x 20 m, corner to corner, CPU time) fitted 0.25 s +
# 3.2e-3 s a piece (the square term came out 0 up to 500 pieces), scaled by 1.68 to cover every
# run: 13.6 ms at 10 pieces, 0.37-0.44 s at 100, 0.88 s at 200, 0.78-0.98 s at 300-500. Each
# further search (planner.iterations; one more per mended polyline) repeats A* and the mend.
AUTO_S, AUTO_S_PER_PIECE, AUTO_S_PER_SEARCH = 0.25, 3.2e-3, 1e-2
# Above GRID_ABOVE_PIECES auto routes on a grid (planners/paths/grid_route.py): building the World's
# grid and one plan took 1.5 s for bench/warehouse.py's 3695 pieces with the body footprint;
# today's map has 2919 pieces and a worker keeps its World and grid: a 7 m plan on it took 0.75 s,
# a 109 m one 1.1 s, tightening included (bench/budget.py).
AUTO_GRID_S_PER_PIECE = 3e-4
# And per cell of that grid (Work.grid_cells, about 400 000 on a large world whatever its
# pieces): rasterising, the moves' sparse graph and the Dijkstra searches of its routes took
# 1.3 s and 0.7-0.9 s of CPU for 400 689 cells among 10 circles (60 m x 60 m), in a phase whose
# exports ran 1.8x their fit (session 32, docs/benchmarks.md): 3e-6 s a cell in the fit's
# seconds. A map's grid is kept by the worker, yet counted on every request, like its pieces.
AUTO_GRID_S_PER_CELL = 3e-6
# On a stored map whose planning graph a worker keeps (service/planning/pipeline.py map_graph),
# a plan searches it: 0.15-0.2 s of CPU across bench/warehouse.py's map (2293 pieces, a disc),
# 0.21-0.24 s with 6 boxes added and 0.33-0.36 s with 30 (their tangents and the tangents they
# block: 1e-3 s a vertex of the request's own; the World of those vertices is counted apart).
# The first plan builds the graph: 1.7-1.9 s of CPU for those 2293 configuration-space pieces
# (8e-4 s a piece), the body's 11465 4.4-4.8 s (4e-4 s a piece: the build grows with the
# exposed circles, not the pieces), both on a loaded machine (docs/benchmarks.md,
# "graph-build"); 8e-4 covers the disc and counts the body's twice.
AUTO_MAP_S, AUTO_MAP_S_PER_OWN_VERTEX, MAP_GRAPH_S_PER_CORE = 0.2, 1e-3, 8e-4
# Merging, triangulating and indexing the request's own obstacles (a map's World is built once
# per worker and kept): 1.3-1.6e-4 s a vertex on combs of 1000 and 2000 vertices, each making
# about one triangle, its body cores, grown outlines and tree entries (bench/budget.py).
WORLD_S_PER_VERTEX = 1.5e-4
# Tightening (planners/paths/tightening.py) the grid route or auto's fallback: its QPs keep a
# half-plane per leg and nearby piece, so they grow with the pieces near the way (Work.near_pieces,
# near the straight line before planning): 6e-3 s a piece round one comb of 996 triangles,
# 3.5e-3 round two (bench/budget.py).
TIGHTEN_S_PER_NEAR_PIECE = 6e-3

# The simulation's cost per piece MuJoCo holds (Work.near_pieces, sim/neighbourhood.py). The
# obstacles share static bodies by square metre (sim/model.py), which MuJoCo's broad and mid
# phases pass, and the body clearance probe (sim/clearance.py) bounds the near ones every chunk.
# Measured side by side against dbfc6d3 (a body a piece, looser bounds) by `python -m bench.sim
# --pieces --against dbfc6d3` (direct along one and two combs' corridor, CPU time a step, two
# rounds): 2.3-3.4 us a piece a step there against 0.72-0.79 here at 996 pieces, 2.5-3.1
# against 0.52-0.59 at 1992, 0.25x and 0.19x; applied to the old fit's 0.57 us a piece and
# 1.6e-4 us a piece squared (0.73 and 0.89 us a piece at those counts): 0.18 us, linear now.
SIM_S_PER_PIECE_STEP = 1.8e-7
# Once per controller: sim/neighbourhood.py's World of the near pieces (1.6e-4 s a piece, on a
# world over SIMULATE_ALL_UP_TO).
NEIGHBOURHOOD_S_PER_PIECE = 1.6e-4
# Once per request (sim/model.py caches the compiled model): MuJoCo's compiler, 0.079 s for
# 996 comb triangles and 0.22 s for 1992 when each piece had a body of its own (6e-8 s a piece
# squared). With bodies by square metre, by the same bench: 1.3x, 0.87x and 0.56x the old time
# at 996, 2988 and 5976 pieces; those ratios applied to the old fit, and fitted again: 5.4e-5 s
# a piece and 2.5e-8 s a piece squared.
COMPILE_S_PER_PIECE = 5.4e-5
COMPILE_S_PER_PIECE_SQUARED = 2.5e-8
COMPILE_S_PER_VERTEX = 5e-6
# Once per request too (sim/clearance.py keeps it by scene): the probe's half-planes and
# outlines, 6.3e-5 s a piece per controller before their hulls came from one GEOS call (0.34x).
PROBE_S_PER_PIECE = 2.1e-5


# Exports run in a worker under the same budget (service/planning/exports.py). A VDA 5050
# order's cost is its corridors: each edge's band (service/formats/bands.py Bands: a piece per
# segment of its sampled track and per bend's wedge) measured against the obstacle pieces its
# widening boxes meet; so it grows with the band pieces, and with the pieces the boxes reach
# (`corridor_reach`: the search's widths, from twice the track's sure width up to each edge's
# free distance or the bounds, against the obstacles' density in the bounds; a turning edge's
# swept body has as many times the pieces as its sweep has steps). A nav_msgs path or
# trajectory costs its poses.
# The World of the request's own obstacles costs WORLD_S_PER_VERTEX (a map's is kept), and a
# World the order builds for an edge at another heading or swept over its headings costs per
# piece it has (`turned_pieces`). `python -m bench.budget --exports` and
# bench/turning_export.py's orders (CPU time of run_export, warm, the cyclic collector off as
# run_export has it): staircases of 81-3112 nodes among 1-1000 pieces, turning orders of
# optimal and the MPC and the README example's, 0.011-1.02 s, fitted (corridors in closed
# form) to 6.6e-5 s a node, 3.8e-5 s a band piece, 2.2e-6 s a piece reached and 1e-3 s a
# piece of a World at another heading, every estimate within 0.85-1.16x; trajectories (JSON
# by orjson) 0.018-0.16 s for 657-5131 poses, fitted to 3 ms and 2.8e-5 s a pose.
ORDER_S_PER_NODE = 6.6e-5
ORDER_S_PER_BAND_PIECE = 3.8e-5
ORDER_S_PER_REACHED = 2.2e-6
ORDER_S_PER_TURNED_PIECE = 1e-3
POSE_S = 2.8e-5
EXPORT_SETUP_S = 0.003  # the robot, the JSON
ORDER_SETUP_S = 0.01  # and an order's motion, kept nodes and World

# The request field each generic parameter of Work comes from; each controller names its own
# (ControllerPlugin.budget_fields). The distance and the obstacles are the task itself, named
# when no parameter is to blame.
PARAMETERS = {"iterations": "planner.iterations", "wheel_radius": "robot.wheel_radius",
              "max_wheel_speed": "robot.max_wheel_speed",
              "max_wheel_accel": "robot.max_wheel_accel"}


def planning_s(work: Work) -> float:
    if work.planned:
        return 0.0
    world = WORLD_S_PER_VERTEX * work.vertices
    if not work.search:  # auto takes the clear straight line (or the World is not built yet)
        return world
    if work.algorithm == "auto" and work.map_graph is not None:  # exact: nothing to tighten
        return world + AUTO_MAP_S + AUTO_MAP_S_PER_OWN_VERTEX * work.vertices + (
            MAP_GRAPH_S_PER_CORE * work.map_graph)
    if work.algorithm == "auto":
        world += TIGHTEN_S_PER_NEAR_PIECE * simulated_pieces(work)
    if work.algorithm in TIMED_IN_CPP:
        return world + TIMED_IN_CPP[work.algorithm]
    iterations = DEFAULT_ITERATIONS[work.algorithm] if work.iterations is None else work.iterations
    if work.algorithm == "auto" and work.pieces > GRID_ABOVE_PIECES:
        return world + AUTO_GRID_S_PER_PIECE * work.pieces + AUTO_GRID_S_PER_CELL * (
            work.grid_cells)
    if work.algorithm == "auto":  # the graph and its searches, and the RRT-Connect fallback
        rrtconnect = PLANNER_S_PER_ITERATION["rrtconnect"]
        return world + AUTO_S + AUTO_S_PER_PIECE * work.pieces + iterations * (
            AUTO_S_PER_SEARCH) + DEFAULT_ITERATIONS["rrtconnect"] * (
            rrtconnect[0] + rrtconnect[1] * work.pieces)
    a, b = PLANNER_S_PER_ITERATION[work.algorithm]
    growth = math.sqrt(max(1.0, iterations / GROWTH_FROM))
    return world + iterations * (a + b * work.pieces) * growth


def controller_s(work: Work, controller: str, duration: float | None = None
                 ) -> tuple[float, float]:
    """Fitted seconds for one controller: (building its schedule and, if asked, the obstacle
    pieces' share of simulating it; the robot's own MuJoCo steps)."""
    plugin, own = REGISTRY.get(controller), work.of(controller)
    if duration is None:
        duration = plugin.least_duration(work, own)
    schedule = (plugin.intervals(work, own, duration) * INTERVAL_S
                + plugin.compute_s(work, own, duration, REGISTRY))
    if not work.validate:
        return schedule, 0.0
    pieces, steps = simulation_s(work, duration)
    return schedule + pieces, steps


def simulated_pieces(work: Work) -> int:
    return work.pieces if work.near_pieces is None else work.near_pieces


def simulation_s(work: Work, duration: float) -> tuple[float, float]:
    """Fitted seconds of one controller's MuJoCo run: (the pieces' share: each step dearer with
    every piece the model holds, and the run's setup among them; the robot's own steps)."""
    pieces = simulated_pieces(work)
    steps = (duration + SIM_EXTRA_S) / TIMESTEP
    setup = NEIGHBOURHOOD_S_PER_PIECE * pieces if work.pieces > SIMULATE_ALL_UP_TO else 0.0
    return steps * SIM_S_PER_PIECE_STEP * pieces + setup, steps / SIM_STEPS_PER_S


def compile_s(work: Work) -> float:
    """Worker seconds of compiling the MuJoCo model and its clearance probe, once a request."""
    if not work.validate or not work.controllers:
        return 0.0
    pieces = simulated_pieces(work)
    return (COMPILE_S_PER_PIECE_SQUARED * pieces ** 2
            + (COMPILE_S_PER_PIECE + PROBE_S_PER_PIECE) * pieces
            + COMPILE_S_PER_VERTEX * work.near_vertices)


def parts(work: Work, durations: dict[str, float] | None = None) -> tuple[float, float]:
    """The whole request's fitted seconds: (everything but the robot's MuJoCo steps, those
    steps); `durations` holds the schedules already built."""
    durations = durations or {}
    each = [controller_s(work, c, durations.get(c)) for c in work.controllers]
    return (planning_s(work) + compile_s(work) + sum(rest for rest, _ in each),
            sum(steps for _, steps in each))


def total_s(work: Work, durations: dict[str, float] | None = None) -> float:
    """The whole request's estimate, each part at this machine's scale."""
    rest, steps = parts(work, durations)
    return WORK_SCALE * rest + SIM_SCALE * steps


def check(work: Work, budget_s: float, stage: str, defaults: Work,
          durations: dict[str, float] | None = None) -> None:
    """Raise WORK_TOO_LARGE if the estimate exceeds the budget, naming the driving field."""
    seconds = total_s(work, durations)
    if seconds <= budget_s:
        return
    field = driver(work, durations, defaults)
    raise MecaplanError(
        f"the request would take about {seconds:.3g} s of work ({stage}), over the budget of "
        f"{budget_s:g} s; {field} drives it", field, "WORK_TOO_LARGE")


def _with_default(work: Work, defaults: Work) -> list[tuple[Work, str]]:
    """`work` with one parameter at its default, for each parameter that differs, and the
    request field it comes from: the generic ones, then each controller's own."""
    out = [(replace(work, **{name: getattr(defaults, name)}), field)
           for name, field in PARAMETERS.items()
           if getattr(work, name) != getattr(defaults, name)]
    for controller, own in work.own:
        default = defaults.of(controller)
        for name, field in REGISTRY.get(controller).budget_fields.items():
            if getattr(own, name) != getattr(default, name):
                changed = replace(own, **{name: getattr(default, name)})
                out.append((replace(work, own=tuple(
                    (c, changed if c == controller else o) for c, o in work.own)), field))
    return out


def driver(work: Work, durations: dict[str, float] | None, defaults: Work) -> str:
    """The parameter whose default value cuts the estimate most, if that cut is at least
    twofold; else the obstacles (`obstacles`, or `map`) if their pieces make most of the
    estimate (planning among them, and simulating them), `goal` (the distance) if not."""
    base = total_s(work, durations)
    best, field = base / 2, None
    for changed, request_field in _with_default(work, defaults):
        seconds = total_s(changed)
        if seconds < best:
            best, field = seconds, request_field
    if field is not None:
        return field
    bare = replace(work, pieces=0, vertices=0, near_pieces=0, near_vertices=0, map_graph=None)
    return work.obstacles_field if base - total_s(bare, durations) > base / 2 else "goal"


def corridor_reach(world, bands, ends, sweeps=None) -> float:
    """The obstacle pieces an order's corridor search is expected to meet, without a test:
    per edge (`bands`, service/formats/bands.py Bands of the edges' tracks; `ends`, each
    edge's end node), the widths Bands.widest searches (from twice the sure width, GROWTH
    times wider each round, until the edge's free distance or the bounds; the bounds' widest
    at once when the pairs are few), each reaching the pieces of the bounds' density within
    that width, clearance and largest radius, times the edge's band pieces, times its
    `sweeps` (a turning edge is measured against the body swept over its headings: that many
    times the configuration-space pieces; 1 for a held one)."""
    if not len(world.radii):
        return 0.0
    low, high = np.asarray(world.bounds_min), np.asarray(world.bounds_max)
    density = len(world.radii) / float(np.prod(high - low))
    most, width = bands.search_widths(world)
    sure = np.minimum(bands.sure_width(world), most)
    free = np.minimum(world.segments_clearance(ends, ends) - world.clearance, most)
    reached = np.zeros(bands.count)
    todo = sure > -np.inf
    while np.any(todo):
        reached += todo * (width + world.clearance + world.max_radius) ** 2
        todo &= (width < free) & (width < most)
        width = np.minimum(width * GROWTH, most)
    if sweeps is not None:
        reached *= sweeps
    return float(density * np.bincount(bands.owner, minlength=bands.count) @ reached)


def export_s(kind: str, poses: int, band_pieces: int = 0, reached: float = 0.0,
             vertices: int = 0, turned_pieces: int = 0) -> float:
    """Worker seconds of one export: an order of `poses` nodes whose corridors' bands have
    `band_pieces` and reach `reached` obstacle pieces (corridor_reach), over a World of the
    request's own `vertices`, building Worlds of `turned_pieces` pieces for its edges at other
    headings (vda5050.turned_pieces); or a path or trajectory of `poses` poses."""
    if kind == "order":
        return WORK_SCALE * (ORDER_SETUP_S + WORLD_S_PER_VERTEX * vertices
                             + ORDER_S_PER_NODE * poses + ORDER_S_PER_BAND_PIECE * band_pieces
                             + ORDER_S_PER_REACHED * reached
                             + ORDER_S_PER_TURNED_PIECE * turned_pieces)
    return WORK_SCALE * (EXPORT_SETUP_S + poses * POSE_S)


def check_export(seconds: float, poses: int, kind: str, budget_s: float, field: str) -> None:
    """Raise WORK_TOO_LARGE naming `field` if the export's estimate exceeds the budget."""
    if seconds > budget_s:
        raise MecaplanError(
            f"the export would take about {seconds:.3g} s of work ({poses} "
            f"{'nodes' if kind == 'order' else 'poses'}), over the budget of {budget_s:g} s; "
            f"{field} drives it", field, "WORK_TOO_LARGE")


# A map upload's conversion (service/planning/map_upload.py) runs in a worker under the same
# budget, estimated before the conversion proper: the body's bytes (strict JSON, validation,
# base64), a grid's pixels (decoded, masked, scanned) and the corners of its blocked cells'
# outline (ros_map.py's cover: a rectangle chosen per corner), or the obstacles' count and their
# polygons' vertices, more for a concave one's (merged by exact union, decomposed into the
# World's pieces). Fitted to `python -m bench.budget --maps` (CPU time of the worker's job,
# warm): ROS grids of 0.25-4 Mpx with 84-151 000 corners, 300-10 000 hexagons apart and
# overlapping, 5000 rectangles, 20 combs of 1000 vertices, 2000 GeoJSON polygons: 0.03-3.6 s,
# every estimate within 0.75-1.9x. That fit was made in a faster phase of the machine than the
# others': in one session (32) the conversions implied a work scale of 3.13, the plans 1.54 and
# the exports 1.53, so its constants are doubled here, into the same fitted seconds; but a
# concave vertex's 3e-5 (not 4.6e-5): 20 combs then took half their estimate at that scale.
CONVERT_S_PER_BYTE = 1.6e-7
CONVERT_S_PER_PIXEL = 2.6e-7
CONVERT_S_PER_CORNER = 4e-5
CONVERT_S_PER_OBSTACLE = 1e-4
CONVERT_S_PER_VERTEX = 3.2e-5
CONVERT_S_PER_CONCAVE_VERTEX = 3e-5
CONVERT_SETUP_S = 0.01


def conversion_s(size: int, pixels: int = 0, corners: int = 0, obstacles: int = 0,
                 vertices: int = 0, concave: int = 0) -> float:
    """Worker seconds of one map upload of `size` bytes: a grid of `pixels` whose outline has
    `corners`, or `obstacles` whose polygons have `vertices` (`concave` of them in concave
    polygons)."""
    return WORK_SCALE * (CONVERT_SETUP_S + CONVERT_S_PER_BYTE * size
                         + CONVERT_S_PER_PIXEL * pixels + CONVERT_S_PER_CORNER * corners
                         + CONVERT_S_PER_OBSTACLE * obstacles + CONVERT_S_PER_VERTEX * vertices
                         + CONVERT_S_PER_CONCAVE_VERTEX * concave)


def check_conversion(seconds: float, budget_s: float, field: str) -> None:
    """Raise WORK_TOO_LARGE naming `field` if a conversion's estimate exceeds the budget."""
    if seconds > budget_s:
        raise MecaplanError(
            f"converting the map would take about {seconds:.3g} s of work, over the budget of "
            f"{budget_s:g} s; {field} drives it", field, "WORK_TOO_LARGE")
