"""``/api/v1/wizards/camera/...``: the checkerboard / ChArUco camera-calibration wizard.

Reads (state, live views, thumbnails) are open; every call that changes state needs
the bearer token. A script drives it headless::

    POST /start {"board": {"kind": "checkerboard", "cols": 10, "rows": 7, "square_m": 0.025}}
    GET  ""            -> progress, coverage, guidance, good_enough
    POST /calibrate    -> result (RMS, std devs, per-sample errors, held-out check)
    POST /drop {"sample_ids": [..]}  -> recalibrated result
    POST /accept  |  POST /cancel
"""

from __future__ import annotations

import logging

from flask import Blueprint, abort, current_app, jsonify, request

from app.api import get_runtime, query_number
from app.openapi import operation
from app.streams import jpeg_response, mjpeg_response
from app.wizards.camera import CameraWizard, WizardError
from calibration_store.store import StoreError
from core.board import BoardSpec
from drivers.sim_board import DISTANCES, PLACES, TILTS

log = logging.getLogger(__name__)

bp = Blueprint("wizard_camera", __name__, url_prefix="/api/v1/wizards/camera")

_EXT_KEY = "seapose.camera_wizard"


def require_token(view):
    """``app.auth.require_token``, imported when the blueprint is built."""
    from app.auth import require_token as _require

    return _require(view)


def _wizard() -> CameraWizard:
    rt = get_runtime()
    wiz = current_app.extensions.get(_EXT_KEY)
    if wiz is None or wiz.runtime is not rt:
        if wiz is not None:
            wiz.close()
        wiz = CameraWizard(rt)
        current_app.extensions[_EXT_KEY] = wiz
    return wiz


def _body() -> dict:
    if not request.data:
        return {}
    data = request.get_json(silent=True)
    if not isinstance(data, dict):
        abort(400, description="the body must be a JSON object (Content-Type: application/json)")
    return data


def _act(fn, *args, **kwargs):
    """Run a wizard action: its refusals keep their status; disk failures -> 503 (JSON, logged)."""
    try:
        return fn(*args, **kwargs)
    except WizardError as exc:
        abort(exc.status, description=str(exc))
    except StoreError as exc:
        abort(409, description=str(exc))
    except OSError as exc:
        log.exception("camera wizard: I/O failed")
        abort(503, description=f"cannot write calibration.json: {exc.strerror or exc}")


def _state(d: dict):
    return jsonify(d)


@bp.get("")
def wizard_state():
    """Everything the page shows: state, samples, X/Y/size/skew progress, coverage, guidance, result."""
    return _state(_wizard().status())


@bp.post("/start")
@require_token
def wizard_start():
    body = _body()
    try:
        board = BoardSpec.from_dict(body.get("board", {}))
    except (ValueError, TypeError) as exc:
        abort(400, description=f"bad board: {exc}")
    return _state(_act(_wizard().start, board))


@bp.post("/resume")
@require_token
def wizard_resume():
    return _state(_act(_wizard().resume))


@bp.post("/calibrate")
@require_token
def wizard_calibrate():
    force = _body().get("force", False)
    if not isinstance(force, bool):
        abort(400, description="force must be true or false")
    return _state(_act(_wizard().calibrate, force=force))


@bp.post("/drop")
@require_token
def wizard_drop():
    ids = _body().get("sample_ids")
    if not isinstance(ids, list) or not ids or not all(isinstance(i, int) and not isinstance(i, bool)
                                                      for i in ids):
        abort(400, description="sample_ids must be a non-empty list of sample ids (integers)")
    return _state(_act(_wizard().drop, ids))


@bp.post("/accept")
@require_token
def wizard_accept():
    return _state(_act(_wizard().accept))


@bp.post("/cancel")
@require_token
def wizard_cancel():
    return _state(_act(_wizard().cancel))


