"""The released chain of an order as geometry, and a timed reference along it for the MPC.

Each edge's NURBS is evaluated exactly (a rational B-spline: the homogeneous control points
(w x, w y, w) through scipy's de Boor evaluation, divided by the weight), at SAMPLES_PER_SPAN
points per knot span; a degree-1 curve is its control polygon. An edge without a trajectory
is the straight line between its nodes. The chain is cut into steps of at most STEP_M.

Heading: along each edge the body turns from the heading it starts with to the edge's end
theta (the short way), in proportion to arc length; an edge without one holds its heading. An
edge shorter than SPIN_M that turns (the exporter's turn on the spot, as `optimal` with a free
heading ends when it reaches the goal before its heading) is a turn on the spot: the body stops
there and turns at rest, in steps of SPIN_STEP_RAD on the fastest rest-to-rest profile at the
MPC's share of the wheel limits (a wheel turns k / r times the body's yaw rate).
Time parameterisation: a body velocity v along a world direction d, turning by dtheta/ds per
metre, needs wheel speeds of |v| (|d_x| + |d_y| + k |dtheta/ds|) / r with d in the body frame
(kinematics.inverse: the four wheels take every sign pattern of vy and k wz): each step's
speed cap is the wheel cap over that factor (and maxRotationSpeed over |dtheta/ds|), and its
acceleration cap the
same for the wheel acceleration, both at the MPC's share of the limits (speeds at
DEFAULT_SPEED_FRACTION, accelerations at its square, the rest is left for feedback) and under
the edge's maxSpeed. A bend limits the speed to what the acceleration cap can turn along
the widest circle that rounds it within CUT_M (the edge's narrower corridor side if less;
`_bends`), the normal direction's wheel factor being the tangent's: on a smooth curve that
is its own radius, and a sharp bend is rounded rather than stopped at (a fixed rule stopped
at every bend over 10 degrees, though `optimal`'s schedule does not: its NURBS follow a
motion whose velocity turns between intervals of constant wheel speeds). Only a corner
sharper than SHARP_RAD (towards a reversal) is passed at rest. While it turns, the speed change
gets what the wheels have left, exactly: the body's acceleration a t + a_n n needs
max(|a (t_x + t_y) + a_n (n_x + n_y)|, |a (t_x - t_y) + a_n (n_x - n_y)|) / r of wheel
acceleration (Chain._left). Along a body axis that is the cap less the turn's share, as
before; across the axes the two partly cancel, so the turn takes less (`optimal`'s blended
corners: references 1.07-1.10x its schedule before, 1.05-1.07x now, the 1.053x being the
MPC's share). A forward and a backward pass give the fastest profile from the speed the
vehicle has to rest at the end of the released base, so nodes that are not corners are passed
at speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline

from planners.control.mpc import DEFAULT_SPEED_FRACTION, Reference
from planners.robot.body import Robot
from planners.robot.motion_profile import rest_to_rest_times

SAMPLES_PER_SPAN = 32
STEP_M = 0.01  # the reference's resolution along the chain
# A bend may be rounded by CUT_M (the MPC rounds it as it follows; at most the edge's
# narrower corridor side), judged on the path resampled every GRID_M over windows of 1 cm to
# 0.32 m; a point turning more than SHARP_RAD at once is a corner, passed at rest.
CUT_M = 0.005
GRID_M = 0.005
WINDOWS = (2, 4, 6, 8, 12, 16, 24, 32, 48, 64)  # grid steps
REACH_M = WINDOWS[-1] * GRID_M / 2  # how far a point's bend cap looks along the path each way
SHARP_RAD = math.radians(100.0)
SPIN_M = 1e-6  # an edge shorter than this that turns is a turn on the spot
SPIN_STEP_RAD = math.radians(1.0)  # a turn on the spot is cut into steps of at most this
SOURCE = "order"


class Unusable(ValueError):
    """An edge's trajectory that no curve can be made of (the order is refused for it)."""


