"""MJCF for a mecanum robot with passive rollers, generated from Robot, plus World obstacles.

Each wheel is a hub on a sprung vertical slide (so all four keep ground contact over the roller
bumps) carrying a wheel on a velocity-actuated hinge, with ROLLERS overlapping sphere rollers on
hinges at 45 degrees to the axle. The roller directions are chosen per wheel so that the wheels
obey planners/kinematics: a roller's free axis at the contact is perpendicular to the direction
that wheel drives, e.g. FL drives (1, -1)/sqrt 2, so its bottom roller's axis is (1, 1)/sqrt 2.
"""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np
import shapely

from planners.geometry.world import World
from planners.robot.body import ROLLERS, Robot, chassis_half_width, roller_radius, roller_ring

# Contact and solver settings, each measured with bench/sim.py's 10.5 s schedule (CPU time,
# old and new alternated in one process) and its direction, Figure 11 and 10 m checks:
# 4 ms steps halve the cost of 2 ms ones (37x -> 60x real time in the open) and change nothing
# measurable: calibration gain 0.99523 against 0.99531, worst direction error at 45 degrees
# 0.370 against 0.370, Figure 11 within 0.03 degrees of the 2 ms figures. 5 ms (73x) is where
# the wheel servo's time constant (armature / kv = 5 ms) is one step: the calibration's loss
# fell from 0.76 to 0.02 mm/s, the 90-degree error rose from 0.003 to 0.15 degrees and the yaw
# drift on a 10 m diagonal from 0.01 to 0.2 degrees, so not that.
TIMESTEP = 0.004
ARENA_BASE_MB = 24  # MuJoCo's default (18 MB here) with room for the robot's contacts
ARENA_BYTES_PER_PAIR = 4.0  # the broad phase asked 1.85 B per pair of geoms at 2700 pieces
# PGS rather than Newton: with 4-8 roller contacts it converges in a few sweeps, while Newton
# builds and factors the 78-dof Hessian; 1.14-1.19x faster overall, every figure above the same
# to 0.002 degrees and 0.1 mm. CG was 2x slower than Newton, a dense Jacobian 2.2x slower,
# the pyramidal cone (with PGS) 1.9x slower and 0.3 degrees of yaw drift on 10 m runs.
SOLVER = "PGS"
# Left as they are, measured: the solver's tolerance (1e-6 instead of 1e-8) and an iteration
# cap of 4-10 saved nothing measurable (within 2 %: the solve stops after a few iterations
# anyway); noslip (2 iterations) cost 0.6 % for nothing the validation needs. MuJoCo's mid
# phase prunes the pieces within an obstacle body (see _obstacle_xml).
CHASSIS_MASS = 20.0
HUB_STIFFNESS = 2000.0  # N/m, per hub
HUB_DAMPING = 60.0
HUB_TRAVEL = 0.04  # m, the suspension's range either way
ACTUATOR_GAIN = 10.0  # N m per rad/s of wheel speed error
ACTUATOR_TORQUE = 6.0  # N m, the motor's limit
# Reflected inertia of a geared wheel motor, kg m^2. Chosen by measurement: at 1e-3 (a bare
# hub) the stiff velocity servo under implicitfast drove the chassis up to 50 % ahead of the
# wheels while accelerating; at 0.05 travel matches the wheels within 1-2 %.
WHEEL_ARMATURE = 0.05
OBSTACLE_HEIGHT = 0.3
CLUSTER_M = 1.0
MAX_OBSTACLE_BODIES = 64
# A radius-0 obstacle still needs a body to be touched: a 5 mm post (sim/clearance.py measures
# to its axis, so the reported distance is to the point).
POINT_OBSTACLE_RADIUS = 0.005
# MuJoCo refuses a mesh whose vertices are (nearly) coplanar, as the prism of a piece with no
# width is (a rectangle with a 1e-9 m side, a sliver triangle): a piece thinner than this is
# simulated as a thin box instead, its minimum rotated rectangle widened to this about its
# midline (and lengthened to it, if shorter). That adds at most half of it, 0.5 mm, to each
# side: well inside validation's 5 mm measurement tolerance, and towards contact, never away.
THIN_PIECE_M = 1e-3
WHEELS = {  # name: (x sign, y sign, roller axis at the contact in the body frame)
    "front_left": (1, 1, (1.0, -1.0)),
    "front_right": (1, -1, (1.0, 1.0)),
    "rear_left": (-1, 1, (1.0, 1.0)),
    "rear_right": (-1, -1, (1.0, -1.0)),
}
# Collision bits: the floor touches only rollers, obstacles touch rollers and the chassis
# (rollers touch nothing else: not each other, not the chassis). Rollers kept off obstacles
# too, so only the chassis box could touch them, saved 1 % past bench/sim.py's 6 obstacles (the
# broad phase already drops the far pairs) and would let a wheel run through a wall unseen.
# Explicit floor-roller <pair>s instead of the floor's bits: 0.94x the time in the open, 1.02x
# past the 6 obstacles, the same physics; not worth the 64 pairs.
FLOOR_BITS = 'contype="1" conaffinity="2"'
ROLLER_BITS = 'contype="2" conaffinity="0"'
CHASSIS_BITS = 'contype="4" conaffinity="0"'
OBSTACLE_BITS = 'contype="1" conaffinity="6"'


