"""Every controller on the benchmark worlds, through the service's own pipeline, MuJoCo included.

    .venv/bin/python -m bench.comparison [--worlds 50] [--clearance 0.1]

The worlds of bench/worlds.py (10 m x 10 m, 5-20 obstacles), with the default robot (its real
body as footprint) and its defaults for everything else. Prints per controller: the MuJoCo
validation pass rate, median and p95 of time_ratio (duration over the least time to follow the
path exactly), median and p95 of distance over path length, the least planned-motion clearance
minus C and the least simulated clearance minus C, and the refusals (e.g. STAIRCASE_BLOCKED).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from bench.common import case_request, parser
from bench.worlds import suite
from planners.errors import MecaplanError
from planners.robot.body import Robot
from service.contract.plan_request import PlanRequest
from service.controllers.registry import REGISTRY
from service.planning import pipeline


def main() -> None:
    args = parser(__doc__, worlds=50, clearance=0.1).parse_args()
    cases = suite(args.worlds, footprint=Robot().outline)
    rows = {name: [] for name in REGISTRY.names()}
    refusals = Counter()
    for case in cases:
        request = PlanRequest.model_validate(case_request(
            case, clearance=args.clearance, controllers=list(REGISTRY.names())))
        try:
            answer = pipeline.run(request)
        except MecaplanError as error:
            refusals[error.code] += 1
            continue
        length = answer["path"]["length"]
        for name, result in answer["controllers"].items():
            metrics, validation = result["metrics"], result["validation"]
            rows[name].append((validation["passed"], metrics["time_ratio"],
                               metrics["distance_m"] / length,
                               metrics["min_clearance_m"] - args.clearance,
                               validation["min_clearance_m"] - args.clearance))
    print(f"{len(cases)} worlds (bench/worlds.py), the default robot's body, clearance "
          f"{args.clearance} m; refusals: {dict(refusals) or 'none'}")
    print(f"{'controller':<15}{'passed':>8}{'time med':>10}{'time p95':>10}{'dist med':>10}"
          f"{'dist p95':>10}{'plan margin':>13}{'sim margin':>12}")
    for name, values in rows.items():
        if not values:
            continue
        passed, ratio, distance, planned, simulated = (np.array(v, dtype=float)
                                                       for v in zip(*values, strict=True))
        print(f"{name:<15}{passed.mean():>8.0%}{np.median(ratio):>10.3f}"
              f"{np.percentile(ratio, 95):>10.3f}{np.median(distance):>10.3f}"
              f"{np.percentile(distance, 95):>10.3f}{planned.min():>13.2e}{simulated.min():>12.2e}")


if __name__ == "__main__":
    main()
