"""The OpenAPI 3.1 document of ``/api/v1``: each blueprint module owns its paths (``OPENAPI_PATHS``,
built with ``operation`` and the shared pieces here) and ``build_document`` gathers them from the
blueprints the app registered, as each Moonraker component registers its own endpoints."""

from __future__ import annotations

import logging
import re

from calibration_store.json_schema import json_schemas

log = logging.getLogger(__name__)

BEARER = [{"bearer": []}]

ERROR = {"description": "error",
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}
_ANY_OBJ = {"type": "object", "additionalProperties": True}


def json_response(desc: str, schema: dict | None = None) -> dict:
    return {"description": desc, "content": {"application/json": {"schema": schema or _ANY_OBJ}}}


def operation(summary: str, *, tag: str, ok: dict | None = None, auth: bool = False,
              params: list | None = None, body: dict | None = None, codes: tuple[int, ...] = (),
              op_id: str, status: int = 200) -> dict:
    """One operation of a blueprint's ``OPENAPI_PATHS``: ``ok`` answered with ``status``, an Error
    for each of ``codes`` (and 401 when it needs the token)."""
    responses: dict = {str(status): ok or json_response("OK")}
    for c in codes:
        responses[str(c)] = ERROR
    if auth:
        responses["401"] = ERROR
    op: dict = {"summary": summary, "operationId": op_id, "tags": [tag], "responses": responses}
    if auth:
        op["security"] = BEARER
    if params:
        op["parameters"] = params
    if body:
        op["requestBody"] = body
    return op


def query_param(name: str, schema: dict, desc: str) -> dict:
    return {"name": name, "in": "query", "required": False, "schema": schema, "description": desc}


def path_param(name: str, schema: dict, desc: str) -> dict:
    return {"name": name, "in": "path", "required": True, "schema": schema, "description": desc}


POSE = {"type": ["object", "null"], "properties": {
    "position": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
                 "description": "m, world frame"},
    "orientation_wxyz": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
    "rpy_deg": {"type": "array", "items": {"type": "number"}}}, "additionalProperties": True}
SCHEMAS = "#/components/schemas/"


def schema_ref(name: str) -> dict:
    """A ``$ref`` to one of ``calibration_store.json_schema``'s documents, published as a component."""
    return {"$ref": SCHEMAS + name}


def document_body(*names: str) -> dict:
    """A request body that is one of the named documents, as JSON or as an uploaded file."""
    one = schema_ref(names[0]) if len(names) == 1 else {"oneOf": [schema_ref(n) for n in names]}
    return {"required": True, "content": {
        "application/json": {"schema": one},
        "multipart/form-data": {"schema": {"type": "object", "properties": {
            "file": {"type": "string", "format": "binary"}}}}}}


def json_body(name: str) -> dict:
    return {"required": True, "content": {"application/json": {"schema": schema_ref(name)}}}


ENTRY_ID = path_param("entry_id", {"type": "string"}, "history entry id (from the history list)")
MAX_S = query_param("max_s", {"type": "number", "minimum": 0, "maximum": 86400},
            "end the stream after this many seconds (0: never)")
OVERLAY = query_param("overlay", {"type": "boolean"},
                      "draw tag outlines, centres, ids and the pose (default true)")
QUALITY = query_param("quality", {"type": "integer", "minimum": 10, "maximum": 100},
                      "JPEG quality (default 80)")


_CONVERTER = re.compile(r"<(?:[a-z_]+:)?([a-zA-Z_][a-zA-Z0-9_]*)>")


def flask_rule_to_path(rule: str) -> str:
    """``/a/<int:tag_id>/b`` -> ``/a/{tag_id}/b``."""
    return _CONVERTER.sub(r"{\1}", rule)


def build_document(app) -> dict:
    """The OpenAPI document for ``app``.

    Every registered blueprint's module contributes its ``OPENAPI_PATHS``; a route no module
    documents is still listed, with a generic entry marked ``x-undocumented`` (so clients and
    the fuzzer see it, and the API tests catch it).
    """
    import sys

    paths: dict = {}
    for bp in app.blueprints.values():
        mod = sys.modules[bp.import_name]
        for p, ops in (getattr(mod, "OPENAPI_PATHS", None) or {}).items():
            paths.setdefault(p, {}).update(ops)
    for rule in app.url_map.iter_rules():
        if not rule.rule.startswith("/api/v1"):
            continue
        p = flask_rule_to_path(rule.rule)
        for m in sorted((rule.methods or set()) - {"HEAD", "OPTIONS"}):
            if m.lower() in paths.get(p, {}):
                continue
            params = [path_param(a, {"type": "integer"
                                     if rule._converters[a].__class__.__name__ == "IntegerConverter"
                                     else "string"}, a) for a in rule.arguments]
            op = {"summary": f"{rule.endpoint} (no schema published by its module)",
                  "operationId": rule.endpoint.replace(".", "_") + "_" + m.lower(),
                  "tags": [rule.endpoint.split(".")[0]], "x-undocumented": True,
                  "responses": {"200": json_response("OK"), "400": ERROR, "404": ERROR, "409": ERROR,
                                "503": ERROR}}
            if params:
                op["parameters"] = params
            if m in ("POST", "PUT", "PATCH", "DELETE"):
                op["security"] = BEARER
                op["responses"]["401"] = ERROR
            paths.setdefault(p, {})[m.lower()] = op
    return {
        "openapi": "3.1.0",
        "info": {"title": "seapose REST API", "version": "1",
                 "description": "Underwater camera positioning: pose, IMU, camera, calibration, wizards. "
                                "SI units; quaternions [w, x, y, z]; T_world_cam maps camera to world. "
                                "Read endpoints are open; state-changing ones need "
                                "'Authorization: Bearer <token>'. Errors are JSON {\"error\": ...}."},
        "servers": [{"url": "/"}],
        "paths": dict(sorted(paths.items())),
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {"Error": {"type": "object", "required": ["error"],
                                  "properties": {"error": {"type": "string"}}},
                        **json_schemas()},
        },
    }
