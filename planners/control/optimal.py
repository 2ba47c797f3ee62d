"""The optimal-control reference: the minimum-time, rest-to-rest motion inside a corridor of the
free space, under the speed and acceleration limits of all four wheels.

Each leg of the planned path gets a convex region: the half-planes that separate it from every
nearby configuration-space piece, pushed out by the piece's radius and the clearance (as
planners/paths/tightening.py builds them), cut to a box around the leg small enough that no
piece left out can be reached. A leg whose region has no width (it crosses from one piece to
another, touching both) is cut in thirds first. A fixed number of shooting intervals is assigned
to each region; the node shared by two consecutive regions must lie in both, so corners are
blended through their intersection instead of being stopped at. Every interval has its own free
duration h_k (the time scaling) and a constant acceleration a_k, posed as its velocity change
dv_k = h_k a_k, so with the heading held

    p+ = p + h (v + dv / 2),   v+ = v + dv,   |W v_k| <= w_max,   |W dv_k| <= alpha h_k

with W the wheel map in the world frame. (Posed on a_k, an interval the optimum collapses to
H_MIN keeps an acceleration that moves nothing, free within its bounds: a degenerate KKT system,
where IPOPT took 100-300 iterations and fatrop failed on most paths of 9 legs or more; on dv_k
the same interval's velocity change is pinned near zero, and fatrop converges in about 20.)
The interval's parabola stays in the hull of p_k, p_k + h v_k / 2 and p+, so those three points
in the region keep the whole arc in it; the schedule cuts each interval into ramp pieces run
at their midpoint speeds, whose straight moves join points of the arc: positions exact, motion
inside the region, clearance exact.

With `heading="free"` the state adds the yaw and the body twist (vx, vy, wz), each interval's
control its twist's change (bounded as dv is, |M dtwist| <= alpha h; scaled by
TWIST_CHANGE_S); each interval's
twist ramps through TURN_PIECES constant pieces, each at its midpoint twist, integrated exactly
on SE(2) (the schedule is those pieces, so the wheels change speed gradually, as the held
schedule's ramp pieces do). The held optimum is solved first; the
turning NLP is then the locally fastest motion in (x, y, theta) around the same path (planned
for the held heading: passages only a turned body fits are not searched). Its rows are the real
body's: each separating half-plane of a body part at the held heading becomes one row per
vertex q of that part that can be its nearest at a heading in range, n . (p + R(theta) q) >=
offset, at every node but the fixed two; each node's rows keep its allowance (a control, at most
SAGITTA_M), at least the sagitta of the intervals either side (how far any body point's arc
bulges past the chord of its ends), so that where the path is taut the body passes with the
least bulge, and all rows are raised by RAMP_M and the certification's half sample: the body
keeps the clearance at every instant and its certified bound (metrics.certified_clearance) is at
least the clearance. The heading stays within TURN_RANGE of the start and goal headings. It is
warm-started from the held optimum with the heading lined up with each leg, then held, and the
held optimum is returned, flagged (heading_reason), when the turning solve fails or is not
faster. A free final heading (final_heading "free") is drawn toward the start's by a small cost.

The NLP is built once per shape (regions, intervals, rows, solver) in a bounded cache; the
world, robot and limits are parameters. It is warm-started from the direct controller's motion
(its three-piece profile per leg, exact in these dynamics, at GUESS_SHARE of the limits) and
solved by fatrop, then by IPOPT if fatrop fails ("auto", from bench/optimal.py's table; the
turning NLP by IPOPT alone, TURNING_CHAIN). A held motion that misses the clearance by no more than
IPOPT's bound relaxation is solved once more from itself with none (EXACT_IPOPT); a turning
motion whose certified clearance falls short by at most RAISE_LIMIT_M (the arc bound is for a
held twist, the twist ramps), once more from itself with its rows raised by the shortfall. It
falls back to direct's motion, flagged with the reason, whenever the held solve fails, its
result is slower, or the returned motion does not keep the clearance (checked exactly on its
rollout; turning, by its certified bound).
"""

from __future__ import annotations

import copy
import functools
import math
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
import shapely

from planners.control.base import (
    Goal,
    Motion,
    SolveNote,
    WheelSchedule,
    downsample,
    rollout,
)
from planners.control.direct import DirectController, diamond_limits, least_time
from planners.control.metrics import TURN_SAMPLE_M, certified_clearance
from planners.errors import InvalidParameter
from planners.geometry.footprint import Footprint
from planners.geometry.polyline import Polyline
from planners.geometry.world import CLEAR_TOLERANCE, World
from planners.paths.tightening import separating_halfplanes
from planners.robot import kinematics
from planners.robot.body import Robot
from planners.robot.motion_profile import RAMP_STEP_S

