"""The OpenAPI 3.1 document of ``/api/v1``, built from one table that mirrors the registered routes."""

from __future__ import annotations

import logging
import re

log = logging.getLogger(__name__)

BEARER = [{"bearer": []}]

ERROR = {"description": "error",
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}
_ANY_OBJ = {"type": "object", "additionalProperties": True}


def _json(desc: str, schema: dict | None = None) -> dict:
    return {"description": desc, "content": {"application/json": {"schema": schema or _ANY_OBJ}}}


def operation(summary: str, *, tag: str, ok: dict | None = None, auth: bool = False,
              params: list | None = None, body: dict | None = None, codes: tuple[int, ...] = (),
              op_id: str) -> dict:
    responses: dict = {"200": ok or _json("OK")}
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


def _q(name: str, schema: dict, desc: str) -> dict:
    return {"name": name, "in": "query", "required": False, "schema": schema, "description": desc}


def _p(name: str, schema: dict, desc: str) -> dict:
    return {"name": name, "in": "path", "required": True, "schema": schema, "description": desc}


_POSE = {"type": ["object", "null"], "properties": {
    "position": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
                 "description": "m, world frame"},
    "orientation_wxyz": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
    "rpy_deg": {"type": "array", "items": {"type": "number"}}}, "additionalProperties": True}
_JSON_BODY = {"required": True, "content": {"application/json": {"schema": _ANY_OBJ}}}
_DOC_BODY = {"required": True, "content": {
    "application/json": {"schema": {"oneOf": [_ANY_OBJ, {"type": "array"}]}},
    "multipart/form-data": {"schema": {"type": "object", "properties": {
        "file": {"type": "string", "format": "binary"}}}}}}
_TAG_BODY = {"required": True, "content": {"application/json": {"schema": {
    "type": "object", "properties": {
        "id": {"type": "integer", "minimum": 0, "maximum": 586},
        "size": {"type": "number", "exclusiveMinimum": 0, "description": "black-square edge, m"},
        "position": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        "orientation_wxyz": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4}},
    "additionalProperties": False}}}}
_TAG_ID = _p("tag_id", {"type": "integer", "minimum": 0, "maximum": 586}, "tag36h11 id")
_ENTRY_ID = _p("entry_id", {"type": "string"}, "history entry id (from the history list)")
_MAX_S = _q("max_s", {"type": "number", "minimum": 0, "maximum": 86400},
            "end the stream after this many seconds (0: never)")
_OVERLAY = _q("overlay", {"type": "boolean"}, "draw tag outlines, centres, ids and the pose (default true)")
_QUALITY = _q("quality", {"type": "integer", "minimum": 10, "maximum": 100}, "JPEG quality (default 80)")


