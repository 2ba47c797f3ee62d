"""The paper's Figure 11 in our simulator: theoretical against achieved direction, Table 3.

    .venv/bin/python -m bench.paper_fig11

Runs the four Table 3 destinations with the decomposition (n = 5) and with direct inverse
kinematics, prints the angles and writes docs/paper_fig11.png (a polar plot).
"""

from __future__ import annotations

import math

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from bench.common import ROOT, parser
from planners import paper
from planners.control.decomposition import DecompositionController
from planners.control.direct import DirectController
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot.body import Robot
from sim.validate import validate


def main() -> None:
    parser(__doc__).parse_args()
    matplotlib.use("Agg")  # a file, not a window: before the first figure
    robot, world = Robot(), World((-1.0, -1.0), (2.0, 2.0))
    controllers = {"decomposition": DecompositionController(paper.TABLE3_SEGMENTS, 10.0),
                   "direct": DirectController()}
    rows = []
    print(f"{'':<4}{'theoretical':>12}{'decomposition':>15}{'end error':>11}"
          f"{'direct':>9}{'end error':>11}")
    for name, goal in paper.TABLE3_DESTINATIONS.items():
        path = Polyline(np.array([(0.0, 0.0), goal]))
        theory = math.degrees(math.atan2(goal[1], goal[0]))
        results = {k: validate(c.schedule(path, robot), world, robot, path)
                   for k, c in controllers.items()}
        rows.append((name, theory, {k: r.achieved_beta_deg[0] for k, r in results.items()}))
        dec, direct = results["decomposition"], results["direct"]
        print(f"{name:<4}{theory:>11.2f}°{dec.achieved_beta_deg[0]:>14.2f}°"
              f"{100 * dec.final_position_error_m:>9.2f}cm{direct.achieved_beta_deg[0]:>8.2f}°"
              f"{100 * direct.final_position_error_m:>9.2f}cm")
    figure = plt.figure(figsize=(6, 6))
    axes = figure.add_subplot(projection="polar")
    for label, marker, pick in (("theoretical", "o", lambda r: r[1]),
                                ("decomposition (n = 5)", "x", lambda r: r[2]["decomposition"]),
                                ("direct", "+", lambda r: r[2]["direct"])):
        angles = [math.radians(pick(r)) for r in rows]
        axes.scatter(angles, [1.0] * len(rows), marker=marker, s=90, label=label)
    for name, theory, _ in rows:
        axes.annotate(name, (math.radians(theory), 1.08))
    axes.set_thetamin(0)
    axes.set_thetamax(90)
    axes.set_rlim(0, 1.2)
    axes.set_rticks([])
    axes.set_title("Table 3 destinations: theoretical vs achieved direction (MuJoCo)")
    axes.legend(loc="lower left", bbox_to_anchor=(0.0, -0.15))
    out = ROOT / "docs" / "paper_fig11.png"
    figure.savefig(out, dpi=110, bbox_inches="tight")
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