BOX_M = 0.5  # half-size of the box around a leg that bounds its region
MIN_WIDTH_M = 0.02  # a region thinner than this has its leg split
SPLITS = 1
INTERVALS_PER_LEG = 4  # measured on 20 suite paths (docs/benchmarks.md): 3 failed on 7, 4 on
# none at the same durations as 6 and 8 (8 failed once), and fatrop converges far more often
FREE_INTERVAL_S = 0.7  # turning: at most about this long per interval (0.3 at first: 0.7 gave
# durations within 0.3 % on 30 of 32 suite paths, 1.6 and 2.4 % slower on 2 (another local
# optimum; 0.5 found main's there at 3.5-4.5x the iterations), with 2-3x fewer IPOPT iterations;
# 1.0 cost up to 2 % more)
FREE_INTERVALS_PER_LEG = 2  # turning, at least this many on a leg: at 4 (and counts rounded
# up to multiples of 4, to share solvers) the short legs of 8-19-leg paths had most of the NLP
# (held + turning p95 1.3-1.5 s on random bearings); at 2, unrounded, 0.36-0.75 s, durations
# -2.2 to +2.9 % over six sets of 20 (docs/benchmarks.md, session 38)
FREE_INTERVALS_MIN = 16  # turning, at least this many intervals on the path: a 4 s motion in
# 8 intervals drifted 2.1 degrees open loop in MuJoCo (tests/test_turning.py), in 16 0.76
HELD_LEG_S = 12.5  # held: INTERVALS_PER_LEG intervals per this much of direct's leg time
TWIST_CHANGE_S = 0.1  # turning, the control is the twist's change over this: IPOPT is not
# scale invariant, and on the change itself (1 s) a single 45-degree leg converged to the held
# motion (4.069 s, tests/test_optimal.py), at 0.25 s one suite path came out 4.9 % slower, at
# 0.1 s every bench path within -1.4 to +0.05 % of the acceleration form (docs/benchmarks.md)
TURN_PIECES = 8  # turning, each interval's twist ramps through this many constant pieces: one
# constant twist an interval stepped the wheels by alpha h (0.14 s on average), past what the
# motors' 6 N m follow, so the README world's 1 rad turn trailed its yaw by 0.024 rad in MuJoCo
# (docs/benchmarks.md, session 36); the held schedule's ramp pieces are RAMP_STEP_S (20 ms)
H_MIN, H_MAX_HELD, H_MAX_FREE = 1e-3, 5.0, 1.0  # turning, the sagitta bound keeps each
# interval's turn h |w| within 0.3 rad for the default body, where _sinc is exact to 1e-9
ROW_QUANTUM = 4  # region row counts are padded to a multiple of this, to share solvers
CACHE_SIZE = 16
REGION_MARGIN_M = 1e-5  # regions shrunk by this, so solver tolerance cannot cost clearance
SAGITTA_M = 4e-3  # turning: how far an interval's arc may bulge past the chord of its ends
TURN_SAMPLES = 33  # headings at which a vertex row is tried against its region
TURN_RANGE = math.pi / 4  # turning, the heading stays within this of the held one (and of the
# goal heading): a body axis lines up with any direction within 45 degrees
RAMP_M = 1.5e-3  # turning: what the twist's ramp may add to an arc's bulge, which the arc
# bound (_sagitta, the midpoint twist held) leaves out: each node's rows keep the bulge of the
# arcs either side of it (its allowance, at most SAGITTA_M) and this; bounded in the NLP, the
# ramp's share cost up to 29 % in duration and 4.3 % even as an estimate (docs/benchmarks.md,
# session 38), and a motion that still falls short is raised (RAISE_LIMIT_M)
TURN_RAISE_M = RAMP_M + 0.5 * TURN_SAMPLE_M + REGION_MARGIN_M  # turning, every row's raise
TURN_MARGIN_M = SAGITTA_M + TURN_RAISE_M  # and the most a node's allowance adds to it
SMOOTH = 1e-2  # |x| as sqrt(x^2 + SMOOTH^2) in the sagitta: above it, and well conditioned
TIE_WEIGHT = 1e-4  # s per rad^2 of final turn, when the final heading is free
GOAL_TOLERANCE_M = 1e-5  # the free-heading step's sinc series is good to ~1e-7 per interval
LIMIT_MARGIN = 1e-5  # wheel limits likewise (1e-7 let IPOPT overshoot the speed cap once)
SAME_TIME = 1e-6  # relative: an optimum this close to direct's time is direct's (solver tol),
# beyond the 1 / (1 - LIMIT_MARGIN) its shrunk limits cost
SAME_TIME_S = 1e-4  # two motions this close in duration are equally fast (the tie-break cost)
FINAL_HEADINGS = ("goal", "free")
SOLVER_CHAINS = {"ipopt": ("ipopt",), "fatrop": ("fatrop",), "auto": ("fatrop", "ipopt")}
FATROP_MAX_ITER = 150  # fatrop converged within ~60 iterations whenever it converged
GUESS_SHARE = 0.8  # of the limits, for the warm start: strictly inside them, which measured
# far fewer IPOPT iterations (and more solves that converge) than the guess at the limits
IPOPT_OPTIONS = {"tol": 1e-6, "mu_strategy": "adaptive"}
# IPOPT relaxes every bound by 1e-8 by default, so a held motion along a taut path (its corners
# on rows no margin may raise, _shrunk) can come back up to ~1e-8 m inside the clearance: such a
# motion, short by at most TAUT_SHORT_M, is solved once more from itself with no relaxation
# (EXACT_IPOPT). Unrelaxed from the start it converged less (suite seed 3 failed) and slower.
EXACT_IPOPT = "ipopt-exact"
EXACT_OPTIONS = {"bound_relax_factor": 0.0}
TAUT_SHORT_M = 1e-6
# A turning motion whose certified clearance still falls short (RAMP_M) by at most
# RAISE_LIMIT_M is solved once more from itself with every row raised by the shortfall and
# RAISE_MARGIN_M.
RAISE_LIMIT_M = 5e-3
RAISE_MARGIN_M = 5e-4
RAISED = "-raised"  # the solver's name, so suffixed, says that its answer is the raised one
FATROP_OPTIONS = {"tol": 1e-6, "mu_init": 1.0}  # mu_init 0.1 (its default) converged on
# none of four bench worlds, 1.0 on two
DEFAULT_SOLVER = "auto"  # fatrop, IPOPT where it fails: bench/optimal.py measures why
TURNING_CHAIN = ("ipopt",)  # turning: fatrop (mu_init 0.1) was 2-4x cheaper per iteration
# but found other local optima (suite seed 100 0.2 % slower, 105 1.5 % faster), and its answer
# depends on what the cached solver solved before (the held fatrop solve of
# tests/test_turning.py's 51.6-degree turn takes 8 iterations alone, 7 after the file's other
# tests, so the turning warm start differs): that turn, by fatrop, was 0.05 % slower and
# drifted 1.66 degrees open loop in MuJoCo, by IPOPT 0.76 (docs/benchmarks.md, optimal-speed)
TURNING_ITER_FACTOR = 2  # turning, the iteration cap is this many times max_iter: on suite
# seeds 112 and 119 IPOPT stopped at 300 and converged at 333 and 426 (17.4 s against 19.2 held)
TURNING_GUESSES = ("legs", "held")  # the warm starts tried, in order, until one is used


@dataclass(frozen=True)
class OptimalStats:
    """What the solve did, and whether the returned motion is direct's fallback (and why)."""

    solver: str  # the one whose answer this is (or the last one tried)
    heading: str  # "held" or "free": what made the returned motion
    intervals: int
    regions: int
    iterations: int | None
    solve_time_ms: float
    build_time_ms: float  # 0 when the solver came from the cache
    status: str
    fallback: bool
    reason: str | None
    duration_s: float  # of the returned motion
    direct_duration_s: float
    min_clearance_m: float | None  # of the returned motion (a lower bound when it turns)
    final_heading: str = "goal"  # asked for: "goal" (goal.theta, else the start's) or "free"
    final_heading_rad: float = 0.0  # where the returned motion ends
    heading_reason: str | None = None  # turning asked for, the held optimum returned: why
    warm_start: str = DirectController.name  # what the returned motion was solved from


@dataclass(frozen=True)
class Corridor:
    """One convex region per leg of `points` (the path, thin legs split):
    n . p + alpha cos(theta) + beta sin(theta) >= offset for each of its (padded) rows. With
    the heading held alpha = beta = 0 (a row of the reference point); turning, a row is one
    vertex q of one body part, alpha = n . q and beta = n x q, so the term is n . R(theta) q."""

    normals: np.ndarray  # (J, R, 2)
    offsets: np.ndarray  # (J, R)
    points: np.ndarray  # (J + 1, 2)
    alpha: np.ndarray  # (J, R)
    beta: np.ndarray  # (J, R)
    widths: tuple[int, ...]  # rows of each region in the NLP: its own, padded to ROW_QUANTUM

    def rows(self, values: np.ndarray) -> np.ndarray:
        """Per-row `values` (J, R, ...) of each region's own rows, region after region."""
        return np.concatenate([v[:w] for v, w in zip(values, self.widths, strict=True)])


