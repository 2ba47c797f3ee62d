"""Obstacles as a plan request writes them: the one writer of obstacle JSON.

Stored map versions, study suites and benches all write obstacles through `obstacle_json`, so
what they store or send reads back exactly as a request's `obstacles`
(service/planning/convert.py `obstacles_of` is the reverse, from the validated request).
"""

from __future__ import annotations

from planners.geometry.world import Circle, Obstacle, Rectangle


def obstacle_json(obstacle: Obstacle) -> dict:
    """One obstacle as a request's `obstacles` item."""
    if isinstance(obstacle, Circle):
        return {"type": "circle", "center": list(obstacle.center), "radius": obstacle.radius}
    if isinstance(obstacle, Rectangle):
        return {"type": "rectangle", "min": list(obstacle.min), "max": list(obstacle.max)}
    return {"type": "polygon", "points": [list(p) for p in obstacle.points]}
