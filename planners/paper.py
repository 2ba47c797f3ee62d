"""The paper's case study (section 2.1, Table 2) and simulation targets (Table 3), recomputed.

Table 2 comes from the case-study geometry, not from the printed numbers; Table 3's angles are
atan(y/x) of the destinations (the printed 28.43 for B4 is a slip, see docs/paper-errata.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.control import base as schedule
from planners.control.decomposition import Staircase
from planners.geometry.polyline import Polyline
from planners.robot.body import Robot

# Case-study lengths, metres: AB0, AA0 (= BB0), AO and the clearance C.
AB0, AA0, AO, CLEARANCE = 1.50, 0.50, 0.75, 0.25
CASE_START = np.array([0.0, 0.0])
CASE_GOAL = np.array([AB0, -AA0])
CASE_OBSTACLE = np.array([AO, 0.0])
TABLE3_DESTINATIONS = {"B1": (0.20, 0.40), "B2": (0.50, 0.20), "B3": (0.20, 0.30),
                       "B4": (0.60, 0.20)}
TABLE3_SEGMENTS = 5


def case_study_optimum() -> float:
    """The true shortest path A-B that keeps C from O: tangent, arc of radius C, tangent (m)."""

    def tangent(p: np.ndarray) -> tuple[float, float]:
        offset = p - CASE_OBSTACLE
        dist = float(np.linalg.norm(offset))
        return math.sqrt(dist**2 - CLEARANCE**2), math.acos(CLEARANCE / dist)

    (la, ha), (lb, hb) = tangent(CASE_START), tangent(CASE_GOAL)
    angle_a = math.atan2(*(CASE_START - CASE_OBSTACLE)[::-1])
    angle_b = math.atan2(*(CASE_GOAL - CASE_OBSTACLE)[::-1])
    # Both tangent points lie below O (the path passes under it); the arc joins them.
    arc = abs(math.remainder((angle_a + ha) - (angle_b - hb), 2 * math.pi)) * CLEARANCE
    return la + lb + arc


def straight_line_clearance() -> float:
    """How close the paper's straight path A-B comes to the obstacle O (m)."""
    return float(Polyline(np.array([CASE_START, CASE_GOAL])).distance(CASE_OBSTACLE)[0])


def case_study_paths() -> dict[str, Polyline]:
    """The four candidate paths of section 2.1, built from the figure's construction."""
    a1 = np.array([AO - CLEARANCE, 0.0])  # the horizontal move stops C before the obstacle
    a2 = a1 + [0.0, -2 * CLEARANCE]  # down by 2C
    a4 = a1 + [2 * CLEARANCE, -2 * CLEARANCE]  # the 45-degree version of the same descent
    a3 = np.array([AO, -AA0])  # straight below the obstacle
    return {
        "Case 1": Polyline(np.array([CASE_START, a1, a2, CASE_GOAL])),
        "Case 2": Polyline(np.array([CASE_START, a1, a4, CASE_GOAL])),
        "Case 3 (path 1)": Polyline(np.array([CASE_START, a3, CASE_GOAL])),
        "Case 3 (path 2)": Polyline(np.array([CASE_START, CASE_GOAL])),
    }


@dataclass(frozen=True)
class Table2Row:
    case: str
    angle_deg: float  # the steepest oblique leg's angle below the x axis (0: axis moves only)
    length_cm: float


def table2() -> list[Table2Row]:
    rows = []
    for name, path in case_study_paths().items():
        angles = [abs(math.degrees(math.atan2(b[1] - a[1], b[0] - a[0]))) for a, b in path.legs]
        oblique = [x for x in angles if 1e-9 < x < 90 - 1e-9]
        rows.append(Table2Row(name, max(oblique, default=0.0), 100 * path.length))
    return rows


@dataclass(frozen=True)
class Table3Row:
    name: str
    destination: tuple[float, float]
    beta_deg: float
    a: float
    b: float
    c: float
    last_corner: tuple[float, float]
    integrated_end: tuple[float, float]


def table3(robot: Robot | None = None, wheel_speed: float = 10.0) -> list[Table3Row]:
    robot = robot or Robot()
    rows = []
    for name, goal in TABLE3_DESTINATIONS.items():
        stair = Staircase.from_coordinates((0.0, 0.0), goal, TABLE3_SEGMENTS, wheel_speed)
        end = schedule.rollout(stair.schedule(robot), robot).positions[-1]
        rows.append(Table3Row(
            name, goal, stair.parameters.beta_deg, stair.step.a, stair.step.b, stair.step.c,
            (float(stair.corners[-1][0]), float(stair.corners[-1][1])),
            (float(end[0]), float(end[1])),
        ))
    return rows
