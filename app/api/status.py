"""``GET /api/v1/status``, ``/telemetry``, ``/info`` and ``POST /api/v1/auth/check``: health and set-up."""

from __future__ import annotations

import logging

from flask import Blueprint, current_app, jsonify, request

from app.auth import auth_enabled, require_token
from app.openapi import operation

log = logging.getLogger(__name__)

bp = Blueprint("status", __name__, url_prefix="/api/v1")


_ERROR_COUNTERS = {"imu": ("read_failures", "transport_errors", "open_failures"),
                   "camera": ("read_failures", "dropped_frames", "dropped")}


def _sensor(name: str, s: dict, fallback_state, rate) -> dict:
    errors = s.get("errors")
    if errors is None:
        found = [int(s[k]) for k in _ERROR_COUNTERS[name] if isinstance(s.get(k), int | float)]
        errors = sum(found) if found else 0
    return {"state": s.get("state", fallback_state), "rate_hz": rate, "errors": errors,
            "last_error": s.get("last_error")}


def _components(rt_status: dict) -> dict:
    """Per component (imu, camera, detector, filter, recorder): state, rate, errors, last error."""
    src = rt_status.get("source") or {}
    rates = rt_status.get("rates") or {}
    errors = rt_status.get("errors") or []
    fallback = src.get("state", rt_status.get("state"))
    out = {}
    for name, rate_key in (("imu", "imu_hz"), ("camera", "frames_hz")):
        s = src.get(name) if isinstance(src.get(name), dict) else src  # a sim rig reports both at once
        out[name] = _sensor(name, s, fallback, rates.get(rate_key))
    out["detector"] = {"state": rt_status.get("state"), "rate_hz": rates.get("frames_hz"),
                       "errors": len(errors), "last_error": errors[-1] if errors else None}
    flt = rt_status.get("filter")
    if isinstance(flt, dict):
        counts = flt.get("counts") or {}
        rejected = sum(int(v) for k, v in counts.items() if "reject" in str(k) and isinstance(v, int | float))
        out["filter"] = {"state": flt.get("state"), "rate_hz": rates.get("imu_hz"),
                         "errors": rejected, "last_error": flt.get("reinit_reason"),
                         "reinit_count": flt.get("reinit_count"), "last_update": flt.get("last_update")}
    else:
        out["filter"] = {"state": "off", "rate_hz": None, "errors": 0, "last_error": None}
    rec = rt_status.get("recording")
    if isinstance(rec, dict):
        out["recorder"] = {"state": rec.get("state"), "rate_hz": None, "errors": rec.get("dropped_total", 0),
                           "last_error": rec.get("error")}
    else:
        out["recorder"] = {"state": "idle", "rate_hz": None, "errors": 0, "last_error": None}
    return out


def _filter_warnings(rt_status: dict) -> list[str]:
    flt = rt_status.get("filter")
    if isinstance(flt, dict) and flt.get("reinit_count"):
        return [f"filter reinitialised {flt['reinit_count']} time(s)"
                + (f" (last: {flt['reinit_reason']})" if flt.get("reinit_reason") else "")]
    return []


@bp.get("/status")
def get_status():
    rt = current_app.extensions.get("seapose")
    hub = current_app.extensions["seapose.hub"]
    telemetry = current_app.extensions["seapose.telemetry"].sample()
    if rt is None:
        body = {"state": "no source", "warnings": ["no source is running"], "components": {}}
    else:
        try:
            body = rt.status()
        except Exception as exc:  # noqa: BLE001 - the status page must answer even when the runtime fails
            log.exception("runtime status failed")
            body = {"state": "error", "errors": [f"{type(exc).__name__}: {exc}"], "warnings": []}
        body["components"] = _components(body)
        body["warnings"] = list(body.get("warnings") or []) + _filter_warnings(body)
    body["telemetry"] = telemetry
    body["streams"] = hub.stats()
    body["auth"] = auth_enabled()
    warnings = list(body.get("warnings") or []) + list(telemetry["warnings"])
    if not auth_enabled():
        warnings.append("authentication is off (--no-auth): anyone on the network can change settings")
    body["warnings"] = warnings
    return jsonify(body)


@bp.get("/telemetry")
def get_telemetry():
    return jsonify(current_app.extensions["seapose.telemetry"].sample())


@bp.get("/info")
def get_info():
    """What the dashboard needs to set itself up: auth mode, 3D view port, optional features."""
    port = current_app.config.get("VISER_PORT")
    rules = {r.rule for r in current_app.url_map.iter_rules()}
    return jsonify({
        "name": "seapose",
        "api": "/api/v1",
        "auth": auth_enabled(),
        "viser_port": port,
        "viser_url": None if port is None else f"{request.scheme}://{request.host.rsplit(':', 1)[0]}:{port}/",
        "features": {"recordings": "/api/v1/recordings" in rules,
                     "camera_wizard": any(r.startswith("/api/v1/wizards/camera") for r in rules)},
    })


@bp.post("/auth/check")
@require_token
def auth_check():
    """200 when the bearer token is right (the dashboard checks the token it was given)."""
    return jsonify({"ok": True, "auth": auth_enabled()})


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/status": {"get": operation(
        "Health: per component state/rate/errors, filter, telemetry, streams, warnings",
        tag="status", op_id="getStatus")},
    "/api/v1/telemetry": {"get": operation("CPU, memory, temperature and disk of the host", tag="status",
                                     op_id="getTelemetry")},
    "/api/v1/info": {"get": operation("Server set-up for clients: auth mode, 3D view port, features",
                                tag="status", op_id="getInfo")},
    "/api/v1/auth/check": {"post": operation("Check a bearer token (200 when right)", tag="status",
                                       op_id="checkAuth", auth=True)},
}
