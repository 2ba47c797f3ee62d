"""The disturbances a study runs every case under: `--disturbance SPEC`, repeatable.

SPEC is `none`, `push:IMPULSE@FRACTION` (N s, at that fraction of each case's own schedule
duration, to the robot's left), `slip:FRICTION_SCALE`, `payload:KG` or
`wheel_noise:STD[:SEED]` (rad/s). Each becomes the `validation.disturbance` of the case's
request (service/contract/plan_request.py), so the numbers are the ones POST /v1/plans gives.
"""

from __future__ import annotations

from dataclasses import dataclass

from pydantic import TypeAdapter, ValidationError

from service.contract.plan_request import DisturbanceIn

NONE_LABEL = "none"


@dataclass(frozen=True)
class Disturbance:
    """One disturbance of a study: its label (the SPEC as given), kind and size."""

    label: str
    kind: str  # none, push, slip, payload, wheel_noise
    size: float  # N s, friction scale, kg or rad/s; 0 for none
    at_fraction: float | None = None  # push: when, as a share of the schedule's duration
    seed: int | None = None  # wheel_noise

    @property
    def undisturbed_size(self) -> float:
        """The size at which this kind does nothing (slip's nominal grip is 1)."""
        return 1.0 if self.kind == "slip" else 0.0

    def request_part(self, duration_s: float | None = None) -> dict | None:
        """`validation.disturbance` for a case whose schedule lasts `duration_s` (push needs
        it: it acts at a fraction of the motion)."""
        if self.kind == "none":
            return None
        if self.kind == "push":
            return {"kind": "push", "impulse_ns": self.size,
                    "at_s": self.at_fraction * (duration_s or 0.0)}
        if self.kind == "slip":
            return {"kind": "slip", "friction_scale": self.size}
        if self.kind == "payload":
            return {"kind": "payload", "mass_kg": self.size}
        part = {"kind": "wheel_noise", "std_rad_s": self.size}
        return part if self.seed is None else part | {"seed": self.seed}


NONE = Disturbance(NONE_LABEL, "none", 0.0)


def parse(spec: str) -> Disturbance:
    """The disturbance a SPEC names; ValueError saying what is wrong otherwise, a size
    included: outside the API's range (DisturbanceIn) every case would fail, and a push at a
    fraction outside 0-1 would never act."""
    text = spec.strip()
    if text == NONE_LABEL:
        return NONE
    found = _spelled(text)
    if found is None:
        raise ValueError(f"--disturbance {spec!r}: expected none, push:IMPULSE@FRACTION, "
                         "slip:FRICTION_SCALE, payload:KG or wheel_noise:STD[:SEED]")
    if found.at_fraction is not None and not 0.0 <= found.at_fraction <= 1.0:
        raise ValueError(f"--disturbance {spec!r}: the push's FRACTION of the case's duration "
                         "must be 0-1")
    try:
        TypeAdapter(DisturbanceIn).validate_python(found.request_part(1.0))
    except ValidationError as error:
        first = error.errors()[0]
        raise ValueError(f"--disturbance {spec!r}: {first['loc'][-1]} {first['msg']}") from None
    return found


def _spelled(text: str) -> Disturbance | None:
    """The disturbance `text` spells, whatever its size; None if it spells none."""
    kind, _, rest = text.partition(":")
    try:
        if kind == "push":
            impulse, _, at = rest.partition("@")
            return Disturbance(text, kind, float(impulse), float(at or 0.5))
        if kind in ("slip", "payload"):
            return Disturbance(text, kind, float(rest))
        if kind == "wheel_noise":
            std, _, seed = rest.partition(":")
            return Disturbance(text, kind, float(std), seed=int(seed) if seed else None)
    except ValueError:
        pass
    return None
