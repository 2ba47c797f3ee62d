"""API keys: the key file that holds their hashes, and its `mecaplan keys add`.

The key file holds only hashes, one key a line: `key_id:sha256hex[:concurrency[:rate_per_min]]`
(`#` starts a comment). A request names its key as `Authorization: Bearer KEY` (checked at the
HTTP edge, service/http/auth.py); the key id becomes the owner of what the request stores.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from pathlib import Path

DEFAULT_CONCURRENCY = 4
DEFAULT_RATE_PER_MIN = 120


@dataclass(frozen=True)
class ApiKey:
    id: str
    digest: str
    concurrency: int = DEFAULT_CONCURRENCY
    rate_per_min: int = DEFAULT_RATE_PER_MIN


def digest(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def load_keys(path: str | Path) -> dict[str, ApiKey]:
    """The keys of a key file, by digest; a malformed line is an error naming it."""
    keys = {}
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.split(":")
        if len(fields) not in (2, 3, 4) or len(fields[1]) != 64 or not fields[0]:
            raise ValueError(f"{path}:{number}: expected key_id:sha256hex[:concurrency"
                             f"[:rate_per_min]]")
        limits = [int(f) for f in fields[2:]]
        keys[fields[1].lower()] = ApiKey(fields[0], fields[1].lower(), *limits)
    return keys


def add_key(path: str | Path, key_id: str, concurrency: int, rate_per_min: int) -> str:
    """Appends a new key's hash to the file and returns the key, which is shown only once."""
    if not key_id or ":" in key_id or "#" in key_id:
        raise ValueError("a key id is a non-empty name without ':' or '#'")
    key = "mk_" + secrets.token_urlsafe(32)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as file:
        file.write(f"{key_id}:{digest(key)}:{concurrency}:{rate_per_min}\n")
    return key
