"""The work budget against the work: estimate and measured worker CPU time, per request.

    .venv/bin/python -m bench.budget [--repeat 3] [--sweep 300] [--schema 300] [--seed 0]
                                     [--only NAME]
    .venv/bin/python -m bench.budget --exports [--repeat 3]
    .venv/bin/python -m bench.budget --maps [--repeat 3]

For a calibration set (the README example, a validated 3 m plan, "comb" polygons of 1000
vertices along a corridor and across the way, 1000 circles, the 300-rack warehouse and
bench/warehouse.py's ROS map) it prints the estimate the pipeline checks before planning
(service.planning.budget.total_s on pipeline.work_of's Work, on the World) and after planning,
the CPU time (time.process_time, this process, warm; the compiled MuJoCo model's cache cleared
before each run, as a new request finds it) of service.planning.pipeline.run under the
default budget, the median of --repeat runs, and their ratio. A refused request shows how
long the refusal took and, where it is feasible, the CPU time of the same request run without
a budget ("unbounded"), against which its estimate is compared. Then --sweep generated
requests and --schema requests that schemathesis draws from openapi/openapi.json's PlanRequest
(fixed seed): each one's CPU time against the budget (none may pass 1.5 x; the worst ratio is
printed) and its estimate; --repeat 0 skips the calibration. --exports and --maps print the
estimates of exports and map conversions against the CPU time of the worker's job. Each table
ends with the scales its ratios imply for this machine (MECAPLAN_WORK_SCALE and, for the plans,
MECAPLAN_SIM_SCALE, fitted by least squares: service/planning/budget.py); run again with them
set to see the ratios a deployment here would check. Timings
come from this bench, never from tests (tests/test_budget.py asserts the behaviour).
"""

from __future__ import annotations

import json
import math
import random
import statistics
import time

import numpy as np

from bench.common import FULL, parser
from bench.sim_speed import comb_points, corridor_combs
from bench.turning_export import BODY as TURNING
from bench.turning_export import GOAL_THETAS
from bench.warehouse import MAP_YAML
from bench.warehouse import warehouse as warehouse_grid
from planners.errors import MecaplanError
from service.contract.plan_request import PLAN_EXAMPLE, PlanRequest
from service.controllers.registry import REGISTRY
from service.formats import ros_map
from service.formats.obstacles import obstacle_json
from service.planning import budget, exports, map_upload, pipeline
from service.planning.budget import DEFAULT_WORK_BUDGET_S
from service.planning.convert import build_robot, build_world
from service.planning.map_data import map_data
from sim import clearance as sim_clearance
from sim import model as sim_model


def comb(x0: float, y0: float, width: float = 4.0, teeth: int = 249, down: bool = True) -> dict:
    """bench/sim_speed.py's comb as a request's polygon."""
    return polygon(comb_points(x0, y0, width, teeth, down))


def polygon(points) -> dict:
    """A request's polygon, its points to 0.1 mm."""
    return {"type": "polygon", "points": [[round(x, 4), round(y, 4)] for x, y in points]}


