"""The official VDA 5050 2.1.0 JSON schemas (MIT, vendored beside this file) and their check."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import jsonschema

from planners.errors import MecaplanError

VERSION = "2.1.0"
SCHEMA_DIR = Path(__file__).with_name("vda5050_2_1_0")


@cache
def validator(name: str) -> jsonschema.protocols.Validator:
    """A validator for "order" or "factsheet", built once."""
    schema = json.loads((SCHEMA_DIR / f"{name}.schema").read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def check(document: object, name: str, code: str, prefix: str) -> None:
    """Raise MecaplanError(code) naming the first offending field (prefix.path.to.it)."""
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
