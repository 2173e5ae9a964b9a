"""``GET /api/v1/imu``: the latest BNO055 sample (the ``/imu`` record of DESIGN.md)."""

from __future__ import annotations

import logging

from flask import Blueprint, jsonify

from app.api import get_runtime

log = logging.getLogger(__name__)

bp = Blueprint("imu", __name__, url_prefix="/api/v1")


@bp.get("/imu")
def get_imu():
    rec = get_runtime().snapshot().get("imu")
    return jsonify({"sample": rec})
