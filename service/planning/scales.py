"""The machine's scales: its CPU seconds per second of the machine the work budget's constants
were fitted on (service/planning/budget.py), read from the environment, which spawned workers
inherit. Apart from the budget so that `mecaplan serve` checks them before importing it."""

from __future__ import annotations

import math

# The environment variable of each scale, and its `mecaplan serve` option.
SCALES = {"MECAPLAN_WORK_SCALE": "--work-scale", "MECAPLAN_SIM_SCALE": "--sim-scale"}


def scale_from(name: str, text: str | None) -> float:
    """A machine's CPU seconds per fitted second, from the text of variable `name` (unset: 1)."""
    try:
        value = 1.0 if text is None else float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} ({SCALES[name]}) must be a positive number, not {text!r}")
    return value
