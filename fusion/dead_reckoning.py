"""IMU-only dead reckoning from one fix: the evaluation's baseline for what the tags add.

It starts from the fused filter's state just after its first fix (the same initialisation:
tag pose plus gravity alignment) and then integrates the accelerometer and gyroscope alone
with the filter's own kinematics (``fusion.propagate``), nominal state only: nothing ever
updates it (not the BNO055's fused attitude either), so a covariance would only cost time.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from core.geometry import Pose
from fusion.propagate import propagate_nominal, readings_at
from fusion.state import NominalState

_HOLD_NS = 100_000_000  # past the last sample, the readings are held this long (as the filter's gap)


@dataclass(frozen=True)
class _Step:
    t_ns: int
    accel: np.ndarray
    gyro: np.ndarray
    x: NominalState


class DeadReckoner:
    """Integrates IMU samples from one state; poses are looked up at frame times.

    Parameters
    ----------
    t_ns : int
        IMU time of ``x``.
    x : NominalState
    accel, gyro : numpy.ndarray (3,)
        The IMU readings at ``t_ns`` (each step integrates the mean of its two ends, as the filter).
    gravity : float
        m/s^2.
    T_imu_cam : Pose
    time_offset_ns : int
        ``t_imu = t_cam + offset``.
    history_s : float
        How far back ``camera_pose_at`` can look.
    """

    def __init__(self, t_ns: int, x: NominalState, accel, gyro, gravity: float, T_imu_cam: Pose,
                 time_offset_ns: int = 0, history_s: float = 1.0):
        self._gravity = gravity
        self._T_imu_cam = T_imu_cam
        self._offset_ns = int(time_offset_ns)
        self._keep_ns = int(history_s * 1e9)
        self._steps = [_Step(int(t_ns), np.asarray(accel, float), np.asarray(gyro, float), x)]
        self._times: list[int] = [int(t_ns)]  # of the steps, for bisect

    def add_imu(self, sample) -> None:
        """Advance to ``sample`` (``t_ns``, ``accel``, ``gyro``); older or non-finite samples are ignored."""
        t = int(sample.t_ns)
        a = np.asarray(sample.accel, float)
        w = np.asarray(sample.gyro, float)
        last = self._steps[-1]
        if t <= last.t_ns or not np.isfinite(a.sum() + w.sum()):
            return
        self._steps.append(_Step(t, a, w, self._advance(last, a, w, t)))
        self._times.append(t)
        if t - self._times[0] > 2 * self._keep_ns:  # trim in batches, not at every sample
            k = bisect.bisect_left(self._times, t - self._keep_ns)
            del self._times[:k]
            del self._steps[:k]

    def camera_pose_at(self, t_ns: int) -> Pose | None:
        """``T_world_cam`` at ``t_ns`` (camera clock), integrated from the last sample before it
        (readings interpolated to ``t_ns``, held past the last sample for up to 0.1 s); None
        outside that."""
        t = int(t_ns) + self._offset_ns
        k = bisect.bisect_right(self._times, t) - 1
        if k < 0 or t - self._times[-1] > _HOLD_NS:
            return None
        prev = self._steps[k]
        x = prev.x
        if t > prev.t_ns:
            nxt = self._steps[k + 1] if k + 1 < len(self._steps) else None
            x = self._advance(prev, *readings_at(prev, nxt, t), t)
        return x.T_world_imu @ self._T_imu_cam

    def _advance(self, prev: _Step, accel, gyro, t: int) -> NominalState:
        """The state at ``t`` from ``prev`` with the mean of the readings at both ends (as the filter)."""
        return propagate_nominal(prev.x, 0.5 * (prev.accel + accel), 0.5 * (prev.gyro + gyro),
                                 (t - prev.t_ns) * 1e-9, self._gravity)