def corridor(world: World | None, path: Polyline,
             turn: tuple[float, float] | None = None) -> Corridor:
    """Per leg, the separating half-planes of every piece that could reach its box, and the box.

    A point of the box is within sqrt(2) BOX_M of the leg, so pieces further than the clearance
    plus that from the leg cannot come closer than the clearance and need no row. Rows that do
    not touch the region they cut out are dropped: they change nothing but the NLP's size.
    A leg whose region is thinner than MIN_WIDTH_M is cut in thirds, up to SPLITS times: a leg
    that crosses between two pieces (touching one at each end, an S-bend of a taut path) lies on
    two opposite rows, a region of zero width. Each end third lies on one of the rows, on its
    own side, and the middle third is clear of both, so its region spans the line and overlaps
    both neighbours (halves would meet only on the line). `turn` (the lowest and highest heading
    from the held one): the rows of the body's vertices at any heading in it (_turning_rows),
    the legs split as for the held heading.
    """
    rows, points = [], [path.points[0]]
    pending = [(a, b, 0) for a, b in path.legs][::-1]
    while pending:
        a, b, depth = pending.pop()
        leg, region = _leg_rows(world, a, b)
        if depth < SPLITS and (region is None or region.buffer(-0.5 * MIN_WIDTH_M).is_empty):
            cuts = a + np.linspace(0.0, 1.0, 4)[:, None] * (b - a)
            pending += [(cuts[i], cuts[i + 1], depth + 1) for i in (2, 1, 0)]
            continue
        rows.append(_turning_rows(world, a, b, turn) if turn is not None else [
            (n, off, 0.0, 0.0) for n, off in leg])
        points.append(b)
    widths = tuple(ROW_QUANTUM * math.ceil(len(r) / ROW_QUANTUM) for r in rows)
    width = max(widths)
    normals = np.zeros((len(rows), width, 2))
    offsets = np.full((len(rows), width), -1.0)  # padding: 0 >= -1
    alpha, beta = np.zeros((len(rows), width)), np.zeros((len(rows), width))
    for j, leg in enumerate(rows):
        for i, (n, off, al, be) in enumerate(leg):
            normals[j, i], offsets[j, i], alpha[j, i], beta[j, i] = n, off, al, be
    return Corridor(normals, offsets, np.array(points), alpha, beta, widths)


def _box(a: np.ndarray, b: np.ndarray):
    """The rows of the box around a leg and its corners."""
    unit = (b - a) / np.linalg.norm(b - a)
    side = np.array([-unit[1], unit[0]])
    box = [(unit, unit @ a - BOX_M), (-unit, -unit @ b - BOX_M),
           (side, side @ a - BOX_M), (-side, -side @ a - BOX_M)]
    corners = np.array([np.linalg.solve(np.array([box[i][0], box[j][0]]),
                                        [box[i][1], box[j][1]])
                        for i, j in ((0, 2), (2, 1), (1, 3), (3, 0))])
    return box, corners


def _leg_rows(world: World | None, a: np.ndarray, b: np.ndarray):
    """(rows, region) of one leg: the box and the touching separating half-planes; region is
    the polygon they cut out (the box without a world), None when that is empty."""
    box, corners = _box(a, b)
    region = shapely.Polygon(corners)
    if world is None or not len(world.radii):
        return box, region
    reach = world.clearance + math.sqrt(2.0) * BOX_M
    planes = [(n, off) for _, n, off in separating_halfplanes(world, np.array([a, b]), reach)]
    region = _cut(region, planes, corners)
    if region.is_empty:  # the leg is not clear: keep every row, the solve will fail
        return box + planes, None
    vertices = shapely.get_coordinates(region)
    kept = box
    for n, off in planes:
        touches = np.min(vertices @ n - off) < 1e-9
        if touches and not any(np.allclose([*n, off], [*m, o], atol=1e-9) for m, o in kept):
            kept = kept + [(n, off)]
    return kept, region


def _cut(region, planes, corners: np.ndarray):
    """The polygon `region` cut by the half-planes n . p >= off."""
    span = 4.0 * BOX_M + float(np.max(np.linalg.norm(corners, axis=1)))
    for n, off in planes:
        foot, along = n * off, np.array([-n[1], n[0]]) * span
        half = shapely.Polygon([foot - along, foot + along, foot + along + n * 2 * span,
                                foot - along + n * 2 * span])
        region = region.intersection(half)
    return region


def _turning_rows(world: World | None, a: np.ndarray, b: np.ndarray,
                  turn: tuple[float, float]) -> list:
    """The box (rows of the reference point) and, per body part and nearby obstacle piece, the
    half-plane that separates them with the heading held, as a row per vertex of the part.

    A separating row n . p >= off of the part's configuration-space piece at the held heading
    is the obstacle's supporting line pushed out by the radii and the clearance; the part at any
    pose keeps that distance when each of its core's vertices q does: n . (p + R(theta) q) >=
    off + min_q n . R(theta0) q. With the heading in `turn` (radians from the held one, lowest
    and highest) a vertex moves at most rho = 2 |q| sin(max |turn| / 2), so pieces are taken
    that much further out, and at any heading the reference point stays in the held region with
    its rows let out by the largest rho: a vertex row that every corner of that polygon meets
    at every heading in range cannot bind and is left out."""
    box, corners = _box(a, b)
    rows = [(n, off, 0.0, 0.0) for n, off in box]
    if world is None or not len(world.radii):
        return rows
    widest = max(abs(turn[0]), abs(turn[1]))
    sizes = [float(np.max(np.linalg.norm(np.asarray(p.core, dtype=float), axis=1)))
             for p in world.footprint.parts]
    rho = 2.0 * max(sizes) * math.sin(min(widest, math.pi) / 2)
    held_reach = world.clearance + math.sqrt(2.0) * BOX_M + rho + TURN_MARGIN_M
    planes = [(n, off - rho) for _, n, off in separating_halfplanes(world, np.array([a, b]),
                                                                   held_reach)]
    outer = _cut(shapely.Polygon(corners), planes, corners)
    if outer.is_empty:
        return rows
    vertices = shapely.get_coordinates(outer)
    angles = world.heading + np.linspace(turn[0], turn[1], TURN_SAMPLES)
    step = (turn[1] - turn[0]) / (TURN_SAMPLES - 1)
    for k, part in enumerate(world.footprint.parts):
        core = np.asarray(part.core, dtype=float)
        reach = world.clearance + math.sqrt(2.0) * BOX_M + rho + TURN_MARGIN_M
        held = part.turned(world.heading)
        for _, n, off in separating_halfplanes(_part_world(world, k), np.array([a, b]), reach):
            offset = off + float(np.min(held @ n))
            for q in core[_least_vertices(core, n, angles)]:
                alpha, beta = float(n @ q), float(n[1] * q[0] - n[0] * q[1])
                # min over the range of alpha cos + beta sin, sampled, less what hides between
                least = float(np.min(alpha * np.cos(angles) + beta * np.sin(angles)))
                least -= np.hypot(alpha, beta) * step * step / 8
                if np.min(vertices @ n) + least >= offset + TURN_MARGIN_M:
                    continue
                rows.append((n, offset, alpha, beta))
    return rows


