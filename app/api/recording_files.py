"""``/api/v1/recordings/<name>``: delete a recording, and its replay report made on demand.

Kept apart from ``app.api.recordings`` (start, stop, list, download). A name is a plain
file name of the recordings folder (``NAME_RE``: no separator, no ``..``), and the file
must be a regular file there, not a symlink: nothing outside the folder can be reached.
Deleting and starting a report need the token; reading a report is open.
"""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path

from flask import Blueprint, abort, current_app, jsonify, send_file

from app.api import get_runtime
from app.api.recordings import NAME_RE, recordings_dir
from app.openapi import json_response, operation, path_param
from app.recording_reports import ReportBusy, ReportJobs

log = logging.getLogger(__name__)

bp = Blueprint("recording_files", __name__, url_prefix="/api/v1/recordings")

_EXT_KEY = "seapose.recording_reports"


def _require_token(view):
    from app.auth import require_token

    return require_token(view)


def recording_path(name: str) -> Path:
    """The recording file ``name`` of the recordings folder (a regular file, not a link), or a 400/404."""
    if not NAME_RE.match(name) or ".." in name or not name.endswith(".mcap"):
        abort(400, description="bad recording name (NAME.mcap: letters, digits, '.', '_', '-')")
    path = recordings_dir() / name
    try:
        st = os.lstat(path)  # lstat: a symlink is refused, never followed
    except FileNotFoundError:
        abort(404, description=f"no recording named {name!r}")
    except OSError as exc:
        abort(503, description=f"cannot read the recordings folder: {exc.strerror or exc}")
    if not stat.S_ISREG(st.st_mode):
        abort(404, description=f"no recording named {name!r} (not a regular file)")
    return path


def _is_live(path: Path) -> bool:
    rt = current_app.extensions.get("seapose")
    st = None if rt is None else rt.recording_status()
    if not st or st.get("state") != "recording":
        return False
    try:
        return os.path.samefile(st["path"], path)
    except OSError:
        return False


def report_jobs() -> ReportJobs:
    jobs = current_app.extensions.get(_EXT_KEY)
    folder = recordings_dir()
    if jobs is None or jobs.root.parent != folder:
        jobs = ReportJobs(folder, timeout_s=float(current_app.config.get("REPORT_TIMEOUT_S", 900.0)))
        current_app.extensions[_EXT_KEY] = jobs
    return jobs


@bp.delete("/<name>")
@_require_token
def delete_recording(name: str):
    """Delete a finished recording (and its report); the running one is refused (409)."""
    path = recording_path(name)
    if _is_live(path):
        abort(409, description=f"{name} is being recorded: stop it first")
    try:
        report_jobs().forget(name)
    except ReportBusy as exc:
        abort(409, description=str(exc))
    try:
        path.unlink()
    except OSError as exc:
        log.exception("cannot delete %s", path)
        abort(503, description=f"cannot delete {name}: {exc.strerror or exc}")
    log.info("recording deleted: %s", path)
    return jsonify({"deleted": name})


@bp.post("/<name>/report")
@_require_token
def start_report(name: str):
    """Replay the recording through the pipeline (``seapose replay --report``) in the background."""
    get_runtime()
    path = recording_path(name)
    if _is_live(path):
        abort(409, description=f"{name} is still being recorded: stop it first")
    try:
        return jsonify(report_jobs().start(name, path)), 202
    except ReportBusy as exc:
        abort(409, description=str(exc))
    except OSError as exc:
        log.exception("cannot start the replay of %s", name)
        abort(503, description=f"cannot start the replay: {exc.strerror or exc}")


@bp.get("/<name>/report")
def get_report(name: str):
    """The report: ``state`` none / running / done / failed, the replay's summary, the plots."""
    recording_path(name)
    return jsonify(report_jobs().status(name))


@bp.get("/<name>/report/<plot>")
def get_report_plot(name: str, plot: str):
    """One plot of the report (PNG)."""
    recording_path(name)
    p = report_jobs().plot_path(name, plot)
    if p is None:
        abort(404, description=f"no plot {plot!r} in the report of {name}")
    return send_file(p, mimetype="image/png", max_age=0)


_NAME = path_param("name", {"type": "string"}, "file name, e.g. dive1.mcap")
_PLOT = path_param("plot", {"type": "string"}, "a name from the report's plots, e.g. error.png")

# Picked up by app.openapi.build_document.
OPENAPI_PATHS: dict = {
    "/api/v1/recordings/{name}": {
        "delete": operation("Delete a finished recording and its report", tag="recordings",
                            op_id="deleteRecording", auth=True, params=[_NAME], codes=(400, 404, 409, 503)),
    },
    "/api/v1/recordings/{name}/report": {
        "post": operation("Make the replay report of a recording (background, one at a time)",
                          tag="recordings", op_id="startRecordingReport", auth=True, params=[_NAME],
                          status=202, ok=json_response("started"), codes=(400, 404, 409, 503)),
        "get": operation("The replay report: state, the replay's summary, the plots", tag="recordings",
                         op_id="getRecordingReport", params=[_NAME], codes=(400, 404)),
    },
    "/api/v1/recordings/{name}/report/{plot}": {
        "get": operation("One plot of the report", tag="recordings", op_id="getRecordingReportPlot",
                         params=[_NAME, _PLOT], codes=(400, 404),
                         ok={"description": "PNG", "content": {"image/png": {"schema": {
                             "type": "string", "format": "binary"}}}}),
    },
}
