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
an edge) and DIRECTIONS fixed ones (off a corner or a circle, within 2 % of the distance). For
a robot geom that is its centre's bound less its bounding radius; for the whole body, a box
about the chassis frame that holds every robot geom at any wheel angle, grown by what a tilt
can add (its height times sin tilt, plus a second-order term, checked numerically to 25
degrees). Measured on generated worlds whose paths hug obstacles at the clearance (CPU time of
validate with and without the distance, alternated): bounds from bounding circles and a body
disc with a fixed 4 cm tilt allowance asked 44-52 thousand pairs a run and added 29-42 % to
it; these ask 1.3-4.5 thousand and add 18 % (past bench/sim.py's 6 obstacles 13-16 % -> 4-5 %),
most of it numpy's per-call cost, which is why the arrays are laid out for few calls.

A point obstacle (radius 0) is a POINT_OBSTACLE_RADIUS post in the model, so it can be touched;
the distance to the point is the distance to the post plus that radius (exact for convex geoms
that do not overlap the post).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
import shapely

from planners.robot.body import Robot, body_outline
from sim.model import HUB_TRAVEL, POINT_OBSTACLE_RADIUS, robot_geoms

DIRECTIONS = 16  # fixed bound directions, 22.5 degrees apart: a bound >= cos(11.25) = 98 %
# The box is grown for tilts up to this (or the tilt at the check, if more); a check made
# while the chassis is tilted further is not skipped.
TILT_COS = math.cos(math.radians(2.0))


@dataclass(frozen=True)
class Probe:
    """The geoms to measure and their bounds in the plane, read once per run."""

    robot_geoms: np.ndarray  # (G,) chassis box and rollers
    robot_bounds: np.ndarray  # (G,) bounding radius about each geom's centre
    half_extents: np.ndarray  # (2,) a box about the chassis frame holding every level geom
    height: float  # every robot geom lies within this above or below the chassis frame
    reach: float  # the box's corner distance from the frame's origin
    obstacle_geoms: np.ndarray  # (K,)
    # (K, E, 3): unit bound directions n (repeated to E) and -h(n), where points o of the
    # obstacle have n . o <= h(n); one matrix product bounds every direction at once.
    planes: np.ndarray
    obstacle_offsets: np.ndarray  # (K,) added to MuJoCo's distance: a point's post radius
    chassis: int  # body id

    def tilt_allowance(self, cos_tilt: float) -> float:
        """How far a tilt moves any robot geom's point in the plane from where the level body
        at the same heading has it, at most: height sin t for the vertical offsets and, for the
        box's turn out of the plane, reach times a matrix norm of second order in t (under
        2 (1 - cos t) up to 30 degrees; validate gives up on a run beyond 20)."""
        return self.height * math.sqrt(max(0.0, 1 - cos_tilt ** 2)) + 2 * self.reach * (
            1 - cos_tilt)


def _half_planes(model: mujoco.MjModel, g: int, point: bool) -> tuple[np.ndarray, np.ndarray]:
    """Bound directions and supports of obstacle geom g in the plane (a point's post: the point
    itself, as the distance reported is to the point)."""
    fixed = 2 * math.pi * np.arange(DIRECTIONS) / DIRECTIONS
    fixed = np.column_stack([np.cos(fixed), np.sin(fixed)])
    centre = model.geom_pos[g][:2]
    if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:  # an upright cylinder
        radius = 0.0 if point else float(model.geom_size[g][0])
        return fixed, fixed @ centre + radius
    mesh = model.geom_dataid[g]
    first, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    turn = np.zeros(9)
    mujoco.mju_quat2Mat(turn, model.geom_quat[g])
    xy = (model.mesh_vert[first:first + count] @ turn.reshape(3, 3).T)[:, :2] + centre
    ring = shapely.MultiPoint(xy).convex_hull.exterior
    corners = np.asarray((ring if ring.is_ccw else ring.reverse()).coords)[:-1]
    edges = np.roll(corners, -1, axis=0) - corners
    normals = np.vstack([np.column_stack([edges[:, 1], -edges[:, 0]])
                         / np.linalg.norm(edges, axis=1)[:, None], fixed])
    return normals, np.max(normals @ corners.T, axis=1)


def probe(model: mujoco.MjModel, robot: Robot, obstacle_geoms: np.ndarray,
          point_obstacles: np.ndarray) -> Probe:
    """Bounds for the robot's colliding geoms and the given obstacle geoms (static, in bodies at
    the origin, so their model pose is their place); `point_obstacles` marks the posts that
    stand for radius-0 obstacles."""
    chassis = model.body("chassis").id
    geoms = np.flatnonzero(robot_geoms(model) & (model.geom_contype != 0))
    planes = [_half_planes(model, int(g), bool(point))
              for g, point in zip(obstacle_geoms, point_obstacles, strict=True)]
    size = max([len(n) for n, _ in planes], default=1)
    rows = np.zeros((len(planes), size, 3))
    for k, (n, h) in enumerate(planes):  # padded by repeating the first direction
        rows[k] = [*n[0], -h[0]]
        rows[k, :len(n)] = np.column_stack([n, -h])
    # The outline planning uses holds the rollers at any wheel angle, and the chassis.
    parts = body_outline(robot).parts
    half = np.max([np.abs(np.asarray(p.core)).max(axis=0) + p.radius for p in parts], axis=0)
    return Probe(
        robot_geoms=geoms,
        robot_bounds=model.geom_rbound[geoms].copy(),
        half_extents=half,
        height=robot.wheel_radius + HUB_TRAVEL,  # the rollers' bottom with the hub sprung up
        reach=float(np.hypot(*half)),
        obstacle_geoms=np.asarray(obstacle_geoms, dtype=int),
        planes=rows,
        obstacle_offsets=np.where(point_obstacles, POINT_OBSTACLE_RADIUS, 0.0),
        chassis=chassis,
    )


class Tracker:
    """The least body-obstacle distance over a run so far (inf without obstacles).

    While the chassis frame has moved less than `slack` since it was last checked (its move
    plus `reach` times its turn) and is tilted no further than the check allowed for, no
    obstacle can be nearer than the least found (each obstacle's bound falls at most that
    fast), so the check costs a few arithmetic operations.
    """

    def __init__(self, model: mujoco.MjModel, p: Probe) -> None:
        self.model, self.p = model, p
        self.least = math.inf
        self._anchor = (0.0, 0.0, 0.0)  # x, y, heading
        self._slack = -math.inf
        self._tilt_cos = 1.0  # the tilt the last check's bounds allow for
        # Python lists for the loop over pairs, and the level box's corners in its frame.
        self._geoms, self._obstacles = p.robot_geoms.tolist(), p.obstacle_geoms.tolist()
        self._offsets = p.obstacle_offsets.tolist()
        # (3, E K), direction-major, so both reductions below run across whole rows: numpy's
        # reductions along a short inner axis cost 12 us each here, across rows about 2.
        self._columns = p.planes.transpose(1, 0, 2).reshape(-1, 3).T
        hx, hy = p.half_extents.tolist()
        self._box = ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))

    def update(self, data: mujoco.MjData) -> None:
        p = self.p
        x, y, _ = data.xpos[p.chassis].tolist()
        ux, _, _, uy, _, _, _, _, tilt = data.xmat[p.chassis].tolist()
        heading = math.atan2(uy, ux)
        moved = math.hypot(x - self._anchor[0], y - self._anchor[1]) + p.reach * abs(
            math.remainder(heading - self._anchor[2], math.tau))
        if not self._obstacles or (moved < self._slack and tilt >= self._tilt_cos):
            return
        # The level box at this heading lies beyond n . o = h(n) by at least the least of
        # n . corner - h(n) over its corners; less what the tilt can add.
        tilt_cos = min(tilt, TILT_COS)
        c, s = math.cos(heading), math.sin(heading)
        corners = [(x + c * bx - s * by, y + s * bx + c * by, 1.0) for bx, by in self._box]
        k, e, _ = p.planes.shape
        gaps = (np.array(corners) @ self._columns).min(axis=0).reshape(e, k).max(axis=0) \
            - p.tilt_allowance(tilt_cos)
        best = self.least
        near = np.flatnonzero(gaps < best)
        if len(near):
            points = data.geom_xpos[p.robot_geoms]  # a copy: z becomes the 1 that adds -h(n)
            points[:, 2] = 1.0
            bounds = ((p.planes[near] @ points.T).max(axis=1) - p.robot_bounds).ravel()
            pairs = np.flatnonzero(bounds < best)
            for bound, at in sorted(zip(bounds[pairs].tolist(), pairs.tolist(), strict=True)):
                if bound >= best:  # sorted: no later pair can be nearer
                    break
                obstacle, geom = divmod(at, len(self._geoms))
                offset = self._offsets[near[obstacle]]
                distance = mujoco.mj_geomDistance(self.model, data, self._geoms[geom],
                                                  self._obstacles[near[obstacle]],
                                                  best - offset, None)
                best = min(best, distance + offset)
        self.least = best
        self._anchor = (x, y, heading)
        self._slack = float(gaps.min()) - best
        self._tilt_cos = tilt_cos