def _least_vertices(core: np.ndarray, n: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The vertices q of a part whose term n . R(theta) q can be the least of the part's at a
    heading in the range `angles` samples evenly: the row of any other vertex is implied, at
    every heading in range, by the rows of these (the same n and offset, a larger term), so
    it is left out. A vertex is dropped only when its term exceeds the kept ones' least by
    more than what the terms (Lipschitz in theta by |q|) can close between two samples."""
    values = (np.outer(core @ n, np.cos(angles))
              + np.outer(core @ np.array([n[1], -n[0]]), np.sin(angles)))  # (vertices, angles)
    kept = np.zeros(len(core), dtype=bool)
    kept[np.argmin(values, axis=0)] = True
    if len(angles) > 1:
        gap = 2.0 * float(np.max(np.linalg.norm(core, axis=1))) * (angles[1] - angles[0]) / 2
        slack = np.min(values - np.min(values[kept], axis=0), axis=1)
        kept |= slack < gap
    return np.flatnonzero(kept)


@functools.lru_cache(maxsize=16)
def _part_world(world: World, part: int) -> World:
    """The world's configuration-space pieces of one body part (they are stored part by part
    for each obstacle piece), for the separating rows of that part alone."""
    parts = world.footprint.parts
    one = copy.copy(world)
    object.__setattr__(one, "footprint", Footprint(world.footprint.kind, (parts[part],)))
    object.__setattr__(one, "cores", world.cores[part::len(parts)])
    object.__setattr__(one, "radii", world.radii[part::len(parts)])
    one._index()
    return one


def _shrunk(lanes: Corridor, path: Polyline, turning: bool) -> np.ndarray:
    """The offsets raised by REGION_MARGIN_M, but not past the ends of the region's own leg (a
    taut path's start, goal and corners lie on rows, and where two regions meet only at the
    corner, shrinking both would leave no way through); never lowered, which would give up
    the clearance. Turning, raised in full by RAMP_M, the certification's half sample and
    REGION_MARGIN_M; what the arcs either side of a node may bulge past their chords is the
    node's own allowance in the NLP (at most SAGITTA_M)."""
    if turning:
        return lanes.offsets + TURN_RAISE_M
    ends = np.minimum(np.einsum("jrd,jd->jr", lanes.normals, path.points[:-1]),
                      np.einsum("jrd,jd->jr", lanes.normals, path.points[1:]))
    return np.maximum(lanes.offsets, np.minimum(lanes.offsets + REGION_MARGIN_M, ends))


@dataclass(frozen=True)
class Shape:
    """What fixes the NLP's structure; everything else is a parameter."""

    free: bool
    counts: tuple[int, ...]  # shooting intervals per region
    rows: tuple[int, ...]  # rows per region (Corridor.widths)
    solver: str
    max_iter: int
    final_free: bool = False  # turning: the final heading is left to the solve


@dataclass(frozen=True)
class Nlp:
    solver: ca.Function
    lbg: np.ndarray
    ubg: np.ndarray
    build_time_ms: float


def _sinc(x):
    """sin(x) / x for the small turns of one interval (|x| <= 0.3: error below 2e-10)."""
    x2 = x * x
    return 1.0 - x2 / 6.0 + x2 * x2 / 120.0 - x2 * x2 * x2 / 5040.0


def _change(free: bool, u):
    """An interval's velocity change, its control: held, dv itself; turning, the twist's
    change, the control scaled by TWIST_CHANGE_S."""
    return TWIST_CHANGE_S * u[0:3] if free else u[0:2]


def _step(free: bool, x, u):
    """The state after one interval (see the module docstring)."""
    if not free:
        p, v, dv, h = x[0:2], x[2:4], _change(free, u), u[2]
        return ca.vertcat(p + h * (v + 0.5 * dv), v + dv)
    p, theta, twist, change, h = x[0:2], x[2], x[3:6], _change(free, u), u[4]
    piece = h / TURN_PIECES
    for j in range(TURN_PIECES):  # the twist ramped: each piece at its own midpoint twist
        mid = twist + ((j + 0.5) / TURN_PIECES) * change
        turn = piece * mid[2]
        angle = theta + 0.5 * turn
        c, s = ca.cos(angle), ca.sin(angle)
        p = p + ca.vertcat(c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]) * piece * _sinc(
            0.5 * turn)
        theta = theta + turn
    return ca.vertcat(p, theta, twist + change)


def _sagitta(x, u, reach):
    """How far the arc of any point of the body in one interval (its midpoint twist held) can
    bulge past the chord of its ends: rho (1 - cos(phi / 2)) <= h^2 |w| (|v| + |w| reach) / 8
    for the arc of radius rho = speed / |w| and angle phi = h |w| (smoothed at zero)."""
    mid, h = x[3:6] + 0.5 * _change(True, u), u[4]
    turn = ca.sqrt(mid[2] * mid[2] + SMOOTH ** 2)
    speed = ca.sqrt(mid[0] * mid[0] + mid[1] * mid[1] + SMOOTH ** 2)
    return h * h * turn * (speed + turn * reach) / 8


def sizes(free: bool) -> tuple[int, int, int]:
    """State, control and velocity sizes: (p, v), (dv, h) held; (p, yaw, twist), (twist
    change, the node's arc allowance, h) free."""
    return (6, 5, 3) if free else (4, 3, 2)


