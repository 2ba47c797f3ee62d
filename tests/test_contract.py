"""The contract does not move: the OpenAPI document and the README example's answers.

1. openapi/openapi.json against tests/contract/openapi-before-issue-19.json, the document as it
   was committed before the reorganisation of issue 19 (byte for byte the openapi.json of commit
   7ca5901), compared semantically with `$ref`s resolved. Nothing may be removed (a path, a
   method, a parameter, a response status, a schema property, an enum value, a required flag)
   and nothing retyped (`type`, `format`, `const`, `items`, the presence of `enum`, the member
   types of `anyOf`/`oneOf`/`allOf`; but `items: {}` added or taken away is no retyping: an
   array without `items` has items of any type, as `{}` says); those fail whatever the
   allowlist says. Every other
   difference (an added path, property or enum value, a changed description or example...)
   fails unless tests/contract/allowlist.txt lists it (that file's header gives the format).
2. openapi/openapi.json is what the app generates now, as `make openapi` writes it, so the
   committed document cannot drift from the code.
3. The README example's answers, byte for byte with ids and timings masked (see
   test_readme_answers_are_identical).
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parent.parent
CONTRACT = ROOT / "tests" / "contract"
BEFORE = CONTRACT / "openapi-before-issue-19.json"
NOW = ROOT / "openapi" / "openapi.json"
ALLOWLIST = CONTRACT / "allowlist.txt"
README_ANSWERS = CONTRACT / "readme-answers.json"


# --- a semantic diff of two OpenAPI documents ----------------------------------------------

METHODS = {"get", "put", "post", "delete", "options", "head", "patch", "trace"}
# Keywords whose value maps names to objects (not keywords to values).
MAPS = {"paths", "properties", "patternProperties", "$defs", "definitions", "responses",
        "content", "headers", "mapping", "schemas", "requestBodies", "securitySchemes",
        "links", "callbacks", "encoding", "variables", "webhooks"}
# Maps whose entries may not be removed: paths, schema properties, response statuses.
KEPT_ENTRIES = {"paths": "path", "properties": "schema property", "responses": "response status"}
# Keywords that say what type a value is: changing, adding or removing them retypes it.
TYPE_KEYS = {"type", "format", "const", "items", "enum", "anyOf", "oneOf", "allOf"}
UNIONS = {"anyOf", "oneOf", "allOf", "prefixItems"}
# Keywords whose value is data (compared whole), not a part of the document.
DATA = {"default", "example", "value", "const"}


# A field that was not required in the old document may not become required: a client written
# against v1 does not send it, and a plan stored before it was added does not hold it.
REQUIRED_ADDED = "made required after v1: old clients and stored answers lack it"


@dataclass(frozen=True)
class Difference:
    kind: str  # removed, added, changed, retyped
    pointer: str
    forbidden: bool  # a removal of a kept thing, or a retyping: no allowlist line allows it
    detail: str = ""

    def __str__(self) -> str:
        tag = "FORBIDDEN " if self.forbidden else ""
        return f"{tag}{self.kind} {self.pointer}" + (f"  ({self.detail})" if self.detail else "")


def escape(token: str) -> str:
    return token.replace("~", "~0").replace("/", "~1")


def pointer(tokens: tuple[str, ...]) -> str:
    return "".join("/" + escape(t) for t in tokens)


def short(value: object) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 80 else text[:77] + "..."


class Differ:
    """Walks two documents side by side; `$ref`s are followed on both sides (a pair of equal
    refs once, located at the component itself), so a component renamed but unchanged is no
    difference and a change inside one is reported once, in the component."""

    def __init__(self, before: dict, after: dict):
        self.docs = (before, after)
        self.found: list[Difference] = []
        self.seen: set[tuple[str | None, str | None]] = set()

    def run(self) -> list[Difference]:
        before, after = self.docs
        # Components first, by name, so every difference inside one is located there.
        b_parts, a_parts = before.get("components", {}), after.get("components", {})
        for section in sorted(b_parts.keys() | a_parts.keys()):
            b_section, a_section = b_parts.get(section, {}), a_parts.get(section, {})
            for name in sorted(b_section.keys() | a_section.keys()):
                tokens = ("components", section, name)
                if name not in a_section:
                    self.add("removed", tokens, False, "component")
                elif name not in b_section:
                    self.add("added", tokens, False, "component")
                else:
                    ref = "#" + pointer(tokens)
                    self.seen.add((ref, ref))
                    self.node(b_section[name], a_section[name], tokens, None)
        rest_b = {k: v for k, v in before.items() if k != "components"}
        rest_a = {k: v for k, v in after.items() if k != "components"}
        self.object(rest_b, rest_a, (), None, None)
        return self.found

    def add(self, kind: str, tokens: tuple[str, ...], forbidden: bool, detail: str = "") -> None:
        self.found.append(Difference(kind, pointer(tokens), forbidden, detail))

    def resolve(self, side: int, node: object) -> tuple[object, str | None]:
        """The node with its `$ref` followed (siblings of the ref kept), and the first ref."""
        first = None
        for _ in range(64):
            if not (isinstance(node, dict) and isinstance(node.get("$ref"), str)):
                return node, first
            ref = node["$ref"]
            first = first or ref
            assert ref.startswith("#/"), f"only local refs are resolved: {ref}"
            target: object = self.docs[side]
            for token in ref[2:].split("/"):
                target = target[token.replace("~1", "/").replace("~0", "~")]
            node = {**target, **{k: v for k, v in node.items() if k != "$ref"}}
        raise AssertionError(f"a $ref chain that does not end: {first}")

    def signature(self, side: int, schema: object, refs: frozenset = frozenset()) -> str:
        """The type of a schema as a union compares its members: type, format and const."""
        if isinstance(schema, dict) and "$ref" in schema:
            if schema["$ref"] in refs:
                return "recursive"
            refs = refs | {schema["$ref"]}
        schema, _ = self.resolve(side, schema)
        if not isinstance(schema, dict):
            return short(schema)
        for union in ("anyOf", "oneOf"):
            if union in schema:
                members = sorted(self.signature(side, m, refs) for m in schema[union])
                return f"{union}[{', '.join(members)}]"
        parts = [f"{k}={short(schema[k])}" for k in ("type", "format", "const") if k in schema]
        return " ".join(parts) or ("enum" if "enum" in schema else "any")

    def node(self, b: object, a: object, tokens: tuple[str, ...], key: str | None,
             entry_of: str | None = None) -> None:
        """Compare b and a, found under keyword `key` (None: an entry of the map `entry_of`)."""
        b_ref = b.get("$ref") if isinstance(b, dict) else None
        a_ref = a.get("$ref") if isinstance(a, dict) else None
        if b_ref or a_ref:
            if (b_ref, a_ref) in self.seen and b_ref and a_ref:
                return
            if b_ref and a_ref:
                self.seen.add((b_ref, a_ref))
                if b_ref == a_ref and set(b) == set(a) == {"$ref"}:
                    tokens = tuple(t.replace("~1", "/").replace("~0", "~")
                                   for t in b_ref[2:].split("/"))
            b, _ = self.resolve(0, b)
            a, _ = self.resolve(1, a)
        if key in DATA or (key is not None and key.startswith("x-")) or (
                key == "examples" and isinstance(b, list)):
            if b != a or type(b) is not type(a):
                self.add("retyped" if key == "const" else "changed", tokens, key == "const",
                         f"{short(b)} -> {short(a)}")
        elif isinstance(b, dict) and isinstance(a, dict):
            self.object(b, a, tokens, key, entry_of)
        elif isinstance(b, list) and isinstance(a, list):
            self.list(b, a, tokens, key)
        elif b != a or type(b) is not type(a):
            if key == "required" and b is True:
                self.add("removed", tokens, True, "required flag: true -> " + short(a))
            else:
                retyped = key in TYPE_KEYS or type(b) is not type(a)
                self.add("retyped" if retyped else "changed", tokens, retyped,
                         f"{short(b)} -> {short(a)}")

    def object(self, b: dict, a: dict, tokens: tuple[str, ...], key: str | None,
               entry_of: str | None) -> None:
        if key in MAPS:  # names to objects
            for name in sorted(b.keys() - a.keys()):
                kept = KEPT_ENTRIES.get(key)
                self.add("removed", (*tokens, name), kept is not None, kept or "")
            for name in sorted(a.keys() - b.keys()):
                self.add("added", (*tokens, name), False)
            for name in sorted(b.keys() & a.keys()):
                self.node(b[name], a[name], (*tokens, name), None, key)
            return
        for k in sorted(b.keys() - a.keys()):  # keywords to values
            if entry_of == "paths" and k in METHODS:
                self.add("removed", (*tokens, k), True, "method")
            elif k in TYPE_KEYS and not _any_items(k, b[k]):
                self.add("retyped", (*tokens, k), True, f"no {k} now (was {short(b[k])})")
            elif k == "required" and (b[k] is True or (isinstance(b[k], list) and b[k])):
                self.add("removed", (*tokens, k), True, f"required {short(b[k])}")
            elif k in {"parameters", "properties"} and b[k]:
                self.add("removed", (*tokens, k), True, f"all {k}")
            else:
                self.add("removed", (*tokens, k), False)
        for k in sorted(a.keys() - b.keys()):
            retyped = k in TYPE_KEYS and not _any_items(k, a[k])
            required = k == "required" and bool(a[k]) and isinstance(a[k], list)
            self.add("retyped" if retyped else "added", (*tokens, k), retyped or required,
                     f"{k} now {short(a[k])}" if retyped else REQUIRED_ADDED if required else "")
        for k in sorted(b.keys() & a.keys()):
            self.node(b[k], a[k], (*tokens, k), k)

    def list(self, b: list, a: list, tokens: tuple[str, ...], key: str | None) -> None:
        if key in {"enum", "required"} and all(isinstance(v, str) for v in b + a) or (
                key == "enum"):
            label = (lambda v: json.dumps(v, sort_keys=True)) if key == "enum" else str
            b_values, a_values = {label(v) for v in b}, {label(v) for v in a}
            for value in sorted(b_values - a_values):
                self.add("removed", (*tokens, value), True, f"{key} value")
            for value in sorted(a_values - b_values):  # a field made required: forbidden
                self.add("added", (*tokens, value), key == "required", REQUIRED_ADDED
                         if key == "required" else "")
        elif key == "parameters":
            self.parameters(b, a, tokens)
        elif key in UNIONS:
            self.union(b, a, tokens, key)
        elif b != a:
            retyped = key == "type"
            self.add("retyped" if retyped else "changed", tokens, retyped,
                     f"{short(b)} -> {short(a)}")

    def parameters(self, b: list, a: list, tokens: tuple[str, ...]) -> None:
        def by_place(side: int, items: list) -> dict[str, object]:
            placed = {}
            for item in items:
                resolved, _ = self.resolve(side, item)
                placed[f"{resolved.get('in')}:{resolved.get('name')}"] = item
            return placed

        b_params, a_params = by_place(0, b), by_place(1, a)
        for place in sorted(b_params.keys() - a_params.keys()):
            self.add("removed", (*tokens, place), True, "parameter")
        for place in sorted(a_params.keys() - b_params.keys()):
            self.add("added", (*tokens, place), False)
        for place in sorted(b_params.keys() & a_params.keys()):
            self.node(b_params[place], a_params[place], (*tokens, place), None, "parameters")

    def union(self, b: list, a: list, tokens: tuple[str, ...], key: str) -> None:
        """Members matched by equal $ref, then by equal type; a member whose type the union
        did not have, or a member gone, retypes it; a further member of a type it had is an
        addition (a new variant of an object union)."""
        b_sig = [self.signature(0, m) for m in b]
        a_sig = [self.signature(1, m) for m in a]
        b_left, a_left = list(range(len(b))), list(range(len(a)))
        pairs = []
        for same in (lambda i, j: isinstance(b[i], dict) and "$ref" in b[i]
                     and b[i].get("$ref") == a[j].get("$ref"),
                     lambda i, j: b_sig[i] == a_sig[j]):
            for i in list(b_left):
                for j in a_left:
                    if isinstance(a[j], dict) and same(i, j):
                        pairs.append((i, j))
                        b_left.remove(i)
                        a_left.remove(j)
                        break
        for i in b_left:
            self.add("retyped", (*tokens, str(i)), True, f"{key} member {b_sig[i]} gone")
        for j in a_left:
            new_type = a_sig[j] not in b_sig
            self.add("retyped" if new_type else "added", (*tokens, str(j)), new_type,
                     f"{key} member {a_sig[j]}")
        for i, j in sorted(pairs, key=lambda p: p[1]):
            self.node(b[i], a[j], (*tokens, str(j)), None, key)


def _any_items(key: str, value: object) -> bool:
    """`items: {}`: what an array without `items` holds already (anything)."""
    return key == "items" and value == {}


def differences(before: dict, after: dict) -> list[Difference]:
    return Differ(before, after).run()


def allowed_lines(path: Path = ALLOWLIST) -> list[str]:
    lines = [line.strip() for line in path.read_text(encoding="utf-8").splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def unexpected(found: list[Difference], allowed: list[str]) -> tuple[list[Difference], set[str]]:
    """The differences that fail (forbidden, or not allowed), and the stale allowlist lines."""
    failing = [d for d in found if d.forbidden or d.pointer not in allowed]
    stale = set(allowed) - {d.pointer for d in found if not d.forbidden}
    return failing, stale


# --- the OpenAPI document ------------------------------------------------------------------


def test_openapi_keeps_the_contract_of_before_issue_19():
    found = differences(json.loads(BEFORE.read_text()), json.loads(NOW.read_text()))
    failing, stale = unexpected(found, allowed_lines())
    message = [f"{len(failing)} difference(s) of openapi/openapi.json from {BEFORE.name} "
               f"not allowed by {ALLOWLIST.name}:", *map(str, failing)]
    if stale:
        message += [f"allowlist lines that match no allowed difference: {sorted(stale)}"]
    assert not failing and not stale, "\n".join(message)


def generated_openapi() -> str:
    """The document as `make openapi` writes it (service/cli.py's openapi command)."""
    from service.app import create_app

    return json.dumps(create_app().openapi(), indent=2, sort_keys=True) + "\n"


def first_line_differences(expected: str, got: str, limit: int = 20) -> str:
    import difflib

    diff = difflib.unified_diff(expected.splitlines(), got.splitlines(), "committed",
                                "generated", n=1, lineterm="")
    return "\n".join(line for _, line in zip(range(limit), diff, strict=False))


def test_committed_openapi_is_what_the_app_generates():
    committed, generated = NOW.read_text(encoding="utf-8"), generated_openapi()
    assert committed == generated, (
        "openapi/openapi.json is not what the app generates (run `make openapi`, then read "
        "test_openapi_keeps_the_contract_of_before_issue_19):\n"
        + first_line_differences(committed, generated))


def test_make_openapi_prints_that_document(capsys):
    from service import cli

    cli.main(["openapi"])
    assert capsys.readouterr().out == generated_openapi()


# --- the differ itself, on made-up documents (so an empty diff is not a blind one) ---------


def document(plan_properties: dict, *, parameters=None, extra_paths=None, schemas=None) -> dict:
    return {
        "openapi": "3.1.0",
        "info": {"title": "t", "version": "1"},
        "paths": {
            "/v1/plans": {"post": {
                "description": "Plan.",
                "parameters": parameters if parameters is not None else [
                    {"in": "query", "name": "format", "required": False,
                     "schema": {"enum": ["v1", "compact"], "type": "string"}}],
                "requestBody": {"required": True, "content": {"application/json": {
                    "schema": {"$ref": "#/components/schemas/PlanRequest"}}}},
                "responses": {
                    "200": {"description": "ok", "content": {"application/json": {
                        "schema": {"$ref": "#/components/schemas/Plan"}}}},
                    "422": {"description": "bad"}},
            }},
            **(extra_paths or {}),
        },
        "components": {"schemas": {
            "PlanRequest": {"type": "object", "required": ["start"], "properties": {
                "start": {"$ref": "#/components/schemas/Pose"},
                "obstacles": {"type": "array", "items": {"oneOf": [
                    {"$ref": "#/components/schemas/CircleIn"},
                    {"$ref": "#/components/schemas/PolygonIn"}]}}}},
            "Pose": {"type": "object", "properties": {"x": {"type": "number"}}},
            "CircleIn": {"type": "object", "properties": {"type": {"const": "circle"}}},
            "PolygonIn": {"type": "object", "properties": {"type": {"const": "polygon"}}},
            "Plan": {"type": "object", "properties": plan_properties},
            **(schemas or {}),
        }},
    }


PLAN = {"id": {"type": "string", "format": "uuid"},
        "distance_m": {"anyOf": [{"type": "number"}, {"type": "null"}]}}


def kinds(found: list[Difference]) -> set[tuple[str, str, bool]]:
    return {(d.kind, d.pointer, d.forbidden) for d in found}


def test_differ_sees_no_difference_between_equal_documents():
    assert differences(document(PLAN), document(PLAN)) == []


def test_differ_forbids_removals():
    before = document(PLAN, extra_paths={"/healthz": {"get": {"responses": {}}}})
    after = document({"id": PLAN["id"]}, parameters=[])
    del after["paths"]["/v1/plans"]["post"]["responses"]["422"]
    after["components"]["schemas"]["PlanRequest"]["required"] = []
    after["paths"]["/v1/plans"]["post"]["requestBody"]["required"] = False
    post = "/paths/~1v1~1plans/post"
    assert kinds(differences(before, after)) == {
        ("removed", "/paths/~1healthz", True),
        ("removed", "/components/schemas/Plan/properties/distance_m", True),
        ("removed", f"{post}/parameters/query:format", True),
        ("removed", f"{post}/responses/422", True),
        ("removed", "/components/schemas/PlanRequest/required/start", True),
        ("removed", f"{post}/requestBody/required", True),
    }
    gone_method = document(PLAN)
    gone_method["paths"]["/v1/plans"] = {"get": gone_method["paths"]["/v1/plans"]["post"]}
    assert kinds(differences(document(PLAN), gone_method)) == {
        ("removed", f"{post}", True), ("added", "/paths/~1v1~1plans/get", False)}


def test_differ_forbids_retyping():
    after = document({"id": {"type": "string"},  # format gone
                      "distance_m": {"anyOf": [{"type": "number"}, {"type": "string"}]}},
                     parameters=[{"in": "query", "name": "format", "required": False,
                                  "schema": {"type": "string"}}])  # enum gone
    after["components"]["schemas"]["Pose"]["properties"]["x"]["type"] = "integer"
    after["components"]["schemas"]["CircleIn"]["properties"]["type"]["const"] = "disc"
    post = "/paths/~1v1~1plans/post"
    assert kinds(differences(document(PLAN), after)) == {
        ("retyped", "/components/schemas/Plan/properties/id/format", True),
        # the null member gone, a string member new: both at index 1
        ("retyped", "/components/schemas/Plan/properties/distance_m/anyOf/1", True),
        ("retyped", f"{post}/parameters/query:format/schema/enum", True),
        ("retyped", "/components/schemas/Pose/properties/x/type", True),
        ("retyped", "/components/schemas/CircleIn/properties/type/const", True),
    }
    # An array of numbers made a number: its items are gone, its type changed.
    array = document({**PLAN, "end": {"type": "array", "items": {"type": "number"}}})
    scalar = document({**PLAN, "end": {"type": "number"}})
    assert kinds(differences(array, scalar)) == {
        ("retyped", "/components/schemas/Plan/properties/end/type", True),
        ("retyped", "/components/schemas/Plan/properties/end/items", True)}
    # An array's items said where they were not: retyped, unless `{}` (any, as before).
    bare = document({**PLAN, "end": {"type": ["array", "string"]}})
    for items, kind in (({}, ("added", False)), ({"type": "number"}, ("retyped", True))):
        said = document({**PLAN, "end": {"type": ["array", "string"], "items": items}})
        assert kinds(differences(bare, said)) == {
            (kind[0], "/components/schemas/Plan/properties/end/items", kind[1])}
    assert kinds(differences(document({**PLAN, "end": {"type": "array", "items": {}}}), bare)) \
        == {("retyped", "/components/schemas/Plan/properties/end/type", True),
            ("removed", "/components/schemas/Plan/properties/end/items", False)}


def test_differ_forbids_a_field_made_required():
    """An added property is allowed; making it, or an old one, required is not."""
    before = document({**PLAN, "footprint": {"type": "object"}})
    after = document({**PLAN, "footprint": {"type": "object"}})
    before["components"]["schemas"]["Plan"]["required"] = ["id"]
    after["components"]["schemas"]["Plan"]["required"] = ["id", "footprint"]
    assert kinds(differences(before, after)) == {
        ("added", "/components/schemas/Plan/required/footprint", True)}
    bare, said = document({"id": PLAN["id"]}), document({"id": PLAN["id"]})
    said["components"]["schemas"]["Plan"]["required"] = ["id"]
    assert kinds(differences(bare, said)) == {
        ("added", "/components/schemas/Plan/required", True)}


def test_differ_lists_additions_and_changes_for_the_allowlist():
    after = document({**PLAN, "footprint": {"type": "object"}},
                     parameters=[{"in": "query", "name": "format", "required": False,
                                  "schema": {"enum": ["v1", "compact", "v2"], "type": "string"}},
                                 {"in": "query", "name": "include", "schema": {}}],
                     extra_paths={"/readyz": {"get": {"responses": {}}}},
                     schemas={"RectangleIn": {"type": "object"}})
    after["paths"]["/v1/plans"]["post"]["description"] = "Plan, stored."
    obstacles = after["components"]["schemas"]["PlanRequest"]["properties"]["obstacles"]
    obstacles["items"]["oneOf"].append({"$ref": "#/components/schemas/RectangleIn"})
    post = "/paths/~1v1~1plans/post"
    found = differences(document(PLAN), after)
    assert kinds(found) == {
        ("added", "/components/schemas/Plan/properties/footprint", False),
        ("added", f'{post}/parameters/query:format/schema/enum/"v2"', False),
        ("added", f"{post}/parameters/query:include", False),
        ("added", "/paths/~1readyz", False),
        ("added", "/components/schemas/RectangleIn", False),
        ("changed", f"{post}/description", False),
        ("added", "/components/schemas/PlanRequest/properties/obstacles/items/oneOf/2", False),
    }
    failing, stale = unexpected(found, [d.pointer for d in found] + ["/paths/~1gone"])
    assert failing == [] and stale == {"/paths/~1gone"}
    failing, _ = unexpected(found, [])
    assert len(failing) == len(found)


def test_differ_resolves_refs():
    """A component renamed but unchanged is no difference in the paths that use it; a
    change inside a shared component is reported once, in the component."""
    after = document(PLAN)
    schemas = after["components"]["schemas"]
    schemas["PlanAnswer"] = schemas.pop("Plan")
    response = after["paths"]["/v1/plans"]["post"]["responses"]["200"]
    response["content"]["application/json"]["schema"] = {
        "$ref": "#/components/schemas/PlanAnswer"}
    assert kinds(differences(document(PLAN), after)) == {
        ("removed", "/components/schemas/Plan", False),
        ("added", "/components/schemas/PlanAnswer", False)}
    inline = document(PLAN)  # the request's schema written out instead of referenced
    body = inline["paths"]["/v1/plans"]["post"]["requestBody"]["content"]["application/json"]
    body["schema"] = json.loads(json.dumps(inline["components"]["schemas"]["PlanRequest"]))
    body["schema"]["properties"]["start"] = {"type": "string"}
    start = ("/paths/~1v1~1plans/post/requestBody/content/application~1json/schema/"
             "properties/start")
    assert kinds(differences(document(PLAN), inline)) == {
        ("retyped", f"{start}/type", True), ("removed", f"{start}/properties", True)}


def test_differ_on_the_real_document():
    """The differ reads the real document's shapes: a property removed from a component, an
    enum value added to a query parameter, a description changed."""
    before = json.loads(BEFORE.read_text())
    after = json.loads(BEFORE.read_text())
    assert differences(before, after) == []
    plan = after["components"]["schemas"]["Plan"]["properties"]
    removed = sorted(plan)[0]
    del plan[removed]
    post = after["paths"]["/v1/plans"]["post"]
    post["description"] += " Changed."
    formats = next(p for p in post["parameters"] if p["name"] == "format")
    formats["schema"]["enum"].append("v2")
    found = kinds(differences(before, after))
    assert ("removed", f"/components/schemas/Plan/properties/{removed}", True) in found
    assert ("changed", "/paths/~1v1~1plans/post/description", False) in found
    assert ("added", '/paths/~1v1~1plans/post/parameters/query:format/schema/enum/"v2"',
            False) in found
    assert len(found) == 3, found


def test_allowlist_format():
    header = [line for line in ALLOWLIST.read_text().splitlines() if line.startswith("#")]
    assert len(header) >= 5, "the allowlist explains its format in a header comment"
    assert all(line.startswith("/") for line in allowed_lines()), "lines are pointers"


# --- the README example's answers ----------------------------------------------------------

BODY = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 1.5, "y": -0.5},
        "obstacles": [{"type": "circle", "center": [0.75, 0.0], "radius": 0.0}],
        "clearance": 0.25}