@bp.post("/sim/move")
@require_token
def wizard_sim_move():
    """Simulation only: hold the simulated board at a place of the image, tilted, at a distance."""
    body = _body()
    args = []
    for key, default in (("place", "centre"), ("tilt", "flat"), ("distance", "mid")):
        v = body.get(key, default)
        if not isinstance(v, str):
            abort(400, description=f"{key} must be a string")
        args.append(v)
    return _state(_act(_wizard().move_board, *args))


@bp.get("/samples/<int:sample_id>.jpg")
def sample_jpg(sample_id: int):
    jpg = _wizard().sample_thumbnail(sample_id)
    if jpg is None:
        abort(404, description=f"no sample {sample_id}")
    return jpeg_response(jpg)


@bp.get("/frame.jpg")
def frame_jpg():
    """The newest frame the wizard judged, corners drawn, with its verdict."""
    jpg = _wizard().annotated_jpeg()
    if jpg is None:
        abort(503, description="no camera frame yet")
    return jpeg_response(jpg)


@bp.get("/undistorted.jpg")
def undistorted_jpg():
    """The live frame undistorted with the wizard's result (409 before a result)."""
    wiz = _wizard()
    if wiz.status()["result"] is None:
        abort(409, description="no calibration result yet: calibrate first")
    jpg = wiz.undistorted_jpeg()
    if jpg is None:
        abort(503, description="no camera frame yet")
    return jpeg_response(jpg)


def _mjpeg(render):
    """MJPEG of ``render()`` at each new runtime frame (15 fps by default)."""
    max_fps = float(current_app.config.get("MJPEG_MAX_FPS", 30.0))
    fps = query_number("fps", min(15.0, max_fps), 0.5, max_fps)
    max_s = query_number("max_s", 0.0, 0.0, 86400.0)
    return mjpeg_response(render, get_runtime().wait_frame, fps=fps, max_s=max_s)


@bp.get("/stream.mjpg")
def stream_mjpg():
    """Live MJPEG of the wizard's view: detected corners drawn, verdict written on it."""
    wiz = _wizard()
    return _mjpeg(wiz.annotated_jpeg)


@bp.get("/undistorted.mjpg")
def undistorted_mjpg():
    """Live MJPEG undistorted with the current result (blank until there is one)."""
    wiz = _wizard()
    return _mjpeg(wiz.undistorted_jpeg)


# -- OpenAPI (picked up by app.openapi.build_document) ----------------------------------------
_STATE = {"description": "wizard state: state, board, samples, progress (X, Y, size, skew), coverage, "
                         "good_enough, guidance, last verdict, result", "content": {"application/json": {
                             "schema": {"type": "object", "additionalProperties": True}}}}
_JPEG = {"description": "JPEG image", "content": {"image/jpeg": {"schema": {"type": "string",
                                                                             "format": "binary"}}}}
_MJPEG = {"description": "MJPEG stream (multipart/x-mixed-replace)", "content": {
    "multipart/x-mixed-replace": {"schema": {"type": "string", "format": "binary"}}}}
_BOARD = {"type": "object", "additionalProperties": False, "properties": {
    "kind": {"type": "string", "enum": ["checkerboard", "charuco"]},
    "cols": {"type": "integer", "minimum": 2, "description": "inner corners along x"},
    "rows": {"type": "integer", "minimum": 2, "description": "inner corners along y"},
    "square_m": {"type": "number", "exclusiveMinimum": 0, "description": "square edge, m"},
    "marker_m": {"type": "number", "exclusiveMinimum": 0, "description": "ChArUco marker edge, m"},
    "dictionary": {"type": "string", "description": "ChArUco ArUco dictionary, e.g. DICT_5X5_100"}}}
_STREAM_Q = [{"name": "fps", "in": "query", "required": False, "schema": {"type": "number"},
              "description": "frame rate cap, Hz"},
             {"name": "max_s", "in": "query", "required": False, "schema": {"type": "number"},
              "description": "end the stream after this many seconds (0: never)"}]


