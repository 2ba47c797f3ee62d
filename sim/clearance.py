"""Least distance between the simulated body and the obstacles, by MuJoCo's own distance query.

The body is what sim/model.py builds: the chassis box and the 64 sphere rollers (their union is
the wheel as it is at that instant, inside the stadium planning uses by at most 0.5 mm: the
scallops between spheres and the end roller off 90 degrees by up to half a pitch). Obstacles
are 0.3 m tall prisms and cylinders standing on the floor, taller than the body, so the 3-D
distance MuJoCo returns is the distance in the plan. `mj_geomDistance` costs about 0.5 us a
pair; a pair is asked only when a lower bound in the plane says it could beat the least
distance found so far, and then with that as `distmax`.

The bounds come in two stages. A read against an obstacle: half-planes, every point x of the
plane being at least max_n (n . x - h(n)) from an obstacle whose points all have n . o <= h(n),
over the obstacle's edge normals (exact beside an edge) and DIRECTIONS fixed ones (off a corner
or a circle, within 0.5 % of the distance), taken at the least of a rectangle about the chassis
holding every geom (a batch's far pieces are first bounded off by one disc holding all its
reads; the rectangle is taken only where a disc about the chassis does not rule the piece out).
A robot geom against an obstacle, for the candidates that pass: the half-planes at its centre
less its bounding radius, and where that lets the pair through, the exact distance in the plane
from a sphere's centre to the obstacle's outline, less its radius; a box by its exact support.
On a comb of 996 pieces beside the path this asked MuJoCo 12 pairs in a run where a bounding
sphere for the chassis had asked 58 000.

The reads are bounded in batches (Tracker): a read keeps the robot geoms' poses, and every
BATCH reads (and whenever the least is asked) the kept reads are bounded together and their
pairs asked nearest bound first. The least is the one a check at every read finds, since a
pair whose bound is not below the least found so far cannot lower it, whenever it is asked;
but while the body closes on an obstacle, which a check at every read must follow one read at
a time, a batch asks its nearest read first and the rest are bounded off. Measured on 19
validations (the README example plain, pushed, with wheel noise, on slip and mpc open loop;
bench/service.py's full case; a post passed 2 cm off the line), the two alternated, a busy
machine: a check at every read (skipped while a box about
the chassis, allowing for tilt, stayed clear) cost 65-69 us a read and asked 45 850 pairs with
16 fixed directions; batches of 32 cost 45-47 us and ask 15 168 with 32 (30 760 with 16), every
result the same to the bit.

A point obstacle (radius 0) is a POINT_OBSTACLE_RADIUS post in the model, so it can be touched;
the distance to the point is the distance to the post plus that radius (exact for convex geoms
that do not overlap the post).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np
import shapely

from planners.geometry.world import World
from planners.robot.body import Robot
from sim.model import POINT_OBSTACLE_RADIUS, compiled, obstacle_geoms, robot_geoms

DIRECTIONS = 32  # fixed bound directions, 11.25 degrees apart: a bound >= cos(5.625) = 99.5 %
BATCH = 32  # reads bounded together (a read keeps 73 geoms' poses: 7 kB)
CANDIDATES = 64  # (read, obstacle) pairs whose geoms are bounded at once (64 x E x 65 floats)


@dataclass(frozen=True)
class Probe:
    """The geoms to measure and their bounds in the plane, read once per run."""

    robot_geoms: np.ndarray  # (G,) chassis box and rollers
    robot_bounds: np.ndarray  # (G,) bounding radius about each geom's centre
    boxes: np.ndarray  # (B,) which of robot_geoms are boxes (the chassis): bounded as boxes
    box_sizes: np.ndarray  # (B, 3) their half sizes
    obstacle_geoms: np.ndarray  # (K,)
    # (K, E, 3): unit bound directions n (repeated to E) and -h(n), where points o of the
    # obstacle have n . o <= h(n); one matrix product bounds every direction at once.
    planes: np.ndarray
    # (K, V, 2): each obstacle's convex outline in the plane, counter-clockwise, padded by
    # repeating its last corner (a cylinder's: its centre, `radii` its radius; a point's: 0).
    outlines: np.ndarray
    radii: np.ndarray  # (K,)
    meshes: np.ndarray  # (K,) bool: the outline is a polygon, not a cylinder's centre
    obstacle_offsets: np.ndarray  # (K,) added to MuJoCo's distance: a point's post radius


def _shapes(model: mujoco.MjModel, obstacle_geoms: np.ndarray,
            point_obstacles: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Per obstacle geom in the plane: its bound directions n and supports h(n) as rows
    (n, -h), its outline's corners and a radius. A cylinder: DIRECTIONS fixed directions, its
    centre and radius (a point's post: the point itself, radius 0, as the distance reported is
    to the point); a mesh: its edge normals and the fixed ones, its convex hull's corners. The
    meshes' hulls in one GEOS call (one call each cost 0.7 s for a comb's 996 pieces here)."""
    fixed = 2 * math.pi * np.arange(DIRECTIONS) / DIRECTIONS
    fixed = np.column_stack([np.cos(fixed), np.sin(fixed)])
    shapes: list = []
    meshes, corners = [], []
    for g, point in zip(obstacle_geoms.tolist(), point_obstacles.tolist(), strict=True):
        centre = model.geom_pos[g][:2]
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:  # an upright cylinder
            radius = 0.0 if point else float(model.geom_size[g][0])
            shapes.append((np.column_stack([fixed, -(fixed @ centre + radius)]),
                           centre[None, :], radius))
            continue
        mesh = model.geom_dataid[g]
        first, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        turn = np.zeros(9)
        mujoco.mju_quat2Mat(turn, model.geom_quat[g])
        corners.append((model.mesh_vert[first:first + count] @ turn.reshape(3, 3).T)[:, :2]
                       + centre)
        meshes.append(len(shapes))
        shapes.append(None)
    if meshes:
        owners = np.repeat(np.arange(len(corners)), [len(c) for c in corners])
        hulls = shapely.convex_hull(shapely.multipoints(np.vstack(corners), indices=owners))
        rings = shapely.get_exterior_ring(shapely.orient_polygons(hulls))  # counter-clockwise
        for at, ring in zip(meshes, rings, strict=True):
            ring = shapely.get_coordinates(ring)[:-1]
            edges = np.roll(ring, -1, axis=0) - ring
            normals = np.vstack([np.column_stack([edges[:, 1], -edges[:, 0]])
                                 / np.linalg.norm(edges, axis=1)[:, None], fixed])
            shapes[at] = (np.column_stack([normals, -np.max(normals @ ring.T, axis=1)]),
                          ring, 0.0)
    return shapes


