"""``/api/v1/wizards/imu/...``: the BNO055 calibration wizard (every route needs the token)."""

from __future__ import annotations

import logging

from flask import Blueprint, abort, current_app, jsonify

from app.api import get_runtime
from app.auth import require_token
from app.openapi import operation
from app.wizards.imu import ImuWizard, WizardError, WizardPoller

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
@require_token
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


# This blueprint's part of the OpenAPI document (app/openapi.py gathers every blueprint's).
OPENAPI_PATHS: dict = {
    "/api/v1/wizards/imu": {"get": operation(
        "BNO055 wizard state: steps, levels and history, faces done, attitude, warnings",
        tag="imu wizard", op_id="getImuWizard", auth=True, codes=(503,))},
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
}
