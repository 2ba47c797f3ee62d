"""The answer, rendered once: domain values into the v1 plan, and the v1 plan into compact.

Domain objects (planners/, sim/) return values; this module alone turns them into the wire
dicts that service/contract/answers.py types (`Plan`, `CompactPlan`), and each controller's own
statistics are rendered by its plugin (service/controllers/). tests/test_responses.py validates
real answers against the models.

The compact form (?format=compact) is the v1 answer sized for a fleet's links: each wheel
schedule becomes parallel arrays (the M + 1 interval boundaries, and per wheel its M speeds)
rounded to 1e-6 (1 us, 1 urad/s: the end of a 10 m run moves by micrometres), and the bulky
arrays a robot does not need (the MuJoCo trajectories, a closed loop's applied commands) are
null unless named in `include`. Everything else is the v1 answer unchanged; making another
array optional is one line in INCLUDES.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from planners.control.base import WheelSchedule
from planners.control.decomposition import beta_deg
from planners.control.metrics import ScheduleMetrics
from planners.geometry.footprint import Footprint
from planners.robot.kinematics import WHEEL_ORDER
from sim.validate import SimResult

DIGITS = 6
# include name -> (the controller result's sub-object, its key): null unless asked for.
INCLUDES = {"trajectory": ("validation", "trajectory"),
            "applied_commands": ("validation", "applied_commands")}


def compact(plan: dict, include: Iterable[str] = ()) -> dict:
    """`plan` (the v1 answer, not changed) in the compact form."""
    dropped = [where for name, where in INCLUDES.items() if name not in set(include)]
    return plan | {"format": "compact",
                   "controllers": {name: _controller(result, dropped)
                                   for name, result in plan["controllers"].items()}}


def _controller(result: dict, dropped: list[tuple[str, str]]) -> dict:
    out = result | {"wheel_schedule": schedule_arrays(result["wheel_schedule"])}
    applied = (out.get("validation") or {}).get("applied_commands")
    if applied is not None:  # a closed loop's commands: a schedule too
        out["validation"] = out["validation"] | {"applied_commands": schedule_arrays(applied)}
    for part, key in dropped:
        if out.get(part) is not None and key in out[part]:
            out[part] = out[part] | {key: None}
    return out


def schedule_arrays(schedule: dict) -> dict:
    """v1 `{wheel_order, intervals: [{t_start, t_end, wheel_speeds}]}` as parallel arrays."""
    intervals = schedule["intervals"]
    times = [round(intervals[0]["t_start"], DIGITS) if intervals else 0.0]
    times += [round(i["t_end"], DIGITS) for i in intervals]
    return {"times": times,
            "wheel_speeds": {wheel: [round(i["wheel_speeds"][k], DIGITS) for i in intervals]
                             for k, wheel in enumerate(schedule["wheel_order"])}}


# The drawn ring's arcs: chords every 11.25 degrees (0.24 mm off a wheel's 5 cm rounding), a
# drawing aid only (the parts are what is planned for), half the points of the default.
OUTLINE_QUAD_SEGS = 8


def footprint(outline: Footprint, body: Footprint) -> dict:
    """The outline planned for: its parts, their union as one ring for drawing, and whether it
    covers `body`, the chassis and wheels the simulator drives."""
    shape = outline.shape(quad_segs=OUTLINE_QUAD_SEGS)
    ring = [] if shape.geom_type != "Polygon" else np.asarray(
        shape.exterior.coords[:-1]).round(6).tolist()
    return {"type": outline.kind, "source": outline.source, "reach_m": outline.reach,
            "covers_body": outline == body or outline.covers(body), "outline": ring,
            "parts": [{"core": [list(c) for c in p.core], "radius": p.radius}
                      for p in outline.parts]}


def wheel_schedule(schedule: WheelSchedule) -> dict:
    """v1's schedule: the wheel order and one object per interval."""
    return {"wheel_order": list(WHEEL_ORDER), "intervals": [
        {"t_start": float(a), "t_end": float(b), "wheel_speeds": [float(w) for w in s]}
        for a, b, s in zip(schedule.times[:-1], schedule.times[1:], schedule.speeds,
                           strict=True)]}


