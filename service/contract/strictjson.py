"""JSON as the contract reads it: UTF-8, shallow, no key twice in an object.

Python's json module takes the last of repeated keys and recurses until RecursionError, and
pydantic never sees either; so a body is checked here before it is validated.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import numpy as np

MAX_DEPTH = 32
STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


@dataclass(frozen=True)
class BodyError:
    """Where the body breaks the rules, as a dotted field ("start.x" or "body")."""

    field: str
    message: str


class _Repeated(Exception):
    def __init__(self, key: str):
        self.key = key


def _no_repeats(pairs: list[tuple[str, object]]) -> dict:
    seen = {}
    for key, value in pairs:
        if key in seen:
            raise _Repeated(key)
        seen[key] = value
    return seen


def check(raw: bytes) -> BodyError | None:
    """None when `raw` is UTF-8 JSON at most MAX_DEPTH deep with no repeated keys."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        return BodyError("body", f"not UTF-8: byte {error.start} is invalid")
    if depth(raw) > MAX_DEPTH:  # before json.loads, which would recurse that deep
        return BodyError("body", f"nested deeper than {MAX_DEPTH} levels")
    try:
        json.loads(text, object_pairs_hook=_no_repeats)
    except _Repeated as repeated:
        return BodyError("body", f"the key {repeated.key!r} appears twice in one object")
    except ValueError as error:
        return BodyError("body", f"not JSON: {error}")
    return None


def depth(raw: bytes) -> int:
    """The deepest nesting of arrays and objects, brackets inside strings not counted."""
    code = np.frombuffer(STRING.sub(b"", raw), dtype=np.uint8)
    step = np.isin(code, (ord("["), ord("{"))).astype(np.int64) - np.isin(code, (ord("]"),
                                                                                 ord("}")))
    return int(step.cumsum().max(initial=0))
