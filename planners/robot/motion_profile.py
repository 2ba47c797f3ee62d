"""Rest-to-rest speed profiles under a speed and an acceleration cap, as constant-speed pieces."""

from __future__ import annotations

import math

import numpy as np

RAMP_STEP_S = 0.02  # ramps are cut into constant-speed pieces of about this length


def rest_to_rest_time(length: float, v_max: float, a_max: float) -> float:
    """The least time to cover `length` from rest to rest under the two caps (closed form)."""
    if length * a_max >= v_max * v_max:
        return length / v_max + v_max / a_max
    return 2.0 * math.sqrt(length / a_max)


def rest_to_rest_times(positions: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    """When the fastest rest-to-rest profile over positions[-1] (from 0) passes each of the
    non-decreasing `positions`."""
    length = float(positions[-1])
    v_peak = min(v_max, math.sqrt(length * a_max))
    ramp = v_peak * v_peak / (2.0 * a_max)
    total = rest_to_rest_time(length, v_max, a_max)
    x = np.clip(np.asarray(positions, dtype=float), 0.0, length)
    return np.where(x <= ramp, np.sqrt(2.0 * x / a_max), np.where(
        x <= length - ramp, v_peak / a_max + (x - ramp) / max(v_peak, 1e-12),
        total - np.sqrt(2.0 * np.maximum(length - x, 0.0) / a_max)))


def rest_to_rest(length: float, v_max: float, a_max: float, ramp_step: float = RAMP_STEP_S):
    """(durations, speeds) of a trapezoidal (or triangular) profile covering `length` exactly.

    The ramp pieces run at their midpoint speed, so their area is that of the true ramp.
    """
    v_peak = min(v_max, math.sqrt(length * a_max))
    t_ramp = v_peak / a_max
    count = max(1, math.ceil(t_ramp / ramp_step))
    dt = t_ramp / count
    ramp = (np.arange(count) + 0.5) * dt * a_max
    cruise = length - v_peak * t_ramp
    durations = [dt] * count
    speeds = list(ramp)
    if cruise > 1e-12 * max(length, 1.0):
        durations.append(cruise / v_peak)
        speeds.append(v_peak)
    return np.array(durations + [dt] * count), np.array(speeds + list(ramp[::-1]))
