"""The optimal-control reference: the minimum-time, rest-to-rest motion inside a corridor of the
free space, under the speed and acceleration limits of all four wheels.

Each leg of the planned path gets a convex region: the half-planes that separate it from every
nearby configuration-space piece, pushed out by the piece's radius and the clearance (as
planners/paths/tightening.py builds them), cut to a box around the leg small enough that no
piece left out can be reached. A leg whose region has no width (it crosses from one piece to
another, touching both) is cut in thirds first. A fixed number of shooting intervals is assigned
to each region; the node shared by two consecutive regions must lie in both, so corners are
blended through their intersection instead of being stopped at. Every interval has its own free
duration h_k (the time scaling) and a constant acceleration, so with the heading held

    p+ = p + h v + h^2 a / 2,   v+ = v + h a,   |W v_k| <= w_max,   |W a_k| <= alpha

with W the wheel map in the world frame. The interval's parabola stays in the hull of p_k,
p_k + h v_k / 2 and p+, so those three points in the region keep the whole arc in it; the
schedule cuts each interval into ramp pieces run at their midpoint speeds, whose straight moves
join points of the arc: positions exact, motion inside the region, clearance exact.

With `heading="free"` the state adds the yaw and the body twist (vx, vy, wz); each interval runs
at its midpoint twist, integrated exactly on SE(2). The regions are then built for the disc
that holds the body at any yaw, and the returned motion is checked on the turned body: exact
part-to-piece distances at poses so close that no point of the body moves more than
TURN_SAMPLE_M between them, minus half of that (a lower bound of the true clearance).

With the heading free and the goal heading the start's, the held optimum is solved as well and
the faster of the two returned: turning is allowed, not required.

The NLP is built once per shape (regions, intervals, rows, solver) in a bounded cache; the
world, robot and limits are parameters. It is warm-started from the direct controller's motion
(its three-piece profile per leg, exact in these dynamics, at GUESS_SHARE of the limits) and
solved by fatrop, then by IPOPT if fatrop fails ("auto", from bench/optimal.py's table). It
falls back to direct's motion, flagged with the reason, whenever the solvers fail, the result
is slower, or the returned motion does not keep the clearance (checked exactly on its rollout).
"""

from __future__ import annotations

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
    twist_displacement,
)
from planners.control.direct import DirectController, diamond_limits, least_time
from planners.errors import InvalidParameter
from planners.geometry.footprint import Footprint, core_geometry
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
FREE_INTERVAL_S = 0.15  # free heading: about this long per interval (the yaw turns within one)
H_MIN, H_MAX_HELD, H_MAX_FREE = 1e-3, 5.0, 0.25
ROW_QUANTUM = 4  # region row counts are padded to a multiple of this, to share solvers
CACHE_SIZE = 16
TURN_SAMPLE_M = 0.002
GOAL_TOLERANCE_M = 1e-5  # the free-heading step's sinc series is good to ~1e-7 per interval
REGION_MARGIN_M = 1e-5  # regions shrunk by this, so solver tolerance cannot cost clearance
LIMIT_MARGIN = 1e-5  # wheel limits likewise (1e-7 let IPOPT overshoot the speed cap once)
SAME_TIME = 1e-6  # relative: an optimum this close to direct's time is direct's (solver tol)
SOLVER_CHAINS = {"ipopt": ("ipopt",), "fatrop": ("fatrop",), "auto": ("fatrop", "ipopt")}
FATROP_MAX_ITER = 150  # fatrop converged within ~60 iterations whenever it converged
GUESS_SHARE = 0.8  # of the limits, for the warm start: strictly inside them, which measured
# far fewer IPOPT iterations (and more solves that converge) than the guess at the limits
IPOPT_OPTIONS = {"tol": 1e-6, "mu_strategy": "adaptive"}
FATROP_OPTIONS = {"tol": 1e-6, "mu_init": 1.0}  # mu_init 0.1 (its default) converged on
# none of four bench worlds, 1.0 on two
DEFAULT_SOLVER = "auto"  # fatrop, IPOPT where it fails: bench/optimal.py measures why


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


