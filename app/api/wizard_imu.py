"""``/api/v1/wizards/imu/...``: the BNO055 calibration wizard (reads are open; actions need the token)."""

from __future__ import annotations

import logging

from flask import Blueprint, abort, current_app, jsonify, request

from app.api import get_runtime
from app.auth import require_token
from app.openapi import operation
from app.wizards.imu import ImuWizard, WizardError, WizardPoller
from drivers.sim.gestures import GESTURES

log = logging.getLogger(__name__)

bp = Blueprint("wizard_imu", __name__, url_prefix="/api/v1/wizards/imu")


def _wizard() -> tuple[ImuWizard, WizardPoller]:
    rt = get_runtime()
    ext = current_app.extensions
    pair = ext.get("seapose.imu_wizard")
    if pair is None or pair[0].runtime is not rt:
        wiz = ImuWizard(rt, face_hold_s=float(current_app.config.get("IMU_WIZARD_FACE_HOLD_S", 2.0)))
        pair = (wiz, WizardPoller(wiz))
        ext["seapose.imu_wizard"] = pair
    pair[1].touch()
    return pair


def _act(fn):
    """Run a wizard action; its refusals -> 409, sensor or disk failures -> 503 (JSON, logged)."""
    from calibration_store.store import StoreError
    from drivers.errors import DriverError

    try:
        return fn()
    except (WizardError, StoreError) as exc:
        abort(409, description=str(exc))
    except DriverError as exc:
        log.exception("BNO055 failed during a wizard action")
        abort(503, description=f"the BNO055 did not answer: {exc}")
    except OSError as exc:
        log.exception("I/O failed during a wizard action")
        abort(503, description=f"cannot write calibration.json: {exc.strerror or exc}")


@bp.get("")
def wizard_state():
    wiz, _ = _wizard()
    return jsonify(wiz.state())


@bp.post("/start")
@require_token
def wizard_start():
    """Start over: clear the faces, history and straighten reference."""
    wiz, _ = _wizard()
    wiz.reset()
    return jsonify(wiz.state())


@bp.post("/straighten")
@require_token
def wizard_straighten():
    wiz, _ = _wizard()
    q = _act(wiz.straighten)
    return jsonify({"reference_quat_wxyz": q})


@bp.post("/save")
@require_token
def wizard_save():
    wiz, _ = _wizard()
    return jsonify(_act(wiz.save))


@bp.post("/load")
@require_token
def wizard_load():
    wiz, _ = _wizard()
    return jsonify(_act(wiz.load))


@bp.post("/sim/motion")
@require_token
def wizard_sim_motion():
    """Simulation: the emulated BNO055 senses a hand motion (still, figure8, faces) or the dive again."""
    wiz, _ = _wizard()
    body = request.get_json(silent=True)
    motion = body.get("motion") if isinstance(body, dict) else None
    if not isinstance(motion, str):
        abort(400, description="send {\"motion\": \"still\" | \"figure8\" | \"faces\" | \"dive\"}")
    return jsonify(_act(lambda: wiz.move(motion)))


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/wizards/imu": {"get": operation(
        "BNO055 wizard state: steps, levels and history, faces done, attitude, warnings",
        tag="imu wizard", op_id="getImuWizard", codes=(503,))},
    "/api/v1/wizards/imu/start": {"post": operation("Start the wizard over", tag="imu wizard",
                                              op_id="startImuWizard", auth=True, codes=(503,))},
    "/api/v1/wizards/imu/straighten": {"post": operation(
        "Zero the displayed attitude at the current orientation", tag="imu wizard",
        op_id="straightenImu", auth=True, codes=(409, 503))},
    "/api/v1/wizards/imu/save": {"post": operation(
        "Read the 22 BNO055 offsets and save them into calibration.json", tag="imu wizard",
        op_id="saveImuCalibration", auth=True, codes=(409, 503))},
    "/api/v1/wizards/imu/load": {"post": operation(
        "Write the saved offsets back into the BNO055", tag="imu wizard", op_id="loadImuCalibration",
        auth=True, codes=(409, 503))},
    "/api/v1/wizards/imu/sim/motion": {"post": operation(
        "Simulated rigs: the emulated BNO055 senses a hand motion (still, figure8, faces) or the dive again",
        tag="imu wizard", op_id="simulateImuMotion", auth=True, codes=(400, 409, 503),
        body={"required": True, "content": {"application/json": {"schema": {
            "type": "object", "required": ["motion"], "additionalProperties": False,
            "properties": {"motion": {"type": "string", "enum": [*GESTURES, "dive"]}}}}}})},
}
