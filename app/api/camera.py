"""``GET /api/v1/camera.mjpg`` (MJPEG with tag overlays) and ``GET /api/v1/camera.jpg`` (one frame)."""

from __future__ import annotations

import logging
import threading

from flask import Blueprint, abort, current_app

from app.api import get_runtime, query_flag, query_number
from app.openapi import MAX_S, OVERLAY, QUALITY, operation, query_param
from app.overlay import draw_overlay, encode_jpeg, pose_text
from app.streams import jpeg_response, mjpeg_response

log = logging.getLogger(__name__)

bp = Blueprint("camera", __name__, url_prefix="/api/v1")



class JpegCache:
    """Encodes each (frame, overlay, quality) once, however many clients watch it."""

    def __init__(self):
        self._lock = threading.Lock()
        self._cache: dict[tuple[bool, int], tuple[int, bytes]] = {}
        self.encoded = 0

    def get(self, rt, seq: int, frame, detections, *, overlay: bool, quality: int) -> bytes:
        key = (overlay, quality)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None and hit[0] == seq:
                return hit[1]
            image = frame.image
            if overlay:
                snap = rt.snapshot()
                est = snap.get("fused") or snap.get("pose")
                label = "fused" if snap.get("fused") else "tags"
                image = draw_overlay(image, detections, pose_text(est, label))
            jpg = encode_jpeg(image, quality)
            self._cache[key] = (seq, jpg)
            self.encoded += 1
            return jpg


def _cache() -> JpegCache:
    return current_app.extensions.setdefault("seapose.jpeg", JpegCache())


@bp.get("/camera.jpg")
def camera_jpg():
    rt = get_runtime()
    overlay = query_flag("overlay", True)
    quality = int(query_number("quality", 80, 10, 100, integer=True))
    got = rt.wait_frame(0, timeout=0.0)
    if got is None:
        abort(503, description="no camera frame yet")
    seq, frame, dets = got
    return jpeg_response(_cache().get(rt, seq, frame, dets, overlay=overlay, quality=quality))


@bp.get("/camera.mjpg")
def camera_mjpg():
    rt = get_runtime()
    overlay = query_flag("overlay", True)
    quality = int(query_number("quality", 80, 10, 100, integer=True))
    max_fps = float(current_app.config["MJPEG_MAX_FPS"])
    fps = query_number("fps", max_fps, 0.5, max_fps)
    max_s = query_number("max_s", 0.0, 0.0, 86400.0)
    cache = _cache()

    def render() -> bytes | None:
        got = rt.wait_frame(0, timeout=0.0)  # the newest frame
        return None if got is None else cache.get(rt, *got, overlay=overlay, quality=quality)

    return mjpeg_response(render, rt.wait_frame, fps=fps, max_s=max_s)


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/camera.mjpg": {"get": operation(
        "MJPEG video with overlays (multipart/x-mixed-replace)", tag="camera", op_id="getCameraMjpeg",
        ok={"description": "MJPEG stream",
            "content": {"multipart/x-mixed-replace": {"schema": {"type": "string"}}}},
        params=[query_param("fps", {"type": "number", "minimum": 0.5, "maximum": 30}, "most frames a second"),
                OVERLAY, QUALITY, MAX_S], codes=(400, 503))},
    "/api/v1/camera.jpg": {"get": operation(
        "The latest frame as one JPEG", tag="camera", op_id="getCameraJpeg",
        ok={"description": "JPEG", "content": {"image/jpeg": {"schema": {"type": "string"}}}},
        params=[OVERLAY, QUALITY], codes=(400, 503))},
}