def curve_points(trajectory: dict) -> np.ndarray:
    """(K, 2) points along a VDA 5050 NURBS trajectory, from its first to its last knot."""
    degree = trajectory["degree"]
    knots = np.asarray(trajectory["knotVector"], dtype=float)
    control = np.array([[p["x"], p["y"], p.get("weight", 1.0)]
                        for p in trajectory["controlPoints"]], dtype=float)
    if int(degree) != degree or degree < 1:
        raise Unusable(f"degree {degree} is not a positive integer")
    degree = int(degree)
    if len(knots) != len(control) + degree + 1:
        raise Unusable(f"{len(knots)} knots for {len(control)} control points of degree "
                       f"{degree} (need {len(control) + degree + 1})")
    if np.any(np.diff(knots) < 0) or not np.all(np.isfinite(knots)):
        raise Unusable("the knot vector must be finite and non-decreasing")
    if np.any(control[:, 2] <= 0) or not np.all(np.isfinite(control)):
        raise Unusable("control points must be finite with positive weights")
    lo, hi = knots[degree], knots[len(control)]
    if not hi > lo:
        raise Unusable("the knot vector spans no parameter range")
    if degree == 1 and np.all(control[:, 2] == control[0, 2]):
        return control[:, :2]
    spans = len(np.unique(knots[degree:len(control) + 1])) - 1
    homogeneous = np.column_stack([control[:, :2] * control[:, 2:], control[:, 2]])
    curve = BSpline(knots, homogeneous, degree)(np.linspace(lo, hi, SAMPLES_PER_SPAN * spans + 1))
    return curve[:, :2] / curve[:, 2:]


@dataclass(frozen=True)
class Edge:
    """One released edge as the vehicle drives it."""

    edge_id: str
    sequence_id: int
    end_node: str
    end_sequence_id: int
    points: np.ndarray  # (K, 2) from its start node to its end node
    max_speed: float | None
    corridor: tuple[float, float] | None  # (left, right) widths about the trajectory
    theta: float | None = None  # the heading at its end node; None: it holds its start's
    max_rotation_speed: float | None = None  # rad/s

    @property
    def length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.points, axis=0), axis=1)))


def _reached(v: float, a: float, step: float) -> float:
    """The speed reached from `v` over `step` metres at acceleration `a`; a step of no length
    changes nothing, whatever `a` (a bend's unbounded acceleration times 0 is not a number)."""
    return math.sqrt(v ** 2 + 2 * a * step) if step > 0 else v


