"""``GET /api/v1/camera.mjpg`` (MJPEG with tag overlays) and ``GET /api/v1/camera.jpg`` (one frame)."""

from __future__ import annotations

import logging
import threading
import time

from flask import Blueprint, abort, current_app

from app.api import get_runtime, query_flag, query_number
from app.openapi import MAX_S, OVERLAY, QUALITY, operation, query_param
from app.overlay import draw_overlay, encode_jpeg, pose_text, preview_resize
from app.streams import jpeg_response, mjpeg_response

log = logging.getLogger(__name__)

bp = Blueprint("camera", __name__, url_prefix="/api/v1")

# Preview widths are rounded up to this step, so that dashboards of similar sizes share one encoding.
WIDTH_STEP_PX = 160
# The fused pose written on the video is at most this old (the SSE "pose" period): the runtime
# keeps it so while a stream draws it, at no more than this rate (``Runtime.pose_payload``).
OVERLAY_POSE_MAX_AGE_S = 0.1


def preview_width(requested: int, frame_width: int) -> int:
    """The width a preview is encoded at: the request rounded up to ``WIDTH_STEP_PX``, never wider
    than the frame (0: the frame's own)."""
    if requested <= 0:
        return frame_width
    return min(frame_width, -(-requested // WIDTH_STEP_PX) * WIDTH_STEP_PX)


class JpegCache:
    """Encodes each (frame, overlay, quality, width) once, however many clients watch it; and for
    streams at a rate below the camera's, at most that rate for all of them together.

    Two dashboards at 15 frames a second pick different frames of a 30 fps camera unless they
    share: a stream asking for a frame within one of its periods of the last encoding at its
    settings gets that encoding (a frame at most one period old, what its rate asks), so the
    encodings a second stay at the fastest stream's rate, not the sum of them.
    """

    def __init__(self, clock=time.monotonic):
        self._lock = threading.Lock()
        self._clock = clock
        # (overlay, quality, width) -> (frame seq, encoded at (monotonic s), JPEG bytes)
        self._cache: dict[tuple[bool, int, int], tuple[int, float, bytes]] = {}
        self.encoded = 0

    def get(self, rt, seq: int, frame, detections, *, overlay: bool, quality: int, width: int = 0,
            period_s: float = 0.0) -> bytes:
        """The JPEG of frame ``seq`` (or, with ``period_s``, of a frame encoded less than
        ``period_s`` seconds ago at the same settings)."""
        image = frame.image
        w = preview_width(width, image.shape[1])
        key = (overlay, quality, w)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None and (hit[0] == seq or (hit[0] < seq and self._clock() - hit[1] < period_s)):
                return hit[2]
            s = w / image.shape[1]
            if w < image.shape[1]:
                # A dashboard's panel is a fraction of the sensor's width: encoding at the panel's
                # size costs a fraction of the full frame's (JPEG and overlay alike).
                h = max(1, round(image.shape[0] * s))
                image = preview_resize(image, w, h)
            if overlay:
                poses = rt.pose_payload(OVERLAY_POSE_MAX_AGE_S)
                est = poses.get("fused") or poses.get("tag")
                label = "fused" if poses.get("fused") else "tags"
                image = draw_overlay(image, detections, pose_text(est, label), image_scale=s)
            jpg = encode_jpeg(image, quality)
            self._cache[key] = (seq, self._clock(), jpg)
            self.encoded += 1
            return jpg


def _cache() -> JpegCache:
    return current_app.extensions.setdefault("seapose.jpeg", JpegCache())


@bp.get("/camera.jpg")
def camera_jpg():
    rt = get_runtime()
    overlay = query_flag("overlay", True)
    quality = int(query_number("quality", 80, 10, 100, integer=True))
    width = int(query_number("width", 0, 0, 16384, integer=True))
    got = rt.wait_frame(0, timeout=0.0)
    if got is None:
        abort(503, description="no camera frame yet")
    seq, frame, dets = got
    return jpeg_response(_cache().get(rt, seq, frame, dets, overlay=overlay, quality=quality, width=width))


@bp.get("/camera.mjpg")
def camera_mjpg():
    rt = get_runtime()
    overlay = query_flag("overlay", True)
    quality = int(query_number("quality", 80, 10, 100, integer=True))
    width = int(query_number("width", 0, 0, 16384, integer=True))
    max_fps = float(current_app.config["MJPEG_MAX_FPS"])
    fps = query_number("fps", max_fps, 0.5, max_fps)
    max_s = query_number("max_s", 0.0, 0.0, 86400.0)
    cache = _cache()

    def render() -> bytes | None:
        got = rt.wait_frame(0, timeout=0.0)  # the newest frame
        return None if got is None else cache.get(rt, *got, overlay=overlay, quality=quality, width=width,
                                                  period_s=0.95 / fps)

    return mjpeg_response(render, rt.wait_frame, fps=fps, max_s=max_s)


WIDTH = query_param("width", {"type": "integer", "minimum": 0, "maximum": 16384},
                    f"encode at about this width, px (rounded up to {WIDTH_STEP_PX}; 0 or wider than the "
                    "frame: the frame's own), the overlay scaled with it")

# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/camera.mjpg": {"get": operation(
        "MJPEG video with overlays (multipart/x-mixed-replace)", tag="camera", op_id="getCameraMjpeg",
        ok={"description": "MJPEG stream",
            "content": {"multipart/x-mixed-replace": {"schema": {"type": "string"}}}},
        params=[query_param("fps", {"type": "number", "minimum": 0.5, "maximum": 30}, "most frames a second"),
                OVERLAY, QUALITY, WIDTH, MAX_S], codes=(400, 503))},
    "/api/v1/camera.jpg": {"get": operation(
        "The latest frame as one JPEG", tag="camera", op_id="getCameraJpeg",
        ok={"description": "JPEG", "content": {"image/jpeg": {"schema": {"type": "string"}}}},
        params=[OVERLAY, QUALITY, WIDTH], codes=(400, 503))},
}
