"""``GET /api/v1/imu``: the latest BNO055 sample (the ``/imu`` record of DESIGN.md)."""

from __future__ import annotations

import logging

from flask import Blueprint, jsonify

from app.api import get_runtime
from app.openapi import operation

log = logging.getLogger(__name__)

bp = Blueprint("imu", __name__, url_prefix="/api/v1")


@bp.get("/imu")
def get_imu():
    rec = get_runtime().imu_record()
    return jsonify({"sample": rec})


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/imu": {"get": operation("Latest BNO055 sample (the /imu record of DESIGN.md)", tag="imu",
                               op_id="getImu", codes=(503,))},
}
