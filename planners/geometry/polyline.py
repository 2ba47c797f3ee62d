"""Polyline: the N x 2 waypoints that are all a controller sees of planning."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planners.errors import InvalidParameter


def frozen_array(array) -> np.ndarray:
    """A float copy that cannot be written to, for the arrays inside frozen values."""
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class Polyline:
    """Waypoints in metres, world frame; consecutive duplicates are not allowed."""

    points: np.ndarray

    def __post_init__(self) -> None:
        points = frozen_array(self.points)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
            raise InvalidParameter("a polyline needs at least two 2-D points", "waypoints")
        if not np.all(np.isfinite(points)):
            raise InvalidParameter("polyline points must be finite", "waypoints")
        if np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) == 0.0):
            raise InvalidParameter("polyline has a zero-length leg", "waypoints")
        object.__setattr__(self, "points", points)

    @property
    def legs(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The straight pieces, (start, end) pairs."""
        return [(self.points[i], self.points[i + 1]) for i in range(len(self.points) - 1)]

    @property
    def length(self) -> float:
        return path_length(self.points)

    def distance(self, query: np.ndarray) -> np.ndarray:
        """Least distance of each query point (M x 2) to the polyline."""
        query = np.atleast_2d(np.asarray(query, dtype=float))
        a, b = self.points[:-1], self.points[1:]
        ab = b - a
        t = np.einsum("mkd,kd->mk", query[:, None, :] - a[None], ab) / np.einsum("kd,kd->k", ab, ab)
        foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
        return np.min(np.linalg.norm(query[:, None, :] - foot, axis=2), axis=1)


def path_length(points: np.ndarray) -> float:
    """The length of the polyline through `points` (N x 2), repeated points allowed: what
    planning, tightening and merging compare candidate paths by."""
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