def _paths() -> dict:
    return {
        "/api/v1/pose": {"get": operation(
            "Latest camera pose T_world_cam: fused (EKF), tag-only, and ground truth when simulated",
            tag="pose", op_id="getPose", ok=_json("pose", {"type": "object", "properties": {
                "fused": _POSE, "tag": _POSE, "truth": _POSE,
                "truth_error": {"type": ["object", "null"]}}}), codes=(503,))},
        "/api/v1/detections": {"get": operation(
            "Tag detections of the latest frame (corners TL,TR,BR,BL, px)", tag="pose", op_id="getDetections",
            codes=(503,))},
        "/api/v1/imu": {"get": operation("Latest BNO055 sample (the /imu record of DESIGN.md)", tag="imu",
                                   op_id="getImu", codes=(503,))},
        "/api/v1/status": {"get": operation(
            "Health: per component state/rate/errors, filter, telemetry, streams, warnings",
            tag="status", op_id="getStatus")},
        "/api/v1/telemetry": {"get": operation("CPU, memory, temperature and disk of the host", tag="status",
                                         op_id="getTelemetry")},
        "/api/v1/info": {"get": operation("Server set-up for clients: auth mode, 3D view port, features",
                                    tag="status", op_id="getInfo")},
        "/api/v1/auth/check": {"post": operation("Check a bearer token (200 when right)", tag="status",
                                           op_id="checkAuth", auth=True)},
        "/api/v1/stream": {"get": operation(
            "Server-sent events: pose (<=10/s), imu (<=10/s), detections (<=5/s), status (1/s)",
            tag="streams", op_id="getStream",
            ok={"description": "event stream",
                "content": {"text/event-stream": {"schema": {"type": "string"}}}},
            params=[_q("events", {"type": "string"}, "comma-separated subset of pose,imu,detections,status"),
                    _MAX_S], codes=(400, 503))},
        "/api/v1/camera.mjpg": {"get": operation(
            "MJPEG video with overlays (multipart/x-mixed-replace)", tag="camera", op_id="getCameraMjpeg",
            ok={"description": "MJPEG stream",
                "content": {"multipart/x-mixed-replace": {"schema": {"type": "string"}}}},
            params=[_q("fps", {"type": "number", "minimum": 0.5, "maximum": 30}, "most frames a second"),
                    _OVERLAY, _QUALITY, _MAX_S], codes=(400, 503))},
        "/api/v1/camera.jpg": {"get": operation(
            "The latest frame as one JPEG", tag="camera", op_id="getCameraJpeg",
            ok={"description": "JPEG", "content": {"image/jpeg": {"schema": {"type": "string"}}}},
            params=[_OVERLAY, _QUALITY], codes=(400, 503))},
        "/api/v1/calibration": {
            "get": operation("calibration.json in force, and whether the file on disk was refused",
                       tag="calibration", op_id="getCalibration", codes=(503,)),
            "put": operation("Upload calibration.json (seapose.calibration/1 or Adafruit's 22 offsets): "
                       "validated, saved atomically with history, put in force",
                       tag="calibration", op_id="putCalibration", auth=True, body=_DOC_BODY,
                       codes=(400, 409, 413, 415, 503))},
        "/api/v1/calibration/download": {"get": operation(
            "calibration.json in force, as a download", tag="calibration", op_id="downloadCalibration",
            codes=(503,))},
        "/api/v1/calibration/history": {"get": operation(
            "Previous calibration.json versions, newest first", tag="calibration",
            op_id="getCalibrationHistory", codes=(503,))},
        "/api/v1/calibration/history/{entry_id}/restore": {"post": operation(
            "Put a previous calibration.json back in force", tag="calibration", op_id="restoreCalibration",
            auth=True, params=[_ENTRY_ID], codes=(404, 409, 503))},
        "/api/v1/tagmap": {
            "get": operation("Tag map in force", tag="tagmap", op_id="getTagmap", codes=(503,)),
            "put": operation("Upload tagmap.json (validated, saved with history)", tag="tagmap",
                             op_id="putTagmap", auth=True, body=_DOC_BODY, codes=(400, 409, 413, 415, 503))},
        "/api/v1/tagmap/tags": {"post": operation(
            "Add a tag", tag="tagmap", op_id="addTag", auth=True, body=_TAG_BODY,
            codes=(400, 409, 415, 503))},
        "/api/v1/tagmap/tags/{tag_id}": {
            "patch": operation("Edit a tag's size and/or pose", tag="tagmap", op_id="editTag", auth=True,
                         params=[_TAG_ID], body=_TAG_BODY, codes=(400, 404, 415, 503)),
            "delete": operation("Remove a tag", tag="tagmap", op_id="deleteTag", auth=True, params=[_TAG_ID],
                          codes=(400, 404, 503))},
        "/api/v1/tagmap/history": {"get": operation("Previous tag maps, newest first", tag="tagmap",
                                              op_id="getTagmapHistory")},
        "/api/v1/tagmap/history/{entry_id}/restore": {"post": operation(
            "Put a previous tag map back in force", tag="tagmap", op_id="restoreTagmap", auth=True,
            params=[_ENTRY_ID], codes=(404, 409, 503))},
        "/api/v1/wizards/imu": {"get": operation(
            "BNO055 wizard state: steps, levels and history, faces done, attitude, warnings",
            tag="imu wizard", op_id="getImuWizard", codes=(503,))},
        "/api/v1/wizards/imu/start": {"post": operation("Start the wizard over", tag="imu wizard",
                                                  op_id="startImuWizard", auth=True, codes=(503,))},
        "/api/v1/wizards/imu/straighten": {"post": operation(
            "Zero the displayed attitude at the current orientation", tag="imu wizard",
            op_id="straightenImu", auth=True, codes=(409, 503))},
        "/api/v1/wizards/imu/save": {"post": operation(
            "Read the 22 BNO055 offsets and save them into calibration.json", tag="imu wizard",
            op_id="saveImuCalibration", auth=True, codes=(409, 503))},
        "/api/v1/wizards/imu/load": {"post": operation(
            "Write the saved offsets back into the BNO055", tag="imu wizard", op_id="loadImuCalibration",
            auth=True, codes=(409, 503))},
        "/api/v1/openapi.json": {"get": operation("This document", tag="docs", op_id="getOpenapi")},
    }


_CONVERTER = re.compile(r"<(?:[a-z_]+:)?([a-zA-Z_][a-zA-Z0-9_]*)>")


def flask_rule_to_path(rule: str) -> str:
    """``/a/<int:tag_id>/b`` -> ``/a/{tag_id}/b``."""
    return _CONVERTER.sub(r"{\1}", rule)


def build_document(app, extra_modules: tuple[str, ...] = ()) -> dict:
    """The OpenAPI document for ``app``.

    Routes of other parts' blueprints (``app.api.recordings``, ``app.api.wizard_camera``)
    are taken from their module's ``OPENAPI_PATHS`` dict when it has one; routes still
    missing are listed with a generic entry marked ``x-undocumented`` (so clients and
    the fuzzer still see them).
    """
    import importlib

    paths = _paths()
    for modname in extra_modules:
        try:
            mod = importlib.import_module(modname)
        except ImportError:
            continue
        for p, ops in (getattr(mod, "OPENAPI_PATHS", None) or {}).items():
            paths.setdefault(p, {}).update(ops)
    for rule in app.url_map.iter_rules():
        if not rule.rule.startswith("/api/v1"):
            continue
        p = flask_rule_to_path(rule.rule)
        for m in sorted((rule.methods or set()) - {"HEAD", "OPTIONS"}):
            if m.lower() in paths.get(p, {}):
                continue
            params = [_p(a, {"type": "integer" if rule._converters[a].__class__.__name__ == "IntegerConverter"
                              else "string"}, a) for a in rule.arguments]
            op = {"summary": f"{rule.endpoint} (no schema published by its module)",
                  "operationId": rule.endpoint.replace(".", "_") + "_" + m.lower(),
                  "tags": [rule.endpoint.split(".")[0]], "x-undocumented": True,
                  "responses": {"200": _json("OK"), "400": ERROR, "404": ERROR, "409": ERROR, "503": ERROR}}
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
                                  "properties": {"error": {"type": "string"}}}},
        },
    }
