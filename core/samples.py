"""The sample types every layer shares: ``ImuSample``, ``Frame`` and the sensor protocols.

Every backend yields the same two kinds of timestamped event, in DESIGN.md units:

- ``ImuSample``: one BNO055 sample, the fields of the ``/imu`` recording channel;
- ``Frame``: one camera image, timestamped at its exposure midpoint.

They live in the kernel so that drivers (which make them), fusion (which consumes them) and the
app (which shows and records them) share one definition without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from core.geometry import Pose


@dataclass(frozen=True)
class CalibLevels:
    """BNO055 CALIB_STAT, each 0 (uncalibrated) .. 3 (fully calibrated)."""

    sys: int = 0
    gyro: int = 0
    accel: int = 0
    mag: int = 0

    def to_dict(self) -> dict:
        return {"sys": self.sys, "gyro": self.gyro, "accel": self.accel, "mag": self.mag}

    @staticmethod
    def from_dict(d: dict) -> CalibLevels:
        return CalibLevels(int(d.get("sys", 0)), int(d.get("gyro", 0)),
                           int(d.get("accel", 0)), int(d.get("mag", 0)))


def _vec(v, n: int = 3) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(n)
    return a


@dataclass(frozen=True)
class ImuSample:
    """One BNO055 sample (the ``/imu`` record of DESIGN.md).

    Attributes
    ----------
    t_ns : int
        Monotonic time the sample was taken, ns.
    accel : numpy.ndarray (3,)
        Specific force in the imu frame, m/s^2 (+9.81 on the up axis at rest).
    gyro : numpy.ndarray (3,)
        Angular rate in the imu frame, rad/s.
    mag : numpy.ndarray (3,)
        Magnetic field in the imu frame, uT.
    quat_wxyz : numpy.ndarray (4,)
        The chip's fused orientation ``q_E_imu`` (E: the chip's earth frame, z up,
        yaw from magnetic north; E is *not* world).
    gravity : numpy.ndarray (3,)
        ``R_E_imu^T [0, 0, 9.81]``, m/s^2.
    lin_accel : numpy.ndarray (3,)
        ``accel - gravity``, m/s^2.
    temp_c : float
        Chip temperature, deg C.
    calib : CalibLevels
        Calibration levels at this sample.
    """

    t_ns: int
    accel: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quat_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    gravity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lin_accel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    temp_c: float = 25.0
    calib: CalibLevels = field(default_factory=CalibLevels)

    def to_record(self) -> dict:
        """JSON-ready dict with exactly the ``/imu`` channel's fields."""
        return {
            "t_ns": int(self.t_ns),
            "accel": [float(v) for v in self.accel],
            "gyro": [float(v) for v in self.gyro],
            "mag": [float(v) for v in self.mag],
            "quat_wxyz": [float(v) for v in self.quat_wxyz],
            "gravity": [float(v) for v in self.gravity],
            "lin_accel": [float(v) for v in self.lin_accel],
            "temp_c": float(self.temp_c),
            "calib": self.calib.to_dict(),
        }

    @staticmethod
    def from_record(d: dict) -> ImuSample:
        """Inverse of ``to_record``; missing optional fields take neutral defaults."""
        return ImuSample(
            t_ns=int(d["t_ns"]),
            accel=_vec(d["accel"]),
            gyro=_vec(d["gyro"]),
            mag=_vec(d.get("mag", [0.0, 0.0, 0.0])),
            quat_wxyz=_vec(d.get("quat_wxyz", [1.0, 0.0, 0.0, 0.0]), 4),
            gravity=_vec(d.get("gravity", [0.0, 0.0, 0.0])),
            lin_accel=_vec(d.get("lin_accel", [0.0, 0.0, 0.0])),
            temp_c=float(d.get("temp_c", 25.0)),
            calib=CalibLevels.from_dict(d.get("calib", {})),
        )


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    Attributes
    ----------
    t_ns : int
        Exposure midpoint on the monotonic clock, ns.
    image : numpy.ndarray (H, W) uint8 grey, or (H, W, 3) uint8 BGR
    seq : int
        Frame counter of the source (gaps mean dropped frames).
    T_world_cam_true : Pose or None
        Ground truth, only from the simulator or a recording that has it.
    encoded : bytes or None
        The PNG / JPEG bytes ``image`` was decoded from, when there are any (a recorder then
        writes them as they are instead of compressing the pixels again).
    """

    t_ns: int
    image: np.ndarray
    seq: int = 0
    T_world_cam_true: Pose | None = None
    encoded: bytes | None = field(default=None, repr=False)

    @property
    def gray(self) -> np.ndarray:
        if self.image.ndim == 2:
            return self.image
        import cv2

        return cv2.cvtColor(self.image, cv2.COLOR_BGR2GRAY)


Event = ImuSample | Frame


@runtime_checkable
class ImuSource(Protocol):
    """Anything that produces IMU samples (BNO055 driver, emulator, simulator)."""

    def read(self, timeout: float | None = None) -> ImuSample | None:
        """Next sample, or None when none arrived within ``timeout`` seconds."""
        ...

    def status(self) -> dict:
        """State, rate and error counters for ``/api/v1/status``."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class FrameSource(Protocol):
    """Anything that produces camera frames (Pi camera, V4L2, video file, renderer)."""

    def read(self, timeout: float | None = None) -> Frame | None:
        """Next frame, or None when none arrived within ``timeout`` seconds."""
        ...

    def status(self) -> dict: ...

    def close(self) -> None: ...
