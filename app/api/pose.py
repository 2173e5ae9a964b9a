"""``GET /api/v1/pose`` and ``GET /api/v1/detections``: the latest fused and tag-only camera pose."""

from __future__ import annotations

import logging

from flask import Blueprint, jsonify

from app.api import get_runtime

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