@dataclass(frozen=True)
class Corridor:
    """One convex region per leg of `points` (the path, thin legs split): n . p >= offset for
    each of its (padded) rows."""

    normals: np.ndarray  # (J, R, 2)
    offsets: np.ndarray  # (J, R)
    points: np.ndarray  # (J + 1, 2)


def corridor(world: World | None, path: Polyline) -> Corridor:
    """Per leg, the separating half-planes of every piece that could reach its box, and the box.

    A point of the box is within sqrt(2) BOX_M of the leg, so pieces further than the clearance
    plus that from the leg cannot come closer than the clearance and need no row. Rows that do
    not touch the region they cut out are dropped: they change nothing but the NLP's size.
    A leg whose region is thinner than MIN_WIDTH_M is cut in thirds, up to SPLITS times: a leg
    that crosses between two pieces (touching one at each end, an S-bend of a taut path) lies on
    two opposite rows, a region of zero width. Each end third lies on one of the rows, on its
    own side, and the middle third is clear of both, so its region spans the line and overlaps
    both neighbours (halves would meet only on the line).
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
        rows.append(leg)
        points.append(b)
    width = ROW_QUANTUM * math.ceil(max(len(r) for r in rows) / ROW_QUANTUM)
    normals = np.zeros((len(rows), width, 2))
    offsets = np.full((len(rows), width), -1.0)  # padding: 0 >= -1
    for j, leg in enumerate(rows):
        for i, (n, off) in enumerate(leg):
            normals[j, i], offsets[j, i] = n, off
    return Corridor(normals, offsets, np.array(points))


def _leg_rows(world: World | None, a: np.ndarray, b: np.ndarray):
    """(rows, region) of one leg: the box and the touching separating half-planes; region is
    the polygon they cut out (the box without a world), None when that is empty."""
    unit = (b - a) / np.linalg.norm(b - a)
    side = np.array([-unit[1], unit[0]])
    box = [(unit, unit @ a - BOX_M), (-unit, -unit @ b - BOX_M),
           (side, side @ a - BOX_M), (-side, -side @ a - BOX_M)]
    corners = [np.linalg.solve(np.array([box[i][0], box[j][0]]), [box[i][1], box[j][1]])
               for i, j in ((0, 2), (2, 1), (1, 3), (3, 0))]
    region = shapely.Polygon(corners)
    if world is None or not len(world.radii):
        return box, region
    reach = world.clearance + math.sqrt(2.0) * BOX_M
    planes = [(n, off) for _, n, off in separating_halfplanes(world, np.array([a, b]), reach)]
    span = 4.0 * BOX_M + float(np.max(np.abs(corners)))
    for n, off in planes:
        foot, along = n * off, np.array([-n[1], n[0]]) * span
        half = shapely.Polygon([foot - along, foot + along, foot + along + n * 2 * span,
                                foot - along + n * 2 * span])
        region = region.intersection(half)
    if region.is_empty:  # the leg is not clear: keep every row, the solve will fail
        return box + planes, None
    vertices = shapely.get_coordinates(region)
    kept = box
    for n, off in planes:
        touches = np.min(vertices @ n - off) < 1e-9
        if touches and not any(np.allclose([*n, off], [*m, o], atol=1e-9) for m, o in kept):
            kept = kept + [(n, off)]
    return kept, region


def _shrunk(lanes: Corridor, path: Polyline) -> np.ndarray:
    """The offsets raised by REGION_MARGIN_M, but not past the ends of the region's own leg (a
    taut path's start, goal and corners lie on rows, and where two regions meet only at the
    corner, shrinking both would leave no way through); never lowered, which would give up
    the clearance."""
    ends = np.minimum(np.einsum("jrd,jd->jr", lanes.normals, path.points[:-1]),
                      np.einsum("jrd,jd->jr", lanes.normals, path.points[1:]))
    return np.maximum(lanes.offsets, np.minimum(lanes.offsets + REGION_MARGIN_M, ends))


@dataclass(frozen=True)
class Shape:
    """What fixes the NLP's structure; everything else is a parameter."""

    free: bool
    counts: tuple[int, ...]  # shooting intervals per region
    rows: int
    solver: str
    max_iter: int


