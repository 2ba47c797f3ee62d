"""Decomposition, direct and optimal replayed open loop and mpc in closed loop, on the same
worlds, undisturbed and under each disturbance, through the service's own pipeline.

    .venv/bin/python -m bench.disturbances [--worlds 5] [--clearance 0.1]

The worlds of bench/worlds.py with the default robot (its real body as footprint). Each world
is planned once per disturbance (the same request but for validation.disturbance, so the same
path and schedules: planning is seeded). Prints per disturbance and controller: the validation
pass rate, the final error (median and worst), the largest distance from the path, the least
simulated body clearance minus C, the duration (median; for mpc the commands it applied) and
the failures by criterion.
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np

from bench.common import case_request, parser
from bench.worlds import suite
from planners.errors import MecaplanError
from planners.robot.body import Robot
from service.contract.plan_request import PlanRequest
from service.planning import pipeline

CONTROLLERS = ("decomposition", "direct", "optimal", "mpc")
DISTURBANCES = {
    "none": None,
    "slip 0.3": {"kind": "slip", "friction_scale": 0.3},
    "slip 0.1": {"kind": "slip", "friction_scale": 0.1},
    "payload 20 kg": {"kind": "payload", "mass_kg": 20.0},
    "push 30 N s at 2 s": {"kind": "push", "impulse_ns": 30.0, "at_s": 2.0},
    "push 60 N s at 2 s": {"kind": "push", "impulse_ns": 60.0, "at_s": 2.0},
    "noise 0.5 rad/s": {"kind": "wheel_noise", "std_rad_s": 0.5, "seed": 3},
}


def main() -> None:
    args = parser(__doc__, worlds=5, clearance=0.1).parse_args()
    cases = suite(args.worlds, footprint=Robot().outline)
    began = time.perf_counter()
    print(f"{len(cases)} worlds (bench/worlds.py seeds {[c.seed for c in cases]}), the default "
          f"robot's body, clearance {args.clearance} m, mpc's defaults (direct's reference at "
          f"0.95 of the limits); final error, deviation and clearance margin in mm")
    print(f"{'disturbance':<20}{'controller':<15}{'mode':<12}{'passed':>7}{'final med':>10}"
          f"{'final max':>10}{'dev max':>9}{'margin min':>11}{'duration':>9}  failures")
    for label, disturbance in DISTURBANCES.items():
        rows = {name: [] for name in CONTROLLERS}
        modes, failures, refusals = {}, {name: Counter() for name in CONTROLLERS}, Counter()
        for case in cases:
            request = PlanRequest.model_validate(case_request(
                case, clearance=args.clearance, controllers=list(CONTROLLERS),
                validation={"disturbance": disturbance}))
            try:
                answer = pipeline.run(request)
            except MecaplanError as error:
                refusals[error.code] += 1
                continue
            for name, result in answer["controllers"].items():
                validation = result["validation"]
                modes[name] = validation["mode"]
                applied = validation["applied_commands"]
                duration = (applied["intervals"][-1]["t_end"] if applied
                            else result["metrics"]["duration_s"])
                rows[name].append((validation["passed"], validation["final_position_error_m"],
                                   validation["max_deviation_m"],
                                   validation["min_clearance_m"] - args.clearance, duration))
                failures[name].update(f["criterion"] for f in validation["failures"])
        for name, values in rows.items():
            if not values:
                continue
            passed, final, deviation, margin, duration = (np.array(v, dtype=float)
                                                          for v in zip(*values, strict=True))
            print(f"{label:<20}{name:<15}{modes[name]:<12}{passed.mean():>7.0%}"
                  f"{1000 * np.median(final):>10.1f}{1000 * final.max():>10.1f}"
                  f"{1000 * deviation.max():>9.0f}{1000 * margin.min():>11.1f}"
                  f"{np.median(duration):>8.2f}s  "
                  f"{dict(failures[name]) or '-'}")
        if refusals:
            print(f"{label:<20}refused: {dict(refusals)}")
    print(f"wall time {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
