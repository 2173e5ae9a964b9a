"""``GET /api/v1/openapi.json`` and ``GET /docs`` (rendered in the browser from local assets)."""

from __future__ import annotations

import logging

from flask import Blueprint, current_app, jsonify, send_from_directory

from app.openapi import build_document, operation

log = logging.getLogger(__name__)

bp = Blueprint("docs", __name__)

@bp.get("/api/v1/openapi.json")
def openapi_json():
    doc = current_app.extensions.get("seapose.openapi")
    if doc is None:
        doc = build_document(current_app)
        current_app.extensions["seapose.openapi"] = doc
    return jsonify(doc)


@bp.get("/docs")
def docs_page():
    from app.server import STATIC_DIR

    return send_from_directory(STATIC_DIR, "docs.html", max_age=0)


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/openapi.json": {"get": operation("This document", tag="docs", op_id="getOpenapi")},
}