@dataclass(frozen=True)
class Nlp:
    solver: ca.Function
    lbg: np.ndarray
    ubg: np.ndarray
    build_time_ms: float


def _sinc(x):
    """sin(x) / x for the small turns of one interval (|x| <= 0.3: error below 2e-7)."""
    x2 = x * x
    return 1.0 - x2 / 6.0 + x2 * x2 / 120.0


def _step(free: bool, x, u):
    """The state after one interval (see the module docstring)."""
    if not free:
        p, v, a, h = x[0:2], x[2:4], u[0:2], u[2]
        return ca.vertcat(p + h * v + 0.5 * h * h * a, v + h * a)
    p, theta, twist, accel, h = x[0:2], x[2], x[3:6], u[0:3], u[3]
    mid = twist + 0.5 * h * accel
    turn = h * mid[2]
    angle = theta + 0.5 * turn
    c, s = ca.cos(angle), ca.sin(angle)
    move = ca.vertcat(c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]) * h * _sinc(0.5 * turn)
    return ca.vertcat(p + move, theta + turn, twist + h * accel)


def sizes(free: bool) -> tuple[int, int, int]:
    """State, control and velocity sizes: (p, v), (a, h) held; (p, yaw, twist), (accel, h) free."""
    return (6, 4, 3) if free else (4, 3, 2)


@functools.lru_cache(maxsize=CACHE_SIZE)
def build(shape: Shape) -> Nlp:
    """The NLP in stage order (x_0, u_0, x_1, ...), so fatrop can detect its structure.

    Parameters: start and goal states (fixed by constraints, not bounds: fatrop treats equal
    bounds as two inequalities), the regions' rows and the wheel maps divided by the speed and
    the acceleration limit (so the wheel rows are bounded by +-1).
    """
    began = time.perf_counter()
    nx, nu, nv = sizes(shape.free)
    n, regions = sum(shape.counts), len(shape.counts)
    phase = np.repeat(np.arange(regions), shape.counts)
    start, goal = ca.SX.sym("start", nx), ca.SX.sym("goal", nx)
    normals = ca.SX.sym("normals", regions * shape.rows, 2)
    offsets = ca.SX.sym("offsets", regions * shape.rows)
    # Held, the rear wheels repeat the front ones (RL = FR, RR = FL): duplicate active rows
    # break IPOPT's constraint qualification, so only the two distinct rows are kept.
    wheels = 4 if shape.free else 2
    speed_map = ca.SX.sym("speed_map", wheels, nv)
    accel_map = ca.SX.sym("accel_map", wheels, nv)

    def inside(j, point):
        rows = slice(int(j) * shape.rows, (int(j) + 1) * shape.rows)
        return ca.mtimes(normals[rows, :], point) - offsets[rows]

    xs = [ca.SX.sym(f"x{k}", nx) for k in range(n + 1)]
    us = [ca.SX.sym(f"u{k}", nu) for k in range(n)]
    g, lbg, ubg = [], [], []

    def add(expr, lo, hi):
        g.append(expr)
        lbg.extend([lo] * expr.shape[0])
        ubg.extend([hi] * expr.shape[0])

    cost = 0
    for k in range(n):  # per stage the gap first, then its own rows (fatrop's auto detection)
        x, u = xs[k], us[k]
        add(xs[k + 1] - _step(shape.free, x, u), 0.0, 0.0)
        if k == 0:
            add(x - start, 0.0, 0.0)
        else:
            add(inside(phase[k - 1], x[0:2]), 0.0, ca.inf)
            add(ca.mtimes(speed_map, x[nx - nv:]), -1.0, 1.0)
            if phase[k] != phase[k - 1]:
                add(inside(phase[k], x[0:2]), 0.0, ca.inf)
        # The arc's middle control point; not for k = 0, where it is the fixed start (as the
        # last node is the fixed goal, with no row either): a row on a fixed point repeats the
        # equality's gradient, and a taut path's start and goal lie on rows.
        if not shape.free and k > 0:
            add(inside(phase[k], x[0:2] + 0.5 * u[2] * x[2:4]), 0.0, ca.inf)
        add(ca.mtimes(accel_map, u[:nv]), -1.0, 1.0)
        cost += u[nu - 1]
    add(xs[n] - goal, 0.0, 0.0)
    variables = [v for k in range(n) for v in (xs[k], us[k])] + [xs[n]]
    nlp = {"x": ca.vertcat(*variables), "f": cost, "g": ca.vertcat(*g),
           "p": ca.vertcat(start, goal, ca.vec(normals), offsets, ca.vec(speed_map),
                           ca.vec(accel_map))}
    if shape.solver == "ipopt":
        options = {"print_time": False, "error_on_fail": False,
                   "ipopt": {"print_level": 0, "sb": "yes", "max_iter": shape.max_iter,
                             **IPOPT_OPTIONS}}
    else:
        options = {"print_time": False, "error_on_fail": False, "structure_detection": "auto",
                   "equality": [lo == hi for lo, hi in zip(lbg, ubg, strict=True)],
                   "expand": True,
                   "fatrop": {"print_level": 0, "max_iter": shape.max_iter, **FATROP_OPTIONS}}
    solver = ca.nlpsol("optimal", shape.solver, nlp, options)
    return Nlp(solver, np.array(lbg), np.array(ubg), 1000.0 * (time.perf_counter() - began))