def _doc(summary: str, op_id: str, *, auth: bool = False, ok: dict = _STATE, body: dict | None = None,
         codes: tuple[int, ...] = (409,), params: list | None = None) -> dict:
    request = None if body is None else {"required": False, "content": {"application/json": {"schema": body}}}
    return operation(summary, tag="camera wizard", ok=ok, auth=auth, params=params, body=request,
                     codes=codes, op_id=op_id)


OPENAPI_PATHS = {
    "/api/v1/wizards/camera": {"get": _doc("Camera wizard state", "getCameraWizard", codes=(503,))},
    "/api/v1/wizards/camera/start": {"post": _doc(
        "Start a session (board default: 10x7 checkerboard, 25 mm)", "startCameraWizard", auth=True,
        body={"type": "object", "properties": {"board": _BOARD}}, codes=(400, 409, 503))},
    "/api/v1/wizards/camera/resume": {"post": _doc("Collect more views after a result", "resumeCameraWizard",
                                                   auth=True)},
    "/api/v1/wizards/camera/calibrate": {"post": _doc(
        "Calibrate from the kept views (409 until coverage is good enough, unless force)",
        "calibrateCameraWizard", auth=True, codes=(400, 409, 422),
        body={"type": "object", "properties": {"force": {"type": "boolean"}}})},
    "/api/v1/wizards/camera/drop": {"post": _doc(
        "Drop samples (a result is recomputed without them)", "dropCameraWizardSamples", auth=True,
        codes=(400, 404, 409), body={"type": "object", "required": ["sample_ids"], "properties": {
            "sample_ids": {"type": "array", "items": {"type": "integer"}, "minItems": 1}}})},
    "/api/v1/wizards/camera/accept": {"post": _doc(
        "Save the result into calibration.json (atomic, with history) and put it in force",
        "acceptCameraWizard", auth=True, codes=(409, 503))},
    "/api/v1/wizards/camera/cancel": {"post": _doc("Abandon the session; calibration unchanged",
                                                   "cancelCameraWizard", auth=True)},
    "/api/v1/wizards/camera/sim/move": {"post": _doc(
        "Simulated rigs: hold the simulated checkerboard at a place, tilt and distance", "moveSimulatedBoard",
        auth=True, codes=(400, 404, 409), body={"type": "object", "additionalProperties": False,
                                                "properties": {
            "place": {"type": "string", "enum": list(PLACES)},
            "tilt": {"type": "string", "enum": list(TILTS),
                     "description": "which edge leans away from the camera (about 40 degrees)"},
            "distance": {"type": "string", "enum": list(DISTANCES)}}})},
    "/api/v1/wizards/camera/samples/{sample_id}.jpg": {"get": _doc(
        "Thumbnail of a kept sample", "getCameraWizardSample", ok=_JPEG, codes=(404,),
        params=[{"name": "sample_id", "in": "path", "required": True, "schema": {"type": "integer"}}])},
    "/api/v1/wizards/camera/frame.jpg": {"get": _doc("The newest judged frame with corners drawn",
                                                     "getCameraWizardFrame", ok=_JPEG, codes=(503,))},
    "/api/v1/wizards/camera/undistorted.jpg": {"get": _doc(
        "The live frame undistorted with the result", "getCameraWizardUndistorted", ok=_JPEG,
        codes=(409, 503))},
    "/api/v1/wizards/camera/stream.mjpg": {"get": _doc(
        "Live MJPEG with the detected corners and the verdict", "streamCameraWizard", ok=_MJPEG, codes=(503,),
        params=_STREAM_Q)},
    "/api/v1/wizards/camera/undistorted.mjpg": {"get": _doc(
        "Live MJPEG undistorted with the result", "streamCameraWizardUndistorted", ok=_MJPEG, codes=(503,),
        params=_STREAM_Q)},
}