ALL = BODY | {"controllers": ["decomposition", "direct", "mpc", "optimal"], "validate": False}
TIMED = {"compute_time_s", "planning_time_s", "wall_time_s", "solve_time_ms", "build_time_ms",
         "id", "timestamp", "orderId", "stamp"}


def mask(v):
    if isinstance(v, dict):
        return {k: ("<masked>" if k in TIMED else mask(x)) for k, x in v.items()}
    if isinstance(v, list):
        return [mask(x) for x in v]
    if isinstance(v, str) and len(v) > 30 and v.count("-") >= 4:
        return "<id>" + v[36:]
    return v


async def readme_answers(data_dir: Path) -> str:
    """The README example's answers (v1, compact), a four-controller plan and its exports
    (VDA 5050 orders, nav_msgs paths and trajectories), through the real ASGI app with one
    worker, masked, as JSON text."""
    from service.app import create_app
    from service.fleet.settings import FleetSettings

    app = create_app(workers=1, fleet_settings=FleetSettings(data_dir=str(data_dir)))
    out = {}
    async with app.router.lifespan_context(app):
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://t", timeout=300) as c:
            out["v1"] = (await c.post("/v1/plans", json=BODY)).json()
            out["compact"] = (await c.post("/v1/plans?format=compact", json=BODY)).json()
            a = (await c.post("/v1/plans", json=ALL)).json()
            out["all"] = a
            for name in ["path", *ALL["controllers"]]:
                plan = f"/v1/plans/{a['id']}"
                out[f"order.{name}"] = (await c.get(f"{plan}/vda5050/order",
                                                    params={"controller": name})).json()
                out[f"path.{name}"] = (await c.get(f"{plan}/path",
                                                   params={"controller": name})).json()
                if name != "path":
                    out[f"traj.{name}"] = (await c.get(
                        f"{plan}/path", params={"controller": name, "format": "trajectory"}
                    )).json()
    return json.dumps(mask(out), sort_keys=True, indent=0) + "\n"  # as print() wrote it