@functools.lru_cache(maxsize=8)
def turning_world(world: World) -> World:
    """The same obstacles for the disc that holds the body at every yaw."""
    return World(world.bounds_min, world.bounds_max, world.obstacles,
                 Footprint.circle(world.footprint.reach), world.clearance)


def _leg_times(path: Polyline, robot: Robot, heading: float) -> np.ndarray:
    """Direct's time per leg, which sizes the free-heading intervals."""
    return np.array([least_time(Polyline(np.array([a, b])), robot, heading) for a, b in path.legs])


def _counts(leg_times: np.ndarray, free: bool) -> tuple[int, ...]:
    """Intervals per region: fixed with the heading held (each h_k is free), else enough for
    H_MAX_FREE, rounded to share solvers."""
    if not free:
        return (INTERVALS_PER_LEG,) * len(leg_times)
    return tuple(int(max(INTERVALS_PER_LEG, ROW_QUANTUM * math.ceil(
        t / FREE_INTERVAL_S / ROW_QUANTUM))) for t in leg_times)


def _direct_stages(path: Polyline, robot: Robot, heading: float, counts: tuple[int, ...]):
    """Direct's motion in the NLP's terms: per leg a ramp up, a cruise and a ramp down at the
    diamond limits, each cut into equal intervals of constant acceleration, so the guess meets
    the dynamics exactly. Returns node positions and velocities, interval accelerations and
    durations (world frame)."""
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


def _warm_start(path: Polyline, robot: Robot, heading: float, counts: tuple[int, ...],
                free: bool, goal_heading: float) -> np.ndarray:
    """Direct's motion as the NLP's variables, in stage order."""
    p, v, a, h = _direct_stages(path, robot, heading, counts)
    if free:
        times = np.concatenate([[0.0], np.cumsum(h)])
        theta = np.interp(times, [0.0, times[-1]], [heading, goal_heading])
        theta += _axis_offset(path, heading) * np.sin(np.pi * times / times[-1])
        c, s = np.cos(theta), np.sin(theta)
        body = np.column_stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]])
        twist = np.column_stack([body, np.gradient(theta, times)])
        twist[0] = twist[-1] = 0.0
        states, accel = np.column_stack([p, theta, twist]), np.diff(twist, axis=0) / h[:, None]
    else:
        states, accel = np.column_stack([p, v]), a
    controls = np.column_stack([accel, h])
    return np.concatenate([np.concatenate([s, c]) for s, c in zip(states, controls, strict=False)]
                          + [states[-1]])


