"""The official VDA 5050 2.1.0 JSON schemas (MIT, vendored beside this file, byte for byte as
published) and their check.

One exception: factsheets are checked against factsheet.patched.schema.json, the official
factsheet.schema with one change (factsheet.patched.schema.diff): the official 2.1.0 schema
puts the enum of protocolFeatures.agvActions[].blockingTypes on the array instead of on its
items, so that no factsheet listing a blocking type can be valid; the copy moves it to the
items, as the 3.x schemas have it. Everything else is checked exactly as published.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import jsonschema
import jsonschema_rs

from planners.errors import MecaplanError

VERSION = "2.1.0"
SCHEMA_DIR = Path(__file__).with_name("vda5050_2_1_0")
PATCHED = {"factsheet": "factsheet.patched.schema.json"}  # name -> the file it is checked by


def schema_file(name: str) -> Path:
    """The file a document of `name` is checked against: the official one, or its patch."""
    return SCHEMA_DIR / PATCHED.get(name, f"{name}.schema")


@cache
def validator(name: str) -> jsonschema.protocols.Validator:
    """A validator for one message type ("order", "factsheet", ...), built once."""
    schema = json.loads(schema_file(name).read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


@cache
def _quick(name: str):
    """The same schema compiled by jsonschema-rs: a yes or no, 50-100x faster than jsonschema
    on a 4000-node order, which would spend seconds of a worker checking itself."""
    return jsonschema_rs.validator_for(json.loads(schema_file(name).read_text()))


def check(document: object, name: str, code: str, prefix: str) -> None:
    """Raise MecaplanError(code) naming the first offending field (prefix.path.to.it). A
    document the quick check passes is valid; any other is judged, and its error named, by
    jsonschema (the reference implementation), so the quick check can only save time."""
    if _quick(name).is_valid(document):
        return
    error = jsonschema.exceptions.best_match(validator(name).iter_errors(document))
    if error is not None:
        path = [prefix, *error.absolute_path]
        if error.validator == "required":  # name the missing field, not its parent
            path += [next(k for k in error.validator_value if k not in error.instance)]
        where = ".".join(str(p) for p in path)
        raise MecaplanError(f"not a VDA 5050 {VERSION} {name}: {error.message}", where,
                            code=code)


@cache
def openapi_schema(name: str) -> dict:
    """The official schema as an OpenAPI 3.1 response schema: its definitions inlined where
    they are referenced (the document has no "#/definitions"), the JSON Schema dialect and
    VDA's own keywords left out."""
    schema = json.loads((SCHEMA_DIR / f"{name}.schema").read_text())
    definitions = schema.pop("definitions", {})

    def inlined(node):
        if isinstance(node, dict):
            ref = node.get("$ref", "")
            if ref.startswith("#/definitions/"):
                return inlined(definitions[ref.removeprefix("#/definitions/")])
            return {k: inlined(v) for k, v in node.items() if k not in ("$schema", "subtopic")}
        if isinstance(node, list):
            return [inlined(v) for v in node]
        return node

    return inlined(schema)
