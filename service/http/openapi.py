"""The OpenAPI document as generated clients read it: what FastAPI does not write by itself.

- `securitySchemes`: the API keys as a Bearer scheme, on every `/v1/*` operation (optional:
  a deployment without `--api-keys` takes none).
- Every array schema says its `items`: JSON Schema reads a missing `items` as "any", but
  openapi-python-client drops a response whose schema has an array without them (the
  official VDA 5050 order.schema's `actionParameter.value`), so `items: {}` says it.

`Idempotency-Key` is declared by its routes (service/http/idempotency.py IDEMPOTENCY_HEADER).
tests/test_generated_client.py generates a client from the committed document, offline.
"""

from __future__ import annotations

from fastapi import FastAPI

from service.http.auth import GUARDED_PREFIX

SCHEME = "ApiKey"
SECURITY_SCHEMES = {SCHEME: {
    "type": "http", "scheme": "bearer",
    "description": "An API key (`mecaplan keys add`), as `Authorization: Bearer KEY`, on "
                   "every /v1 route of a deployment started with --api-keys; 401 "
                   "UNAUTHORIZED without a known one"}}
# The key, or none where the deployment runs without keys (loopback only).
SECURITY = [{SCHEME: []}, {}]
METHODS = ("get", "put", "post", "delete", "patch")


def complete(document: dict) -> dict:
    """`document` (FastAPI's) with the security scheme and every array's items, in place."""
    document.setdefault("components", {})["securitySchemes"] = SECURITY_SCHEMES
    for path, item in document["paths"].items():
        if path.startswith(GUARDED_PREFIX):
            for method in METHODS:
                if method in item:
                    item[method]["security"] = SECURITY
    _say_items(document)
    return document


def _say_items(node: object) -> None:
    if isinstance(node, dict):
        types = node.get("type")
        if (types == "array" or (isinstance(types, list) and "array" in types)) and not (
                "items" in node or "prefixItems" in node):
            node["items"] = {}
        for value in node.values():
            _say_items(value)
    elif isinstance(node, list):
        for value in node:
            _say_items(value)


def for_clients(app: FastAPI) -> None:
    """Make `app.openapi()` (and /openapi.json, and `mecaplan openapi`) the completed document,
    built once."""
    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            complete(generate())  # FastAPI keeps the document it returns: completed in place
        return app.openapi_schema

    app.openapi = openapi