@functools.lru_cache(maxsize=CACHE_SIZE)
def build(shape: Shape) -> Nlp:
    """The NLP in stage order (x_0, u_0, x_1, ...), so fatrop can detect its structure.

    Parameters: start and goal states (fixed by constraints, not bounds: fatrop treats equal
    bounds as two inequalities), the regions' rows and the wheel maps divided by the speed and
    the acceleration limit (so the wheel rows are bounded by +-1); turning, the rows' heading
    terms and the body's reach too. Turning, every node but the fixed two keeps each vertex row
    of the regions of both intervals it ends and starts, less its allowance, which is at least
    the sagitta of both, so each body point's arc stays in its region (the rows raised by the
    ramp's share and the certification's half sample, _shrunk). A free final heading is drawn
    toward the start's by a small cost (TIE_WEIGHT), so that of two equally fast ends the one
    that turns less is taken.
    """
    began = time.perf_counter()
    nx, nu, nv = sizes(shape.free)
    n, regions = sum(shape.counts), len(shape.counts)
    phase = np.repeat(np.arange(regions), shape.counts)
    start, goal = ca.SX.sym("start", nx), ca.SX.sym("goal", nx)
    total = sum(shape.rows)
    first = np.concatenate([[0], np.cumsum(shape.rows)])
    normals = ca.SX.sym("normals", total, 2)
    offsets = ca.SX.sym("offsets", total)
    turns = ca.SX.sym("turns", total, 2 if shape.free else 0)
    reach = ca.SX.sym("reach", 1 if shape.free else 0)
    # Held, the rear wheels repeat the front ones (RL = FR, RR = FL): duplicate active rows
    # break IPOPT's constraint qualification, so only the two distinct rows are kept.
    wheels = 4 if shape.free else 2
    speed_map = ca.SX.sym("speed_map", wheels, nv)
    accel_map = ca.SX.sym("accel_map", wheels, nv)

    def inside(j, x):
        rows = slice(int(first[j]), int(first[j + 1]))
        value = ca.mtimes(normals[rows, :], x[0:2]) - offsets[rows]
        if shape.free:
            value += ca.mtimes(turns[rows, :], ca.vertcat(ca.cos(x[2]), ca.sin(x[2])))
        return value

    xs = [ca.SX.sym(f"x{k}", nx) for k in range(n + 1)]
    us = [ca.SX.sym(f"u{k}", nu) for k in range(n)]
    g, lbg, ubg = [], [], []

    def add(expr, lo, hi):
        g.append(expr)
        lbg.extend([lo] * expr.shape[0])
        ubg.extend([hi] * expr.shape[0])

    cost, arc_before = 0, None
    for k in range(n):  # per stage the gap first, then its own rows (fatrop's auto detection)
        x, u = xs[k], us[k]
        add(xs[k + 1] - _step(shape.free, x, u), 0.0, 0.0)
        # turning, a node's rows keep the allowance of the arcs either side of it (u[3])
        allowance = u[3] if shape.free else 0.0
        if k == 0:
            add(x - start, 0.0, 0.0)
        else:
            add(inside(phase[k - 1], x) - allowance, 0.0, ca.inf)
            add(ca.mtimes(speed_map, x[nx - nv:]), -1.0, 1.0)
            if phase[k] != phase[k - 1]:
                add(inside(phase[k], x) - allowance, 0.0, ca.inf)
        # The arc's middle control point; not for k = 0, where it is the fixed start (as the
        # last node is the fixed goal, with no row either): a row on a fixed point repeats the
        # equality's gradient, and a taut path's start and goal lie on rows.
        if not shape.free and k > 0:
            add(inside(phase[k], x[0:2] + 0.5 * u[2] * x[2:4]), 0.0, ca.inf)
        if shape.free:
            arc = _sagitta(x, u, reach)  # at most the allowance, so at most SAGITTA_M
            add(allowance - arc, 0.0, ca.inf)  # the arc from this node
            if arc_before is not None:
                add(allowance - arc_before, 0.0, ca.inf)  # and the arc to it
            arc_before = arc
        wheels_change = ca.mtimes(accel_map, _change(shape.free, u))  # |W dv| <= alpha h
        add(wheels_change - u[nu - 1], -ca.inf, 0.0)
        add(wheels_change + u[nu - 1], 0.0, ca.inf)
        cost += u[nu - 1]
    if shape.final_free:
        add(ca.vertcat(xs[n][0:2] - goal[0:2], xs[n][3:] - goal[3:]), 0.0, 0.0)
        cost += TIE_WEIGHT * (xs[n][2] - start[2]) ** 2
    else:
        add(xs[n] - goal, 0.0, 0.0)
    variables = [v for k in range(n) for v in (xs[k], us[k])] + [xs[n]]
    nlp = {"x": ca.vertcat(*variables), "f": cost, "g": ca.vertcat(*g),
           "p": ca.vertcat(start, goal, ca.vec(normals), offsets, ca.vec(turns), reach,
                           ca.vec(speed_map), ca.vec(accel_map))}
    exact = EXACT_OPTIONS if shape.solver == EXACT_IPOPT else {}
    if shape.solver in ("ipopt", EXACT_IPOPT):
        options = {"print_time": False, "error_on_fail": False,
                   "ipopt": {"print_level": 0, "sb": "yes", "max_iter": shape.max_iter,
                             **IPOPT_OPTIONS, **exact}}
    else:
        options = {"print_time": False, "error_on_fail": False, "structure_detection": "auto",
                   "equality": [lo == hi for lo, hi in zip(lbg, ubg, strict=True)],
                   "expand": True,
                   "fatrop": {"print_level": 0, "max_iter": shape.max_iter, **FATROP_OPTIONS}}
    solver = ca.nlpsol("optimal", "ipopt" if exact else shape.solver, nlp, options)
    return Nlp(solver, np.array(lbg), np.array(ubg), 1000.0 * (time.perf_counter() - began))


def _leg_times(path: Polyline, robot: Robot, heading: float) -> np.ndarray:
    """Direct's time per leg, which sizes the free-heading intervals."""
    return np.array([least_time(Polyline(np.array([a, b])), robot, heading) for a, b in path.legs])


def _counts(leg_times: np.ndarray, free: bool) -> tuple[int, ...]:
    """Intervals per region: fixed with the heading held (each h_k is free); turning, one per
    FREE_INTERVAL_S of direct's time (shorter on short paths, for FREE_INTERVALS_MIN in all),
    at least FREE_INTERVALS_PER_LEG."""
    if not free:
        return tuple(_held_count(t) for t in leg_times)
    step = min(FREE_INTERVAL_S, float(np.sum(leg_times)) / FREE_INTERVALS_MIN)
    return tuple(max(FREE_INTERVALS_PER_LEG, math.ceil(t / step)) for t in leg_times)


def _held_count(leg_time: float) -> int:
    """INTERVALS_PER_LEG per HELD_LEG_S of direct's time on the leg (or part of it): with four
    intervals of at most H_MAX_HELD, no leg of more than about 15 s could be driven (a straight
    10.9 m warehouse leg was Infeasible_Problem_Detected, every straight leg of 15 m)."""
    return INTERVALS_PER_LEG * max(1, math.ceil(leg_time / HELD_LEG_S - 1e-9))


