"""Shorten a clear polyline to the taut string in its homotopy class (sequential convex QPs).

The polyline's legs are subdivided and each QP minimises sum |p_{i+1} - p_i|^2 / l_i, with l_i
the leg lengths of the previous iterate: a quadratic majoriser of the length, so the true length
falls at every step and points need not be spread evenly. Each QP keeps every leg on the far
side of a half-plane that separates it from each nearby configuration-space piece by the
clearance; a half-plane holds for a whole segment once it holds for its two ends, so every
iterate is exactly clear, not only at sampled points. A box trust region bounds each step so
that pieces further away than the step cannot be crossed. The result is checked exactly once
more and the input is returned unchanged if anything went wrong. Every loop here is bounded by
a count (QP steps, qrqp iterations), never by a clock, so the answer does not depend on load.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import casadi as ca
import numpy as np
import shapely

from planners.geometry.polyline import path_length
from planners.geometry.world import World

SPACING_M = 0.25  # legs are cut into pieces no longer than this before tightening
MAX_POINTS = 80
TRUST_M = 0.5
MAX_ITERATIONS = 30
CONVERGED = 1e-5  # relative length decrease at which the iteration stops
# The QP solver and its own iteration cap. daqp, not qrqp: qrqp returned steps that broke their
# own half-planes (seen on bench world 1: 6 cm inside an obstacle, so tightening gave up at
# once) and hung on the 300 repeated obstacles of issue 9; a capped, unfinished step is caught
# by the exact check that follows it.
QP_SOLVER, QP_MAX_ITER = "daqp", 1000


def subdivide(points: np.ndarray, spacing: float, max_points: int) -> np.ndarray:
    """The same curve with every leg cut into equal pieces of at most `spacing`."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    spacing = max(spacing, float(np.sum(steps)) / max_points)
    out = [points[:1]]
    for a, b, step in zip(points[:-1], points[1:], steps, strict=True):
        count = max(1, math.ceil(step / spacing))
        out.append(a + np.linspace(0.0, 1.0, count + 1)[1:, None] * (b - a))
    return np.concatenate(out)


def shortcut(world: World, points: np.ndarray) -> np.ndarray:
    """Greedy: from each kept point jump to the furthest later point it sees in the clear."""
    kept, i = [points[0]], 0
    while i < len(points) - 1:
        later = points[i + 1:]
        ok = world.segments_clear(np.repeat(points[i:i + 1], len(later), axis=0), later)
        ok &= np.all((later >= world.bounds_min) & (later <= world.bounds_max), axis=1)
        j = i + 1 + int(np.flatnonzero(ok)[-1]) if np.any(ok) else i + 1
        kept.append(points[j])
        i = j
    return np.array(kept)


def separating_halfplanes(world: World, points: np.ndarray, reach: float):
    """Rows (segment index, normal n, offset) with n.x >= offset for both ends of the segment.

    One row per segment and nearby configuration-space piece (a core grown by a radius): the
    half-plane through the core's nearest point, pushed out by the radius and the clearance.
    """
    lines = shapely.linestrings(np.stack([points[:-1], points[1:]], axis=1))
    which, piece = world.tree.query(lines, predicate="dwithin",
                                    distance=reach + world.max_radius)
    gaps = shapely.distance(lines[which], world.cores[piece]) - world.radii[piece]
    near = gaps < reach
    which, piece = which[near], piece[near]
    links = shapely.get_coordinates(shapely.shortest_line(lines[which], world.cores[piece]))
    on_seg, on_piece = links[0::2], links[1::2]
    away = on_seg - on_piece
    dist = np.linalg.norm(away, axis=1)
    good = dist > 1e-12
    normals = away[good] / dist[good, None]
    offsets = (np.einsum("md,md->m", normals, on_piece[good]) + world.radii[piece[good]]
               + world.clearance)
    return list(zip(which[good], normals, offsets, strict=True))


def _sparse(dense: np.ndarray) -> ca.DM:
    rows, cols = np.nonzero(dense)
    return ca.DM.triplet(rows.tolist(), cols.tolist(), dense[rows, cols].tolist(), *dense.shape)


def _qp_step(world: World, points: np.ndarray, trust: float) -> np.ndarray:
    """One convex subproblem around `points`; returns the new points (ends fixed)."""
    k = len(points)
    free = 2 * (k - 2)
    # Objective sum w_i |p_{i+1} - p_i|^2, w_i = 1 / l_i, over interior points flattened.
    weights = 1.0 / np.maximum(np.linalg.norm(np.diff(points, axis=0), axis=1), 1e-6)
    diff = np.zeros((k - 1, k))
    diff[np.arange(k - 1), np.arange(k - 1)] = -1.0
    diff[np.arange(k - 1), np.arange(1, k)] = 1.0
    lap = np.kron(diff.T @ (weights[:, None] * diff), np.eye(2))
    inner = slice(2, 2 * k - 2)
    hessian = 2.0 * lap[inner, inner]
    ends = np.zeros(2 * k)
    ends[:2], ends[-2:] = points[0], points[-1]
    gradient = 2.0 * lap[inner] @ ends
    rows, lower = [], []
    reach = world.clearance + 1.5 * trust
    for seg, normal, offset in separating_halfplanes(world, points, reach):
        for idx in (seg, seg + 1):
            if 0 < idx < k - 1:
                row = np.zeros(free)
                row[2 * (idx - 1):2 * idx] = normal
                rows.append(row)
                lower.append(offset)
    current = points[1:-1].ravel()
    lo = np.maximum(current - trust, np.tile(world.bounds_min, k - 2))
    hi = np.minimum(current + trust, np.tile(world.bounds_max, k - 2))
    a, h = _sparse(np.array(rows).reshape(-1, free)), _sparse(hessian)
    solver = ca.conic("tighten", QP_SOLVER, {"h": h.sparsity(), "a": a.sparsity()},
                      {"error_on_fail": False, "daqp": {"iter_limit": QP_MAX_ITER}})
    sol = solver(h=h, g=gradient, a=a, lba=np.array(lower), uba=np.inf, lbx=lo, ubx=hi,
                 x0=current)
    return np.vstack([points[0], np.array(sol["x"]).reshape(-1, 2), points[-1]])


def tighten(world: World, points: np.ndarray,
            check: Callable[[], None] | None = None) -> np.ndarray:
    """The shortest clear polyline found near `points`; `points` itself if nothing better.

    `check` runs before every QP step and may raise (the request's deadline) to abort; it
    cannot make the loop stop early with another answer."""
    points = np.asarray(points, dtype=float)
    if len(points) < 3:
        return points
    current = subdivide(shortcut(world, points), SPACING_M, MAX_POINTS)
    for _ in range(MAX_ITERATIONS):
        if check is not None:
            check()
        candidate = _qp_step(world, current, TRUST_M)
        if not np.all(np.isfinite(candidate)) or not np.all(
            world.segments_clear(candidate[:-1], candidate[1:])
        ):
            break
        gain = path_length(current) - path_length(candidate)
        current = candidate
        if gain < CONVERGED * path_length(current):
            break
    result = shortcut(world, current)
    if path_length(result) < path_length(points) and np.all(world.segments_clear(result[:-1],
                                                                                  result[1:])):
        return result
    return points


