"""Geometry the export tests check the writers against, kept apart from planners/."""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import BSpline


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


def nurbs_arc_length(curve: dict) -> float:
    """A VDA 5050 trajectory's length (weights 1) from 20 001 points and its knots, so that a
    degree-1 curve's corners are on it: scipy's B-spline, apart from the writer's quadrature."""
    control = np.array([[p["x"], p["y"]] for p in curve["controlPoints"]])
    knots = np.array(curve["knotVector"])
    points = BSpline(knots, control, curve["degree"])(
        np.union1d(np.linspace(0.0, 1.0, 20_001), knots))
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def twist_step(vx, vy, wz, tau):
    """The robot-frame displacement after `tau` (a number or an array) under a constant twist
    (vx, vy, wz): the exact arc, a straight move when wz is 0."""
    if abs(wz) < 1e-12:
        return vx * tau, vy * tau
    turn = wz * tau
    return ((np.sin(turn) * vx - (1 - np.cos(turn)) * vy) / wz,
            ((1 - np.cos(turn)) * vx + np.sin(turn) * vy) / wz)