def _axis_offset(path: Polyline, heading: float) -> float:
    """The turn (within +-45 degrees) that lines a body axis up with the start-goal chord.

    A guess that turns breaks the symmetry between turning either way, at which the solver
    would otherwise stay with the heading held."""
    chord = path.points[-1] - path.points[0]
    angle = math.atan2(chord[1], chord[0]) - heading
    return float((angle + math.pi / 4) % (math.pi / 2) - math.pi / 4)


def _variable_bounds(world: World | None, counts, free: bool) -> tuple[np.ndarray, np.ndarray]:
    """Positions in the world's bounds, durations in range."""
    nx, nu, _ = sizes(free)
    stage_lo, stage_hi = np.full(nx + nu, -np.inf), np.full(nx + nu, np.inf)
    if world is not None:
        stage_lo[0:2], stage_hi[0:2] = world.bounds_min, world.bounds_max
    stage_lo[-1], stage_hi[-1] = H_MIN, H_MAX_FREE if free else H_MAX_HELD
    n = sum(counts)
    return (np.concatenate([np.tile(stage_lo, n), stage_lo[:nx]]),
            np.concatenate([np.tile(stage_hi, n), stage_hi[:nx]]))


def _held_schedule(solution: np.ndarray, n: int, robot: Robot, heading: float,
                   start: np.ndarray) -> WheelSchedule:
    """Each interval cut into ramp pieces at their midpoint speeds: the arc's points, exactly."""
    stages = solution[:-4].reshape(n, 7)
    wheel = kinematics.inverse(robot, np.eye(3)[:2]).T @ kinematics.rotation(-heading)
    durations, velocities = [], []
    for v, a, h in zip(stages[:, 2:4], stages[:, 4:6], stages[:, 6], strict=True):
        count = 1 if np.max(np.abs(wheel @ a)) * h < 1e-9 else math.ceil(h / RAMP_STEP_S)
        step = h / count
        durations += [step] * count
        velocities.append(v + np.outer((np.arange(count) + 0.5) * step, a))
    return WheelSchedule(times=np.concatenate([[0.0], np.cumsum(durations)]),
                         speeds=np.concatenate(velocities) @ wheel.T, start=start,
                         heading=heading)


def _free_schedule(solution: np.ndarray, n: int, robot: Robot, heading: float,
                   start: np.ndarray) -> WheelSchedule:
    """Each interval at its midpoint twist, which the NLP integrated on SE(2)."""
    stages = solution[:-6].reshape(n, 10)
    h = stages[:, 9]
    twist = stages[:, 3:6] + 0.5 * h[:, None] * stages[:, 6:9]
    return WheelSchedule(times=np.concatenate([[0.0], np.cumsum(h)]),
                         speeds=kinematics.inverse(robot, twist), start=start, heading=heading)


