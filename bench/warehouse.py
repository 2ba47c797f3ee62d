"""Planning on a warehouse-size ROS map: upload and conversion, then plans across the map.

    .venv/bin/python -m bench.warehouse [--plans 20] [--footprint body|disc] [--validated N]
        [--added N] [--repeat 3]
    .venv/bin/python -m bench.warehouse --compare-pieces [--plans 8] [--footprint body|disc]
    .venv/bin/python -m bench.warehouse --build 2 [--footprint body|disc]

Generates a 100 m x 60 m occupancy grid at 5 cm (2000 x 1200 pixels): outer walls, rows of
double racks with aisles and cross aisles, round columns, and clutter (turned pallets and
boxes, rasterised, so their ragged edges make thousands of obstacle pieces). Measures the
conversion of the PGM into obstacles (the map upload), then plan-only requests between random
free points far apart: planning time (first request, which builds the map's cached World, and
the rest), exact clearance (the body against the grid's own occupied cells), and, for a disc
footprint, length against a lower bound on the optimum (a visibility graph on the
configuration-space obstacles drawn *inside* their true outline, so no path is shorter).
The first plan on the fresh worker and the warm plans after it are reported apart.

--compare-pieces plans the same pairs in process (planners' `plan`, a fresh World each) on three
exact conversions of the same cells: the row runs (the conversion before issue 21), the cover of
overlapping rectangles (ros_map.cover, the conversion now), and the cells' outline as polygons
with holes along the grid lines, split as the World splits a concave polygon (constrained
Delaunay triangles): pieces, World build, first plan and warm plans of each.

--build N builds the map's World and its planning graph (tangent_graph.prepare: what a worker
builds before its first plan there, unless it reads the graph's file) N times in process, and
prints their CPU times.
"""

from __future__ import annotations

import base64
import math
import statistics
import tempfile
import time

import httpx
import numpy as np
import shapely
import shapely.affinity
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from bench.common import parser
from planners.geometry.footprint import Footprint
from planners.geometry.world import PolygonObstacle, Rectangle, World
from planners.paths import tangent_graph
from planners.paths.global_path import plan
from planners.robot.body import Robot
from service.fleet.settings import FleetSettings
from service.formats import ros_map
from tests.support.server import serve

WIDTH_M, HEIGHT_M, RESOLUTION = 100.0, 60.0, 0.05
FREE_PX, OCCUPIED_PX = 254, 0  # map_server's own shades (negate 0: dark is occupied)


