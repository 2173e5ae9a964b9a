"""Calibration page API: calibration.json in force, history/restore, download/upload; the tag map."""

from __future__ import annotations

import json
import logging
from dataclasses import replace

from flask import Blueprint, Response, abort, current_app, jsonify

from app.api import get_runtime, json_document, json_object
from app.auth import require_token
from app.openapi import ENTRY_ID, document_body, json_body, operation, path_param
from calibration_store.json_schema import tag_id_schema
from calibration_store.schema import Calibration, SchemaError, TagMap
from core.tag_families import FAMILIES

log = logging.getLogger(__name__)

bp = Blueprint("calibration", __name__, url_prefix="/api/v1")


def _store_errors():
    from calibration_store.store import StoreError, UnknownEntryError

    return StoreError, UnknownEntryError


def calibration_view(rt) -> dict:
    cal: Calibration = rt.calibration
    store = getattr(rt, "store", None)
    return {
        "calibration": cal.to_dict(),
        "ok": getattr(rt, "calibration_error", None) is None,
        "error": getattr(rt, "calibration_error", None),
        "path": None if store is None else str(store.path),
        "persistent": store is not None,
    }


def _save(fn, what: str):
    """Run a store write; StoreError -> 409, OSError -> 503, both JSON, nothing half-done."""
    StoreError, UnknownEntryError = _store_errors()
    try:
        return fn()
    except UnknownEntryError as exc:
        abort(404, description=str(exc))
    except StoreError as exc:
        abort(409, description=str(exc))
    except OSError as exc:
        log.exception("cannot write %s", what)
        abort(503, description=f"cannot write {what}: {exc.strerror or exc}")


@bp.get("/calibration")
def get_calibration():
    return jsonify(calibration_view(get_runtime()))


@bp.get("/calibration/download")
def download_calibration():
    rt = get_runtime()
    body = json.dumps(rt.calibration.to_dict(), indent=2)
    resp = Response(body, mimetype="application/json")
    resp.headers["Content-Disposition"] = 'attachment; filename="calibration.json"'
    return resp


@bp.put("/calibration")
@require_token
def put_calibration():
    """Upload a calibration.json (seapose.calibration/1 or Adafruit's list of 22 offsets)."""
    rt = get_runtime()
    doc = json_document()
    cal = Calibration.from_dict(doc)  # SchemaError -> 400 naming the field
    if isinstance(doc, list):  # Adafruit's file holds only the IMU offsets: keep the rest in force
        cal = replace(rt.calibration, imu=replace(rt.calibration.imu, bno055_offsets=cal.imu.bno055_offsets))
    path = _save(lambda: rt.apply_calibration(cal, save=True), "calibration.json")
    body = calibration_view(rt)
    body["saved_to"] = None if path is None else str(path)
    return jsonify(body)


@bp.get("/calibration/history")
def calibration_history():
    store = getattr(get_runtime(), "store", None)
    entries = [] if store is None else [e.to_dict() for e in store.history()]
    return jsonify({"entries": entries})


@bp.post("/calibration/history/<entry_id>/restore")
@require_token
def restore_calibration(entry_id: str):
    rt = get_runtime()
    store = getattr(rt, "store", None)
    if store is None:
        abort(409, description="this server keeps calibration in memory only (no store): nothing to restore")

    def do():
        store.restore(entry_id)
        res = store.load()
        if not res.ok:
            abort(409, description=res.error)
        rt.apply_calibration(res.calibration, save=False)

    _save(do, "calibration.json")
    return jsonify(calibration_view(rt))


# -- tag map --------------------------------------------------------------------------------------
def _tagmap_store():
    return current_app.extensions.get("seapose.tagmap_store")


def _apply_tagmap(rt, tm: TagMap) -> dict:
    want = getattr(getattr(getattr(rt, "options", None), "pipeline", None), "family", None)
    if want is not None and tm.family != want:
        raise SchemaError("family", f"the server's [tags] family is {want}, got {tm.family!r}")
    store = _tagmap_store()
    if store is not None:
        _save(lambda: store.save(tm), "tagmap.json")
    rt.apply_tagmap(tm)
    return tagmap_view(rt)


def tagmap_view(rt) -> dict:
    store = _tagmap_store()
    return {"tagmap": rt.tagmap.to_dict(), "persistent": store is not None,
            "path": None if store is None else str(store.path),
            # the map's family (its id range) and every family, for the editor
            "family": rt.tagmap.tag_family.to_dict(),
            "families": [f.to_dict() for f in FAMILIES.values()]}


@bp.get("/tagmap")
def get_tagmap():
    return jsonify(tagmap_view(get_runtime()))


@bp.put("/tagmap")
@require_token
def put_tagmap():
    rt = get_runtime()
    tm = TagMap.from_dict(json_document())
    return jsonify(_apply_tagmap(rt, tm))


