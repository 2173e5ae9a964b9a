"""A camera calibration from whatever file a user has: our calibration.json, a ROS camera_info
YAML (``ost.yaml``), or an OpenCV ``FileStorage`` file (YAML or XML, as ``cv::FileStorage`` and
OpenCV's calibration samples write it).

OpenCV files have no fixed key names; the common spellings are accepted: ``camera_matrix`` /
``cameraMatrix`` / ``K`` / ``intrinsic`` for K, ``distortion_coefficients`` / ``dist_coeffs`` /
``distCoeffs`` / ``D`` for the coefficients, ``image_width`` + ``image_height`` or
``image_size`` / ``imageSize`` for the size.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np

from calibration_store.schema import Calibration, CameraCalibration, SchemaError

log = logging.getLogger(__name__)

_K_KEYS = ("camera_matrix", "cameraMatrix", "K", "intrinsic", "intrinsics", "Camera_Matrix")
_DIST_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "distortion",
              "Distortion_Coefficients")
_SIZE_KEYS = ("image_size", "imageSize", "image_Size")


def _node_matrix(fs: cv2.FileStorage, keys: tuple[str, ...]) -> tuple[str, np.ndarray] | None:
    for k in keys:
        node = fs.getNode(k)
        if node.empty():
            continue
        m = node.mat()
        if m is None and node.isSeq():
            m = np.array([node.at(i).real() for i in range(node.size())])
        if m is not None:
            return k, np.asarray(m, float)
    return None


def _node_int(fs: cv2.FileStorage, key: str) -> int | None:
    node = fs.getNode(key)
    return None if node.empty() else int(node.real())


def load_opencv_file(path: str | Path) -> CameraCalibration:
    """K, distortion and image size from an OpenCV FileStorage YAML/XML file.

    Raises
    ------
    SchemaError
        Not readable as FileStorage, or no K / distortion / image size under the accepted names.
    """
    path = Path(path)
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise SchemaError("(document)", f"not an OpenCV FileStorage file ({exc.msg.strip()})") from None
    if not fs.isOpened():
        raise SchemaError("(document)", "not an OpenCV FileStorage file")
    try:
        found = _node_matrix(fs, _K_KEYS)
        if found is None:
            raise SchemaError("camera_matrix", f"missing (looked for {', '.join(_K_KEYS)})")
        kname, K = found
        if K.shape != (3, 3):
            raise SchemaError(kname, f"must be 3x3, got {K.shape}")
        found = _node_matrix(fs, _DIST_KEYS)
        if found is None:
            raise SchemaError("distortion_coefficients", f"missing (looked for {', '.join(_DIST_KEYS)})")
        dist = found[1].ravel()
        w, h = _node_int(fs, "image_width"), _node_int(fs, "image_height")
        if w is None or h is None:
            size = _node_matrix(fs, _SIZE_KEYS)
            if size is None or size[1].size != 2:
                raise SchemaError("image_width", "missing: give image_width and image_height (or image_size)")
            w, h = (int(v) for v in size[1].ravel())
    finally:
        fs.release()
    if dist.size not in (4, 5, 8) and dist.size > 5:
        log.warning("%s: %d distortion coefficients; the first 5 (plumb_bob) are used", path.name, dist.size)
        dist = dist[:5]
    return CameraCalibration.from_dict({"image_size": [w, h], "K": K.tolist(), "dist": dist.tolist(),
                                        "model": "plumb_bob"})


def load_camera_file(path: str | Path) -> tuple[Calibration, str]:
    """(calibration, what the file was: "seapose", "ros" or "opencv") from any of the three kinds.

    A ROS or OpenCV file gives the camera part; the IMU and extrinsics keep their defaults.

    Raises
    ------
    SchemaError
        The file is none of the three, or is malformed (the field is named).
    OSError
        It cannot be read.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    head = text.lstrip()[:200]
    if path.suffix.lower() == ".json" or head.startswith(("{", "[")):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SchemaError("(json)", f"invalid JSON at line {exc.lineno} column {exc.colno}: "
                                        f"{exc.msg}") from None
        return Calibration.from_dict(doc), "seapose"
    if head.startswith("%YAML") or head.startswith("<?xml") or path.suffix.lower() == ".xml":
        return Calibration(camera=load_opencv_file(path)), "opencv"
    from calibration_store.ros_yaml import from_ost_yaml

    try:
        return Calibration(camera=from_ost_yaml(text).camera), "ros"
    except SchemaError as ros_error:
        try:  # an OpenCV YAML without its %YAML header
            return Calibration(camera=load_opencv_file(path)), "opencv"
        except SchemaError:
            raise ros_error from None
