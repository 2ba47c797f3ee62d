"""The compact form of a plan (?format=compact): the v1 answer, sized for a fleet's links.

Each wheel schedule becomes parallel arrays (the M + 1 interval boundaries, and per wheel its
M speeds) rounded to 1e-6 (1 us, 1 urad/s: the end of a 10 m run moves by micrometres), and
the bulky arrays a robot does not need (the MuJoCo trajectories, a closed loop's applied
commands) are null unless named in
`include`. Everything else is the v1 answer unchanged. The model is
service/responses.py CompactPlan; making another array optional is one line in INCLUDES.
"""

from __future__ import annotations

from collections.abc import Iterable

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