def _wheel_xml(robot: Robot, name: str, sx: int, sy: int, axis_xy) -> str:
    r = robot.wheel_radius
    rr, ring = roller_radius(robot), roller_ring(robot)  # the outline planning uses
    half_pitch = math.pi / ROLLERS
    # Off the bottom the drive direction turns with phi: lateral drive scales as 1 / sec(phi).
    # Rollers at atan(1 / mean sec(phi)), just under 45 degrees, make it right on average.
    mean_sec = math.log(1 / math.cos(half_pitch) + math.tan(half_pitch)) / half_pitch
    axis_xy = np.array([axis_xy[0], axis_xy[1] / mean_sec])
    ax, ay = axis_xy / np.linalg.norm(axis_xy)
    rollers = []
    for j in range(ROLLERS):
        phi = 2 * math.pi * j / ROLLERS
        pos = ring * np.array([math.sin(phi), 0.0, -math.cos(phi)])
        # In the rim's tangent plane, at (ax, ay) to the axle when at the bottom.
        axis = ax * np.array([math.cos(phi), 0.0, math.sin(phi)]) + ay * np.array([0, 1.0, 0])
        rollers.append(
            f'<body name="{name}_roller{j}" pos="{pos[0]:.6f} 0 {pos[2]:.6f}">'
            f'<joint name="{name}_roller{j}" type="hinge" axis="{axis[0]:.6f} {axis[1]:.6f} '
            f'{axis[2]:.6f}" damping="1e-5" armature="1e-6"/>'
            f'<geom type="sphere" size="{rr:.6f}" mass="0.02" {ROLLER_BITS} '
            f'friction="1 0.005 0.0001" condim="3"/></body>'
        )
    y = sy * robot.half_width
    return (
        f'<body name="{name}_hub" pos="{sx * robot.half_length:.6f} {y:.6f} 0">'
        f'<joint name="{name}_suspension" type="slide" axis="0 0 1" stiffness="{HUB_STIFFNESS}" '
        f'damping="{HUB_DAMPING}" range="-{HUB_TRAVEL} {HUB_TRAVEL}" limited="true"/>'
        f'<geom type="cylinder" size="0.01 0.01" mass="0.3" contype="0" conaffinity="0"/>'
        f'<body name="{name}" pos="0 0 0">'
        f'<joint name="{name}" type="hinge" axis="0 1 0" damping="0.01" '
        f'armature="{WHEEL_ARMATURE}"/>'
        f'<geom type="cylinder" size="{0.3 * r:.6f} 0.01" euler="90 0 0" mass="0.4" '
        f'contype="0" conaffinity="0"/>{"".join(rollers)}</body></body>'
    )


def _obstacle_xml(world: World) -> tuple[str, str]:
    """Meshes, and static bodies at the origin (so each geom's model pose is still its place)
    holding the obstacle geoms, one body per square of the plane (`_cells`). Why, measured
    (bench/sim.py --speed-only): MuJoCo's broad phase pairs bodies and its mid phase prunes the
    geoms within a pair by their bounding-volume tree. In the world body, with the infinite
    floor, every roller met every obstacle; one body per obstacle made the broad phase the cost
    among many pieces (1.4 of 1.8 ms a step among one comb's 996); one body for all of them
    made each of the robot's 74 bodies meet it (0.84x the speed past 6 obstacles)."""
    half = OBSTACLE_HEIGHT / 2
    geoms, meshes, centres = [], [], []
    for i, (cx, cy, radius) in enumerate(world.circles):
        geoms.append(f'<geom name="obstacle{i}" type="cylinder" pos="{cx} {cy} {half}" '
                     f'size="{max(radius, POINT_OBSTACLE_RADIUS)} {half}" {OBSTACLE_BITS}/>')
        centres.append((cx, cy))
    pieces = [p for p in world.pieces if p.polygon is not None]
    for j, piece in enumerate(pieces):
        xy = _prism_base(piece.polygon)
        verts = " ".join(f"{x} {y} {z}" for x, y in xy for z in (0.0, OBSTACLE_HEIGHT))
        meshes.append(f'<mesh name="piece{j}" vertex="{verts}"/>')
        geoms.append(f'<geom name="obstacle{len(world.circles) + j}" type="mesh" '
                     f'mesh="piece{j}" {OBSTACLE_BITS}/>')
        centres.append(xy.mean(axis=0))
    bodies = _cells(np.asarray(centres, dtype=float).reshape(-1, 2))
    return "".join(meshes), "".join(
        "<body>" + "".join(geoms[k] for k in members) + "</body>" for members in bodies)


