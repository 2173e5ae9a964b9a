"""The one narrow interface behind which the simulated rig, the real devices and recordings sit.

Every backend yields the same two kinds of timestamped event, in DESIGN.md units:

- ``ImuSample``: one BNO055 sample, the fields of the ``/imu`` recording channel;
- ``Frame``: one camera image, timestamped at its exposure midpoint.

A backend is a ``Rig``: it owns its sensors, knows the calibration and tag map in
force, and hands out events in the order they *arrive* (a frame arrives after the
IMU samples taken during its readout, as on the real Pi), each carrying the
time it was *taken* (``t_ns``). Consumers (fusion, app) never ask which backend
they got; a name -> class table (``drivers.registry``) picks it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from calibration_store.schema import Calibration, TagMap
    from fusion.geometry import Pose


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
    """

    t_ns: int
    image: np.ndarray
    seq: int = 0
    T_world_cam_true: Pose | None = None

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


@runtime_checkable
class Rig(Protocol):
    """A complete sensor head: IMU + camera + what is known about them.

    ``events()`` yields ``ImuSample`` and ``Frame`` objects in arrival order and
    ends when the source ends (a recording's last message, a simulation's
    duration); live rigs never end until ``close()``.
    """

    calibration: Calibration
    tagmap: TagMap

    def events(self) -> Iterator[Event]: ...

    def status(self) -> dict: ...

    def close(self) -> None: ...


class RateMeter:
    """Events per second over the last ``window_s``, ticked and read from any threads (the one
    rate figure of every source's and the runtime's ``status``)."""

    def __init__(self, window_s: float = 2.0):
        self._t: deque[float] = deque()
        self._window = float(window_s)
        self._lock = threading.Lock()

    def tick(self, t: float | None = None) -> None:
        """One event at monotonic time ``t`` s (None: now)."""
        with self._lock:
            self._t.append(time.monotonic() if t is None else t)
            self._trim(self._t[-1])

    def hz(self) -> float:
        """Events per second in the window (0 with fewer than two)."""
        with self._lock:
            self._trim(time.monotonic())
            if len(self._t) < 2 or self._t[-1] <= self._t[0]:
                return 0.0
            return round((len(self._t) - 1) / (self._t[-1] - self._t[0]), 2)

    def _trim(self, now: float) -> None:
        while self._t and now - self._t[0] > self._window:
            self._t.popleft()


class ArrivalQueue:
    """The arrival-ordered merge of a rig's IMU samples and frames, for a consumer that may lag.

    A pipeline starved of CPU cannot keep up with 30 frames a second, but it can with 100 IMU
    samples: so ``put`` never blocks and never drops a sample to make room for a frame. When
    more than ``max_frames`` frames wait, the oldest waiting frame is dropped (a frame that
    old is of little use to a real-time estimate, and the filter must not lose the IMU that
    bridges it); only past ``max_events`` (a consumer stopped for minutes) does the oldest
    event of any kind go.

    Parameters
    ----------
    max_frames : int
        Frames allowed to wait.
    max_events : int
        Events of any kind allowed to wait.

    Attributes
    ----------
    dropped_frames, dropped_events : int
        Frames dropped for a newer one; events (of any kind) dropped for room.
    """

    def __init__(self, max_frames: int = 4, max_events: int = 20000):
        if max_frames < 1 or max_events < max_frames:
            raise ValueError(f"need 1 <= max_frames <= max_events, got {max_frames}, {max_events}")
        self.max_frames = int(max_frames)
        self.max_events = int(max_events)
        self._q: deque = deque()
        self._frames = 0
        self._cv = threading.Condition()
        self.dropped_frames = 0
        self.dropped_events = 0

    def put(self, ev) -> None:
        """Queue ``ev`` (a ``Frame``, an ``ImuSample``, or any marker object), without blocking."""
        with self._cv:
            if isinstance(ev, Frame):
                if self._frames >= self.max_frames:
                    for i, old in enumerate(self._q):
                        if isinstance(old, Frame):
                            del self._q[i]
                            self._frames -= 1
                            self.dropped_frames += 1
                            break
                self._frames += 1
            self._q.append(ev)
            while len(self._q) > self.max_events:
                if isinstance(self._q.popleft(), Frame):
                    self._frames -= 1
                self.dropped_events += 1
            self._cv.notify()

    def get(self, timeout: float | None = None):
        """The oldest waiting event, or None after ``timeout`` s with none."""
        with self._cv:
            if not self._q:
                self._cv.wait(timeout)
            if not self._q:
                return None
            ev = self._q.popleft()
            if isinstance(ev, Frame):
                self._frames -= 1
            return ev

    def __len__(self) -> int:
        with self._cv:
            return len(self._q)
