"""Which API key may see and command which vehicle: the operator's assignment file.

One assignment a line, `key_id manufacturer serial_number` (`#` starts a comment), written by
`mecaplan keys assign-vehicle` and read at startup (`--vehicles FILE`). Without API keys the
service has one user, who has every vehicle; with keys, a key has only the vehicles assigned
to it (none without a file).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from service.formats.vda5050_mqtt import LEVEL_RULE, valid_level


@dataclass(frozen=True)
class Assignments:
    pairs: frozenset[tuple[str, str, str]] = frozenset()
    everyone: bool = False  # no API keys: the one user has every vehicle

    def allows(self, owner: str, manufacturer: str, serial_number: str) -> bool:
        return self.everyone or (owner, manufacturer, serial_number) in self.pairs


def load(path: str | Path | None, keyed: bool) -> Assignments:
    """The file's assignments; a malformed line is an error naming it."""
    if not keyed:
        return Assignments(everyone=True)
    if path is None:
        return Assignments()
    pairs = set()
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) != 3 or not all(valid_level(f) for f in fields[1:]):
            raise ValueError(f"{path}:{number}: expected key_id manufacturer serial_number "
                             f"(names without {LEVEL_RULE})")
        pairs.add(tuple(fields))
    return Assignments(frozenset(pairs))


def assign(path: str | Path, key_id: str, manufacturer: str, serial_number: str) -> None:
    """Appends one assignment to the file."""
    if not all(valid_level(f) for f in (key_id, manufacturer, serial_number)):
        raise ValueError(f"a key id, manufacturer and serial number are names without "
                         f"{LEVEL_RULE}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as file:
        file.write(f"{key_id} {manufacturer} {serial_number}\n")
