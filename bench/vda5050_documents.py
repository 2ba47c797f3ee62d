"""The document defects of issue 23 counted over exported VDA 5050 orders (not a speed figure: a
check of what the orders say, apart from the writer), every controller and the path.

    .venv/bin/python -m bench.vda5050_documents [--worlds N]

Worlds: the export tests' four (case study, taut, gap turned, polygons past pi), a staircase with
a 0.09 mm leg, the study's N random worlds and one narrow passage (service/study/suites.py,
`random:N` and `narrow:1`, the body). Each order is checked against the official order schema
(../shared when present) and counted: nodes whose allowedDeviationXY is not positive or exceeds
the narrower side of a corridor of the edge before or after it; edges whose NURBS is shorter
than 1 mm (tests/support/geometry.py); the largest |length - arc length of the edge's own NURBS|;
edges without a corridor; headerIds.
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import jsonschema

from bench.common import parser
from service.contract.plan_request import PlanRequest
from service.controllers.registry import REGISTRY
from service.formats.vda5050 import order_from_plan
from service.planning import convert, pipeline
from service.planning.exports import nodes_at_waypoints
from service.study.suites import load
from tests.support.geometry import nurbs_arc_length
from tests.test_exports import WORLDS as EXPORT_WORLDS

SHARED = Path(__file__).resolve().parents[2] / "shared/vda5050/2.1.0"
VENDORED = Path(__file__).resolve().parents[1] / "service/formats/vda5050_2_1_0"
WORLDS = EXPORT_WORLDS | {
    "0.09 mm leg": {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 2.0, "y": 9e-5},
                    "clearance": 0.1},
}


def study_worlds(count: int) -> dict[str, dict]:
    return {w.id: w.request for w in load(f"random:{count}") + load("narrow:1")}


def defects(order: dict) -> dict:
    edges = order["edges"]
    outside = 0
    for i, node in enumerate(order["nodes"]):
        deviation = node["nodePosition"]["allowedDeviationXY"]
        sides = [min(e["corridor"]["leftWidth"], e["corridor"]["rightWidth"])
                 for e in edges[max(i - 1, 0):i + 1] if "corridor" in e]
        outside += deviation <= 0.0 or any(deviation > side for side in sides)
    arcs = [nurbs_arc_length(e["trajectory"]) for e in edges]
    return {"nodes": len(order["nodes"]), "outside": outside, "edges": len(edges),
            "short": sum(a < 1e-3 for a in arcs),
            "length_gap": max(abs(a - e["length"]) for a, e in zip(arcs, edges, strict=True)),
            "no_corridor": sum("corridor" not in e for e in edges)}


def main() -> None:
    args = parser(__doc__, worlds=3).parse_args()
    schema = json.loads(((SHARED if SHARED.is_dir() else VENDORED) / "order.schema").read_text())
    check = jsonschema.Draft7Validator(schema, format_checker=jsonschema.FormatChecker())
    base = {"validate": False, "controllers": list(REGISTRY.names()),
            "planner": {"algorithm": "rrtconnect", "seed": 5}}
    total = {"orders": 0, "valid": 0, "nodes": 0, "outside": 0, "edges": 0, "short": 0,
             "length_gap": 0.0, "no_corridor": 0}
    headers = set()
    print(f"{'world':18} {'controller':14} {'nodes':>6} {'outside':>8} {'edges':>6} "
          f"{'<1 mm':>6} {'|len-arc| mm':>13} {'no corridor':>12} valid")
    for name, body in (WORLDS | study_worlds(args.worlds)).items():
        request = PlanRequest.model_validate(base | body)  # a world's own planner, if any
        plan = pipeline.run(request, work_budget_s=1e9)
        robot = convert.build_robot(request)
        world = convert.build_world(request, robot)
        for controller in ("path", *REGISTRY.names()):
            order = order_from_plan(plan, controller, robot=robot, world=world,
                                    order_id="bench", order_update_id=2,
                                    timestamp=dt.datetime(2026, 1, 1, tzinfo=dt.UTC),
                                    nodes_at_waypoints=nodes_at_waypoints(controller))
            found = defects(order)
            valid = not any(True for _ in check.iter_errors(order))
            headers.add(order["headerId"])
            total["orders"] += 1
            total["valid"] += valid
            for key in ("nodes", "outside", "edges", "short", "no_corridor"):
                total[key] += found[key]
            total["length_gap"] = max(total["length_gap"], found["length_gap"])
            print(f"{name:18} {controller:14} {found['nodes']:6d} {found['outside']:8d} "
                  f"{found['edges']:6d} {found['short']:6d} {found['length_gap'] * 1e3:13.4f} "
                  f"{found['no_corridor']:12d} {valid}")
    print(f"\n{total['orders']} orders, {total['valid']} valid against the official schema; "
          f"{total['outside']} of {total['nodes']} nodes outside a corridor beside them or "
          f"not positive; {total['short']} of {total['edges']} edges under 1 mm; largest "
          f"|length - arc length| {total['length_gap'] * 1e3:.4f} mm; {total['no_corridor']} "
          f"edges without corridor; headerIds {sorted(headers)} (orderUpdateId 2)")


if __name__ == "__main__":
    main()