def _fill_box(grid: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> None:
    """Occupy the cells whose centres lie in the box (metres, y up)."""
    h = grid.shape[0]
    c0, c1 = int(round(x0 / RESOLUTION)), int(round(x1 / RESOLUTION))
    r0, r1 = int(round(y0 / RESOLUTION)), int(round(y1 / RESOLUTION))
    grid[h - r1:h - r0, max(c0, 0):c1] = OCCUPIED_PX


def _fill_turned(grid: np.ndarray, cx: float, cy: float, w: float, d: float, angle: float,
                 rows: np.ndarray, cols: np.ndarray) -> None:
    """Occupy the cells whose centres lie in a w x d box turned by `angle` about (cx, cy)."""
    h = grid.shape[0]
    reach = math.hypot(w, d) / 2 + RESOLUTION
    c0, c1 = int((cx - reach) / RESOLUTION), int((cx + reach) / RESOLUTION) + 1
    r0, r1 = int((cy - reach) / RESOLUTION), int((cy + reach) / RESOLUTION) + 1
    x = (cols[r0:r1, c0:c1] + 0.5) * RESOLUTION - cx
    y = (rows[r0:r1, c0:c1] + 0.5) * RESOLUTION - cy
    u = x * math.cos(angle) + y * math.sin(angle)
    v = -x * math.sin(angle) + y * math.cos(angle)
    inside = (np.abs(u) <= w / 2) & (np.abs(v) <= d / 2)
    block = grid[h - r1:h - r0, c0:c1]
    block[np.flipud(inside)] = OCCUPIED_PX


def warehouse(seed: int = 0) -> np.ndarray:
    """The grid as a PGM would hold it (top row first), uint8 shades."""
    rng = np.random.default_rng(seed)
    h, w = int(round(HEIGHT_M / RESOLUTION)), int(round(WIDTH_M / RESOLUTION))
    grid = np.full((h, w), FREE_PX, dtype=np.uint8)
    rows, cols = np.mgrid[0:h, 0:w]
    wall = 0.3
    for box in ((0, 0, WIDTH_M, wall), (0, HEIGHT_M - wall, WIDTH_M, HEIGHT_M),
                (0, 0, wall, HEIGHT_M), (WIDTH_M - wall, 0, WIDTH_M, HEIGHT_M)):
        _fill_box(grid, *box)
    # Double racks 2.2 m deep along x, 3.2 m aisles, broken by cross aisles every 12.5 m;
    # a staging area (x < 16 m) and a dock strip (y < 6 m) stay open.
    y = 7.0
    while y + 2.2 < HEIGHT_M - 3.0:
        x = 17.0
        while x < WIDTH_M - 3.0:
            length = min(10.0 + rng.uniform(-1.0, 1.0), WIDTH_M - 2.5 - x)
            _fill_box(grid, x, y, x + length, y + 2.2)
            x += length + 3.0
        y += 2.2 + 3.2
    for cx in np.arange(4.0, WIDTH_M, 12.0):  # round columns, 0.5 m, in the open areas
        for cy in (3.0, 30.0, 57.0):
            if cx < 16.0 or cy < 6.0:
                _fill_turned(grid, cx, cy, 0.5, 0.5, math.pi / 4, rows, cols)
    placed = 0
    for _ in range(100_000):  # pallets and boxes, turned at random, in the open areas
        if placed == CLUTTER:
            break
        cx, cy = rng.uniform(1.0, WIDTH_M - 1.0), rng.uniform(1.0, HEIGHT_M - 1.0)
        size = (1.2, 0.8) if rng.random() < 0.6 else tuple(rng.uniform(0.3, 0.7, size=2))
        r0, c0 = int(cy / RESOLUTION), int(cx / RESOLUTION)
        k = int(2.0 / RESOLUTION)  # off the racks and other clutter: every aisle stays open
        if np.any(grid[h - r0 - k:h - r0 + k, c0 - k:c0 + k] != FREE_PX):
            continue
        _fill_turned(grid, cx, cy, *size, rng.uniform(0, math.pi), rows, cols)
        placed += 1
    return grid


def pgm(grid: np.ndarray) -> bytes:
    return f"P5\n{grid.shape[1]} {grid.shape[0]}\n255\n".encode() + grid.tobytes()


CLUTTER = 220
MAP_YAML = ("image: warehouse.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
            "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n")


CLEARANCE, MARGIN, DISC_RADIUS = 0.25, 0.02, 0.35


def footprint_of(name: str) -> tuple[dict, Footprint]:
    if name == "disc":
        return {"type": "circle", "radius": DISC_RADIUS}, Footprint.circle(DISC_RADIUS)
    return {"type": "body"}, Robot().outline


def planning_world(obstacles, footprint: Footprint) -> World:
    """The World the map's plans are made on: the map's bounds, clearance and margin."""
    return World((0.0, 0.0), (WIDTH_M, HEIGHT_M), obstacles, footprint, CLEARANCE + MARGIN)


def queries(world: World, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Free start and goal pairs at least 60 m apart (the map is 100 m x 60 m)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        a, b = rng.uniform((1.0, 1.0), (WIDTH_M - 1.0, HEIGHT_M - 1.0), size=(2, 2))
        if np.linalg.norm(a - b) >= 60.0 and world.is_free(a) and world.is_free(b):
            out.append((a, b))
    return out


def lower_bound_graph(world: World, shrink: float = 0.02, tolerance: float = 0.01):
    """A visibility graph whose shortest paths are never longer than the true optimum: each
    configuration-space piece is grown by its radius and the clearance less `shrink`, with
    chords on the arc (inside it), simplified by less than `shrink` (still inside the true
    outline), so the free space drawn is a superset of the true one."""
    shapes = shapely.buffer(world.cores, world.radii + world.clearance - shrink, quad_segs=4)
    union = shapely.union_all(shapes).simplify(tolerance)
    region = shapely.orient_polygons(shapely.box(*world.bounds_min, *world.bounds_max)
                                     .difference(union))
    corners = []
    for polygon in getattr(region, "geoms", [region]):
        for ring in [polygon.exterior, *polygon.interiors]:
            pts = np.asarray(ring.coords)[:-1]
            prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
            cross = ((pts - prev)[:, 0] * (nxt - pts)[:, 1] - (pts - prev)[:, 1]
                     * (nxt - pts)[:, 0])
            corners.append(np.column_stack([pts, prev, nxt])[cross < 0])
    corners = np.concatenate(corners)
    inside = region.buffer(1e-7)
    shapely.prepare(inside)
    nodes = corners[:, :2]
    i, j = np.triu_indices(len(nodes), k=1)
    keep = np.ones(len(i), dtype=bool)
    for a, b in ((i, j), (j, i)):  # tangent at both ends
        s1 = _side(nodes[b], nodes[a], corners[a, 2:4])
        s2 = _side(nodes[b], nodes[a], corners[a, 4:6])
        keep &= ~(s1 * s2 < 0)
    i, j = i[keep], j[keep]
    visible = np.zeros(len(i), dtype=bool)
    for first in range(0, len(i), 200_000):
        chunk = slice(first, first + 200_000)
        visible[chunk] = shapely.contains(inside, shapely.linestrings(
            np.stack([nodes[i[chunk]], nodes[j[chunk]]], axis=1)))
    return nodes, i[visible], j[visible], inside


def _side(p, q, r):
    return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1])
                   - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))