def turning_clearance(world: World, schedule: WheelSchedule, robot: Robot) -> float:
    """A lower bound of the body's least distance to the obstacles along a turning motion.

    Exact part-to-piece distances at poses between which no point of the body moves more than
    TURN_SAMPLE_M, minus half of that; inf without obstacles.
    """
    if not len(world.pieces):
        return math.inf
    roll = rollout(schedule, robot)
    twist = kinematics.forward(robot, schedule.speeds)
    reach = world.footprint.reach
    travel = (np.linalg.norm(twist[:, :2], axis=1) + np.abs(twist[:, 2]) * reach)
    counts = np.maximum(1, np.ceil(travel * schedule.durations / TURN_SAMPLE_M)).astype(int)
    which = np.repeat(np.arange(len(counts)), counts)
    tau = (np.concatenate([np.arange(c) for c in counts]) / counts[which]) * schedule.durations[
        which]
    turn = twist[which, 2] * tau
    local = twist_displacement(twist[which], tau)
    theta = roll.headings[which]
    c, s = np.cos(theta), np.sin(theta)
    x = roll.positions[which] + np.column_stack([c * local[:, 0] - s * local[:, 1],
                                                 s * local[:, 0] + c * local[:, 1]])
    yaw = theta + turn
    x, yaw = np.vstack([x, roll.positions[-1]]), np.append(yaw, roll.headings[-1])
    pieces = [core_geometry(piece.core) for piece in world.pieces]
    piece_radii = np.array([piece.radius for piece in world.pieces])
    tree = shapely.STRtree(pieces)
    best = math.inf
    for part in world.footprint.parts:
        core = np.asarray(part.core, dtype=float)
        cy, sy = np.cos(yaw), np.sin(yaw)
        pts = np.stack([cy[:, None] * core[:, 0] - sy[:, None] * core[:, 1] + x[:, 0:1],
                        sy[:, None] * core[:, 0] + cy[:, None] * core[:, 1] + x[:, 1:2]], axis=2)
        if len(core) == 1:
            bodies = shapely.points(pts[:, 0])
        elif len(core) == 2:
            bodies = shapely.linestrings(pts)
        else:
            bodies = shapely.polygons(shapely.linearrings(pts))
        limit = world.clearance + part.radius + float(piece_radii.max()) + 1.0
        body, piece = tree.query(bodies, predicate="dwithin", distance=limit)
        if len(body):
            gaps = (shapely.distance(bodies[body], np.asarray(pieces)[piece]) - part.radius
                    - piece_radii[piece])
            best = min(best, float(gaps.min()))
    return best - 0.5 * TURN_SAMPLE_M


