"""``GET /api/v1/openapi.json`` and ``GET /docs`` (rendered in the browser from local assets)."""

from __future__ import annotations

import logging

from flask import Blueprint, current_app, jsonify, send_from_directory

from app.openapi import build_document

log = logging.getLogger(__name__)

bp = Blueprint("docs", __name__)

OPTIONAL_MODULES = ("app.api.recordings", "app.api.recording_files", "app.api.wizard_camera",
                    "app.api.wizard_imu")


@bp.get("/api/v1/openapi.json")
def openapi_json():
    doc = current_app.extensions.get("seapose.openapi")
    if doc is None:
        doc = build_document(current_app, OPTIONAL_MODULES)
        current_app.extensions["seapose.openapi"] = doc
    return jsonify(doc)


@bp.get("/docs")
def docs_page():
    from app.server import STATIC_DIR

    return send_from_directory(STATIC_DIR, "docs.html", max_age=0)