def _direct_stages(path: Polyline, robot: Robot, heading: float, counts: tuple[int, ...]):
    """Direct's motion in the NLP's terms: per leg a ramp up, a cruise and a ramp down at
    GUESS_SHARE of the diamond limits, each cut into equal intervals of constant acceleration, so
    the guess meets the dynamics exactly. Returns node positions and velocities, interval
    accelerations and durations (world frame)."""
    back = kinematics.rotation(-heading)
    p, v, a, h = [path.points[0]], [np.zeros(2)], [], []
    for (start, end), count in zip(path.legs, counts, strict=True):
        length = float(np.linalg.norm(end - start))
        unit = (end - start) / length
        v_max, a_max = (GUESS_SHARE * limit for limit in diamond_limits(robot, back @ unit))
        v_peak = min(v_max, math.sqrt(length * a_max))
        ramp, cruise = v_peak / a_max, (length - v_peak * v_peak / a_max) / v_peak
        ramps = count // 4 if cruise > H_MIN * count else count // 2
        pieces = [(ramp, a_max, ramps), (cruise, 0.0, count - 2 * ramps), (ramp, -a_max, ramps)]
        for duration, accel, intervals in pieces:
            for _ in range(intervals):
                step = duration / intervals
                p.append(p[-1] + step * v[-1] + 0.5 * step * step * accel * unit)
                v.append(v[-1] + step * accel * unit)
                a.append(accel * unit)
                h.append(step)
        p[-1], v[-1] = end, np.zeros(2)  # rounding off, not a change of the motion
    return np.array(p), np.array(v), np.array(a), np.array(h)


def _held_guess(path: Polyline, robot: Robot, heading: float, counts: tuple[int, ...]):
    """Direct's motion (at GUESS_SHARE of the limits) as the held NLP's variables, its
    controls the velocity changes, in stage order."""
    p, v, a, h = _direct_stages(path, robot, heading, counts)
    return _stacked(np.column_stack([p, v]), np.column_stack([a * h[:, None], h]))


def _stacked(states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    return np.concatenate([np.concatenate([s, c]) for s, c in zip(states, controls,
                                                                   strict=False)]
                          + [states[-1]])


def _held_stages(solution: np.ndarray):
    """A held solution's node positions, velocities, interval accelerations and durations."""
    stages = solution[:-4].reshape(-1, 7)
    p = np.vstack([stages[:, 0:2], solution[-4:-2]])
    v = np.vstack([stages[:, 2:4], solution[-2:]])
    return p, v, stages[:, 4:6] / stages[:, 6:7], stages[:, 6]


def _turning_guesses(base, held_counts: tuple[int, ...], path: Polyline, heading: float,
                     goal_heading: float | None, counts: tuple[int, ...]) -> dict[str, np.ndarray]:
    """The turning NLP's warm starts: the held motion `base` (node positions, velocities,
    interval accelerations and durations, `held_counts` intervals per region) resampled at
    each region's own intervals (`counts`), with the heading held ("held", turning to the goal
    heading at a steady rate when it differs) and with the heading that lines a body axis up
    with each leg at the leg's middle ("legs": the body is fastest along its axes; at 45
    degrees its x axis, the default body's longer, so narrower across the leg). goal_heading
    None: free, the guess ends where it is headed."""
    p, v, a, h = base
    node_t = np.concatenate([[0.0], np.cumsum(h)])
    edges = node_t[np.concatenate([[0], np.cumsum(held_counts)])]
    times = np.concatenate([[0.0]] + [np.linspace(t0, t1, c + 1)[1:] for t0, t1, c in zip(
        edges[:-1], edges[1:], counts, strict=True)])
    k = np.clip(np.searchsorted(node_t, times, side="right") - 1, 0, len(h) - 1)
    tau = (times - node_t[k])[:, None]
    pos, vel = p[k] + tau * v[k] + 0.5 * tau * tau * a[k], v[k] + tau * a[k]
    pos[-1], vel[-1] = p[-1], 0.0
    aligned = []
    for start, end in path.legs:  # the x axis along the leg, else the y axis (ties: x)
        offset = math.remainder(math.atan2(*(end - start)[::-1]) - heading, math.pi)
        aligned.append(heading + (offset if abs(offset) <= math.pi / 4
                                  else offset - math.copysign(math.pi / 2, offset)))
    middles = 0.5 * (edges[:-1] + edges[1:])
    end_held = heading if goal_heading is None else goal_heading
    end_legs = aligned[-1] if goal_heading is None else goal_heading
    knots = {"held": ([0.0, times[-1]], [heading, end_held]),
             "legs": ([0.0, *middles, times[-1]], [heading, *aligned, end_legs])}
    guesses = {}
    for name, (knot_t, knot_theta) in knots.items():
        theta = np.interp(times, knot_t, knot_theta)
        c, s = np.cos(theta), np.sin(theta)
        twist = np.column_stack([c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1],
                                 np.gradient(theta, times)])
        twist[0] = twist[-1] = 0.0
        step = np.diff(times)
        guesses[name] = _stacked(np.column_stack([pos, theta, twist]), np.column_stack([
            np.diff(twist, axis=0) / TWIST_CHANGE_S, np.full(len(step), 0.5 * SAGITTA_M), step]))
    return guesses


def _variable_bounds(world: World | None, counts, free: bool,
                     headings: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray]:
    """Positions in the world's bounds, headings in the corridor's range, durations in range."""
    nx, nu, _ = sizes(free)
    stage_lo, stage_hi = np.full(nx + nu, -np.inf), np.full(nx + nu, np.inf)
    if world is not None:
        stage_lo[0:2], stage_hi[0:2] = world.bounds_min, world.bounds_max
    if headings is not None:
        stage_lo[2], stage_hi[2] = headings
    if free:
        stage_lo[nx + 3], stage_hi[nx + 3] = 0.0, SAGITTA_M  # the node's arc allowance
    stage_lo[-1], stage_hi[-1] = H_MIN, H_MAX_FREE if free else H_MAX_HELD
    n = sum(counts)
    return (np.concatenate([np.tile(stage_lo, n), stage_lo[:nx]]),
            np.concatenate([np.tile(stage_hi, n), stage_hi[:nx]]))


def _held_schedule(solution: np.ndarray, robot: Robot, heading: float,
                   start: np.ndarray) -> WheelSchedule:
    """Each interval cut into ramp pieces at their midpoint speeds: the arc's points, exactly."""
    _, vs, accels, hs = _held_stages(solution)
    wheel = kinematics.inverse(robot, np.eye(3)[:2]).T @ kinematics.rotation(-heading)
    durations, velocities = [], []
    for v, a, h in zip(vs, accels, hs, strict=False):
        count = 1 if np.max(np.abs(wheel @ a)) * h < 1e-9 else math.ceil(h / RAMP_STEP_S)
        step = h / count
        durations += [step] * count
        velocities.append(v + np.outer((np.arange(count) + 0.5) * step, a))
    return WheelSchedule(times=np.concatenate([[0.0], np.cumsum(durations)]),
                         speeds=np.concatenate(velocities) @ wheel.T, start=start,
                         heading=heading)


