"""``/api/v1/recordings``: start and stop an MCAP recording, list the recordings, download one.

The listing comes from ``app.recording_index`` (described once, kept at stop), never from
reading the files per call. A start is one step under the runtime's recording lock: of
parallel starts one answers 201 and the others 409, with nothing created.
"""

from __future__ import annotations

import logging
import os
import re
from datetime import UTC, datetime
from pathlib import Path

from flask import Blueprint, abort, current_app, jsonify, request, send_file

from app.api import InsufficientStorage, get_runtime, json_object
from app.openapi import json_response, operation, path_param
from app.recording_index import RecordingIndex

log = logging.getLogger(__name__)

bp = Blueprint("recordings", __name__, url_prefix="/api/v1/recordings")

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


def _require_token(view):
    """``app.auth.require_token``, imported when the route is registered (the auth module may load later)."""
    from app.auth import require_token

    return require_token(view)


def _folder_of(app) -> Path:
    return Path(app.config.get("RECORDINGS_DIR") or app.config.get("DATA_DIR") or ".")


def recordings_dir() -> Path:
    """Where recordings live: config ``RECORDINGS_DIR``, else ``DATA_DIR``."""
    return _folder_of(current_app)


def recorder_info(status: dict) -> dict:
    """A listing entry from a stopped recorder's ``status()`` (its own counts: no file read)."""
    return {"name": status.get("name"), "bytes": status.get("bytes"), "duration_s": status.get("duration_s"),
            "channels": dict(status.get("messages") or {}),
            "complete": status.get("state") in ("stopped", "disk_full") and not status.get("error"),
            "error": status.get("error")}


@bp.record_once
def _start_index(state) -> None:
    """One index per app, started at registration: files already in the folder are described once
    in the background, and each recording that stops is entered from the recorder's figures."""
    app = state.app
    index = RecordingIndex(_folder_of(app)).start()
    app.extensions["seapose.recording_index"] = index
    rt = app.extensions.get("seapose")
    hooks = getattr(rt, "recording_stopped_hooks", None)
    if hooks is not None:
        hooks.append(lambda path, status: index.put(path, recorder_info(status)))


def _index() -> RecordingIndex:
    return current_app.extensions["seapose.recording_index"]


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
    from drivers.recording.writer import InsufficientSpace, RecorderError

    rt = get_runtime()
    body = json_object() if request.content_length else {}
    unknown = set(body) - {"name"}
    if unknown:
        abort(400, description=f"unknown field(s) {sorted(unknown)}; only 'name' is accepted")
    name = _file_name(body.get("name"))
    folder = recordings_dir()
    path = folder / name
    if os.path.lexists(path):  # a dangling symbolic link counts: it is never followed
        abort(409, description=f"a recording named {name!r} already exists")
    if _current_path(rt) is not None:
        abort(409, description="a recording is already running; stop it first "
                               "(DELETE /api/v1/recordings/current)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        # the runtime checks, clears one that ended by itself and starts under one lock
        status = rt.start_recording(path)
    except InsufficientSpace as exc:
        raise InsufficientStorage(description=str(exc)) from None
    except RecorderError as exc:
        abort(409, description=str(exc))
    except RuntimeError as exc:
        abort(409, description=str(exc))
    except OSError as exc:
        log.exception("cannot start a recording in %s", folder)
        raise InsufficientStorage(description=f"cannot write to the recordings folder: "
                                              f"{exc.strerror or exc}") from None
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
    """Every ``*.mcap`` in the recordings folder: name, size, duration, channels (with counts), from
    the index (``pending`` while a file found in the folder is still being described)."""
    rt = current_app.extensions.get("seapose")
    current = None if rt is None else rt.recording_status()
    live_path = None if rt is None else _current_path(rt)
    if live_path is not None and live_path.parent != recordings_dir().resolve():
        live_path = None
    folder = recordings_dir().resolve()
    # the index describes each file once; the start time is its last write less its duration (a stat)
    items = [dict(info, recording=False, started_at=_started_at(folder / info["name"], info))
             for info in _index().scan(exclude=live_path)]
    if live_path is not None:
        items.append({"name": live_path.name, "bytes": current.get("bytes"),
                      "duration_s": current.get("duration_s"), "channels": current.get("messages", {}),
                      "complete": False, "recording": True, "error": None, "pending": False,
                      "started_at": _iso(current.get("started_at"))})
        items.sort(key=lambda i: i["name"])
    return jsonify({"recordings": items, "current": current})


def _iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(float(t), UTC).isoformat(timespec="seconds")


def _started_at(path: Path, info: dict) -> str | None:
    """When a finished recording started (UTC ISO 8601): its file's last write less its duration
    (MCAP times are the sensors' monotonic clock, not the wall clock)."""
    try:
        end = path.stat().st_mtime
    except OSError:
        return None
    return _iso(end - float(info.get("duration_s") or 0.0))


@bp.get("/<name>")
def download_recording(name: str):
    """The file itself (``application/octet-stream``, as an attachment)."""
    if not NAME_RE.match(name) or ".." in name:
        abort(400, description="bad recording name")
    folder = recordings_dir().resolve()
    if (folder / name).is_symlink():  # never followed, wherever it points
        abort(404, description=f"no recording named {name!r}")
    path = (folder / name).resolve()
    if path.parent != folder or not path.is_file() or path.suffix != ".mcap":
        abort(404, description=f"no recording named {name!r}")
    return send_file(path, mimetype="application/octet-stream", as_attachment=True, download_name=name,
                     conditional=True, max_age=0)


_NAME = path_param("name", {"type": "string"}, "file name, e.g. dive1.mcap")
_BINARY = {"type": "string", "format": "binary"}

# Picked up by app.openapi.build_document.
OPENAPI_PATHS: dict = {
    "/api/v1/recordings": {
        "post": operation("Start recording to MCAP (name optional)", tag="recordings", op_id="startRecording",
                          auth=True, status=201, ok=json_response("started"),
                          body={"required": False, "content": {"application/json": {"schema": {
                              "type": "object", "additionalProperties": False,
                              "properties": {"name": {"type": "string", "pattern": NAME_RE.pattern}}}}}},
                          codes=(400, 403, 409, 415, 503, 507)),
        "get": operation("List recordings: name, size, duration, channels", tag="recordings",
                         op_id="listRecordings"),
    },
    "/api/v1/recordings/current": {
        "get": operation("Status of the running recording", tag="recordings", op_id="getCurrentRecording",
                         codes=(503,)),
        "delete": operation("Stop the running recording", tag="recordings", op_id="stopRecording", auth=True,
                            codes=(409, 503)),
    },
    "/api/v1/recordings/{name}": {
        "get": operation("Download a recording", tag="recordings", op_id="downloadRecording", params=[_NAME],
                         ok={"description": "the MCAP file",
                             "content": {"application/octet-stream": {"schema": _BINARY}}},
                         codes=(400, 404)),
    },
}