def lower_bound(graph, start, goal) -> float:
    """The shortest start-goal path in the lower-bound graph."""
    nodes, i, j, inside = graph
    n = len(nodes)
    ends = np.vstack([start, goal])
    links = []
    for k, end in enumerate(ends):
        lines = shapely.linestrings(np.stack([np.repeat(end[None], n + 1, axis=0),
                                              np.vstack([nodes, ends[1 - k]])], axis=1))
        seen = np.flatnonzero(shapely.contains(inside, lines))
        links += [(n + k, int(m) if m < n else n + 1 - k) for m in seen]
    a = np.concatenate([i, [p for p, _ in links]])
    b = np.concatenate([j, [q for _, q in links]])
    everything = np.vstack([nodes, ends])
    weights = np.linalg.norm(everything[a] - everything[b], axis=1)
    graph = coo_matrix((weights, (a, b)), shape=(n + 2, n + 2)).tocsr()
    return float(dijkstra(graph, directed=False, indices=n)[n + 1])


def body_clearance(points: np.ndarray, footprint: Footprint, heading: float,
                   cells: shapely.STRtree) -> float:
    """The body's least distance to the grid's own occupied cells, the outline placed every
    centimetre along the path (sampled, independent of World)."""
    outline = shapely.union_all([shapely.buffer(shapely.MultiPoint(p.turned(heading))
                                                .convex_hull, p.radius, quad_segs=32)
                                 for p in footprint.parts])
    samples = [points[:1]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        steps = max(1, int(math.ceil(np.linalg.norm(b - a) / 0.01)))
        samples.append(a + np.linspace(0.0, 1.0, steps + 1)[1:, None] * (b - a))
    placed = [shapely.affinity.translate(outline, x, y) for x, y in np.concatenate(samples)]
    _, gaps = cells.query_nearest(placed, return_distance=True, all_matches=False)
    return float(np.min(gaps))


ADDED_BOX_M = 0.5


def with_added(url: str, body: dict, points: np.ndarray, k: int,
               repeat: int) -> tuple[float, float]:
    """The same request with three boxes added inline across its map-only path (at a
    quarter, half and three quarters of its length, where the start and goal stay free):
    the map's cached graph extended by them. The map-only request and this one `repeat` times
    each, taking turns (the machine's phases fall on both alike); their median planning times."""
    line = shapely.LineString(points)
    boxes = [shapely.box(*(np.array(line.interpolate(f, normalized=True).coords[0])
                           - ADDED_BOX_M / 2), *(np.array(line.interpolate(
                               f, normalized=True).coords[0]) + ADDED_BOX_M / 2))
             for f in (0.25, 0.5, 0.75)]
    obstacles = [{"type": "rectangle", "min": list(b.bounds[:2]), "max": list(b.bounds[2:])}
                 for b in boxes]
    alone, added = [], []
    for _ in range(repeat):
        for request, times in ((body, alone), ({**body, "obstacles": obstacles}, added)):
            answer = httpx.post(f"{url}/v1/plans", json=request, timeout=120)
            assert answer.status_code == 200, answer.text
            times.append(answer.json()["path"]["planning_time_s"])
    path = answer.json()["path"]
    print(f"  added {k}: {path['length']:.2f} m, planning median {statistics.median(added):.3f} s"
          f" against {statistics.median(alone):.3f} s map-only, {path['planner']}")
    return statistics.median(alone), statistics.median(added)


def validated(url: str, body: dict, k: int) -> None:
    """The same request validated in MuJoCo (direct: a cross-map run is 70-90 m, and all three
    controllers validated are more work than the budget allows)."""
    began = time.perf_counter()
    answer = httpx.post(f"{url}/v1/plans", timeout=120, json=body | {"validate": True})
    total = time.perf_counter() - began
    if answer.status_code != 200:
        print(f"  validated {k}: {answer.status_code} {answer.json()['code']}")
        return
    runs = {name: c["validation"] for name, c in answer.json()["controllers"].items()}
    print(f"  validated {k}: request {total:.3f} s; " + ", ".join(
        f"{name} {'passed' if v['passed'] else 'FAILED ' + v['reason']} in "
        f"{v['wall_time_s']:.2f} s (clearance {v['min_clearance_m']:.3f} m)"
        for name, v in runs.items()))


def conversions(grid: ros_map.OccupancyMap) -> dict[str, tuple]:
    """The same blocked cells as exact obstacles three ways (see the module docstring)."""
    mask = ros_map.blocked(grid)
    r = grid.meta.resolution

    def boxes(cells: np.ndarray) -> tuple:
        return tuple(Rectangle((c0 * r, r0 * r), (c1 * r, r1 * r)) for c0, r0, c1, r1 in
                     cells.tolist())

    runs = boxes(ros_map.rectangles(mask))
    outline = shapely.simplify(shapely.union_all([shapely.box(*o.min, *o.max) for o in runs]),
                               0.0)  # along the grid lines, no collinear vertices
    triangles = [t for polygon in getattr(outline, "geoms", [outline])
                 for t in shapely.constrained_delaunay_triangles(polygon).geoms]
    return {"row runs": runs, "cover": boxes(ros_map.cover(mask)),
            "polygons": tuple(PolygonObstacle(tuple(map(tuple, np.asarray(
                t.exterior.coords)[:-1].tolist()))) for t in triangles)}


def compare_pieces(grid: ros_map.OccupancyMap, footprint: Footprint, plans: int,
                   seed: int) -> None:
    """Plans in process on each conversion, taking turns pair by pair (the same load on each):
    its pieces, World, first plan and warm plans."""
    worlds, build = {}, {}
    for name, obstacles in conversions(grid).items():
        began = time.perf_counter()
        worlds[name] = planning_world(obstacles, footprint)
        build[name] = time.perf_counter() - began
    times = {name: [] for name in worlds}
    lengths = {name: 0.0 for name in worlds}
    for a, b in queries(worlds["cover"], plans, seed + 1):
        for name, world in worlds.items():
            began = time.perf_counter()
            path = plan(world, a, b)
            times[name].append(time.perf_counter() - began)
            lengths[name] += path.polyline.length
    for name, world in worlds.items():
        print(f"{name}: {len(world.pieces)} pieces; World {build[name]:.3f} s; first plan "
              f"{times[name][0]:.3f} s; warm plans median {statistics.median(times[name][1:]):.3f}"
              f" s, max {max(times[name][1:]):.3f} s; length sum {lengths[name]:.2f} m")


def graph_builds(obstacles, footprint: Footprint, count: int) -> None:
    """The map graph's build CPU (tangent_graph.prepare) on fresh Worlds, as pipeline.map_graph
    builds it."""
    for _ in range(count):
        began = time.process_time()
        world = World((0.0, 0.0), (WIDTH_M, HEIGHT_M), obstacles, footprint, 0.0)
        world = world.with_clearance(CLEARANCE + MARGIN)
        world_s, began = time.process_time() - began, time.process_time()
        tangent_graph.prepare(world)
        static = tangent_graph.static_graph(world)
        print(f"map World: {len(world.cores)} configuration-space pieces in {world_s:.3f} s CPU; "
              f"graph: {len(static.circles.radius)} exposed circles, {len(static.tangents.a)} "
              f"tangents, built in {time.process_time() - began:.3f} s CPU")


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--plans", type=int, default=20)
    options.add_argument("--footprint", choices=("body", "disc"), default="disc")
    options.add_argument("--seed", type=int, default=0)
    options.add_argument("--no-optimum", action="store_true")
    options.add_argument("--validated", type=int, default=0,
                         help="then this many of the plans again, direct validated in MuJoCo "
                              "(sim/neighbourhood.py at work)")
    options.add_argument("--compare-pieces", action="store_true")
    options.add_argument("--build", type=int, default=0,
                         help="only build the map's planning graph this many times (CPU)")
    options.add_argument("--added", type=int, default=0,
                         help="then this many of the pairs again, each with boxes added inline "
                              "across its map-only path (the cached map graph extended)")
    options.add_argument("--repeat", type=int, default=3,
                         help="each added plan and its map-only plan this many times, in turns")
    args = options.parse_args()
    grid = warehouse(args.seed)
    image = pgm(grid)
    if args.compare_pieces:
        compare_pieces(ros_map.occupancy_map(MAP_YAML, image), footprint_of(args.footprint)[1],
                       args.plans, args.seed)
        return
    began = time.perf_counter()
    obstacles = ros_map.obstacles_from_map_server(MAP_YAML, image)
    convert_s = time.perf_counter() - began
    print(f"warehouse {WIDTH_M:g} m x {HEIGHT_M:g} m at {RESOLUTION} m: {grid.shape[1]} x "
          f"{grid.shape[0]} px, PGM {len(image) / 1e6:.2f} MB, base64 "
          f"{len(base64.b64encode(image)) / 1e6:.2f} MB; {len(obstacles)} obstacle pieces")
    print(f"conversion (ros_map, in process): {convert_s:.3f} s")
    spec, footprint = footprint_of(args.footprint)
    if args.build:
        graph_builds(obstacles, footprint, args.build)
        return
    world = planning_world(obstacles, footprint)
    pairs = queries(world, args.plans, args.seed + 1)
    cells = shapely.STRtree([shapely.box(*o.min, *o.max) for o in obstacles])
    graph = None
    if args.footprint == "disc" and not args.no_optimum:
        began = time.perf_counter()
        graph = lower_bound_graph(world)
        print(f"lower-bound visibility graph: {len(graph[0])} corners, {len(graph[1])} edges, "
              f"{time.perf_counter() - began:.1f} s")
    data = tempfile.TemporaryDirectory()
    with serve(workers=1, queue_size=4, fleet_settings=FleetSettings(data_dir=data.name)) as (
            url, _):
        upload = {"format": "ros", "yaml": MAP_YAML,
                  "image_base64": base64.b64encode(image).decode()}
        began = time.perf_counter()
        put = httpx.put(f"{url}/v1/maps/warehouse", json=upload, timeout=60)
        upload_s = time.perf_counter() - began
        assert put.status_code == 201, put.text
        print(f"upload PUT /v1/maps/warehouse (base64, JSON, conversion, database): "
              f"{upload_s:.3f} s -> version {put.json()['version']}")
        totals, planning, planning_first, ratios, margins = [], [], [], [], []
        first_request = math.nan
        over, paths = [], []
        for k, (a, b) in enumerate(pairs):
            body = {"start": {"x": float(a[0]), "y": float(a[1])},
                    "goal": {"x": float(b[0]), "y": float(b[1])}, "clearance": CLEARANCE,
                    "execution_margin": MARGIN, "robot": {"footprint": spec},
                    "controllers": ["direct"], "validate": False, "map": {"id": "warehouse"}}
            began = time.perf_counter()
            answer = httpx.post(f"{url}/v1/plans", json=body, timeout=120)
            total = time.perf_counter() - began
            if answer.status_code != 200:
                print(f"  plan {k}: {answer.status_code} {answer.json()['code']}: "
                      f"{answer.json()['detail']}")
                continue
            path = answer.json()["path"]
            points = np.array(path["waypoints"])
            if args.footprint == "disc":
                _, gap = cells.query_nearest(shapely.LineString(points), return_distance=True)
                margin = float(gap[0]) - DISC_RADIUS - CLEARANCE
            else:
                margin = body_clearance(points, footprint, 0.0, cells) - CLEARANCE
            ratio = math.nan if graph is None else path["length"] / lower_bound(graph, a, b)
            optimum = path["optimum_length_m"]
            (totals if k else [None]).append(total)
            first_request = total if k == 0 else first_request
            (planning if k else planning_first).append(path["planning_time_s"])
            ratios.append(ratio)
            margins.append(margin)
            over.append(math.nan if optimum is None else path["length"] / optimum)
            paths.append((body, points))
            print(f"  plan {k}: {path['length']:.2f} m, {path['vertex_count']} vertices, "
                  f"request {total:.3f} s, planning {path['planning_time_s']:.3f} s, "
                  f"clearance margin {margin * 1000:+.2f} mm, length / lower bound {ratio:.4f}, "
                  f"/ geodesic {over[-1]:.5f}, {path['planner']}"
                  + ("  (first: builds the map's World and graph)" if k == 0 else ""))
            if k < args.validated:
                validated(url, body, k)
        added = [with_added(url, body, points, k, args.repeat) for k, (body, points)
                 in enumerate(paths[1:1 + args.added], 1)]
    # The service again on the same data directory: its worker is fresh, the graph's file is
    # there (service/planning/graph_files.py), the map's World is built again.
    with serve(workers=1, queue_size=4, fleet_settings=FleetSettings(data_dir=data.name)) as (
            url, _):
        began = time.perf_counter()
        answer = httpx.post(f"{url}/v1/plans", json=paths[0][0], timeout=120)
        reread = time.perf_counter() - began
        assert answer.status_code == 200, answer.text
    data.cleanup()
    first = planning_first[0] if planning_first else math.nan
    print(f"first plan on the fresh worker: request {first_request:.3f} s, planning "
          f"{first:.3f} s (it builds the map's World and graph, and writes the graph)")
    print(f"first plan on a fresh worker once the graph is written: request {reread:.3f} s "
          "(it builds the map's World and reads the graph)")
    print(f"warm, after the first: request median {statistics.median(totals):.3f} s, max "
          f"{max(totals):.3f} s; planning median {statistics.median(planning):.3f} s")
    print(f"least clearance margin {min(margins) * 1000:+.3f} mm over {len(margins)} plans")
    good = [r for r in over if math.isfinite(r)]
    if good:
        print(f"length / the returned geodesic (optimum_length_m): median "
              f"{statistics.median(good):.5f}, max {max(good):.5f} over {len(good)} plans")
    if added:
        alone, extended = zip(*added, strict=True)
        paired = [a / p for p, a in added]
        print(f"with boxes added inline ({args.repeat} times each, in turns with the map-only "
              f"plan): planning median {statistics.median(extended):.3f} s against "
              f"{statistics.median(alone):.3f} s map-only; pair by pair median "
              f"{statistics.median(paired):.2f}x, max {max(paired):.2f}x")
    if graph is not None:
        good = [r for r in ratios if math.isfinite(r)]
        print(f"length / lower bound on the optimum: median {statistics.median(good):.4f}, "
              f"max {max(good):.4f}, within 1.01: {sum(r <= 1.01 for r in good)}/{len(good)}")


if __name__ == "__main__":
    main()
