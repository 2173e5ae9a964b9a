"""Guided calibration procedures: the BNO055 wizard (``imu``) and the camera wizard (``camera``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from calibration_store.schema import Calibration


def save_calibration_parts(runtime, **parts) -> tuple[Path | None, Calibration]:
    """Replace ``parts`` (``camera``, ``imu``, ``extrinsics``) of the calibration in force, save them
    and put the result in force: (file written or None, calibration now in force).

    Through the store's read-modify-write under its lock, so what another tool saved in the
    meantime (the other wizard, ``seapose calibrate extrinsics --save``) is kept; with no store
    (``runtime.store`` None), in memory only.
    """
    store = runtime.store
    if store is None:
        cal = replace(runtime.calibration, **parts).stamped()
        runtime.apply_calibration(cal, save=False)
        return None, cal
    path = store.update(**parts, pin=True)  # a procedure's result: never flushed from history
    res = store.load()
    cal = res.calibration if res.ok else replace(runtime.calibration, **parts).stamped()
    runtime.apply_calibration(cal, save=False)
    return path, cal