def probe(model: mujoco.MjModel, obstacle_geoms: np.ndarray,
          point_obstacles: np.ndarray) -> Probe:
    """Bounds for the robot's colliding geoms and the given obstacle geoms (static, in bodies at
    the origin, so their model pose is their place); `point_obstacles` marks the posts that
    stand for radius-0 obstacles."""
    geoms = np.flatnonzero(robot_geoms(model) & (model.geom_contype != 0))
    shapes = _shapes(model, np.asarray(obstacle_geoms, dtype=int),
                     np.asarray(point_obstacles, dtype=bool))
    size = max([len(plane) for plane, _, _ in shapes], default=1)
    corners = max([len(outline) for _, outline, _ in shapes], default=1)
    rows, outlines = np.zeros((len(shapes), size, 3)), np.zeros((len(shapes), corners, 2))
    for k, (plane, outline, _) in enumerate(shapes):  # padded by repeating a row
        rows[k] = plane[0]
        rows[k, :len(plane)] = plane
        outlines[k] = outline[-1]
        outlines[k, :len(outline)] = outline
    return Probe(
        robot_geoms=geoms,
        robot_bounds=model.geom_rbound[geoms].copy(),
        boxes=np.flatnonzero(model.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_BOX),
        box_sizes=model.geom_size[geoms[model.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_BOX]],
        obstacle_geoms=np.asarray(obstacle_geoms, dtype=int),
        planes=rows,
        outlines=outlines,
        radii=np.array([radius for _, _, radius in shapes]),
        meshes=np.array([len(outline) > 1 for _, outline, _ in shapes], dtype=bool),
        obstacle_offsets=np.where(point_obstacles, POINT_OBSTACLE_RADIUS, 0.0),
    )


@functools.lru_cache(maxsize=8)
def scene_probe(robot: Robot, world: World) -> Probe:
    """The probe of `compiled(robot, world)`, kept beside it: a request's validations (one a
    controller) share one scene, and a disturbance changes friction or mass, never a geom's
    place or size."""
    model = compiled(robot, world)
    return probe(model, *obstacle_geoms(model, world))


