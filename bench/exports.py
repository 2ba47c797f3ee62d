"""What an export costs: a plan's VDA 5050 order (World rebuilt from the request, corridors
measured, curved edges fitted) and its 50 Hz trajectory, per controller.

    .venv/bin/python -m bench.exports

Worlds: the paper's case study, and a 30 m run past 40 random discs (seed 1). Each export is
timed as the route runs it (service/planning/exports.py: build_robot, build_world, the writer),
median of 3.
"""

from __future__ import annotations

import json

import numpy as np

from bench.common import parser, timed
from service.contract.plan_request import PlanRequest
from service.controllers.registry import REGISTRY
from service.formats.nav_path import trajectory
from service.formats.vda5050 import order_from_plan
from service.planning import convert, pipeline
from service.planning.exports import nodes_at_waypoints


def worlds() -> dict[str, dict]:
    rng = np.random.default_rng(1)
    discs = [{"type": "circle", "center": [float(x), float(y)], "radius": 0.2}
             for x, y in zip(rng.uniform(2, 28, 40), rng.uniform(-3, 3, 40), strict=True)]
    return {
        "case study": {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
                       "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
                       "clearance": 0.25},
        "30 m, 40 discs": {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 30.0, "y": 0.5},
                           "obstacles": discs, "clearance": 0.1},
    }


def exports_of(name: str, request: PlanRequest) -> None:
    """One line per controller: the order's time and size, the trajectory's time."""
    plan = pipeline.run(request, work_budget_s=1e9)
    robot = convert.build_robot(request)
    for controller in ("path", *REGISTRY.names()):
        seconds, written = timed(lambda c=controller: order_from_plan(
            plan, c, robot=convert.build_robot(request), order_id="bench",
            nodes_at_waypoints=nodes_at_waypoints(c),
            world=convert.build_world(request, robot)), 3)
        points = sum(len(e["trajectory"]["controlPoints"]) for e in written["edges"])
        line = (f"{name:16} {controller:14} {seconds:8.3f} {len(written['nodes']):6d} "
                f"{points:8d} {len(json.dumps(written)) / 1000:8.1f}")
        if controller != "path":
            seconds, samples = timed(lambda c=controller: trajectory(
                plan, c, 50.0, robot=robot, heading=request.start.theta,
                nodes_at_waypoints=nodes_at_waypoints(c)), 3)
            line += f" {seconds:12.3f} {len(samples['points']):8d}"
        print(line)


def main() -> None:
    parser(__doc__).parse_args()
    print(f"{'world':16} {'controller':14} {'order s':>8} {'nodes':>6} {'ctrl pts':>8} "
          f"{'order kB':>8} {'traj 50 Hz s':>12} {'samples':>8}")
    for name, body in worlds().items():
        exports_of(name, PlanRequest.model_validate(body | {
            "validate": False, "controllers": list(REGISTRY.names())}))


if __name__ == "__main__":
    main()
