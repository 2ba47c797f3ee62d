"""Fewer vertices for a taut path: every vertex is a stop for `direct` and for the staircase.

The tightened path bends around a round configuration-space obstacle in many small kinks.
Two neighbouring kinks can be replaced by one vertex where the leg before them and the leg
after them meet: the new legs are tangent-like lines outside the old ones, so they stay clear
of a convex obstacle the old ones were clear of, at a small cost in length. The cheapest merge
is taken first, each one checked exactly, until the next would spend more than the length
slack allowed.
"""

from __future__ import annotations

import numpy as np

from planners.geometry.polyline import path_length
from planners.geometry.world import World

LENGTH_SLACK = 1e-3  # the path may grow by this share of its length to lose vertices


def _meet(p0, p1, p2, p3):
    """Where the line p0->p1, continued, meets the line p3->p2, continued; None if they do not
    meet ahead of both (parallel, or behind one of them)."""
    d1, d2 = p1 - p0, p2 - p3
    cross = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(cross) < 1e-12:
        return None
    rel = p3 - p0
    s = (rel[0] * d2[1] - rel[1] * d2[0]) / cross
    t = (rel[0] * d1[1] - rel[1] * d1[0]) / cross
    if s < 1.0 or t < 1.0:
        return None
    return p0 + s * d1


def merge_vertices(world: World, points: np.ndarray, slack: float = LENGTH_SLACK) -> np.ndarray:
    """`points` with pairs of neighbouring interior vertices merged while the path stays clear
    and grows by at most `slack` of its length in all."""
    points = np.asarray(points, dtype=float)
    allowance = slack * path_length(points)
    while len(points) > 3:
        best, best_cost = None, allowance
        for i in range(1, len(points) - 2):
            meet = _meet(points[i - 1], points[i], points[i + 1], points[i + 2])
            if meet is None or not world.in_bounds(meet):
                continue
            cost = (np.linalg.norm(meet - points[i - 1]) + np.linalg.norm(points[i + 2] - meet)
                    - path_length(points[i - 1:i + 3]))
            if cost <= best_cost and np.all(world.segments_clear(
                    np.array([points[i - 1], meet]), np.array([meet, points[i + 2]]))):
                best, best_cost = (i, meet), cost
        if best is None:
            return points
        i, meet = best
        points = np.vstack([points[:i], meet, points[i + 2:]])
        allowance -= best_cost
    return points