@bp.post("/tagmap/tags")
@require_token
def add_tag():
    rt = get_runtime()
    body = json_object()
    tid = rt.tagmap.check_id(body.get("id"))
    if tid in rt.tagmap.by_id():
        abort(409, description=f"tag {tid} is already in the map; PATCH /api/v1/tagmap/tags/{tid} to edit it")
    tag = rt.tagmap.edited_tag(body, tid)
    tm = replace(rt.tagmap, tags=tuple(sorted(rt.tagmap.tags + (tag,), key=lambda t: t.id)))
    return jsonify(_apply_tagmap(rt, tm)), 201


@bp.patch("/tagmap/tags/<int:tag_id>")
@require_token
def edit_tag(tag_id: int):
    rt = get_runtime()
    rt.tagmap.check_id(tag_id)
    if tag_id not in rt.tagmap.by_id():
        abort(404, description=f"no tag {tag_id} in the map")
    tag = rt.tagmap.edited_tag(json_object(), tag_id)
    tm = replace(rt.tagmap, tags=tuple(tag if t.id == tag_id else t for t in rt.tagmap.tags))
    return jsonify(_apply_tagmap(rt, tm))


@bp.delete("/tagmap/tags/<int:tag_id>")
@require_token
def delete_tag(tag_id: int):
    rt = get_runtime()
    rt.tagmap.check_id(tag_id)
    if tag_id not in rt.tagmap.by_id():
        abort(404, description=f"no tag {tag_id} in the map")
    tm = replace(rt.tagmap, tags=tuple(t for t in rt.tagmap.tags if t.id != tag_id))
    return jsonify(_apply_tagmap(rt, tm))


@bp.get("/tagmap/history")
def tagmap_history():
    store = _tagmap_store()
    return jsonify({"entries": [] if store is None else [e.to_dict() for e in store.history()]})


@bp.post("/tagmap/history/<entry_id>/restore")
@require_token
def restore_tagmap(entry_id: str):
    rt = get_runtime()
    store = _tagmap_store()
    if store is None:
        abort(409, description="this server keeps the tag map in memory only (no store): nothing to restore")

    def do():
        store.restore(entry_id)
        res = store.load()
        if not res.ok:
            abort(409, description=res.error)
        rt.apply_tagmap(res.tagmap)

    _save(do, "tagmap.json")
    return jsonify(tagmap_view(rt))


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's); the
# documents' shapes are calibration_store.json_schema's components.
_TAG_ID = path_param("tag_id", tag_id_schema(), "tag id, in the range of the map's family")
OPENAPI_PATHS: dict = {
    "/api/v1/calibration": {
        "get": operation("calibration.json in force, and whether the file on disk was refused",
                   tag="calibration", op_id="getCalibration", codes=(503,)),
        "put": operation("Upload calibration.json (seapose.calibration/1 or Adafruit's 22 offsets): "
                   "validated, saved atomically with history, put in force",
                   tag="calibration", op_id="putCalibration", auth=True,
                   body=document_body("Calibration", "Bno055Offsets"),
                   codes=(400, 409, 413, 415, 503))},
    "/api/v1/calibration/download": {"get": operation(
        "calibration.json in force, as a download", tag="calibration", op_id="downloadCalibration",
        codes=(503,))},
    "/api/v1/calibration/history": {"get": operation(
        "Previous calibration.json versions, newest first", tag="calibration",
        op_id="getCalibrationHistory", codes=(503,))},
    "/api/v1/calibration/history/{entry_id}/restore": {"post": operation(
        "Put a previous calibration.json back in force", tag="calibration", op_id="restoreCalibration",
        auth=True, params=[ENTRY_ID], codes=(404, 409, 503))},
    "/api/v1/tagmap": {
        "get": operation("Tag map in force", tag="tagmap", op_id="getTagmap", codes=(503,)),
        "put": operation("Upload tagmap.json (validated, saved with history)", tag="tagmap",
                         op_id="putTagmap", auth=True, body=document_body("TagMap"),
                         codes=(400, 409, 413, 415, 503))},
    "/api/v1/tagmap/tags": {"post": operation(
        "Add a tag", tag="tagmap", op_id="addTag", auth=True, body=json_body("TagEdit"),
        codes=(400, 409, 415, 503))},
    "/api/v1/tagmap/tags/{tag_id}": {
        "patch": operation("Edit a tag's size and/or pose", tag="tagmap", op_id="editTag", auth=True,
                     params=[_TAG_ID], body=json_body("TagEdit"), codes=(400, 404, 415, 503)),
        "delete": operation("Remove a tag", tag="tagmap", op_id="deleteTag", auth=True, params=[_TAG_ID],
                      codes=(400, 404, 503))},
    "/api/v1/tagmap/history": {"get": operation("Previous tag maps, newest first", tag="tagmap",
                                          op_id="getTagmapHistory")},
    "/api/v1/tagmap/history/{entry_id}/restore": {"post": operation(
        "Put a previous tag map back in force", tag="tagmap", op_id="restoreTagmap", auth=True,
        params=[ENTRY_ID], codes=(404, 409, 503))},
}
