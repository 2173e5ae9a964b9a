"""The camera part of calibration.json as ROS ``camera_info`` YAML (``ost.yaml``), both ways.

ROS ``camera_calibration`` (``cameracalibrator.py``) saves a monocular result as
``ost.yaml`` with the keys ``image_width``, ``image_height``, ``camera_name``,
``camera_matrix``, ``distortion_model``, ``distortion_coefficients``,
``rectification_matrix`` and ``projection_matrix``, each matrix as
``{rows, cols, data: [row-major values]}``. ``camera_calibration_parsers``
(ROS 1 and 2) read and write the same keys.

Export writes that layout (flow lists, one matrix row a line, full float
precision; no YAML library needed). Import reads it with PyYAML's
``safe_load``, so every YAML spelling ROS tools produce (flow or block lists,
numbers split over lines, ``1e-05``, comments) is accepted; it checks each
matrix's shape and refuses anything else with a ``SchemaError`` naming the key.

The projection matrix is computed as ROS does for a monocular camera:
``cv2.getOptimalNewCameraMatrix(K, dist, size, alpha)`` with ``alpha=0``
(``MonoCalibrator.set_alpha``) and a zero 4th column; the rectification
matrix is the identity.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from calibration_store.schema import FLIPS, CameraCalibration, SchemaError
from core.files import atomic_write_bytes

log = logging.getLogger(__name__)

ROS_KEYS = ("image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
            "distortion_coefficients", "rectification_matrix", "projection_matrix")
MAX_YAML_CHARS = 1_000_000
_SHAPES = {"camera_matrix": (3, 3), "rectification_matrix": (3, 3), "projection_matrix": (3, 4)}


@dataclass(frozen=True)
class RosCameraInfo:
    """A parsed ``ost.yaml``.

    Attributes
    ----------
    camera : CameraCalibration
        K, dist, image_size (and the ``flip`` given to the reader; ROS has none).
    camera_name : str
    R_rect : np.ndarray, shape (3, 3)
        ``rectification_matrix`` (identity for a monocular camera).
    P : np.ndarray, shape (3, 4)
        ``projection_matrix`` (pixels of the rectified image).
    """

    camera: CameraCalibration
    camera_name: str
    R_rect: np.ndarray
    P: np.ndarray


def projection_matrix(camera: CameraCalibration, alpha: float = 0.0) -> np.ndarray:
    """(3, 4) ROS projection matrix of the rectified image, as camera_calibration computes it.

    Parameters
    ----------
    camera : CameraCalibration
    alpha : float
        0 keeps only valid pixels (ROS's default), 1 keeps all source pixels.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    K = np.asarray(camera.K, dtype=np.float64)
    dist = np.asarray(camera.dist, dtype=np.float64)
    size = (int(camera.image_size[0]), int(camera.image_size[1]))
    if np.any(dist != 0):
        K_new, _ = cv2.getOptimalNewCameraMatrix(K, dist, size, alpha)
    else:
        K_new = K.copy()
    P = np.zeros((3, 4))
    P[:3, :3] = K_new
    return P


def _fmt(x: float) -> str:
    v = float(x)
    if v == 0.0:
        return "0.0"  # also turns -0.0 into 0.0
    return repr(v)


def _flow_matrix(M: np.ndarray) -> str:
    rows = [", ".join(_fmt(v) for v in row) for row in np.atleast_2d(M)]
    return "[" + ",\n         ".join(rows) + "]"


def to_ost_yaml(camera: CameraCalibration, camera_name: str = "camera", *, alpha: float = 0.0) -> str:
    """The camera part as ``ost.yaml`` text (ROS ``camera_info``).

    Parameters
    ----------
    camera : CameraCalibration
        Intrinsics of the (flipped) frames; ROS has no flip, so the yaml
        describes the images as the pipeline sees them.
    camera_name : str
        ROS camera name: letters, digits and ``_`` (ROS's own rule).
    alpha : float
        Free scaling of the projection matrix (0, ROS's default).
    """
    if not camera_name or not all(c.isalnum() or c == "_" for c in camera_name):
        raise ValueError(f"camera_name must be letters, digits or '_', got {camera_name!r}")
    if camera.model != "plumb_bob":
        raise ValueError(f"only the plumb_bob model is exported, got {camera.model!r}")
    dist = np.asarray(camera.dist, dtype=np.float64).ravel()
    lines = [
        f"image_width: {int(camera.image_size[0])}",
        f"image_height: {int(camera.image_size[1])}",
        f"camera_name: {camera_name}",
        "camera_matrix:",
        "  rows: 3",
        "  cols: 3",
        "  data: " + _flow_matrix(np.asarray(camera.K, dtype=np.float64)),
        "distortion_model: plumb_bob",
        "distortion_coefficients:",
        "  rows: 1",
        f"  cols: {dist.size}",
        "  data: [" + ", ".join(_fmt(v) for v in dist) + "]",
        "rectification_matrix:",
        "  rows: 3",
        "  cols: 3",
        "  data: " + _flow_matrix(np.eye(3)),
        "projection_matrix:",
        "  rows: 3",
        "  cols: 4",
        "  data: " + _flow_matrix(projection_matrix(camera, alpha)),
        "",
    ]
    return "\n".join(lines)


def _number(v, where: str) -> float:
    if isinstance(v, bool):
        raise SchemaError(where, f"must be a number, got {v!r}")
    if isinstance(v, str):  # PyYAML (YAML 1.1) reads "1e-05" and ".nan"-like spellings as strings
        try:
            v = float(v)
        except ValueError:
            raise SchemaError(where, f"must be a number, got {v!r}") from None
    if not isinstance(v, int | float) or not math.isfinite(v):
        raise SchemaError(where, f"must be a finite number, got {v!r}")
    return float(v)


def _int(d: dict, key: str) -> int:
    if key not in d:
        raise SchemaError(key, "missing")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise SchemaError(key, f"must be an integer > 0, got {v!r}")
    return v


def _matrix(d: dict, key: str, shape: tuple[int, int] | None) -> np.ndarray:
    if key not in d:
        raise SchemaError(key, "missing")
    m = d[key]
    if not isinstance(m, dict):
        raise SchemaError(key, "must be a mapping with rows, cols and data")
    for k in ("rows", "cols", "data"):
        if k not in m:
            raise SchemaError(f"{key}.{k}", "missing")
    rows, cols, data = m["rows"], m["cols"], m["data"]
    for k, v in (("rows", rows), ("cols", cols)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise SchemaError(f"{key}.{k}", f"must be an integer > 0, got {v!r}")
    if shape is not None and (rows, cols) != shape:
        raise SchemaError(key, f"must be {shape[0]}x{shape[1]}, got {rows}x{cols}")
    if not isinstance(data, list):
        raise SchemaError(f"{key}.data", f"must be a list, got {type(data).__name__}")
    if len(data) != rows * cols:
        raise SchemaError(f"{key}.data", f"must have rows*cols = {rows * cols} values, got {len(data)}")
    vals = [_number(v, f"{key}.data[{i}]") for i, v in enumerate(data)]
    return np.array(vals).reshape(rows, cols)


def _ros_field(schema_field: str) -> str:
    """``camera.K[1][1]`` -> ``camera_matrix.data[4]``: name the key the yaml user sees."""
    m = re.fullmatch(r"camera\.K\[(\d)\]\[(\d)\]", schema_field)
    if m:
        return f"camera_matrix.data[{3 * int(m.group(1)) + int(m.group(2))}]"
    m = re.fullmatch(r"camera\.K\[(\d)\]", schema_field)
    if m:
        r = int(m.group(1))
        return f"camera_matrix.data[{3 * r}:{3 * r + 3}]"
    if schema_field.startswith("camera.dist"):
        return "distortion_coefficients" + schema_field[len("camera.dist"):]
    if schema_field == "camera.image_size":
        return "image_width/image_height"
    return schema_field


def from_ost_yaml(text: str, *, flip: str = "none") -> RosCameraInfo:
    """Parse ``ost.yaml`` text (as ROS camera_calibration writes it) into a ``RosCameraInfo``.

    Parameters
    ----------
    text : str
    flip : str
        The image flip the calibrated frames had (none|vertical|horizontal|both):
        ROS does not record it.

    Raises
    ------
    SchemaError
        Bad YAML or a missing / malformed key; ``field`` names the key
        (``camera_matrix.data[4]``), and the camera part is checked by the
        calibration schema too.
    """
    if flip not in FLIPS:
        raise ValueError(f"flip must be one of {FLIPS}, got {flip!r}")
    if len(text) > MAX_YAML_CHARS:
        raise SchemaError("(document)", f"{len(text)} characters is far more than a camera_info file holds")
    try:
        import yaml  # PyYAML; only reading needs it (export writes the text itself)
    except ImportError as exc:
        raise RuntimeError("reading ost.yaml needs PyYAML: pip install 'pyyaml>=6'") from exc
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1} column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise SchemaError("(yaml)", f"invalid YAML{where}: {problem}") from None
    if not isinstance(d, dict):
        raise SchemaError("(document)", "must be a YAML mapping of camera_info keys")
    width, height = _int(d, "image_width"), _int(d, "image_height")
    name = d.get("camera_name", "camera")
    name = "camera" if name is None else str(name)
    model = d.get("distortion_model", "plumb_bob")  # old camera_info files have no model: plumb_bob
    if model != "plumb_bob":
        raise SchemaError("distortion_model", f"only 'plumb_bob' is supported, got {model!r}")
    K = _matrix(d, "camera_matrix", _SHAPES["camera_matrix"])
    dist_m = _matrix(d, "distortion_coefficients", None)
    if dist_m.shape[0] != 1:
        raise SchemaError("distortion_coefficients.rows", f"must be 1, got {dist_m.shape[0]}")
    dist = dist_m.ravel()
    if dist.size not in (4, 5, 8):
        raise SchemaError("distortion_coefficients.cols", f"plumb_bob has 5 coefficients, got {dist.size}")
    R_rect = _matrix(d, "rectification_matrix", _SHAPES["rectification_matrix"]) \
        if "rectification_matrix" in d else np.eye(3)
    P = _matrix(d, "projection_matrix", _SHAPES["projection_matrix"]) if "projection_matrix" in d else None
    try:
        camera = CameraCalibration.from_dict(
            {"image_size": [width, height], "K": K.tolist(), "dist": dist.tolist(), "model": "plumb_bob",
             "flip": flip})
    except SchemaError as exc:
        raise SchemaError(_ros_field(exc.field), exc.problem) from None
    if P is None:
        P = projection_matrix(camera)
    if not np.allclose(R_rect, np.eye(3), atol=1e-9):
        log.warning("ost.yaml has a non-identity rectification matrix (a stereo camera?); "
                    "seapose uses the raw images and ignores it")
    return RosCameraInfo(camera, name, R_rect, P)


def load_ost_yaml(path: Path, *, flip: str = "none") -> RosCameraInfo:
    """Read an ``ost.yaml`` file (see ``from_ost_yaml``); OSError if it cannot be read."""
    return from_ost_yaml(Path(path).read_text(encoding="utf-8"), flip=flip)


def save_ost_yaml(camera: CameraCalibration, path: Path, camera_name: str = "camera", *,
                  alpha: float = 0.0) -> Path:
    """Write ``to_ost_yaml(camera, camera_name)`` atomically to ``path``; returns ``path``."""
    return atomic_write_bytes(Path(path), to_ost_yaml(camera, camera_name, alpha=alpha).encode("utf-8"))
