"""Turning motions exported and driven (issue 22 item 3): what a VDA 5050 order of optimal with
a free heading (and of the MPC following it) costs to write, against the held-heading `direct`
order of the same plan, and how the simulated vehicle drives it.

For each goal heading: one plan (no validation) among two obstacles, its orders from the
exporter (the wall time of one export each: a turning edge's corridor is measured against
the body swept over its headings, more configuration-space pieces than the held body's), the
nodes, the edges that turn and the largest turn of an edge; then the order handed to a
Vehicle (bench/vehicle.py `drive`, no broker, no pacing): its simulated time against the
controller's schedule, the end's distance from the last node and its heading's from the goal
heading, the least corridor margin it left, and the errors it reports.

    python -m bench.turning_export
"""

from __future__ import annotations

import functools
import math

import numpy as np

from bench.common import parser, timed
from bench.vehicle import drive
from service.contract.plan_request import PlanRequest
from service.formats.vda5050 import order_from_plan
from service.planning import convert, pipeline

GOAL_THETAS = (0.9, -0.6)
BODY = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.0, "y": 1.5},
        "obstacles": [{"type": "circle", "center": [1.0, 1.2], "radius": 0.2},
                      {"type": "rectangle", "min": [1.3, -0.6], "max": [2.2, 0.35]}],
        "clearance": 0.05, "validate": False, "controllers": ["optimal", "mpc", "direct"],
        "optimal": {"heading": "free"}, "mpc": {"reference": "optimal"},
        "planner": {"algorithm": "rrtconnect", "seed": 3}}


def main() -> None:
    parser(__doc__).parse_args()
    print(f"{'goal theta':>10} {'controller':<10}{'export s':>9}{'nodes':>6}{'turning':>8}"
          f"{'max turn':>9}{'schedule s':>11}{'vehicle s':>10}{'ratio':>7}{'ref':>7}{'end mm':>8}"
          f"{'theta deg':>10}{'margin mm':>10}"
          "  errors")
    for theta in GOAL_THETAS:
        body = BODY | {"goal": BODY["goal"] | {"theta": theta}}
        request = PlanRequest.model_validate(body)
        robot = convert.build_robot(request)
        world = convert.build_world(request, robot)
        plan = pipeline.run(request)
        for controller in body["controllers"]:
            seconds, order = timed(functools.partial(
                order_from_plan, plan, controller, robot=robot, world=world, order_id="bench"), 1)
            thetas = np.unwrap([n["nodePosition"]["theta"] for n in order["nodes"]])
            turning = sum(e["rotationAllowed"] for e in order["edges"])
            schedule = plan["controllers"][controller]["metrics"]["duration_s"]
            driven, reference, state, margin = drive(order, request)
            goal = order["nodes"][-1]["nodePosition"]
            end = state["agvPosition"]
            off = math.hypot(end["x"] - goal["x"], end["y"] - goal["y"])
            turn = math.remainder(end["theta"] - goal["theta"], 2 * math.pi)
            print(f"{theta:>10.2f} {controller:<10}{seconds:>9.2f}{len(order['nodes']):>6}"
                  f"{turning:>8}{math.degrees(np.max(np.abs(np.diff(thetas)))):>9.2f}"
                  f"{schedule:>11.2f}"
                  f"{driven:>10.2f}{driven / schedule:>7.3f}{reference / schedule:>7.3f}"
                  f"{1000 * off:>8.2f}{math.degrees(turn):>10.3f}{1000 * margin:>10.1f}  "
                  f"{[e['errorType'] for e in state['errors']] or 'none'}")


if __name__ == "__main__":
    main()