@dataclass(frozen=True)
class Chain:
    """The released edges from the node the vehicle last reached (after an update, from one
    a little behind it), cut into short steps."""

    points: np.ndarray  # (K, 2)
    s: np.ndarray  # (K,) arc length from the chain's start
    edge_of: np.ndarray  # (K - 1,) which edge each step belongs to
    edges: tuple[Edge, ...]
    node_s: np.ndarray  # (len(edges),) arc length of each edge's end node
    speed_cap: np.ndarray  # (K - 1,) per step
    accel_cap: np.ndarray  # (K - 1,) per step
    vertex_cap: np.ndarray  # (K,) per point: corners and bends
    headings: np.ndarray  # (K,) per point, unwrapped from the start heading
    body: np.ndarray | None = None  # (K - 1, 2) each step's direction in the body frame
    spin_rate: np.ndarray | None = None  # (K - 1,) rad/s cap of a turn on the spot; 0: moves
    spin_accel: float = 0.0  # rad/s^2 of a turn on the spot

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def timed(self, s0: float, v0: float) -> Track:
        """The fastest profile from arc length `s0` at speed `v0` to rest at the chain's end."""
        i = int(np.clip(np.searchsorted(self.s, s0, side="right") - 1, 0, len(self.s) - 2))
        share = np.clip((s0 - self.s[i]) / max(self.s[i + 1] - self.s[i], 1e-12), 0.0, 1.0)
        first = self.points[i] + share * (self.points[i + 1] - self.points[i])
        points = np.vstack([first, self.points[i + 1:]])
        headings = np.r_[self.headings[i] + share * (self.headings[i + 1] - self.headings[i]),
                         self.headings[i + 1:]]
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        speed_cap, accel_cap = self.speed_cap[i:], self.accel_cap[i:]
        caps = np.r_[min(v0, speed_cap[0]), self.vertex_cap[i + 1:]]
        caps[1:-1] = np.minimum(caps[1:-1], np.minimum(speed_cap[:-1], speed_cap[1:]))
        caps[-1] = 0.0
        bends = np.r_[self.vertex_cap[i:-1], math.inf]  # step i turns as its start point does
        bends = np.where(bends > 0, bends, math.inf)  # a corner is passed at rest: no turning
        left = self._left(i, len(steps), bends)
        v = caps.copy()
        for k in range(len(steps)):  # forward: what the acceleration left by the bend reaches
            v[k + 1] = min(v[k + 1], _reached(v[k], left(k, k, v[k], 1.0), steps[k]))
        for k in range(len(steps) - 1, -1, -1):  # backward: what it can stop from
            v[k] = min(v[k], _reached(v[k + 1], left(k, k + 1, v[k + 1], -1.0), steps[k]))
        mean = (v[:-1] + v[1:]) / 2
        durations = np.where(mean > 0, steps / np.maximum(mean, 1e-12),
                             2 * np.sqrt(steps / accel_cap))
        spins = self._spins(i, steps, headings)
        durations = np.where(np.isnan(spins), durations, spins)
        keep = (steps > 1e-12) | ~np.isnan(spins)
        s = s0 + np.r_[0.0, np.cumsum(steps)]
        return Track(points, np.r_[0.0, np.cumsum(durations[keep])], points[:-1][keep],
                     (np.diff(points, axis=0) / np.maximum(durations, 1e-12)[:, None])[keep],
                     s, v, headings[:-1][keep],
                     (np.diff(headings) / np.maximum(durations, 1e-12))[keep],
                     np.flatnonzero(keep))

    def _spins(self, i: int, steps: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """Per step from chain step `i`: its duration where it is part of a turn on the spot
        (the fastest rest-to-rest turn over the run of such steps, at its rate cap and
        spin_accel), NaN elsewhere."""
        out = np.full(len(steps), np.nan)
        if self.spin_rate is None:
            return out
        rate = self.spin_rate[i:i + len(steps)]
        spinning = (rate > 0) & (steps <= 1e-12)
        edges = np.flatnonzero(np.diff(np.r_[0, spinning.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            turned = np.r_[0.0, np.cumsum(np.abs(np.diff(headings[a:b + 1])))]
            if turned[-1] > 1e-12:
                out[a:b] = np.diff(rest_to_rest_times(turned, float(np.min(rate[a:b])),
                                                      self.spin_accel))
        return out


    def _left(self, i: int, count: int, bends: np.ndarray):
        """left(k, j, v, sign): the acceleration (sign 1) or braking (sign -1) along the
        `count` steps from chain step `i` that the wheels leave on local step k while the
        bend at local point j turns the velocity at speed v. The wheels need
        |a t + a_n n|_1 / r of acceleration (t the step's direction and n the bend's normal,
        in the body frame; a_n = v^2 times the bend's curvature), which is
        max(|a (t_x + t_y) + a_n (n_x + n_y)|, |a (t_x - t_y) + a_n (n_x - n_y)|) / r: the
        largest a within the cap, exactly; along a body axis that is the cap less a_n, but
        across the axes a turn may take nothing from the speed change. Without the
        directions (a chain cut for braking) the turn's share, (v / bend)^2, is taken off
        the cap (the bound that is exact along the axes)."""
        accel_cap = self.accel_cap[i:i + count]
        ends = np.r_[accel_cap[:1], np.minimum(accel_cap[:-1], accel_cap[1:]), accel_cap[-1:]]
        curvature = np.where(np.isfinite(bends), ends / np.where(np.isfinite(bends), bends,
                                                                  1.0) ** 2, 0.0)
        if self.body is None:
            return lambda k, j, v, _sign: accel_cap[k] * max(0.0, 1.0 - (v / bends[j]) ** 2)
        tangent = self.body[i:i + count]
        first = 0 if i > 0 else 1  # the first point turns from step i - 1 if there is one
        turn = np.diff(self.body[i - 1 + first:i + count], axis=0)
        normal = np.zeros((count + 1, 2))
        normal[first:-1] = turn / np.maximum(np.linalg.norm(turn, axis=1), 1e-12)[:, None]
        bound = accel_cap * np.abs(tangent).sum(axis=1)  # r times the wheels' acceleration
        pairs = np.stack([tangent.sum(axis=1), tangent[:, 0] - tangent[:, 1]], axis=1)
        mixes = np.stack([normal.sum(axis=1), normal[:, 0] - normal[:, 1]], axis=1)

        def left(k: int, j: int, v: float, sign: float) -> float:
            best = math.inf
            for alpha, beta in zip(pairs[k], v * v * curvature[j] * mixes[j], strict=True):
                if abs(alpha) > 1e-9:
                    best = min(best, (bound[k] - sign * math.copysign(1.0, alpha) * beta)
                               / abs(alpha))
                elif abs(beta) > bound[k]:
                    return 0.0
            return max(0.0, best)

        return left


@dataclass(frozen=True)
class Track:
    """A timed piece of a chain: the reference the tracker follows."""

    points: np.ndarray  # (K, 2)
    times: np.ndarray  # (M + 1,) boundaries of the steps that move
    starts: np.ndarray  # (M, 2)
    velocities: np.ndarray  # (M, 2)
    s: np.ndarray  # (K,) arc length along the chain of each point
    speeds: np.ndarray  # (K,) speed at each point
    headings: np.ndarray  # (M,) at each step's start
    rates: np.ndarray  # (M,) yaw rate of each step
    at_point: np.ndarray  # (M,) the point each step starts at (steps that do nothing left out)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def reference(self) -> Reference:
        return Reference(self.times, self.starts, self.velocities, SOURCE, None, self.headings,
                         self.rates)

    def at(self, t: float) -> tuple[float, float]:
        """(arc length along the chain, speed) of the reference at time `t`."""
        if len(self.starts) == 0 or t >= self.duration:
            return float(self.s[-1]), 0.0
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.starts) - 1))
        j = self.at_point[k]
        share = (t - self.times[k]) / (self.times[k + 1] - self.times[k])
        return (float(self.s[j] + share * (self.s[j + 1] - self.s[j])),
                float(self.speeds[j] + share * (self.speeds[j + 1] - self.speeds[j])))


def chain(start: np.ndarray, edges: list[Edge], robot: Robot, heading: float) -> Chain:
    """The chain of `edges` from `start` (a node the vehicle reached, where the body was at
    `heading`) for `robot`."""
    parts, owner, ends, spinning = [np.asarray(start, dtype=float)[None]], [], [], []
    turns, theta = [np.array([float(heading)])], float(heading)
    for index, edge in enumerate(edges):
        pts = edge.points
        lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        run = np.cumsum(lengths) / max(float(np.sum(lengths)), 1e-12)
        end = theta if edge.theta is None else theta + math.remainder(edge.theta - theta,
                                                                      2 * math.pi)
        if edge.length < SPIN_M and abs(end - theta) > 1e-12:  # a turn on the spot
            count = max(1, math.ceil(abs(end - theta) / SPIN_STEP_RAD))
            parts.append(np.repeat(parts[-1][-1:], count, axis=0))
            turns.append(theta + (end - theta) * np.arange(1, count + 1) / count)
            owner += [index] * count
            spinning += [True] * count
        else:
            for a, b, length, before, after in zip(pts[:-1], pts[1:], lengths,
                                                   np.r_[0.0, run[:-1]], run, strict=True):
                count = max(1, math.ceil(length / STEP_M))
                share = np.arange(1, count + 1) / count
                parts.append(a + np.outer(share, b - a))
                turns.append(theta + (end - theta) * (before + share * (after - before)))
                owner += [index] * count
                spinning += [False] * count
        ends.append(sum(len(p) for p in parts) - 1)
        theta = end
    points, headings = np.vstack(parts), np.concatenate(turns)
    steps = np.diff(points, axis=0)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(steps, axis=1))]
    length = np.linalg.norm(steps, axis=1)
    direction = steps / np.maximum(length, 1e-12)[:, None]
    middle = (headings[:-1] + headings[1:]) / 2
    c, sn = np.cos(middle), np.sin(middle)
    body = np.column_stack([c * direction[:, 0] + sn * direction[:, 1],
                            -sn * direction[:, 0] + c * direction[:, 1]])  # R(-heading) d
    per_m = np.abs(np.diff(headings)) / np.maximum(length, 1e-12)  # rad per metre
    factor = (np.maximum(np.abs(body).sum(axis=1), 1.0) + robot.k * per_m) / robot.wheel_radius
    speed_cap = DEFAULT_SPEED_FRACTION * robot.max_wheel_speed / factor
    owner = np.asarray(owner, dtype=int)
    limits = np.array([e.max_speed if e.max_speed is not None else math.inf for e in edges])
    turning = np.array([e.max_rotation_speed if e.max_rotation_speed is not None else math.inf
                        for e in edges])
    if len(owner):
        with np.errstate(divide="ignore"):
            speed_cap = np.minimum(speed_cap, np.minimum(limits[owner],
                                                         turning[owner] / per_m))
    accel_cap = DEFAULT_SPEED_FRACTION ** 2 * robot.max_wheel_accel / factor
    vertex_cap = np.full(len(points), math.inf)
    if len(steps) > 1:
        before, after = direction[:-1], direction[1:]
        turn = np.abs(np.arctan2(before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0],
                                 np.sum(before * after, axis=1)))
        corridors = np.array([min(e.corridor) if e.corridor is not None else math.inf
                              for e in edges])
        cut = np.minimum(CUT_M, corridors[owner])  # per step
        vertex_cap[1:-1] = _bends(points, s, turn, np.minimum(accel_cap[:-1], accel_cap[1:]),
                                  np.minimum(cut[:-1], cut[1:]))
    lever = robot.k / robot.wheel_radius  # wheel rad/s per rad/s of a turn on the spot
    spin_rate = np.where(spinning, np.minimum(
        DEFAULT_SPEED_FRACTION * robot.max_wheel_speed / lever, turning[owner]), 0.0)
    return Chain(points, s, owner, tuple(edges), s[np.asarray(ends, dtype=int)], speed_cap,
                 accel_cap, vertex_cap, headings, body, spin_rate,
                 DEFAULT_SPEED_FRACTION ** 2 * robot.max_wheel_accel / lever)


