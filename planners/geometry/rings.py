"""Polygon rings counted in bulk, before any World is built: how many vertices each has and
whether it is convex, for the work estimates read off a plan request or a map upload (a Python
loop over 50 000 polygons took seconds of the worker's time before the estimate could refuse)."""

from __future__ import annotations

import numpy as np


def convex_rings(rings: list) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, convex) per ring, each ring a sequence of (x, y): convex when every turn
    between consecutive edges (the last edge followed by the first) has the same sign or none."""
    counts = np.array([len(ring) for ring in rings], dtype=int)
    if not len(counts):
        return counts, np.zeros(0, dtype=bool)
    xy = np.concatenate([np.asarray(ring, dtype=float).reshape(-1, 2) for ring in rings])
    first = np.repeat(np.cumsum(counts) - counts, counts)
    size = np.repeat(counts, counts)
    following = first + (np.arange(len(xy)) - first + 1) % size
    edges = xy[following] - xy
    after = edges[following]
    turns = edges[:, 0] * after[:, 1] - edges[:, 1] * after[:, 0]
    owner = np.repeat(np.arange(len(counts)), counts)
    left = np.bincount(owner, turns >= 0, minlength=len(counts))
    right = np.bincount(owner, turns <= 0, minlength=len(counts))
    return counts, (left == counts) | (right == counts)


def pieces(counts: np.ndarray, convex: np.ndarray) -> np.ndarray:
    """Per ring, the convex pieces a World cuts it into (planners/geometry/world.py): one if it
    is convex, else the n - 2 constrained Delaunay triangles of a polygon without holes."""
    return np.where(convex, 1, np.maximum(counts - 2, 1))
