"""``GET /api/v1/stream``: server-sent events pose / imu / detections / status for the dashboard."""

from __future__ import annotations

import logging

from flask import Blueprint, Response, abort, current_app, request, stream_with_context

from app.api import get_runtime, query_number
from app.openapi import MAX_S, operation, query_param
from app.streams import DEFAULT_RATES_HZ, StreamLimitReached, refused_response, sse_events

log = logging.getLogger(__name__)

bp = Blueprint("stream", __name__, url_prefix="/api/v1")

QUEUE_LEN = 64  # per client; the oldest message is dropped when full


@bp.get("/stream")
def stream():
    rt = get_runtime()
    hub = current_app.extensions["seapose.hub"]
    names = set(DEFAULT_RATES_HZ)
    raw = request.args.get("events")
    if raw:
        asked = {n.strip() for n in raw.split(",") if n.strip()}
        unknown = asked - names
        if unknown or not asked:
            abort(400, description=f"unknown event name(s) {sorted(unknown)}; choose from {sorted(names)}")
        names = asked
    max_s = query_number("max_s", 0.0, 0.0, 86400.0)
    try:
        slot = hub.acquire("sse", request.remote_addr)
    except StreamLimitReached as exc:
        return refused_response(exc)

    def release() -> None:
        hub.release(slot)

    try:
        snap = rt.snapshot()
        initial = []
        if "status" in names:
            initial.append(("status", rt.status()))
        if "imu" in names and snap.get("imu"):
            initial.append(("imu", snap["imu"]))
        if "pose" in names and (snap.get("fused") or snap.get("pose")):
            initial.append(("pose", {"fused": snap.get("fused"), "tag": snap.get("pose"),
                                     "truth": snap.get("truth")}))

        def unsubscribe(sub) -> None:
            hub.add_dropped(int(getattr(sub, "dropped", 0)))
            sub.close()

        gen = sse_events(lambda: rt.bus.subscribe(QUEUE_LEN, names), unsubscribe, names=names,
                         initial=initial, max_duration_s=max_s or None)
        resp = Response(stream_with_context(gen), mimetype="text/event-stream")
    except BaseException:
        release()
        raise
    resp.call_on_close(release)
    resp.headers["Cache-Control"] = "no-cache"
    resp.headers["X-Accel-Buffering"] = "no"
    return resp


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/stream": {"get": operation(
        "Server-sent events: pose (<=10/s), imu (<=10/s), detections (<=5/s), status (1/s)",
        tag="streams", op_id="getStream",
        ok={"description": "event stream",
            "content": {"text/event-stream": {"schema": {"type": "string"}}}},
        params=[query_param("events", {"type": "string"},
                            "comma-separated subset of pose,imu,detections,status"),
                MAX_S], codes=(400, 503))},
}
