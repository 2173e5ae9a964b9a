"""``/api/v1/survey``: the dashboard's survey workflow (``app.survey_session``).

Start and stop a survey recording (the recorder path of ``POST /recordings``: one recording at a
time), read the live per-tag guidance, solve the finished recording in the background
(``fusion.survey``), and accept the surveyed map (saved through the tag-map store with its
history, put in force as a tag-map PUT does) or discard it. State changes need the token.
"""

from __future__ import annotations

import logging

from flask import Blueprint, abort, current_app, jsonify, request

from app.api import InsufficientStorage, get_runtime, json_object
from app.auth import require_token
from app.openapi import json_response, operation

log = logging.getLogger(__name__)

bp = Blueprint("survey", __name__, url_prefix="/api/v1/survey")

_EXT_KEY = "seapose.survey"


def session():
    """The app's ``SurveySession`` (made on first use, on the running runtime)."""
    from app.api.recordings import recordings_dir
    from app.survey_session import SurveySession

    rt = get_runtime()
    s = current_app.extensions.get(_EXT_KEY)
    if s is None or s.runtime is not rt:
        s = current_app.extensions[_EXT_KEY] = SurveySession(rt, recordings_dir())
    return s


def _conflicts(fn):
    from app.survey_session import SurveyConflict

    try:
        return fn()
    except SurveyConflict as exc:
        abort(409, description=str(exc))


def _body(allowed: set[str]) -> dict:
    body = json_object() if request.content_length else {}
    unknown = set(body) - allowed
    if unknown:
        abort(400, description=f"unknown field(s) {sorted(unknown)}; accepted: {sorted(allowed) or 'none'}")
    return body


@bp.get("")
def get_survey():
    """The job state, the live guidance while recording, progress while solving, the result."""
    return jsonify(session().status())


@bp.post("/start")
@require_token
def start_survey():
    """Start a survey recording (409 if a recording or a solve runs)."""
    from drivers.recording.writer import InsufficientSpace, RecorderError

    _body(set())
    s = session()
    try:
        _conflicts(s.start)
    except InsufficientSpace as exc:
        raise InsufficientStorage(description=str(exc)) from None
    except RecorderError as exc:
        abort(409, description=str(exc))
    except OSError as exc:
        log.exception("cannot start a survey recording in %s", s.folder)
        raise InsufficientStorage(description=f"cannot write to the recordings folder: "
                                              f"{exc.strerror or exc}") from None
    return jsonify(s.status()), 201


@bp.post("/stop")
@require_token
def stop_survey():
    """Stop the survey recording (409 when none runs)."""
    _body(set())
    s = session()
    _conflicts(s.stop)
    return jsonify(s.status())


@bp.post("/solve")
@require_token
def solve_survey():
    """Solve the finished survey recording in the background: body ``{"anchors": [ids]}`` (optional;
    none: the mapped poses are a soft prior, see ``fusion.survey``)."""
    body = _body({"anchors"})
    anchors = body.get("anchors", [])
    if not isinstance(anchors, list) or not all(isinstance(a, int) and not isinstance(a, bool)
                                                for a in anchors):
        abort(400, description="anchors must be a list of tag ids (integers)")
    s = session()
    _conflicts(lambda: s.solve(anchors))
    return jsonify(s.status()), 202


@bp.post("/accept")
@require_token
def accept_survey():
    """Save the surveyed map through the tag-map store (with history) and put it in force. 409 when
    the map in force changed since the survey was recorded, unless ``{"force": true}``."""
    from app.api.calibration import _apply_tagmap

    body = _body({"force"})
    force = body.get("force", False)
    if not isinstance(force, bool):
        abort(400, description="force must be true or false")
    rt = get_runtime()
    s = session()
    result, map_at_start = _conflicts(s.take_result)
    if rt.tagmap is not map_at_start and not force:
        abort(409, description="the tag map in force changed since the survey was recorded: accepting "
                               "would overwrite that change (send {\"force\": true} to accept anyway)")
    view = _apply_tagmap(rt, result.tagmap)
    s.accepted(view.get("path") if view.get("persistent") else None)
    log.info("surveyed tag map accepted (%d tags)", len(result.tagmap.tags))
    return jsonify({"survey": s.status(), "tagmap": view})


@bp.post("/discard")
@require_token
def discard_survey():
    """Drop the result (the recording stays and can be solved again)."""
    _body(set())
    s = session()
    _conflicts(s.discard)
    return jsonify(s.status())


_STATE = json_response("the survey's state", {"type": "object", "additionalProperties": True, "properties": {
    "state": {"type": "string", "enum": ["idle", "recording", "recorded", "solving", "solved", "failed"]},
    "recording": {"type": ["string", "null"]},
    "guidance": {"type": ["object", "null"], "description": "per tag: frames_seen, views, views_expected, "
                 "spread_deg, enough; and the thresholds"},
    "progress": {"type": ["number", "null"], "minimum": 0, "maximum": 1},
    "result": {"type": ["object", "null"], "description": "per tag: prior and surveyed pose, 1-sigma, "
               "moved_m, turned_deg, moved; refused tags with the reason"}}})
_EMPTY = {"required": False, "content": {"application/json": {"schema": {
    "type": "object", "additionalProperties": False}}}}

# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/survey": {"get": operation(
        "Survey state: live per-tag guidance while recording, progress while solving, the result",
        tag="survey", op_id="getSurvey", ok=_STATE, codes=(503,))},
    "/api/v1/survey/start": {"post": operation(
        "Start a survey recording (one recording at a time)", tag="survey", op_id="startSurvey",
        auth=True, ok=_STATE, body=_EMPTY, codes=(400, 409, 415, 503, 507), status=201)},
    "/api/v1/survey/stop": {"post": operation(
        "Stop the survey recording", tag="survey", op_id="stopSurvey", auth=True, ok=_STATE, body=_EMPTY,
        codes=(400, 409, 415, 503))},
    "/api/v1/survey/solve": {"post": operation(
        "Bundle-adjust the finished survey recording in the background", tag="survey",
        op_id="solveSurvey", auth=True, ok=_STATE, codes=(400, 409, 415, 503), status=202,
        body={"required": False, "content": {"application/json": {"schema": {
            "type": "object", "additionalProperties": False,
            "properties": {"anchors": {"type": "array", "items": {"type": "integer"},
                                       "description": "mapped tags held at their mapped pose"}}}}}})},
    "/api/v1/survey/accept": {"post": operation(
        "Save the surveyed tag map (with history) and put it in force", tag="survey",
        op_id="acceptSurvey", auth=True, codes=(400, 409, 415, 503),
        body={"required": False, "content": {"application/json": {"schema": {
            "type": "object", "additionalProperties": False,
            "properties": {"force": {"type": "boolean"}}}}}})},
    "/api/v1/survey/discard": {"post": operation(
        "Drop the survey result", tag="survey", op_id="discardSurvey", auth=True, ok=_STATE, body=_EMPTY,
        codes=(400, 409, 415, 503))},
}