@dataclass(frozen=True)
class OptimalController:
    """Minimum-time motion in the corridor around the path; see the module docstring.

    heading: "held" (the body keeps its heading) or "free" (it may turn; it ends at
    goal_heading, or at the start heading when that is None).
    """

    heading_mode: str = "held"
    goal_heading: float | None = None
    solver: str = DEFAULT_SOLVER
    max_iter: int = 300  # converged solves on the bench took <= 177 iterations (IPOPT)
    name = "optimal"

    def __post_init__(self) -> None:
        if self.heading_mode not in ("held", "free"):
            raise InvalidParameter("optimal.heading must be 'held' or 'free'", "optimal.heading")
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
        turning motion's clearance is the solve's lower bound (exact distances at poses 2 mm
        apart, less the most that can hide between them), stated with the motion."""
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

        With the heading free and the goal heading the start's, the held optimum is solved too
        and the faster motion returned: turning is allowed, not required."""
        free = self.heading_mode == "free"
        goal_heading = heading if self.goal_heading is None or not free else self.goal_heading
        if free and math.isclose(math.remainder(goal_heading - heading, 2 * math.pi), 0.0,
                                 abs_tol=1e-12):
            held = replace(self, heading_mode="held").run(path, robot, heading, world)
            turning = self._solve(path, robot, heading, world, goal_heading)
            return min(held, turning, key=lambda result: result[0].duration)
        return self._solve(path, robot, heading, world, goal_heading)

    def _solve(self, path: Polyline, robot: Robot, heading: float, world: World | None,
               goal_heading: float) -> tuple[WheelSchedule, OptimalStats]:
        free = self.heading_mode == "free"
        direct = DirectController().schedule(path, robot, heading)
        region_world = turning_world(world) if free and world is not None else world
        lanes = corridor(region_world, path)
        path = Polyline(lanes.points)  # the legs the regions belong to
        leg_times = _leg_times(path, robot, heading)
        counts = _counts(leg_times, free)
        ik = kinematics.inverse(robot, np.eye(3)).T  # (4, 3): wheels per unit body twist
        if free:
            wheel = ik
            start = np.concatenate([path.points[0], [heading], np.zeros(3)])
            goal = np.concatenate([path.points[-1], [goal_heading], np.zeros(3)])
        else:
            wheel = (ik[:, :2] @ kinematics.rotation(-heading))[:2]
            start = np.concatenate([path.points[0], np.zeros(2)])
            goal = np.concatenate([path.points[-1], np.zeros(2)])
        params = np.concatenate([
            start, goal, lanes.normals.reshape(-1, 2).T.ravel(),
            _shrunk(lanes, path).ravel(),
            (wheel / (robot.max_wheel_speed * (1 - LIMIT_MARGIN))).T.ravel(),
            (wheel / (robot.max_wheel_accel * (1 - LIMIT_MARGIN))).T.ravel()])
        lbx, ubx = _variable_bounds(world, counts, free)
        guess = _warm_start(path, robot, heading, counts, free, goal_heading)
        solve_ms = built = 0.0
        for name in SOLVER_CHAINS[self.solver]:  # the next only when the one before failed
            limit = self.max_iter if name == "ipopt" else min(self.max_iter, FATROP_MAX_ITER)
            misses = build.cache_info().misses
            nlp = build(Shape(free, counts, lanes.normals.shape[1], name, limit))
            built += nlp.build_time_ms if build.cache_info().misses > misses else 0.0
            began = time.perf_counter()
            try:
                result = nlp.solver(x0=guess, p=params, lbg=nlp.lbg, ubg=nlp.ubg, lbx=lbx,
                                    ubx=ubx)
                info, solution = nlp.solver.stats(), np.array(result["x"]).ravel()
            except RuntimeError as error:  # a solver that throws is one that failed
                info, solution = {"return_status": str(error).splitlines()[-1]}, guess
            solve_ms += 1000.0 * (time.perf_counter() - began)
            if info.get("success", False) and np.all(np.isfinite(solution)):
                break
        n = sum(counts)
        motion, reason, clearance = None, None, None
        if not info.get("success", False) or not np.all(np.isfinite(solution)):
            reason = f"solver: {info.get('return_status', 'failed')}"
        else:
            build_schedule = _free_schedule if free else _held_schedule
            motion = build_schedule(solution, n, robot, heading, path.points[0])
            reason, clearance = self._check(motion, robot, path, world, direct.duration)
        fallback = reason is not None
        if fallback:
            motion, moves = direct, rollout(direct, robot).positions
            clearance = None if world is None else float(np.min(world.segments_clearance(
                moves[:-1], moves[1:])))
            if free and not math.isclose(goal_heading, heading):
                reason += "; direct holds the start heading, not the goal heading"
        stats = OptimalStats(
            solver=name, heading=self.heading_mode, intervals=n, regions=len(counts),
            iterations=info.get("iter_count"), solve_time_ms=solve_ms, build_time_ms=built,
            status=str(info.get("return_status", "")), fallback=fallback, reason=reason,
            duration_s=motion.duration, direct_duration_s=direct.duration,
            min_clearance_m=clearance)
        return motion, stats

    def _check(self, motion: WheelSchedule, robot: Robot, path: Polyline, world: World | None,
               direct_s: float) -> tuple[str | None, float | None]:
        """(why the motion cannot be used or None, its least clearance)."""
        roll = rollout(motion, robot)
        miss = float(np.linalg.norm(roll.positions[-1] - path.points[-1]))
        if miss > GOAL_TOLERANCE_M:
            return f"ends {miss:.2e} m from the goal", None
        if np.max(np.abs(motion.speeds)) > robot.max_wheel_speed * (1 + 1e-9):
            return "exceeds the wheel speed limit", None
        if motion.duration > direct_s * (1 + SAME_TIME):
            return f"slower than direct ({motion.duration:.3f} s > {direct_s:.3f} s)", None
        if world is None:
            return None, None
        if self.heading_mode == "free":
            clearance = turning_clearance(world, motion, robot)
        else:
            clearance = float(np.min(world.segments_clearance(roll.positions[:-1],
                                                              roll.positions[1:])))
        inside = np.all((roll.positions >= world.bounds_min) & (roll.positions <= world.bounds_max))
        if clearance < world.clearance - CLEAR_TOLERANCE or not inside:
            return f"clearance {clearance:.4f} m < {world.clearance} m or out of bounds", clearance
        return None, clearance
