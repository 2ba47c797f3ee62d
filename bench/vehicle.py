"""How long the simulated vehicle (service/vehicle) takes to drive an exported order, against
the controller's own schedule, and whether it keeps the order's corridors and node margins.

For each world and controller: the plan (no validation) and its VDA 5050 order from the
exporter, handed to a `mecaplan vehicle` Vehicle as if it had arrived over MQTT (it is never
connected), which is then stepped period by period (Vehicle.tick, no wall-clock pacing) until
it stands at the end or stops with an error. Printed: the schedule's duration, the vehicle's
simulated time, their ratio, the vehicle's reference alone (the speed profile of the whole
released chain, service/vehicle/track.py) against the schedule, the end's distance from the
last node and its heading's from the held one, the least corridor margin it left (mm; the
corridors' sides less its largest offset towards them), the nodes its state still lists
(0: finished) and the errors it reports (none: it kept every corridor and node margin); then,
per seed, the range of the ratios.

    python -m bench.vehicle [--seeds 3 1 2] [--world "case study"]
"""

from __future__ import annotations

import json
import math

import numpy as np

from bench.common import FULL, PLAN_ONLY, parser
from service.contract.plan_request import PlanRequest
from service.formats.vda5050 import order_from_plan
from service.formats.vda5050_mqtt import Broker, Headers
from service.planning import convert, pipeline
from service.vehicle.agent import Identity, Vehicle
from service.vehicle.drive import PERIOD_S

CONTROLLERS = ("direct", "decomposition", "mpc", "optimal")
GAP = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.6, "y": 0.3},
       "obstacles": [{"type": "rectangle", "min": [1.2, -2.0], "max": [1.6, -0.2]},
                     {"type": "rectangle", "min": [1.2, 0.85], "max": [1.6, 2.0]}],
       "bounds": {"min": [-1.0, -1.5], "max": [4.0, 1.5]}, "clearance": 0.05}
WORLDS = {"case study": PLAN_ONLY, "obstacle": FULL, "gap": GAP}
LIMIT_S = 120.0  # simulated; a vehicle still going by then has a problem the table shows
NOWHERE = Broker("127.0.0.1", 1, False)  # never connected: tick() publishes nothing


def drive(order: dict, request: PlanRequest) -> tuple[float, float, dict, float]:
    """(simulated seconds until it stood at the end or stopped, its first reference's
    duration, its last state, the least corridor margin it left)."""
    start = order["nodes"][0]["nodePosition"]
    vehicle = Vehicle(Identity("bench", "0", "uagv", "map", "1"),
                      convert.build_robot(request), NOWHERE,
                      np.array([start["x"], start["y"], start["theta"]]))
    vehicle.inbox.put(("order", json.dumps(Headers("bench", "0").stamp("order", order))))
    periods, began, reference = 0, None, math.nan
    while periods * PERIOD_S < LIMIT_S:
        vehicle.tick()
        periods += 1
        if began is None and vehicle.driving:
            began, reference = periods, vehicle.driver.track.duration
        if began is not None and not vehicle.driving:
            break
    return ((periods - (began or periods)) * PERIOD_S, reference, vehicle.state(),
            vehicle.corridor_left_m)


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--seeds", type=int, nargs="+", default=[3],
                         help="the planner's seeds (default 3)")
    options.add_argument("--world", choices=list(WORLDS), action="append",
                         help="only these worlds (default all)")
    args = options.parse_args()
    print(f"{'seed':<5}{'world':<12}{'controller':<15}{'schedule s':>11}{'vehicle s':>11}"
          f"{'ratio':>8}{'ref':>7}{'end mm':>8}{'yaw deg':>9}{'margin mm':>10}{'left':>6}  errors")
    ratios = {}
    for seed in args.seeds:
        for name in args.world or WORLDS:
            ratios[seed] = ratios.get(seed, []) + drive_world(seed, name)
    for seed, found in ratios.items():
        print(f"seed {seed}: {min(found):.3f}-{max(found):.3f}x the schedules")


def drive_world(seed: int, name: str) -> list[float]:
    """Prints one row per controller of the world planned with `seed`; their ratios."""
    ratios = []
    request = PlanRequest.model_validate(
        {**WORLDS[name], "validate": False, "controllers": list(CONTROLLERS),
         "planner": {"algorithm": "rrtconnect", "seed": seed}})
    plan = pipeline.run(request)
    robot = convert.build_robot(request)
    world = convert.build_world(request, robot)
    for controller in CONTROLLERS:
        order = order_from_plan(plan, controller, robot=robot, world=world,
                                order_id="bench",
                                nodes_at_waypoints=controller == "decomposition")
        schedule = plan["controllers"][controller]["metrics"]["duration_s"]
        took, reference, state, margin = drive(order, request)
        ratios.append(took / schedule)
        goal = order["nodes"][-1]["nodePosition"]
        at = state["agvPosition"]
        end = float(np.hypot(at["x"] - goal["x"], at["y"] - goal["y"]))
        yaw = math.degrees(abs(math.remainder(at["theta"] - goal["theta"], 2 * math.pi)))
        errors = ", ".join(e["errorDescription"] for e in state["errors"]) or "-"
        print(f"{seed:<5}{name:<12}{controller:<15}{schedule:>11.2f}{took:>11.2f}"
              f"{took / schedule:>8.3f}{reference / schedule:>7.3f}{1000 * end:>8.1f}"
              f"{yaw:>9.3f}{1000 * margin:>10.1f}{len(state['nodeStates']):>6}  {errors}")
    return ratios


if __name__ == "__main__":
    main()