def _free_schedule(solution: np.ndarray, robot: Robot, heading: float,
                   start: np.ndarray) -> WheelSchedule:
    """Each interval in TURN_PIECES pieces at their midpoint twists, as the NLP integrated
    them on SE(2)."""
    stages = solution[:-6].reshape(-1, 11)
    piece = np.repeat(stages[:, 10] / TURN_PIECES, TURN_PIECES)
    ramp = np.tile(np.arange(TURN_PIECES) + 0.5, len(stages))
    twist = np.repeat(stages[:, 3:6], TURN_PIECES, axis=0) + (ramp / TURN_PIECES)[:, None] * (
        TWIST_CHANGE_S * np.repeat(stages[:, 6:9], TURN_PIECES, axis=0))
    return WheelSchedule(times=np.concatenate([[0.0], np.cumsum(piece)]),
                         speeds=kinematics.inverse(robot, twist), start=start, heading=heading)


@dataclass(frozen=True)
class Attempt:
    """One NLP solve and what came of it: the motion (None when the solver failed) and why it
    cannot be used (None: it can)."""

    motion: WheelSchedule | None
    reason: str | None
    clearance: float | None
    solution: np.ndarray | None
    solver: str
    iterations: int | None
    status: str
    solve_ms: float
    build_ms: float
    intervals: int
    regions: int
    guess: str


