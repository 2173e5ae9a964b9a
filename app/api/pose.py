"""``GET /api/v1/pose`` and ``GET /api/v1/detections``: the latest fused and tag-only camera pose."""

from __future__ import annotations

import logging

from flask import Blueprint, jsonify

from app.api import get_runtime
from app.openapi import POSE, json_response, operation

log = logging.getLogger(__name__)

bp = Blueprint("pose", __name__, url_prefix="/api/v1")


def pose_payload(rt) -> dict:
    """The body of ``/api/v1/pose``: fused, tag-only and (simulation) true ``T_world_cam``."""
    snap = rt.snapshot()
    return {
        "frame": "world",
        "fused": snap.get("fused"),
        "tag": snap.get("pose"),
        "truth": snap.get("truth"),
        "truth_error": rt.truth_error,
        "camera_frame": snap.get("frame"),
    }


@bp.get("/pose")
def get_pose():
    return jsonify(pose_payload(get_runtime()))


@bp.get("/detections")
def get_detections():
    snap = get_runtime().snapshot()
    return jsonify({"camera_frame": snap.get("frame"), "detections": snap.get("detections") or []})


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/pose": {"get": operation(
        "Latest camera pose T_world_cam: fused (EKF), tag-only, and ground truth when simulated",
        tag="pose", op_id="getPose", ok=json_response("pose", {"type": "object", "properties": {
            "fused": POSE, "tag": POSE, "truth": POSE,
            "truth_error": {"type": ["object", "null"]}}}), codes=(503,))},
    "/api/v1/detections": {"get": operation(
        "Tag detections of the latest frame (corners TL,TR,BR,BL, px)", tag="pose", op_id="getDetections",
        codes=(503,))},
}