def _bounds(points: np.ndarray, turns: np.ndarray, p: Probe, best: float) -> np.ndarray:
    """(reads x obstacles) lower bounds on the body's distance, inf where the batch's disc
    (holding every read's body) is bounded off `best`, so a far piece costs one bound a batch,
    not one a read. A read's: its disc about its first geom's centre (the chassis box's)
    holding every geom's bounding sphere, and where that does not rule the piece out, its
    rectangle along that geom's axis in the plane, holding every geom (spheres, and boxes by
    their support), whose least n . x - h(n) is n . c - |n . u| a - |n . v| b: beside a wall or
    a comb's teeth a disc falls short by the body's half length less its half width."""
    k = len(p.planes)
    centres = points[:, 0]  # (R, 3), z = 1
    offsets = points[:, :, :2] - centres[:, None, :2]
    spans = (np.linalg.norm(offsets, axis=2) + p.robot_bounds).max(axis=1)
    middle = np.append(centres[:, :2].mean(axis=0), 1.0)
    span = (np.linalg.norm(centres[:, :2] - middle[:2], axis=1) + spans).max()
    near = np.flatnonzero((p.planes @ middle).max(axis=1) - span < best)
    out = np.full((len(points), k), np.inf)
    if not len(near):
        return out.ravel()
    planes = p.planes[near]  # (N, E, 3)
    discs = np.einsum("rj,nej->rne", centres, planes).max(axis=2) - spans[:, None]
    out[:, near] = discs
    reads, pieces = np.nonzero(discs < best)  # the rectangle only where the disc lets through
    if not len(reads):
        return out.ravel()
    along = turns[:, 0, [0, 3]] / np.linalg.norm(turns[:, 0, [0, 3]], axis=1)[:, None]
    across = np.column_stack([-along[:, 1], along[:, 0]])
    boxes = turns[:, p.boxes].reshape(len(points), len(p.boxes), 3, 3)[:, :, :2, :]
    reach = []
    for axis in (along, across):
        extent = np.broadcast_to(p.robot_bounds, offsets.shape[:2]).copy()
        extent[:, p.boxes] = np.einsum("rbj,bj->rb", np.abs(np.einsum("ri,rbij->rbj", axis,
                                                                      boxes)), p.box_sizes)
        reach.append((np.abs(np.einsum("rgi,ri->rg", offsets, axis)) + extent).max(axis=1))
    chosen = planes[pieces]  # (M, E, 3)
    rectangles = (np.einsum("mj,mej->me", centres[reads], chosen)
                  - reach[0][reads, None] * np.abs(np.einsum("mi,mei->me", along[reads],
                                                             chosen[:, :, :2]))
                  - reach[1][reads, None] * np.abs(np.einsum("mi,mei->me", across[reads],
                                                             chosen[:, :, :2]))).max(axis=1)
    out[reads, near[pieces]] = np.maximum(discs[reads, pieces], rectangles)
    return out.ravel()


def _outline_distances(centres: np.ndarray, p: Probe, obstacles: np.ndarray) -> np.ndarray:
    """(M,): the distance in the plane from each of M geom centres to its obstacle's outline
    (0 inside a polygon; less the radius for a cylinder), exact: a lower bound on the 3-D
    distance from the centre to the upright prism or cylinder."""
    start = p.outlines[obstacles]  # (M, V, 2)
    side = np.roll(start, -1, axis=1) - start
    off = centres[:, None] - start
    squared = np.einsum("mvi,mvi->mv", side, side)
    along = np.clip(np.einsum("mvi,mvi->mv", off, side) / np.where(squared > 0, squared, 1.0),
                    0.0, 1.0)
    gaps = np.linalg.norm(off - along[..., None] * side, axis=2).min(axis=1)
    inside = (side[..., 0] * off[..., 1] - side[..., 1] * off[..., 0] >= 0).all(axis=1)
    return np.where(inside & p.meshes[obstacles], 0.0, gaps) - p.radii[obstacles]


def _box_bounds(centres: np.ndarray, turns: np.ndarray, sizes: np.ndarray,
                planes: np.ndarray) -> np.ndarray:
    """(C, B): lower bounds on the distance from C candidates' B boxes (centres with z = 1,
    rotation matrices, half sizes) to their obstacle: over its bound directions n, the box's
    least n . x, n . c less its support sum_j |n . R e_j| s_j (exact for a tilted box), less
    h(n). A bounding sphere would fall short by the chassis's half diagonal less its half
    width, and every piece beside the body would be asked of MuJoCo."""
    turns = turns.reshape(*turns.shape[:2], 3, 3)[:, :, :2, :]  # world x, y rows of R
    lift = np.einsum("cei,cbi->cbe", planes, centres)
    along = np.einsum("cei,cbij->cbej", planes[:, :, :2], turns)  # n . R e_j
    return (lift - np.einsum("cbej,bj->cbe", np.abs(along), sizes)).max(axis=2)