def metrics(measured: ScheduleMetrics) -> dict:
    """The metrics every controller shares; an unbounded clearance (no obstacles) is null."""
    clearance = measured.min_clearance_m
    return {
        "duration_s": measured.duration_s,
        "distance_m": measured.distance_m,
        "end_point": list(measured.end_point),
        "max_deviation_m": measured.max_deviation_m,
        "wheel_rotation_rad": measured.wheel_rotation_rad,
        "direction_changes": measured.direction_changes,
        "peak_wheel_speed": measured.peak_wheel_speed,
        "peak_wheel_accel": measured.peak_wheel_accel,
        "wheel_reversals": measured.wheel_reversals,
        "min_clearance_m": None if clearance is None or not np.isfinite(clearance)
        else clearance,
        "keeps_clearance": measured.keeps_clearance,
        "time_ratio": measured.time_ratio,
        "time_bound_ratio": None if measured.time_bound_ratio is None else dict(
            zip(("held", "free"), measured.time_bound_ratio, strict=True)),
    }


def validation(result: SimResult) -> dict:
    """The MuJoCo run: its verdict, every failure, what was measured and how."""
    tolerances = result.tolerances
    return {
        "simulator": "mujoco",
        "passed": result.passed,
        "reason": result.reason,
        "failures": [{"criterion": f.criterion, "measured": f.measured,
                      "threshold": f.threshold, "unit": f.unit, "text": f.text}
                     for f in result.failures],
        "final_position_error_m": result.final_position_error_m,
        "max_deviation_m": result.max_deviation_m,
        "yaw_drift_rad": result.yaw_drift_rad,
        "min_clearance_m": result.min_clearance_m if math.isfinite(result.min_clearance_m)
        else None,  # no obstacles
        "requested_clearance_m": result.requested_clearance_m,
        "collisions": result.collisions,
        "achieved_beta_deg": list(result.achieved_beta_deg),
        "energy_j": result.energy_j,
        "trajectory": result.trajectory.round(5).tolist(),
        "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s,
        "drive_calibration": {"gain": result.drive.gain, "loss_m_s": result.drive.loss,
                              "turn_gain": result.drive.turn_gain,
                              "turn_loss_rad_s": result.drive.turn_loss,
                              "fitted": result.drive.fitted,
                              "turn_fitted": result.drive.turn_fitted},
        "tolerances": {"clearance_m": tolerances.clearance_m,
                       "yaw_drift_rad": tolerances.yaw_drift_rad,
                       "final_error_share": tolerances.final_share,
                       "final_error_cap_m": tolerances.final_cap_m},
        "mode": result.mode,
        "disturbance": result.disturbance,
        "applied_commands": None if result.applied is None else wheel_schedule(result.applied),
    }


def path_leg(a: np.ndarray, b: np.ndarray) -> dict:
    """A leg when no staircase was asked for: its geometry, and no step."""
    return {"start": a.tolist(), "end": b.tolist(), "length": float(np.linalg.norm(b - a)),
            "beta_deg": beta_deg(b - a), "segments": None, "a": None, "b": None, "c": None}


def controller_result(waypoints: np.ndarray, schedule: WheelSchedule, shared: dict,
                      own: dict, result: SimResult | None) -> dict:
    """One controller's entry: its waypoints, schedule, metrics (the shared ones, then its
    plugin's `own`) and its MuJoCo validation."""
    return {
        "waypoints": np.asarray(waypoints).round(6).tolist(),
        "wheel_schedule": wheel_schedule(schedule),
        "metrics": shared | own,
        "validation": None if result is None else validation(result),
    }