def _bends(points: np.ndarray, s: np.ndarray, turn: np.ndarray, accel: np.ndarray,
           cut: np.ndarray) -> np.ndarray:
    """The speed cap at each of the chain's inner points (turning by `turn` rad there) for a
    body of acceleration cap `accel` that may round the path by `cut` m.

    The path about each turning point is matched by circles through the point and the path's
    points half a window before and after it, over windows of WINDOWS steps of GRID_M: the
    widest circle that stays within `cut` of the path (checked every GRID_M over the window)
    gives the radius R, and the point is passed at sqrt(accel R). Each window is centred on
    the point itself: a window between two of a polyline's vertices is straight, and would
    hide the vertex it was not centred on. On a smooth curve each window finds its own radius; a
    sharp bend (between two straight edges, or a NURBS fitted to a motion whose velocity
    turns between two intervals of constant wheel speeds, as `optimal`'s does) is rounded
    within `cut`, so a 20 degree bend is passed at speed (about 0.5 m/s for the default robot)
    where a fixed rule stopped at every bend over 10 degrees; the ripples of a fitted curve
    and a jog (two opposite turns) are measured, not summed. A point turning more than
    SHARP_RAD at once is a corner, passed at rest."""
    caps = np.full(len(turn), math.inf)
    where = np.flatnonzero(turn > 1e-9)
    if len(where) == 0:
        return caps
    at, centre_points = s[1:-1][where], points[1:-1][where]

    def along(x: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(x, s, points[:, 0]), np.interp(x, s, points[:, 1])])

    best, allowed = np.zeros(len(where)), cut[where]
    for width in WINDOWS:
        half = width // 2
        a, b = along(at - half * GRID_M), along(at + half * GRID_M)
        ab, am = b - a, centre_points - a
        twice = ab[:, 0] * am[:, 1] - ab[:, 1] * am[:, 0]  # twice the triangle's signed area
        chord = np.linalg.norm(ab, axis=1)
        straight = np.abs(twice) <= 1e-12 * np.maximum(chord, 1e-12) ** 2
        # the circle through a, the point and b (its centre relative to a)
        sq_b, sq_m = np.sum(ab * ab, axis=1), np.sum(am * am, axis=1)
        safe = np.where(straight, 1.0, twice)
        centre = np.column_stack([am[:, 1] * sq_b - ab[:, 1] * sq_m,
                                  ab[:, 0] * sq_m - am[:, 0] * sq_b]) / (2 * safe[:, None])
        radius = np.linalg.norm(centre, axis=1)
        unit = ab / np.maximum(chord, 1e-12)[:, None]
        worst = np.zeros(len(where))
        for j in range(-half, half + 1):
            rel = along(at + j * GRID_M) - a
            off = np.where(straight, np.abs(unit[:, 0] * rel[:, 1] - unit[:, 1] * rel[:, 0]),
                           np.abs(np.linalg.norm(rel - centre, axis=1) - radius))
            worst = np.maximum(worst, off)
        best = np.maximum(best, np.where(worst <= allowed, np.where(straight, math.inf, radius),
                                         0.0))
    caps[where] = np.where(turn[where] > SHARP_RAD, 0.0, np.sqrt(accel[where] * best))
    return caps


def lateral(chain_: Chain, point: np.ndarray, near: int, window: int = 400) -> tuple[int, float]:
    """(step index, signed distance left of the travel direction) of the chain step nearest
    `point`, searched from step `near` onwards within `window` steps (progress only grows)."""
    lo, hi = near, min(near + window, len(chain_.points) - 1)
    a, b = chain_.points[lo:hi], chain_.points[lo + 1:hi + 1]
    d = b - a
    share = np.clip(np.sum((point - a) * d, axis=1) / np.maximum(np.sum(d * d, axis=1), 1e-24),
                    0.0, 1.0)
    foot = a + share[:, None] * d
    k = int(np.argmin(np.linalg.norm(point - foot, axis=1)))
    unit = d[k] / max(float(np.linalg.norm(d[k])), 1e-12)
    rel = point - a[k]
    return lo + k, float(unit[0] * rel[1] - unit[1] * rel[0])
