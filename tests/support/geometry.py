"""Geometry the export tests check the writers against, kept apart from planners/."""

from __future__ import annotations

import math

import numpy as np


def wrapped(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


def without_straight_runs(points: np.ndarray) -> np.ndarray:
    """The points less those in the middle of a straight run (two moves in one direction, as
    a staircase gives when a y-first step follows an x-first one); the waypoints are rounded to
    1 um, so a run bends by up to about 1e-5 rad."""
    keep = [0]
    for i in range(1, len(points) - 1):
        into, out = points[i] - points[keep[-1]], points[i + 1] - points[i]
        cross = into[0] * out[1] - into[1] * out[0]
        if abs(cross) > 1e-5 * np.linalg.norm(into) * np.linalg.norm(out) or into @ out < 0:
            keep.append(i)
    return points[keep + [len(points) - 1]]