def comb_corridor(count: int) -> dict:
    """`count` combs in pairs on both sides of a straight 0.7 m wide corridor along y = 0,
    teeth towards it: the path exists and runs past every tooth."""
    obstacles = [polygon(points) for points in corridor_combs(count)]
    return {"start": {"x": -0.8, "y": 0.0},
            "goal": {"x": ((count + 1) // 2) * 4.2 + 0.6, "y": 0.0}, "obstacles": obstacles}


def comb_across(count: int) -> dict:
    """`count` combs stacked across the straight line, teeth towards the start: the path goes
    round them (auto's grid and tightening)."""
    obstacles = [{**comb(-2.0 * count + 4.4 * k, 1.0, down=True)} for k in range(count)]
    return {"start": {"x": 0.0, "y": -1.0}, "goal": {"x": 0.0, "y": 3.0}, "obstacles": obstacles}


def far_apart_circles(count: int) -> list[dict]:
    rng = np.random.default_rng(0)
    centres = rng.uniform(2.0, 60.0, size=(count, 2))
    return [{"type": "circle", "center": c.tolist(), "radius": 0.1} for c in centres]


def racks() -> list[dict]:
    """tests/test_budget.py's warehouse: 300 racks of 3 m x 1.2 m in 12 rows."""
    return [{"type": "rectangle", "min": [2 + col * 3.9, 3 + row * 3.9],
             "max": [5 + col * 3.9, 4.2 + row * 3.9]} for row in range(12) for col in range(25)]


def ros_warehouse():
    """bench/warehouse.py's 100 m x 60 m ROS map as the MapData a worker gets."""
    from bench.warehouse import pgm
    obstacles = ros_map.obstacles_from_map_server(MAP_YAML, pgm(warehouse_grid(0)))
    return map_data("warehouse", 1, "bench-warehouse", {"bounds": [[0.0, 0.0], [100.0, 60.0]]},
                    json.dumps([obstacle_json(o) for o in obstacles]))


def cases() -> list[tuple[str, dict, bool, bool]]:
    """(name, request, on the ROS warehouse map, feasible without a budget); "plan only" runs
    the first default controller unvalidated."""
    one = [REGISTRY.defaults()[0]]
    plan_only = {"validate": False, "controllers": one}
    out = [("readme", dict(PLAN_EXAMPLE), False, True),
           ("full 3 m", dict(FULL), False, True)]
    for count in (1, 2, 3):
        out.append((f"comb corridor x{count}", comb_corridor(count), False, count <= 2))
    out += [("comb corridor x10 (133 kB)", comb_corridor(10), False, False),
            ("comb corridor x20", comb_corridor(20), False, False),
            ("comb corridor x10 plan only", comb_corridor(10) | plan_only, False, True),
            ("comb across x1", comb_across(1), False, True),
            ("comb across x2 plan only", comb_across(2) | plan_only, False, True),
            ("1000 circles plan only", {"start": {"x": 0.0, "y": 0.0},
                                        "goal": {"x": 60.0, "y": 60.0},
                                        "obstacles": far_apart_circles(1000)} | plan_only,
             False, True),
            ("1000 circles 6 m", {"start": {"x": 18.0, "y": 14.0}, "goal": {"x": 20.0, "y": 20.0},
                                  "obstacles": far_apart_circles(1000)}, False, True),
            ("racks plan only", {"obstacles": racks(), "start": {"x": 0.0, "y": 0.0},
                                 "goal": {"x": 99.0, "y": 49.0},
                                 "bounds": {"min": [0, 0], "max": [100, 50]}} | plan_only,
             False, True),
            ("racks 6 m", {**PLAN_EXAMPLE, "obstacles": racks(), "goal": {"x": 6.0, "y": 2.5},
                           "bounds": {"min": [0, 0], "max": [100, 50]}}, False, True),
            ("ros warehouse plan only", {"start": {"x": 3.0, "y": 3.0},
                                         "goal": {"x": 90.0, "y": 55.0},
                                         "map": {"id": "warehouse"}} | plan_only, True, True),
            ("ros warehouse 6 m, one", {"start": {"x": 3.0, "y": 3.0},
                                        "goal": {"x": 9.0, "y": 3.5}, "map": {"id": "warehouse"},
                                        "controllers": one}, True, True)]
    return out


def estimates(request: PlanRequest, map_value) -> tuple[float, float | None]:
    """The estimate the pipeline checks on the World before planning, and after planning
    (None when planning fails)."""
    robot = build_robot(request)
    world = build_world(request, robot, map_value)
    work = pipeline.planning_work(request, robot, world, map_value)
    before = budget.total_s(work)
    try:
        out = pipeline.run(request, math.inf, map_value)
    except MecaplanError:
        return before, None
    points = np.array(out["path"]["waypoints"])
    length = out["path"]["length"]
    from dataclasses import replace
    after = replace(work, distance=length, legs=len(points) - 1, planned=True,
                    **pipeline.simulated(world, points))
    return before, budget.total_s(after)


def cpu_run(request: PlanRequest, work_budget_s: float, map_value) -> tuple[float, str]:
    """CPU seconds of one pipeline.run and its outcome ("ok" or the error code and field)."""
    sim_model.compiled.cache_clear()
    sim_clearance.scene_probe.cache_clear()
    began = time.process_time()
    try:
        pipeline.run(request, work_budget_s, map_value)
        outcome = "ok"
    except MecaplanError as error:
        outcome = f"{error.code} {error.field}"
    return time.process_time() - began, outcome


def spread(ratios) -> str:
    """Estimate / CPU ratios in brief: median, range, how many within 2x."""
    within = sum(0.5 <= r <= 2.0 for r in ratios)
    return (f"median {statistics.median(ratios):.2f}, {min(ratios):.2f}-{max(ratios):.2f}, "
            f"within 2x {within} of {len(ratios)}")


def scale_summary(ratios: list[float]) -> None:
    """The work scale that geometry's estimate / CPU ratios imply: the median's inverse, times
    the scale they were made with."""
    if ratios:
        print(f"\n  estimate / CPU at work scale {budget.WORK_SCALE:g}: {spread(ratios)}; this "
              f"machine's: MECAPLAN_WORK_SCALE={budget.WORK_SCALE / statistics.median(ratios):.2f}",
              flush=True)


def scales_fit(rows: list[tuple[float, float, float]]) -> None:
    """The two scales that best fit rows of (fitted seconds of all but the robot's MuJoCo steps,
    those steps' fitted seconds, CPU seconds) by least squares of the relative error, and the
    ratios at both scales."""
    if len(rows) < 2:
        return
    parts = np.array([(geometry / cpu, simulation / cpu) for geometry, simulation, cpu in rows])
    now = parts @ [budget.WORK_SCALE, budget.SIM_SCALE]
    (work, sim), *_ = np.linalg.lstsq(parts, np.ones(len(rows)), rcond=None)
    work, sim = max(work, 1e-3), max(sim, 1e-3)
    print(f"\n  estimate / CPU at work scale {budget.WORK_SCALE:g}, sim scale "
          f"{budget.SIM_SCALE:g}: {spread(now)}\n  this machine's scales (least squares): "
          f"MECAPLAN_WORK_SCALE={work:.2f} MECAPLAN_SIM_SCALE={sim:.2f}, at which estimate / "
          f"CPU: {spread(parts @ [work, sim])}", flush=True)


def calibration(repeat: int, only: str | None) -> None:
    print(f"budget {DEFAULT_WORK_BUDGET_S:g} s, work scale {budget.WORK_SCALE:g}, sim scale "
          f"{budget.SIM_SCALE:g}; CPU s, median of {repeat}\n")
    print(f"{'case':30} {'pieces':>6} {'near':>6} {'est. before':>11} {'est. after':>10} "
          f"{'served CPU':>10} {'unbounded':>9} {'ratio':>6}  outcome")
    warehouse_map, rows = None, []
    for name, body, on_map, feasible in cases():
        if only and only not in name:
            continue
        if on_map and warehouse_map is None:
            warehouse_map = ros_warehouse()
            pipeline.run(PlanRequest.model_validate(body | {"validate": False}),
                         math.inf, warehouse_map)  # the worker's cached World of the map
        value = warehouse_map if on_map else None
        request = PlanRequest.model_validate(body)
        robot = build_robot(request)
        world = build_world(request, robot, value)
        work = pipeline.planning_work(request, robot, world, value)
        runs = [cpu_run(request, DEFAULT_WORK_BUDGET_S, value) for _ in range(repeat)]
        served = statistics.median(r[0] for r in runs)
        outcome = runs[-1][1]
        unbounded = None
        if outcome != "ok" and feasible:
            unbounded = statistics.median(cpu_run(request, math.inf, value)[0]
                                          for _ in range(repeat))
        before, after = estimates(request, value) if feasible else (budget.total_s(work), None)
        measured = served if outcome == "ok" else unbounded
        ratio = "" if measured is None else f"{before / measured:6.2f}"
        if measured is not None:
            rows.append((*budget.parts(work), measured))
        print(f"{name:30} {work.pieces:6d} {work.near_pieces:6d} {before:11.2f} "
              f"{'' if after is None else f'{after:10.2f}':>10} {served:10.2f} "
              f"{'' if unbounded is None else f'{unbounded:9.2f}':>9} {ratio:>6}  {outcome}",
              flush=True)
    scales_fit(rows)


def generated(rng: random.Random) -> dict:
    """A schema-valid plan request: a few metres, a handful of obstacles of every type, any
    controller subset, planner and robot parameters drawn from their ranges' useful part."""
    span = rng.choice([2.0, 5.0, 10.0, 20.0])
    start = {"x": rng.uniform(-span, span), "y": rng.uniform(-span, span),
             "theta": rng.uniform(-3.0, 3.0)}
    goal = {"x": rng.uniform(-span, span), "y": rng.uniform(-span, span)}
    obstacles = []
    for _ in range(rng.choice([0, 1, 3, 10, 30, 100])):
        cx, cy = rng.uniform(-span, span), rng.uniform(-span, span)
        kind = rng.choice(["circle", "rectangle", "polygon"])
        if kind == "circle":
            obstacles.append({"type": "circle", "center": [cx, cy],
                              "radius": rng.choice([0.0, rng.uniform(0.05, 1.0)])})
        elif kind == "rectangle":
            w, h = rng.uniform(0.05, 2.0), rng.uniform(0.05, 2.0)
            obstacles.append({"type": "rectangle", "min": [cx, cy], "max": [cx + w, cy + h]})
        else:
            n = rng.choice([3, 5, 12, 40, 200])
            radii = [rng.uniform(0.1, 1.0) for _ in range(n)]
            obstacles.append({"type": "polygon", "points": [
                [cx + r * math.cos(2 * math.pi * i / n), cy + r * math.sin(2 * math.pi * i / n)]
                for i, r in enumerate(radii)]})
    names = [p.name for p in REGISTRY]
    body = {"start": start, "goal": goal, "obstacles": obstacles,
            "clearance": rng.choice([0.0, 0.05, 0.1, 0.25]),
            "controllers": rng.sample(names, rng.randint(1, len(names))),
            "validate": rng.random() < 0.6,
            "planner": {"algorithm": rng.choice(["auto", "auto", "rrtconnect", "rrtstar",
                                                 "bitstar", "fmt", "aorrtc"])}}
    if rng.random() < 0.3:
        body["planner"]["iterations"] = rng.choice([100, 2000, 20000, 200000])
    if rng.random() < 0.3:
        body["robot"] = {"max_wheel_speed": rng.uniform(0.5, 40.0),
                         "max_wheel_accel": rng.uniform(0.1, 50.0),
                         "wheel_radius": rng.uniform(0.02, 0.2)}
    return body


def schema_generated(count: int, seed: int) -> list[dict]:
    """`count` bodies of POST /v1/plans drawn by schemathesis (pinned) from openapi/openapi.json,
    hypothesis seeded with `seed` (no example database): the same bodies on every run. A
    stored map named is dropped (there is no store here)."""
    import schemathesis
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as seeded

    from bench.common import ROOT
    operation = schemathesis.openapi.from_path(ROOT / "openapi/openapi.json")["/v1/plans"]["POST"]
    bodies = []

    @seeded(seed)
    @settings(max_examples=count, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(operation.as_strategy())
    def collect(case):
        bodies.append({k: v for k, v in case.body.items() if k != "map"})

    collect()
    return bodies[:count]


def sweep(bodies: list[dict], title: str) -> None:
    """Each body's worker CPU time under the default budget (none may pass 1.5 x) and, for
    the served ones, the estimate before planning against it."""
    worst, outcomes, ratios = [], {}, []
    for k, body in enumerate(bodies):
        try:
            request = PlanRequest.model_validate(body)
        except ValueError:
            outcomes["schema 422"] = outcomes.get("schema 422", 0) + 1
            continue
        cpu, outcome = cpu_run(request, DEFAULT_WORK_BUDGET_S, None)
        code = outcome.split()[0]
        outcomes[code] = outcomes.get(code, 0) + 1
        if outcome == "ok":
            robot = build_robot(request)
            work = pipeline.planning_work(request, robot, build_world(request, robot), None)
            ratios.append((budget.total_s(work) / max(cpu, 1e-3), k))
        worst.append((cpu, k, outcome))
    worst.sort(reverse=True)
    print(f"\nsweep: {title}: " + ", ".join(f"{n} {c}" for c, n in sorted(outcomes.items())))
    print("  most CPU: " + "; ".join(f"#{k} {cpu:.2f} s ({o})" for cpu, k, o in worst[:5]))
    if worst:
        print(f"  worst CPU / budget: {worst[0][0] / DEFAULT_WORK_BUDGET_S:.3f}; over 1.5 x the "
              f"budget ({1.5 * DEFAULT_WORK_BUDGET_S:g} s): "
              f"{sum(cpu > 1.5 * DEFAULT_WORK_BUDGET_S for cpu, _, _ in worst)}")
    served = sorted(r for r, _ in ratios)
    if served:
        print(f"  served: estimate / CPU median {statistics.median(served):.2f}, min "
              f"{served[0]:.2f}, under 0.5 (estimate less than half): "
              f"{sum(r < 0.5 for r in served)} of {len(served)}")


def staircase(segments: int, pieces: int) -> tuple[PlanRequest, dict]:
    """A three-leg staircase of `segments` steps a leg round one circle, and `pieces` - 1 small
    circles out of its way (at least 1.5 m off its line): planned, not validated."""
    rng = np.random.default_rng(0)
    obstacles = [{"type": "circle", "center": [2.0, 0.8], "radius": 0.1}]
    while len(obstacles) < pieces:
        x, y = rng.uniform([-10, -10], [14, 12])
        if min(math.hypot(x, y), math.hypot(x - 4, y - 1.6)) > 0.8 \
                and abs((1.6 * x - 4 * y) / 4.3) > 1.5:
            obstacles.append({"type": "circle", "center": [float(x), float(y)], "radius": 0.05})
    request = PlanRequest.model_validate({
        "start": {"x": 0.0, "y": 0.0}, "goal": {"x": 4.0, "y": 1.6},
        "decomposition": {"segments": segments}, "controllers": ["decomposition"],
        "validate": False, "obstacles": obstacles,
        "bounds": {"min": [-10, -10], "max": [14, 12]}})
    for _ in range(2):  # planning's 10 s is wall time: a loaded machine may pass it
        try:
            return request, pipeline.run(request, math.inf)
        except MecaplanError as error:
            if error.field != "planner.time_limit":
                raise
    return request, pipeline.run(request, math.inf)


def exports_calibration(repeat: int) -> None:
    """Each export's estimate (exports.order_s and budget.export_s, as run_export checks them)
    against its CPU time in this process, warm, the median of `repeat`: the orders and
    trajectories of staircases of 20, 200 and 1000 steps a leg among 1, 300 and 1000 pieces,
    then bench/turning_export.py's orders (optimal with a free heading and the MPC following
    it, whose edges turn, and `direct`, held)."""
    print(f"\nexports: estimate against CPU s, median of {repeat}\n")
    print(f"{'export':<11}{'pieces':>7}{'poses':>7}{'estimate':>10}{'CPU':>8}{'ratio':>7}")
    ratios = []
    for pieces in (1, 300, 1000):
        for segments in (20, 200, 1000):
            request, plan = staircase(segments, pieces)
            for form in ("order", "trajectory"):
                ratios.append(export_row(request, plan, "decomposition", form, form, repeat))
    for theta in GOAL_THETAS:
        request = PlanRequest.model_validate(TURNING | {"goal": TURNING["goal"] | {
            "theta": theta}})
        plan = pipeline.run(request, math.inf)
        for controller in TURNING["controllers"]:
            ratios.append(export_row(request, plan, controller, "order",
                                     f"{controller} {theta:g}", repeat))
    scale_summary(ratios)


def export_row(request: PlanRequest, plan: dict, controller: str, form: str, name: str,
               repeat: int) -> float:
    """One line: the export's estimate, its median CPU time over `repeat` and their ratio
    (returned)."""
    kind = "order" if form == "order" else "path"
    job = {"kind": kind, "request": request.model_dump_json(by_alias=True),
           "plan": json.dumps(plan), "controller": controller, "manufacturer": "bench",
           "serial_number": "0", "order_id": "o", "order_update_id": 0, "map_id": "map",
           "timestamp": "2026-01-01T00:00:00+00:00", "format": form, "rate_hz": 20.0}
    poses = exports.poses_of(plan, controller, form, 20.0)
    if kind == "order":
        robot = build_robot(request)
        world = build_world(request, robot)
        estimate = exports.order_s(exports.order_route(plan, controller, robot, world), request,
                                   world)
    else:
        estimate = budget.export_s(kind, poses)
    times = []
    for _ in range(repeat):
        began = time.process_time()
        exports.run_export(job, None, math.inf)
        times.append(time.process_time() - began)
    cpu = statistics.median(times)
    print(f"{name:<11}{len(request.obstacles):>7}{poses:>7}{estimate:>10.3f}{cpu:>8.3f}"
          f"{estimate / cpu:>7.2f}", flush=True)
    return estimate / cpu


def ros_upload(grid: np.ndarray, png: bool = False) -> dict:
    """A ROS map upload of an image-order grid (0 occupied, 254 free, 205 unknown), 5 cm cells."""
    if png:
        import io

        from PIL import Image
        out = io.BytesIO()
        Image.fromarray(grid).save(out, format="PNG")
        image = out.getvalue()
    else:
        from bench.warehouse import pgm
        image = pgm(grid)
    import base64
    return {"format": "ros", "yaml": MAP_YAML, "image_base64": base64.b64encode(image).decode()}


def speckle(side: int, share: float, seed: int = 0) -> np.ndarray:
    """A side x side grid with `share` of its cells occupied at random: the most corners."""
    rng = np.random.default_rng(seed)
    return np.where(rng.random((side, side)) < share, 0, 254).astype(np.uint8)


def hexagons(count: int, span: float, seed: int = 0) -> list[dict]:
    """`count` random hexagons of 0.2-0.6 m in a span x span square (overlapping where dense)."""
    rng = np.random.default_rng(seed)
    out = []
    for centre in rng.uniform(0.0, span, (count, 2)):
        angles, radius = np.sort(rng.uniform(0.0, 2 * np.pi, 6)), rng.uniform(0.2, 0.6)
        out.append({"type": "polygon", "points": [
            [float(centre[0] + radius * np.cos(a)), float(centre[1] + radius * np.sin(a))]
            for a in angles]})
    return out


def map_cases() -> list[tuple[str, dict]]:
    """Uploads of every format, from a small grid to the limits' neighbourhood."""
    walls = np.full((2000, 2000), 254, dtype=np.uint8)
    walls[::100, :] = walls[:, ::100] = 0
    rooms = [{"type": "rectangle", "min": [4.0 * (k % 50), 4.0 * (k // 50)],
              "max": [4.0 * (k % 50) + 1.0, 4.0 * (k // 50) + 2.0]} for k in range(5000)]
    collection = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {
            "type": "Polygon", "coordinates": [h["points"] + [h["points"][0]]]}}
        for h in hexagons(2000, 100.0, seed=1)]}
    return [("ros warehouse 2000x1200", ros_upload(warehouse_grid(0))),
            ("ros warehouse png", ros_upload(warehouse_grid(0), png=True)),
            ("ros walls 2000x2000", ros_upload(walls)),
            ("ros speckle 500x500 2%", ros_upload(speckle(500, 0.02))),
            ("ros speckle 1000x1000 2%", ros_upload(speckle(1000, 0.02))),
            ("ros speckle 1400x1400 2%", ros_upload(speckle(1400, 0.02))),
            ("ros speckle 2000x2000 0.5%", ros_upload(speckle(2000, 0.005))),
            ("obstacles 5000 rectangles", {"format": "obstacles", "obstacles": rooms}),
            ("obstacles 300 hexagons apart", {"format": "obstacles",
                                              "obstacles": hexagons(300, 100.0)}),
            ("obstacles 3000 hexagons", {"format": "obstacles", "obstacles": hexagons(3000, 40.0)}),
            ("obstacles 10000 hexagons", {"format": "obstacles",
                                          "obstacles": hexagons(10000, 100.0)}),
            ("obstacles 20 combs", {"format": "obstacles", "obstacles": comb_corridor(20)[
                "obstacles"]}),
            ("geojson 2000 hexagons", {"format": "geojson", "geojson": collection})]


def maps_calibration(repeat: int) -> None:
    """Each map upload's estimate (as map_upload.convert checks it) against the CPU time of
    the worker's whole job (map_upload.read_upload: strict JSON, validation, conversion)."""
    print(f"\nmap conversions: estimate against CPU s, median of {repeat}\n")
    print(f"{'upload':32}{'kB':>7}{'estimate':>10}{'CPU':>8}{'ratio':>7}  outcome")
    ratios = []
    for name, body in map_cases():
        raw = json.dumps(body).encode()
        upload = map_upload.UPLOAD.validate_json(raw)
        size = len(raw)
        if upload.format == "ros":
            import base64
            grid = ros_map.occupancy_map(upload.yaml, base64.b64decode(upload.image_base64))
            estimate = map_upload.grid_s(grid, upload.unknown_is_occupied, size)
        else:
            from service.formats import geojson
            given = (geojson.obstacles_from_geojson(upload.geojson, ros_map.MAX_OBSTACLES)
                     if upload.format == "geojson" else map_upload.obstacles_of(upload.obstacles))
            estimate = map_upload.obstacles_s(given, size)
        times, outcome = [], "ok"
        for _ in range(repeat):
            began = time.process_time()
            try:
                _, _, summary = map_upload.read_upload(raw)
                outcome = f"ok, {summary['obstacles']} obstacles"
            except MecaplanError as error:
                outcome = f"{error.code} {error.field}"
            times.append(time.process_time() - began)
        cpu = statistics.median(times)
        print(f"{name:32}{len(raw) / 1e3:7.0f}{estimate:10.3f}{cpu:8.3f}{estimate / cpu:7.2f}"
              f"  {outcome}", flush=True)
        ratios.append(estimate / cpu)
    scale_summary(ratios)


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--repeat", type=int, default=3)
    options.add_argument("--sweep", type=int, default=300)
    options.add_argument("--seed", type=int, default=0)
    options.add_argument("--schema", type=int, default=300,
                         help="bodies schemathesis generates from the OpenAPI for the sweep")
    options.add_argument("--only", help="only the calibration cases whose name holds this")
    options.add_argument("--exports", action="store_true",
                         help="the exports' estimates against their CPU time instead")
    options.add_argument("--maps", action="store_true",
                         help="the map conversions' estimates against their CPU time instead")
    args = options.parse_args()
    pipeline.warm_up()
    if args.exports:
        exports_calibration(args.repeat)
        return
    if args.maps:
        maps_calibration(args.repeat)
        return
    if args.repeat:
        calibration(args.repeat, args.only)
    if args.sweep:
        rng = random.Random(args.seed)
        sweep([generated(rng) for _ in range(args.sweep)],
              f"{args.sweep} generated requests (seed {args.seed})")
    if args.schema:
        sweep(schema_generated(args.schema, args.seed),
              f"{args.schema} schema-generated requests (schemathesis, seed {args.seed})")


if __name__ == "__main__":
    main()