def _cells(centres: np.ndarray) -> list[np.ndarray]:
    """The geoms (by index) grouped by the CLUSTER_M square their centre lies in, the square
    doubled until there are at most MAX_OBSTACLE_BODIES groups; in the order of their first
    geom (so obstacles that each have a square of their own keep the order they came in)."""
    if len(centres) == 0:
        return []
    size = CLUSTER_M
    while True:
        _, first, group = np.unique(np.floor(centres / size), axis=0, return_index=True,
                                    return_inverse=True)
        if len(first) <= MAX_OBSTACLE_BODIES:
            return [np.flatnonzero(group.ravel() == g) for g in np.argsort(first)]
        size *= 2


def _prism_base(polygon) -> np.ndarray:
    """The corners of a piece's prism: its own, or a thin box's (see THIN_PIECE_M)."""
    box = np.asarray(shapely.minimum_rotated_rectangle(polygon).exterior.coords)[:4]
    if len(box) < 4:  # the rectangle of a segment is the segment itself
        box = np.vstack([box, box[::-1]])[:4]
    sides = np.roll(box, -1, axis=0) - box
    lengths = np.linalg.norm(sides, axis=1)
    if np.min(lengths) >= THIN_PIECE_M:
        return np.array(polygon.exterior.coords[:-1])
    long = int(np.argmax(lengths[:2]))
    axis = sides[long] / lengths[long] if lengths[long] > 0 else np.array([1.0, 0.0])
    across = np.array([-axis[1], axis[0]])
    centre = box.mean(axis=0)
    half_length, half_width = max(lengths[long], THIN_PIECE_M) / 2, THIN_PIECE_M / 2
    return np.array([centre + sx * half_length * axis + sy * half_width * across
                     for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def obstacle_geoms(model: mujoco.MjModel, world: World) -> tuple[np.ndarray, np.ndarray]:
    """The obstacle geom ids (circles, then polygon pieces) and which are radius-0 posts."""
    pieces = sum(p.polygon is not None for p in world.pieces)
    ids = np.array([model.geom(f"obstacle{i}").id for i in range(len(world.circles) + pieces)],
                   dtype=int)
    points = np.zeros(len(ids), dtype=bool)
    points[:len(world.circles)] = world.circles[:, 2] <= 0
    return ids, points


def robot_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Which geoms are the robot's (ngeom booleans): those of the chassis's body tree. Not
    `geom_bodyid != 0`: the obstacles have bodies of their own too."""
    return model.body_rootid[model.geom_bodyid] == model.body("chassis").id


def chassis_height(robot: Robot) -> float:
    """Height of the chassis frame at rest: the wheel axles, lowered by the loaded springs."""
    load = (CHASSIS_MASS + 4 * (0.7 + ROLLERS * 0.02)) * 9.81 / 4
    return robot.wheel_radius - load / HUB_STIFFNESS


def arena_mb(pieces: int) -> int:
    """MuJoCo's arena for a model with this many obstacle pieces: its broad phase takes memory
    per pair of geoms (13.5 MB asked at about 2700 pieces overflowed the default 18 MB), so
    ARENA_BASE_MB plus ARENA_BYTES_PER_PAIR per pair of pieces."""
    return int(ARENA_BASE_MB + ARENA_BYTES_PER_PAIR * pieces * pieces / 1e6) + 1


def mjcf(robot: Robot, world: World | None = None) -> str:
    """The whole scene as an MJCF string."""
    meshes, obstacles = _obstacle_xml(world) if world is not None else ("", "")
    wheels = "".join(_wheel_xml(robot, n, sx, sy, a) for n, (sx, sy, a) in WHEELS.items())
    actuators = "".join(
        f'<velocity name="{n}" joint="{n}" kv="{ACTUATOR_GAIN}" forcelimited="true" '
        f'forcerange="-{ACTUATOR_TORQUE} {ACTUATOR_TORQUE}"/>' for n in WHEELS
    )
    lx = robot.half_length
    height = 0.5 * robot.wheel_radius
    return f"""<mujoco model="mecanum">
  <size memory="{arena_mb(0 if world is None else len(world.pieces))}M"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" solver="{SOLVER}"/>
  <asset>{meshes}</asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1" {FLOOR_BITS} friction="1 0.005 0.0001"/>
    {obstacles}
    <body name="chassis" pos="0 0 {chassis_height(robot):.6f}">
      <freejoint name="chassis"/>
      <geom name="chassis" type="box" pos="0 0 {height:.6f}"
            size="{lx:.6f} {chassis_half_width(robot):.6f} {0.4 * robot.wheel_radius:.6f}"
            mass="{CHASSIS_MASS}" {CHASSIS_BITS}/>
      {wheels}
    </body>
  </worldbody>
  <actuator>{actuators}</actuator>
</mujoco>"""


@functools.lru_cache(maxsize=8)
def compiled(robot: Robot, world: World | None = None) -> mujoco.MjModel:
    """One compiled model per robot and obstacle set, reused (and reset) between runs."""
    return mujoco.MjModel.from_xml_string(mjcf(robot, world))
