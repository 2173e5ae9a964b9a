"""`seapose calibrate camera IMAGE... --board COLSxROWS --square M`: offline intrinsic calibration."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
from dataclasses import replace
from pathlib import Path

import cv2

from calibration_store.ros_yaml import save_ost_yaml
from calibration_store.schema import FLIPS, CameraCalibration
from calibration_store.store import CalibrationStore, StoreError
from core.board import BoardSpec
from fusion.camera_board import detect_board, parse_board_size
from fusion.camera_solve import STD_NAMES, CalibrationError, CalibrationResult, calibrate

log = logging.getLogger(__name__)

HELP = "calibrate the camera from board images (or, when available, the camera-IMU extrinsics)"


def _extrinsics_module():
    try:
        return importlib.import_module("app.commands.calibrate_extrinsics")
    except ImportError:
        return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="target", required=True, metavar="TARGET")
    cam = sub.add_parser("camera", help="intrinsics from checkerboard or ChArUco images",
                         description="Intrinsics (plumb_bob) from images of a board: findChessboardCorners "
                                     "+ cornerSubPix + calibrateCameraExtended.")
    cam.add_argument("images", nargs="+", metavar="IMAGE", help="board images (all the same size)")
    cam.add_argument("--board", default="10x7", help="inner corners COLSxROWS (default 10x7, the thesis's "
                                                      "A4 board of 11x8 squares)")
    cam.add_argument("--square", type=float, default=0.025, help="square edge in m (default 0.025)")
    cam.add_argument("--charuco", metavar="DICT", default=None,
                     help="the board is ChArUco with this ArUco dictionary (e.g. DICT_5X5_100)")
    cam.add_argument("--marker", type=float, default=None, help="ChArUco marker edge in m")
    cam.add_argument("--flip", choices=FLIPS, default="none",
                     help="the camera flip these images were taken with (stored with the result)")
    cam.add_argument("--out", metavar="FILE", help="write/update this calibration.json (atomic, with history "
                                                    "when the calibration store is available)")
    cam.add_argument("--ros-yaml", metavar="FILE", help="also write ROS camera_info YAML (ost.yaml)")
    cam.add_argument("--json", action="store_true", help="print the full result as JSON")
    cam.set_defaults(_target_run=run_camera)
    ext = _extrinsics_module()
    if ext is not None:
        p = sub.add_parser("extrinsics", help=getattr(ext, "HELP", "camera-IMU extrinsics"),
                           description=getattr(ext, "HELP", None))
        ext.add_arguments(p)
        p.set_defaults(_target_run=ext.run)


def run(args: argparse.Namespace) -> int:
    return int(args._target_run(args) or 0)


def _board(args) -> BoardSpec:
    cols, rows = parse_board_size(args.board)
    if args.charuco:
        return BoardSpec("charuco", cols, rows, args.square, args.marker, args.charuco)
    return BoardSpec("checkerboard", cols, rows, args.square)


def _write_calibration(path: Path, camera: CameraCalibration) -> Path:
    """Replace the camera part of ``path`` (the rest kept as it was) and save it atomically, with history."""
    store = CalibrationStore(path)
    loaded = store.load()
    if not loaded.ok:
        raise StoreError(f"{loaded.error}; not overwriting it (move it away or fix it first)")
    return store.save(replace(loaded.calibration, camera=camera).stamped())


def _report(result: CalibrationResult, board: BoardSpec, n_found: int, n_total: int) -> str:
    K, d = result.K, result.dist
    s = result.std
    lines = [
        f"board: {board.kind} {board.cols}x{board.rows} inner corners, square {board.square_m:g} m",
        f"views: {n_found} of {n_total} images had the board",
        f"RMS reprojection error: {result.rms_px:.4f} px",
        "parameter       value      std dev",
        f"  fx      {K[0, 0]:12.4f}   {s['fx']:10.4f}",
        f"  fy      {K[1, 1]:12.4f}   {s['fy']:10.4f}",
        f"  cx      {K[0, 2]:12.4f}   {s['cx']:10.4f}",
        f"  cy      {K[1, 2]:12.4f}   {s['cy']:10.4f}",
    ]
    for i, name in enumerate(STD_NAMES[4:]):
        lines.append(f"  {name:<6}{d[i]:14.6f}   {s[name]:10.6f}")
    lines.append("worst images (RMS px):")
    for name, e in result.worst(3):
        lines.append(f"  {e:8.4f}  {name}")
    if result.outliers():
        lines.append("outliers (> 2x median error): " + ", ".join(result.names[i] for i in result.outliers()))
    if result.held_out:
        h = result.held_out
        lines.append(f"held-out check: trained on {h['n_train']} views (RMS {h['train_rms_px']:.4f} px), "
                     f"{h['n_test']} unseen views RMS {h['test_rms_px']:.4f} px")
    return "\n".join(lines)


def run_camera(args: argparse.Namespace) -> int:
    try:
        board = _board(args)
    except ValueError as e:
        log.error("%s", e)
        return 2
    views, names, size = [], [], None
    for f in args.images:
        img = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
        if img is None:
            log.error("cannot read image %s", f)
            return 2
        if size is None:
            size = (img.shape[1], img.shape[0])
        elif size != (img.shape[1], img.shape[0]):
            log.error("%s is %dx%d, the first image was %dx%d: all images must be the same size",
                      f, img.shape[1], img.shape[0], *size)
            return 2
        view = detect_board(img, board)
        if view is None:
            log.warning("no %dx%d board found in %s", board.cols, board.rows, f)
            continue
        views.append(view)
        names.append(Path(f).name)
    try:
        result = calibrate(views, board, size, names=names)
    except CalibrationError as e:
        log.error("%s (check --board: it counts inner corners, COLSxROWS)", e)
        return 1
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(_report(result, board, len(views), len(args.images)))
    camera = CameraCalibration(image_size=size, K=result.K, dist=result.dist, rms_px=result.rms_px,
                               flip=args.flip)
    if args.out:
        try:
            path = _write_calibration(Path(args.out), camera)
        except (StoreError, OSError) as e:
            log.error("cannot write %s: %s", args.out, e)
            return 1
        log.info("wrote %s", path)
    if args.ros_yaml:
        save_ost_yaml(camera, Path(args.ros_yaml))
        log.info("wrote %s", args.ros_yaml)
    return 0