def json_differences(expected: object, got: object, path: str = "$") -> Iterator[str]:
    if type(expected) is not type(got):
        yield f"{path}: {short(expected)} -> {short(got)}"
    elif isinstance(expected, dict):
        for k in sorted(expected.keys() - got.keys()):
            yield f"{path}.{k}: missing now"
        for k in sorted(got.keys() - expected.keys()):
            yield f"{path}.{k}: new"
        for k in sorted(expected.keys() & got.keys()):
            yield from json_differences(expected[k], got[k], f"{path}.{k}")
    elif isinstance(expected, list):
        if len(expected) != len(got):
            yield f"{path}: {len(expected)} items -> {len(got)}"
        for i, (e, g) in enumerate(zip(expected, got, strict=False)):
            yield from json_differences(e, g, f"{path}[{i}]")
    elif expected != got:
        yield f"{path}: {short(expected)} -> {short(got)}"


def test_readme_answers_are_identical(tmp_path):
    """The README example's answers and exports, byte for byte with ids and timings masked.

    tests/contract/readme-answers.json was made BEFORE the reorganisation of issue 19 by the
    script tests/contract/make_readme_answers.py.txt, whose logic is readme_answers() above
    (the script is gone; this module holds it): the real ASGI app with one worker, the
    README example posted in v1 and compact form and as a four-controller request, that
    plan's VDA 5050 orders and nav_msgs paths and trajectories; ids, timestamps and timing
    fields masked; the JSON printed with sort_keys and indent=0. Run against the code of commit
    7ca5901 (the parent of the reorganisation, FleetSettings then in service/fleet_cli.py), it
    prints the stored file byte for byte.

    Never regenerate that file from the code under test to make this test pass: it is the
    contract, not a snapshot of whatever the code does. Only an issue that changes the
    contract may replace it, saying so, with the matching lines in allowlist.txt. Replaced
    since: issue 22 added metrics.time_bound_ratio to every controller; the new file was
    checked to equal the old one with that key removed, everywhere; issue 20 added
    path.margin_relaxed (empty for the README example), checked the same way. Issue 23 (item 6)
    added footprint.source and made each order edge's length its NURBS's arc length and each
    node's allowedDeviationXY fit the corridors beside it; the new file was checked to equal the
    old one with those three keys removed, everywhere. Issue 21 replaced auto's
    planner by the exact tangent graph: the example's path is now the polyline round the exact
    geodesic (6 vertices, 1.70054 m, within 0.081 % of the optimum 1.69916 m; it was 5 vertices,
    1.70131 m, 0.127 % long), so every schedule and trajectory changed, and path.optimum_length_m
    was added (the only key added or removed). Issue 22 again added
    metrics.optimal's final_heading, final_heading_rad, heading_reason and warm_start, and
    validation.drive_calibration's turn_gain and turn_loss_rad_s; checked likewise with those
    keys removed. Issue 20 drew footprint.outline's arcs with half the chords (a drawing aid;
    the README example's compact answer had grown past 40 kB with the exact planner's extra
    leg); checked equal without `outline`. Issue 21's map graph (the tangent graph built once
    per World, queried apart) changed path.optimum_length_m in its last bit
    (1.6991617964843362 -> ...364: the same geodesic summed in another order); nothing else.
    Then its pair screen by dot products (graph-build) put the polyline round the obstacle's
    arc at other tangent points: the same 6 vertices and length (1.70053547199628 m, to the
    bit; optimum_length_m back to ...362), direct 4.650 -> 4.629 s, decomposition 6.032 ->
    5.972 s, every validation passing; all schedules and exports follow the new vertices.
    Issue 20 made each corridor side exact to the millimetre (the widest whole millimetre
    that keeps the clearance, the next one failing; the bisection had stopped up to 1.5 mm
    short): 41 values changed, every one a corridor width or an allowedDeviationXY (capped by
    the corridors beside its node), every one 1 mm wider; nothing else. Issue 23 (item 5, the
    vehicle within 10 % of a turning schedule) made an edge's maxSpeed and maxRotationSpeed
    count the step beside each of its nodes (a step holds its ramp's middle speed): three
    values changed, the maxSpeed of optimal's order edges 1-3, each higher (0.6927 -> 0.7037,
    0.7386 -> 0.7508, 0.7761 -> 0.7890 m/s); nothing else. Session 35 found the file was
    one machine's arithmetic, not the contract's: the same code, pinned requirements and
    request gave 3771 other numbers on an AVX2 machine (the held optimum's solve 43 iterations
    instead of 45, its duration 5e-8 s longer, its wheel speeds within 1.1e-3 rad/s and its
    waypoints within 9e-5 m, the MPC's numbers within 1.3e-13; every key, string and flag the
    same, and the other controllers but a validation's final error in its last bit). The
    processes now start with the same numpy and OpenBLAS kernels on every x86-64 CPU with AVX2
    (service/planning/arithmetic.py, also set for this suite by tests/__init__.py), and the
    file was made again by readme_answers() with them; checked to differ from the old one only
    in those numbers. Session 36 added footprint.covers_body (true for the README example):
    made again by readme_answers(), the only difference that key, in its three answers.
    Session 37 posed the held optimum on each interval's velocity change (issue 22 item 1: its
    solves 7-9 ms at the median where they took 150-330): the example's optimum is now
    fatrop's (70 iterations; IPOPT's 43 before), 3.0333602 s against 3.0333587 (5e-7 relative:
    both at the solvers' tolerance), another motion of the same time (a minimum-time motion
    round a corner is not unique); made again by readme_answers(), the differences only in
    `optimal`'s answer and its order, path and trajectory exports, no key added or removed.
    Session 37 also added validation.drive_calibration's fitted and turn_fitted (true for the
    README example's robot): made again, the only difference those keys, in six validations.
    """
    expected = README_ANSWERS.read_text(encoding="utf-8")
    got = asyncio.run(readme_answers(tmp_path))
    if got != expected:
        paths = list(json_differences(json.loads(expected), json.loads(got)))
        first = next((i for i, (e, g) in enumerate(zip(expected, got, strict=False)) if e != g),
                     min(len(expected), len(got)))
        where = paths[:15] or [f"the same JSON, another text from character {first}"]
        pytest.fail(f"the README answers differ from {README_ANSWERS.name} "
                    f"({len(paths)} JSON paths), first:\n" + "\n".join(where))
