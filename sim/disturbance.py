"""Disturbances a validation run can be put through, applied to the built MuJoCo model and data.

The compiled model is cached and shared (sim/model.py), so one that changes the model works on
a copy. A run asks each disturbance three things: the model to simulate, the force on the
chassis at time t, and the noise on the wheels at time t (t: seconds since the schedule
started). The none disturbance answers the model itself, no force and no noise.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class Disturbance:
    """No disturbance; the base of the others."""

    kind = "none"

    def model(self, model: mujoco.MjModel) -> mujoco.MjModel:
        return model

    def force(self, t: float, yaw: float) -> np.ndarray | None:
        """World-frame force (3,) on the chassis at its centre of mass, N; None: none."""
        return None

    def noise(self, t: float) -> np.ndarray | None:
        """Wheel-speed error (4,) added to the commands, rad/s; None: none."""
        return None

    def payload(self) -> dict | None:
        return None if self.kind == "none" else {"kind": self.kind} | asdict(self)


NONE = Disturbance()


@dataclass(frozen=True)
class Slip(Disturbance):
    """Lower grip: the sliding friction of the rollers and the floor scaled by friction_scale.
    MuJoCo takes the larger friction of the two geoms in contact, so both are scaled (the floor
    touches nothing but the rollers)."""

    friction_scale: float
    kind = "slip"

    def model(self, model: mujoco.MjModel) -> mujoco.MjModel:
        scaled = copy.copy(model)
        floor = scaled.geom("floor").id
        touching = (scaled.geom_contype & scaled.geom_conaffinity[floor]) != 0
        touching[floor] = True
        scaled.geom_friction[touching, 0] *= self.friction_scale
        return scaled


@dataclass(frozen=True)
class Payload(Disturbance):
    """Extra mass carried on the chassis, spread like the chassis itself (its inertia scales
    with its mass), the drive calibrated for the empty robot."""

    mass_kg: float
    kind = "payload"

    def model(self, model: mujoco.MjModel) -> mujoco.MjModel:
        loaded = copy.copy(model)
        chassis = loaded.body("chassis").id
        scale = (loaded.body_mass[chassis] + self.mass_kg) / loaded.body_mass[chassis]
        loaded.body_mass[chassis] *= scale
        loaded.body_inertia[chassis] *= scale
        return loaded


@dataclass(frozen=True)
class Push(Disturbance):
    """A push of the chassis: impulse_ns spread evenly over duration_s from at_s, in the
    direction direction_deg from the robot's forward axis (90: to its left) at that moment.
    Applied per 10 ms read of the run, so at_s and duration_s count in 10 ms."""

    impulse_ns: float
    at_s: float
    direction_deg: float = 90.0
    duration_s: float = 0.1
    kind = "push"

    def force(self, t: float, yaw: float) -> np.ndarray | None:
        if not self.at_s <= t < self.at_s + self.duration_s - 1e-9:
            return None
        angle = yaw + math.radians(self.direction_deg)
        size = self.impulse_ns / self.duration_s
        return np.array([size * math.cos(angle), size * math.sin(angle), 0.0])


@dataclass(frozen=True)
class WheelNoise(Disturbance):
    """Each wheel's speed off its command by a normal error of std_rad_s, drawn anew every
    hold_s from `seed` (the same seed, the same errors); a drive commanded to rest holds still."""

    std_rad_s: float
    seed: int
    hold_s: float = 0.05
    kind = "wheel_noise"

    def noise(self, t: float) -> np.ndarray | None:
        if t < 0.0:
            return None
        index = int(math.floor(t / self.hold_s + 1e-9))
        return np.random.default_rng([self.seed, index]).normal(0.0, self.std_rad_s, 4)


KINDS = {cls.kind: cls for cls in (Slip, Payload, Push, WheelNoise)}


def from_spec(spec: dict | None) -> Disturbance:
    """The disturbance a request names ({"kind": ..., its fields}), NONE for None."""
    if spec is None:
        return NONE
    fields = dict(spec)
    return KINDS[fields.pop("kind")](**fields)
