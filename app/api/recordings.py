"""``/api/v1/recordings``: start and stop an MCAP recording, list the recordings, download one."""

from __future__ import annotations

import logging
import re
from datetime import UTC, datetime
from pathlib import Path

from flask import Blueprint, abort, current_app, jsonify, request, send_file

from app.api import get_runtime
from app.openapi import BEARER, ERROR

log = logging.getLogger(__name__)

bp = Blueprint("recordings", __name__, url_prefix="/api/v1/recordings")

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


def _require_token(view):
    """``app.auth.require_token``, imported when the route is registered (the auth module may load later)."""
    from app.auth import require_token

    return require_token(view)


def recordings_dir() -> Path:
    """Where recordings live: config ``RECORDINGS_DIR``, else ``DATA_DIR``."""
    return Path(current_app.config.get("RECORDINGS_DIR") or current_app.config.get("DATA_DIR") or ".")


def _file_name(raw) -> str:
    """A safe ``NAME.mcap`` from the request, or a 400."""
    if raw is None:
        return datetime.now(UTC).strftime("seapose-%Y%m%d-%H%M%S.mcap")
    if not isinstance(raw, str) or not NAME_RE.match(raw) or ".." in raw:
        abort(400, description="name must be 1-100 characters of letters, digits, '.', '_' or '-', "
                               "starting with a letter or digit")
    return raw if raw.endswith(".mcap") else raw + ".mcap"


def _current_path(rt) -> Path | None:
    st = rt.recording_status()
    if not st or st.get("state") != "recording":
        return None
    return Path(st["path"]).resolve()


@bp.post("")
@_require_token
def start_recording():
    """Start recording the live pipeline: body ``{"name": "dive1"}`` (optional; default a UTC stamp)."""
    from drivers.recording.writer import RecorderError

    rt = get_runtime()
    body = {}
    if request.content_length:
        if not request.is_json:
            abort(415, description="send a JSON body ({\"name\": ...}) or none")
        body = request.get_json(silent=True)
        if not isinstance(body, dict):
            abort(400, description="the body must be a JSON object like {\"name\": \"dive1\"}")
    unknown = set(body) - {"name"}
    if unknown:
        abort(400, description=f"unknown field(s) {sorted(unknown)}; only 'name' is accepted")
    name = _file_name(body.get("name"))
    folder = recordings_dir()
    path = folder / name
    if path.exists():
        abort(409, description=f"a recording named {name!r} already exists")
    if _current_path(rt) is not None:
        abort(409, description="a recording is already running; stop it first "
                               "(DELETE /api/v1/recordings/current)")
    if rt.recording_status() is not None:  # one that ended by itself (disk full, error): clear it
        rt.stop_recording()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        status = rt.start_recording(path)
    except RecorderError as exc:
        code = 507 if "free" in str(exc) else 409
        abort(code, description=str(exc))
    except RuntimeError as exc:
        abort(409, description=str(exc))
    except OSError as exc:
        log.exception("cannot start a recording in %s", folder)
        abort(507, description=f"cannot write to the recordings folder: {exc.strerror or exc}")
    log.info("recording started: %s", path)
    return jsonify(status), 201


@bp.get("/current")
def current_recording():
    """The running recording's status (``{"recording": null}`` when none)."""
    rt = get_runtime()
    return jsonify({"recording": rt.recording_status()})


@bp.delete("/current")
@_require_token
def stop_recording():
    """Stop the running recording; returns its final status (409 when none is running)."""
    rt = get_runtime()
    if rt.recording_status() is None:
        abort(409, description="no recording is running")
    status = rt.stop_recording()
    if status is None:
        abort(409, description="no recording is running")
    return jsonify(status)


@bp.get("")
def list_recordings():
    """Every ``*.mcap`` in the recordings folder: name, size, duration, channels (with counts)."""
    from drivers.recording.reader import describe_recording

    rt = current_app.extensions.get("seapose")
    folder = recordings_dir()
    current = None if rt is None else rt.recording_status()
    live_path = None if rt is None else _current_path(rt)
    items = []
    if folder.is_dir():
        for p in sorted(folder.glob("*.mcap")):
            if live_path is not None and p.resolve() == live_path:
                items.append({"name": p.name, "bytes": current.get("bytes"),
                              "duration_s": current.get("duration_s"),
                              "channels": current.get("messages", {}), "complete": False,
                              "recording": True, "error": None})
                continue
            try:
                info = describe_recording(p)
            except OSError as exc:
                info = {"name": p.name, "bytes": None, "duration_s": None, "channels": {},
                        "complete": False, "error": str(exc)}
            info["recording"] = False
            items.append(info)
    return jsonify({"recordings": items, "current": current})


@bp.get("/<name>")
def download_recording(name: str):
    """The file itself (``application/octet-stream``, as an attachment)."""
    if not NAME_RE.match(name) or ".." in name:
        abort(400, description="bad recording name")
    folder = recordings_dir().resolve()
    path = (folder / name).resolve()
    if path.parent != folder or not path.is_file() or path.suffix != ".mcap":
        abort(404, description=f"no recording named {name!r}")
    return send_file(path, mimetype="application/octet-stream", as_attachment=True, download_name=name,
                     conditional=True, max_age=0)


_OBJ = {"description": "OK", "content": {"application/json": {"schema": {"type": "object",
                                                                        "additionalProperties": True}}}}
_NAME = {"name": "name", "in": "path", "required": True, "schema": {"type": "string"},
         "description": "file name, e.g. dive1.mcap"}

# Picked up by app.openapi.build_document.
OPENAPI_PATHS: dict = {
    "/api/v1/recordings": {
        "post": {"summary": "Start recording to MCAP (name optional)", "operationId": "startRecording",
                 "tags": ["recordings"], "security": BEARER,
                 "requestBody": {"required": False, "content": {"application/json": {"schema": {
                     "type": "object", "additionalProperties": False,
                     "properties": {"name": {"type": "string", "pattern": NAME_RE.pattern}}}}}},
                 "responses": {"201": {"description": "started", "content": _OBJ["content"]},
                               **{str(c): ERROR for c in (400, 401, 409, 415, 503, 507)}}},
        "get": {"summary": "List recordings: name, size, duration, channels", "operationId": "listRecordings",
                "tags": ["recordings"], "responses": {"200": _OBJ}},
    },
    "/api/v1/recordings/current": {
        "get": {"summary": "Status of the running recording", "operationId": "getCurrentRecording",
                "tags": ["recordings"], "responses": {"200": _OBJ, "503": ERROR}},
        "delete": {"summary": "Stop the running recording", "operationId": "stopRecording",
                   "tags": ["recordings"], "security": BEARER,
                   "responses": {"200": _OBJ, "401": ERROR, "409": ERROR, "503": ERROR}},
    },
    "/api/v1/recordings/{name}": {
        "get": {"summary": "Download a recording", "operationId": "downloadRecording", "tags": ["recordings"],
                "parameters": [_NAME],
                "responses": {"200": {"description": "the MCAP file",
                                      "content": {"application/octet-stream": {"schema": {
                                          "type": "string", "format": "binary"}}}},
                              "400": ERROR, "404": ERROR}},
    },
}
