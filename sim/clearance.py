"""Least distance between the simulated body and the obstacles, by MuJoCo's own distance query.

The body is what sim/model.py builds: the chassis box and the 64 sphere rollers (their union is
the wheel as it is at that instant, inside the stadium planning uses by at most 0.5 mm: the
scallops between spheres and the end roller off 90 degrees by up to half a pitch). Obstacles
are 0.3 m tall prisms and cylinders standing on the floor, taller than the body, so the 3-D
distance MuJoCo returns is the distance in the plan. `mj_geomDistance` costs about 0.5 us a
pair; a pair is asked only when a lower bound in the plane says it could beat the least
distance found so far, and then with that as `distmax`.

The bounds are half-planes: every point x of the plane is at least max_n (n . x - h(n)) from an
obstacle whose points all have n . o <= h(n), over the obstacle's edge normals (exact beside
an edge) and DIRECTIONS fixed ones (off a corner or a circle, within 0.5 % of the distance). For
a robot geom that is its centre's bound less its bounding radius; for the whole body at a read,
a disc about one geom's centre that holds every geom's bounding sphere.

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
    obstacle_geoms: np.ndarray  # (K,)
    # (K, E, 3): unit bound directions n (repeated to E) and -h(n), where points o of the
    # obstacle have n . o <= h(n); one matrix product bounds every direction at once.
    planes: np.ndarray
    obstacle_offsets: np.ndarray  # (K,) added to MuJoCo's distance: a point's post radius


def _half_planes(model: mujoco.MjModel, obstacle_geoms: np.ndarray,
                 point_obstacles: np.ndarray) -> list[np.ndarray]:
    """Per obstacle geom, its bound directions n and supports h(n) in the plane, rows (n, -h):
    a cylinder's DIRECTIONS fixed ones (a point's post: the point itself, as the distance
    reported is to the point), a mesh's edge normals and the fixed ones. The meshes' convex
    hulls in one GEOS call (one call each cost 0.7 s for a comb's 996 pieces here)."""
    fixed = 2 * math.pi * np.arange(DIRECTIONS) / DIRECTIONS
    fixed = np.column_stack([np.cos(fixed), np.sin(fixed)])
    rows: list[np.ndarray | None] = []
    meshes, corners = [], []
    for g, point in zip(obstacle_geoms.tolist(), point_obstacles.tolist(), strict=True):
        centre = model.geom_pos[g][:2]
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:  # an upright cylinder
            radius = 0.0 if point else float(model.geom_size[g][0])
            rows.append(np.column_stack([fixed, -(fixed @ centre + radius)]))
            continue
        mesh = model.geom_dataid[g]
        first, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        turn = np.zeros(9)
        mujoco.mju_quat2Mat(turn, model.geom_quat[g])
        corners.append((model.mesh_vert[first:first + count] @ turn.reshape(3, 3).T)[:, :2]
                       + centre)
        meshes.append(len(rows))
        rows.append(None)
    if meshes:
        owners = np.repeat(np.arange(len(corners)), [len(c) for c in corners])
        hulls = shapely.convex_hull(shapely.multipoints(np.vstack(corners), indices=owners))
        rings = shapely.get_exterior_ring(shapely.orient_polygons(hulls))  # counter-clockwise
        for at, ring in zip(meshes, rings, strict=True):
            ring = shapely.get_coordinates(ring)[:-1]
            edges = np.roll(ring, -1, axis=0) - ring
            normals = np.vstack([np.column_stack([edges[:, 1], -edges[:, 0]])
                                 / np.linalg.norm(edges, axis=1)[:, None], fixed])
            rows[at] = np.column_stack([normals, -np.max(normals @ ring.T, axis=1)])
    return rows


def probe(model: mujoco.MjModel, obstacle_geoms: np.ndarray,
          point_obstacles: np.ndarray) -> Probe:
    """Bounds for the robot's colliding geoms and the given obstacle geoms (static, in bodies at
    the origin, so their model pose is their place); `point_obstacles` marks the posts that
    stand for radius-0 obstacles."""
    geoms = np.flatnonzero(robot_geoms(model) & (model.geom_contype != 0))
    planes = _half_planes(model, np.asarray(obstacle_geoms, dtype=int),
                          np.asarray(point_obstacles, dtype=bool))
    size = max([len(r) for r in planes], default=1)
    rows = np.zeros((len(planes), size, 3))
    for k, plane in enumerate(planes):  # padded by repeating the first direction
        rows[k] = plane[0]
        rows[k, :len(plane)] = plane
    return Probe(
        robot_geoms=geoms,
        robot_bounds=model.geom_rbound[geoms].copy(),
        obstacle_geoms=np.asarray(obstacle_geoms, dtype=int),
        planes=rows,
        obstacle_offsets=np.where(point_obstacles, POINT_OBSTACLE_RADIUS, 0.0),
    )


@functools.lru_cache(maxsize=8)
def scene_probe(robot: Robot, world: World) -> Probe:
    """The probe of `compiled(robot, world)`, kept beside it: a request's validations (one a
    controller) share one scene, and a disturbance changes friction or mass, never a geom's
    place or size."""
    model = compiled(robot, world)
    return probe(model, *obstacle_geoms(model, world))


def _bounds(points: np.ndarray, radii: np.ndarray, planes: np.ndarray,
            best: float) -> np.ndarray:
    """(reads x obstacles) lower bounds on the body's distance: each read's disc about its
    first geom's centre, holding every geom's sphere; inf where the batch's own disc, holding
    every read's, is bounded off `best` (so a far piece costs one bound a batch, not a read)."""
    k = len(planes)
    centres = points[:, 0]  # (R, 3), z = 1
    spans = (np.linalg.norm(points[:, :, :2] - centres[:, None, :2], axis=2) + radii).max(axis=1)
    middle = np.append(centres[:, :2].mean(axis=0), 1.0)
    span = (np.linalg.norm(centres[:, :2] - middle[:2], axis=1) + spans).max()
    near = np.flatnonzero((planes @ middle).max(axis=1) - span < best)
    out = np.full((len(points), k), np.inf)
    if len(near):
        out[:, near] = np.einsum("rj,nej->rne", centres, planes[near]).max(axis=2) - spans[:, None]
    return out.ravel()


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
        discs = _bounds(points, p.robot_bounds, p.planes, best)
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
            bounds = ((p.planes[obstacles] @ points[reads].transpose(0, 2, 1)).max(axis=1)
                      - p.robot_bounds).ravel()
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