@dataclass(frozen=True)
class OptimalController:
    """Minimum-time motion in the corridor around the path; see the module docstring.

    heading: "held" (the body keeps its heading) or "free" (it may turn; it ends at
    goal_heading, or at the start heading when that is None, or, final_heading "free", at
    whatever heading is fastest).
    """

    heading_mode: str = "held"
    goal_heading: float | None = None
    solver: str = DEFAULT_SOLVER
    max_iter: int = 300  # converged solves on the bench took <= 177 iterations (IPOPT)
    final_heading: str = "goal"
    name = "optimal"

    def __post_init__(self) -> None:
        if self.heading_mode not in ("held", "free"):
            raise InvalidParameter("optimal.heading must be 'held' or 'free'", "optimal.heading")
        if self.final_heading not in FINAL_HEADINGS:
            raise InvalidParameter("optimal.final_heading must be 'goal' or 'free'",
                                   "optimal.final_heading")
        if self.solver not in SOLVER_CHAINS:
            raise InvalidParameter(f"optimal.solver must be one of {sorted(SOLVER_CHAINS)}",
                                   "optimal.solver")
        if self.goal_heading is not None and not math.isfinite(self.goal_heading):
            raise InvalidParameter("goal heading must be finite", "goal.theta")

    def schedule(self, path: Polyline, robot: Robot, heading: float = 0.0) -> WheelSchedule:
        return self.run(path, robot, heading)[0]

    def motion(self, path: Polyline, robot: Robot, world: World,
               goal: Goal | None = None) -> Motion:
        """The controller protocol, ending at `goal.theta` when given (else goal_heading). A
        turning motion's clearance is its certified lower bound (metrics.certified_clearance),
        stated with the motion."""
        controller = self if goal is None or goal.theta is None else replace(
            self, goal_heading=goal.theta)
        schedule, stats = controller.run(path, robot, world.heading, world)
        stated = None
        if stats.heading == "free" and stats.min_clearance_m is not None and math.isfinite(
                stats.min_clearance_m):
            stated = (stats.min_clearance_m, stats.min_clearance_m >= world.clearance - 1e-9)
        return Motion(schedule, downsample(rollout(schedule, robot).positions), stats,
                      stated_clearance=stated,
                      note=SolveNote(stats.fallback, stats.reason, stats.duration_s))

    def run(self, path: Polyline, robot: Robot, heading: float = 0.0,
            world: World | None = None) -> tuple[WheelSchedule, OptimalStats]:
        """(schedule, stats); without a world the corridor is the boxes around the legs.

        With the heading free the held optimum is solved first: it warm-starts the turning
        solve, and it is returned (flagged, stats.heading_reason) when turning fails or is not
        faster. It stands in for a goal heading other than the start's only when turning
        fails, and says so."""
        direct = DirectController().schedule(path, robot, heading)
        lanes = corridor(world, path)
        counts = _counts(_leg_times(Polyline(lanes.points), robot, heading), False)
        guess = _held_guess(Polyline(lanes.points), robot, heading, counts)
        held = self._solve(False, lanes, robot, heading, world, heading, guess,
                           DirectController.name, direct.duration)
        attempts = [held]
        used, why = held, None
        final_free = self.heading_mode == "free" and self.final_heading == "free"
        if self.heading_mode == "free":
            change = 0.0 if self.goal_heading is None or final_free else math.remainder(
                self.goal_heading - heading, 2 * math.pi)
            goal_heading = heading + change
            turns = not math.isclose(change, 0.0, abs_tol=1e-12)
            turn = (min(0.0, change) - TURN_RANGE, max(0.0, change) + TURN_RANGE)
            turning = corridor(world, path, turn)
            free_counts = _counts(_leg_times(Polyline(turning.points), robot, heading), True)
            base = (_held_stages(held.solution) if held.solution is not None
                    else _direct_stages(Polyline(lanes.points), robot, heading, counts))
            guesses = _turning_guesses(base, counts, Polyline(turning.points), heading,
                                       None if final_free else goal_heading, free_counts)
            frees = []
            for name in TURNING_GUESSES:  # the next only when the one before could not be used
                frees.append(self._solve(True, turning, robot, heading, world, goal_heading,
                                         guesses[name], name, direct.duration, final_free, turn))
                if frees[-1].reason is None:
                    break
            attempts += frees
            good = [a for a in frees if a.reason is None]
            best = min(good, key=lambda a: (round(a.motion.duration / SAME_TIME_S),
                                            abs(_final(a.motion, robot) - heading)), default=None)
            held_s = held.motion.duration if held.reason is None else direct.duration
            if best is not None and (turns or best.motion.duration < held_s - SAME_TIME_S):
                used = best
            elif best is not None:
                why = (f"not faster than the held optimum ({best.motion.duration:.3f} s >= "
                       f"{held_s:.3f} s)")
            else:
                why = "; ".join(f"{a.guess}: {a.reason}" for a in frees)
                if turns:
                    why += "; the held optimum keeps the start heading, not the goal heading"
        if self.heading_mode != "free" and self.goal_heading is not None and not math.isclose(
                math.remainder(self.goal_heading - heading, 2 * math.pi), 0.0, abs_tol=1e-9):
            why = (f"goal.theta {self.goal_heading:.4g} rad is for free-heading motion: the "
                   f"held heading keeps the start's, {heading:.4g} rad")
        motion, clearance, reason = used.motion, used.clearance, used.reason
        fallback = reason is not None
        if fallback or (used is held and motion.duration >= direct.duration):  # or direct's
            # motion is the held optimum (a straight leg), which the shrunk limits only approach
            motion, moves = direct, rollout(direct, robot).positions
            clearance = None if world is None else float(np.min(world.segments_clearance(
                moves[:-1], moves[1:])))
        stats = OptimalStats(
            solver=used.solver, heading="free" if used is not held else "held",
            intervals=used.intervals, regions=used.regions, iterations=used.iterations,
            solve_time_ms=sum(a.solve_ms for a in attempts),
            build_time_ms=sum(a.build_ms for a in attempts), status=used.status,
            fallback=fallback, reason=reason, duration_s=motion.duration,
            direct_duration_s=direct.duration, min_clearance_m=clearance,
            final_heading=self.final_heading if self.heading_mode == "free" else "goal",
            final_heading_rad=_final(motion, robot),
            heading_reason=why, warm_start=used.guess)
        return motion, stats

    def _solve(self, free: bool, lanes: Corridor, robot: Robot, heading: float,
               world: World | None, goal_heading: float, guess: np.ndarray, guess_name: str,
               direct_s: float, final_free: bool = False,
               turn: tuple[float, float] | None = None) -> Attempt:
        """One solve from `guess` through the solver chain, and its motion checked."""
        path = Polyline(lanes.points)  # the legs the regions belong to
        counts = _counts(_leg_times(path, robot, heading), free)
        ik = kinematics.inverse(robot, np.eye(3)).T  # (4, 3): wheels per unit body twist
        if free:
            wheel = ik
            start = np.concatenate([path.points[0], [heading], np.zeros(3)])
            goal = np.concatenate([path.points[-1], [goal_heading], np.zeros(3)])
            turns = [lanes.rows(lanes.alpha), lanes.rows(lanes.beta), [robot.outline.reach]]
        else:
            wheel = (ik[:, :2] @ kinematics.rotation(-heading))[:2]
            start = np.concatenate([path.points[0], np.zeros(2)])
            goal = np.concatenate([path.points[-1], np.zeros(2)])
            turns = []

        def parameters(raised_m: float) -> np.ndarray:
            return np.concatenate([
                start, goal, lanes.rows(lanes.normals).T.ravel(),
                lanes.rows(_shrunk(lanes, path, free)) + raised_m, *turns,
                (wheel / (robot.max_wheel_speed * (1 - LIMIT_MARGIN))).T.ravel(),
                (wheel / (robot.max_wheel_accel * (1 - LIMIT_MARGIN))).T.ravel()])
        lbx, ubx = _variable_bounds(world, counts, free, None if turn is None else (
            heading + turn[0], heading + turn[1]))
        solve_ms = built = 0.0
        chain = TURNING_CHAIN if free and self.solver == DEFAULT_SOLVER else (
            SOLVER_CHAINS[self.solver])

        def run(name: str, x0: np.ndarray, raised_m: float = 0.0) -> tuple[dict, np.ndarray]:
            nonlocal solve_ms, built
            limit = self.max_iter if name != "fatrop" else min(self.max_iter, FATROP_MAX_ITER)
            limit *= TURNING_ITER_FACTOR if free else 1
            misses = build.cache_info().misses
            nlp = build(Shape(free, counts, lanes.widths, name, limit, final_free))
            built += nlp.build_time_ms if build.cache_info().misses > misses else 0.0
            began = time.perf_counter()
            try:
                result = nlp.solver(x0=x0, p=parameters(raised_m), lbg=nlp.lbg, ubg=nlp.ubg,
                                    lbx=lbx, ubx=ubx)
                out = nlp.solver.stats(), np.array(result["x"]).ravel()
            except RuntimeError as error:  # a solver that throws is one that failed
                out = {"return_status": str(error).splitlines()[-1]}, x0
            solve_ms += 1000.0 * (time.perf_counter() - began)
            return out

        def solved(info: dict, solution: np.ndarray) -> bool:
            return info.get("success", False) and bool(np.all(np.isfinite(solution)))

        for name in chain:  # the next only when the one before failed
            info, solution = run(name, guess)
            if solved(info, solution):
                break
        motion = clearance = None
        if not solved(info, solution):
            reason, solution = f"solver: {info.get('return_status', 'failed')}", None
        else:
            build_schedule = _free_schedule if free else _held_schedule
            motion = build_schedule(solution, robot, heading, path.points[0])
            reason, clearance = self._check(motion, robot, path, world, direct_s, free)
            # a motion just short of the clearance, solved once more from itself: (solver, rows
            # raised by, the answer's solver name)
            again = None
            if reason and not free and clearance is not None and (
                    clearance >= world.clearance - TAUT_SHORT_M):
                again = EXACT_IPOPT, 0.0, EXACT_IPOPT
            elif reason and free and clearance is not None and (
                    clearance >= world.clearance - RAISE_LIMIT_M):
                again = name, world.clearance - clearance + RAISE_MARGIN_M, name + RAISED
            if again is not None:
                again_info, again_solution = run(again[0], solution, again[1])
                if solved(again_info, again_solution):
                    name, info, solution = again[2], again_info, again_solution
                    motion = build_schedule(solution, robot, heading, path.points[0])
                    reason, clearance = self._check(motion, robot, path, world, direct_s, free)
        return Attempt(motion, reason, clearance, solution, name, info.get("iter_count"),
                       str(info.get("return_status", "")), solve_ms, built, sum(counts),
                       len(counts), guess_name)

    @staticmethod
    def _check(motion: WheelSchedule, robot: Robot, path: Polyline, world: World | None,
               direct_s: float, free: bool) -> tuple[str | None, float | None]:
        """(why the motion cannot be used or None, its least clearance: exact when held, the
        certified lower bound when it turns)."""
        roll = rollout(motion, robot)
        miss = float(np.linalg.norm(roll.positions[-1] - path.points[-1]))
        if miss > GOAL_TOLERANCE_M:
            return f"ends {miss:.2e} m from the goal", None
        if np.max(np.abs(motion.speeds)) > robot.max_wheel_speed * (1 + 1e-9):
            return "exceeds the wheel speed limit", None
        if not free and motion.duration > direct_s * (1 + SAME_TIME) / (1 - LIMIT_MARGIN):
            return f"slower than direct ({motion.duration:.3f} s > {direct_s:.3f} s)", None
        if world is None:
            return None, None
        if free:
            clearance = certified_clearance(world, motion, robot)
        else:
            clearance = float(np.min(world.segments_clearance(roll.positions[:-1],
                                                              roll.positions[1:])))
        inside = np.all((roll.positions >= world.bounds_min) & (roll.positions <= world.bounds_max))
        if clearance < world.clearance - CLEAR_TOLERANCE or not inside:
            return f"clearance {clearance:.4f} m < {world.clearance} m or out of bounds", clearance
        return None, clearance


def _final(schedule: WheelSchedule, robot: Robot) -> float:
    """The heading a schedule ends at."""
    return float(schedule.heading + np.sum(kinematics.forward(robot, schedule.speeds)[:, 2]
                                           * schedule.durations))