class Tracker:
    """The least body-obstacle distance over a run's reads so far (inf without obstacles):
    `update` reads, `least` answers (bounding the reads kept, see the module's note)."""

    def __init__(self, model: mujoco.MjModel, p: Probe) -> None:
        self.model, self.p = model, p
        self._least = math.inf
        self._data: mujoco.MjData | None = None
        self._kept = 0
        # A read copies the run of geoms from the first robot geom to the last (two slices
        # cost less than picking the geoms out), hubs included; `_bound` picks them.
        self._run = slice(int(p.robot_geoms.min(initial=0)), int(p.robot_geoms.max(initial=0)) + 1)
        self._picked = p.robot_geoms - self._run.start
        size = self._run.stop - self._run.start
        self._xpos, self._xmat = np.empty((BATCH, size, 3)), np.empty((BATCH, size, 9))

    def update(self, data: mujoco.MjData) -> None:
        """Keep this read (the robot geoms' poses in `data`)."""
        if not len(self.p.obstacle_geoms):
            return
        self._data = data
        self._xpos[self._kept] = data.geom_xpos[self._run]
        self._xmat[self._kept] = data.geom_xmat[self._run]
        self._kept += 1
        if self._kept == BATCH:
            self._bound()

    @property
    def least(self) -> float:
        if self._kept:
            self._bound()
        return self._least

    def _bound(self) -> None:
        """Lower the least by the kept reads' pairs that can: the (read, obstacle) candidates
        in order of their disc's bound, CANDIDATES at a time (so that the geoms' bounds take
        bounded memory whatever the count of obstacles), each one's pairs nearest bound first."""
        p, data = self.p, self._data
        xpos, xmat = self._xpos[:self._kept, self._picked], self._xmat[:self._kept, self._picked]
        self._kept = 0
        k, e, _ = p.planes.shape
        points = xpos.copy()  # z becomes the 1 that adds -h(n)
        points[:, :, 2] = 1.0
        best = self._least
        discs = _bounds(points, xmat, p, best)
        candidates = np.flatnonzero(discs < best)
        if not len(candidates):
            return
        candidates = candidates[np.argsort(discs[candidates], kind="stable")]
        geoms = p.robot_geoms.tolist()
        now = data.geom_xpos[self._run].copy(), data.geom_xmat[self._run].copy()
        for first in range(0, len(candidates), CANDIDATES):
            some = candidates[first:first + CANDIDATES]
            some = some[discs[some] < best]
            if not len(some):  # in order: none after them can be nearer
                break
            reads, obstacles = np.divmod(some, k)
            # Half-planes at each geom's sphere first; where they let a pair through, a
            # sphere's exact outline distance and a box's support bound.
            bounds = ((p.planes[obstacles] @ points[reads].transpose(0, 2, 1)).max(axis=1)
                      - p.robot_bounds)
            bounds[:, p.boxes] = np.maximum(bounds[:, p.boxes], _box_bounds(
                points[reads][:, p.boxes], xmat[reads][:, p.boxes], p.box_sizes,
                p.planes[obstacles]))
            near, geom = np.nonzero(bounds < best)
            sphere = ~np.isin(geom, p.boxes)
            near, geom = near[sphere], geom[sphere]
            bounds[near, geom] = np.maximum(bounds[near, geom], _outline_distances(
                points[reads[near], geom, :2], p, obstacles[near]) - p.robot_bounds[geom])
            bounds = bounds.ravel()
            pairs = np.flatnonzero(bounds < best)
            for bound, at in sorted(zip(bounds[pairs].tolist(), pairs.tolist(), strict=True)):
                if bound >= best:  # sorted: no later pair can be nearer
                    break
                candidate, geom = divmod(at, len(geoms))
                read, obstacle = int(reads[candidate]), int(obstacles[candidate])
                data.geom_xpos[geoms[geom]] = xpos[read, geom]  # the pose as it was read
                data.geom_xmat[geoms[geom]] = xmat[read, geom]
                offset = float(p.obstacle_offsets[obstacle])
                distance = mujoco.mj_geomDistance(self.model, data, geoms[geom],
                                                  int(p.obstacle_geoms[obstacle]),
                                                  best - offset, None)
                best = min(best, distance + offset)
        data.geom_xpos[self._run], data.geom_xmat[self._run] = now
        self._least = best
