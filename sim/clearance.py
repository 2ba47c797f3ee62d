"""Least distance between the simulated body and the obstacles, by MuJoCo's own distance query.

The body is what sim/model.py builds: the chassis box and the 64 sphere rollers (their union is
the wheel as it is at that instant, inside the stadium planning uses by at most 0.5 mm: the
scallops between spheres and the end roller off 90 degrees by up to half a pitch). Obstacles
are 0.3 m tall prisms and cylinders standing on the floor, taller than the body, so the 3-D
distance MuJoCo returns is the distance in the plan. `mj_geomDistance` costs about 1 us a pair;
a pair is asked only when a cheap bound (centre distances minus bounding radii in the plane)
says it could beat the least distance found so far, and then with that as `distmax`.

A point obstacle (radius 0) is a POINT_OBSTACLE_RADIUS post in the model, so it can be touched;
the distance to the point is the distance to the post plus that radius (exact for convex geoms
that do not overlap the post).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from planners.footprint import Footprint
from planners.kinematics import Robot
from sim.model import POINT_OBSTACLE_RADIUS

# Robot geoms stay within 9 cm above or below the chassis frame (rollers, sprung hubs); tilted
# up to 20 degrees (beyond, the run has failed as tipped over) they move out by under 4 cm.
REACH_SLACK_M = 0.04


@dataclass(frozen=True)
class Probe:
    """The geoms to measure and their bounds in the plane, read once per run."""

    robot_geoms: np.ndarray  # (G,) chassis box and rollers
    robot_bounds: np.ndarray  # (G,) bounding radius about each geom's centre
    reach: float  # bounds every robot geom's extent from the chassis frame's origin, in the plane
    obstacle_geoms: np.ndarray  # (K,)
    obstacle_xy: np.ndarray  # (K, 2) centres (obstacles do not move)
    obstacle_bounds: np.ndarray  # (K,) bounding radius in the plane about the centre
    obstacle_offsets: np.ndarray  # (K,) added to MuJoCo's distance: a point's post radius
    chassis: int  # body id


def probe(model: mujoco.MjModel, robot: Robot, obstacle_geoms: np.ndarray,
          point_obstacles: np.ndarray) -> Probe:
    """Bounds for the robot's colliding geoms and the given obstacle geoms (static, in bodies at
    the origin, so their model pose is their place); `point_obstacles` marks the posts that
    stand for radius-0 obstacles."""
    chassis = model.body("chassis").id
    geoms = np.array([g for g in range(model.ngeom)
                      if model.body_rootid[model.geom_bodyid[g]] == chassis
                      and model.geom_contype[g]], dtype=int)
    bounds = []
    for g in obstacle_geoms:
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = model.geom_dataid[g]
            first, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            turn = np.zeros(9)
            mujoco.mju_quat2Mat(turn, model.geom_quat[g])
            verts = model.mesh_vert[first:first + count] @ turn.reshape(3, 3).T
            bounds.append(float(np.max(np.linalg.norm(verts[:, :2], axis=1))))
        else:  # an upright cylinder
            bounds.append(float(model.geom_size[g][0]))
    return Probe(
        robot_geoms=geoms,
        robot_bounds=model.geom_rbound[geoms].copy(),
        reach=Footprint.body(robot).reach + REACH_SLACK_M,
        obstacle_geoms=np.asarray(obstacle_geoms, dtype=int),
        obstacle_xy=model.geom_pos[obstacle_geoms][:, :2].copy(),
        obstacle_bounds=np.array(bounds, dtype=float),
        obstacle_offsets=np.where(point_obstacles, POINT_OBSTACLE_RADIUS, 0.0),
        chassis=chassis,
    )


class Tracker:
    """The least body-obstacle distance over a run so far (inf without obstacles).

    While the chassis stays within `slack` of where it was last checked, no obstacle can be
    nearer than the least found (each obstacle's bound, with a reach that holds at any heading,
    falls at most as fast as the chassis moves), so the check costs one distance.
    """

    def __init__(self, model: mujoco.MjModel, p: Probe) -> None:
        self.model, self.p = model, p
        self.least = math.inf
        self._anchor = np.zeros(2)
        self._slack = -math.inf

    def update(self, data: mujoco.MjData) -> None:
        p = self.p
        centre = data.xpos[p.chassis][:2]
        if not len(p.obstacle_geoms) or math.dist(centre, self._anchor) < self._slack:
            return
        gaps = (np.linalg.norm(p.obstacle_xy - centre, axis=1) - p.reach - p.obstacle_bounds
                + p.obstacle_offsets)
        best = self.least
        near = np.flatnonzero(gaps < best)
        xy = data.geom_xpos[p.robot_geoms][:, :2] if len(near) else None
        for k in near:
            bound = (np.linalg.norm(xy - p.obstacle_xy[k], axis=1) - p.robot_bounds
                     - p.obstacle_bounds[k] + p.obstacle_offsets[k])
            offset = float(p.obstacle_offsets[k])
            for i in np.argsort(bound):
                if bound[i] >= best:  # sorted: no later geom can be nearer
                    break
                distance = mujoco.mj_geomDistance(self.model, data, int(p.robot_geoms[i]),
                                                  int(p.obstacle_geoms[k]), best - offset, None)
                best = min(best, distance + offset)
        self.least = best
        self._anchor = centre.copy()
        self._slack = float(np.min(gaps)) - best
