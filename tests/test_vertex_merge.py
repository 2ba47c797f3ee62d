import numpy as np
import pytest

from planners.geometry.world import Circle, World
from planners.paths.vertex_merge import LENGTH_SLACK, merge_vertices


def test_kinks_around_a_round_obstacle_become_few_tangent_legs():
    world = World((-3, -3), (3, 3), (Circle((0.0, 0.0), 1.0),), 0.0, 0.1)
    angles = np.radians(np.linspace(200, 340, 29))  # 28 kinks of 5 degrees under the disc
    arc = 1.1 / np.cos(np.radians(2.5)) * np.column_stack([np.cos(angles), np.sin(angles)])
    points = np.vstack([[-2.5, -0.4], arc, [2.5, -0.4]])
    assert np.all(world.segments_clear(points[:-1], points[1:]))
    merged = merge_vertices(world, points)
    assert len(merged) < len(points) - 10
    assert np.all(world.segments_clear(merged[:-1], merged[1:]))
    length = lambda p: np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))  # noqa: E731
    assert length(points) <= length(merged) <= length(points) * (1 + LENGTH_SLACK) + 1e-12
    assert np.array_equal(merged[[0, -1]], points[[0, -1]])


def test_a_merge_that_would_cut_an_obstacle_is_refused():
    world = World((-3, -3), (3, 3), (Circle((0.0, 1.0), 0.3),), 0.0, 0.05)
    # the two kinks' legs meet at (0, 1): right on the obstacle
    points = np.array([[-2.0, -1.0], [-0.5, 0.5], [0.5, 0.5], [2.0, -1.0]])
    assert np.all(world.segments_clear(points[:-1], points[1:]))
    assert merge_vertices(world, points, slack=10.0) == pytest.approx(points)
