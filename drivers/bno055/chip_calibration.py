"""The BNO055's own calibration progress as the emulator models it: levels rise with the motions made.

The chip calibrates itself in the background (datasheet 3.10, 3.11): the gyroscope once
the device has been still for a while, the accelerometer once it has rested still in
several orientations ("six faces of a cube"), the magnetometer once the field has been
seen from many directions ("figure-eights"); the system level follows the sensors. The
datasheet gives no thresholds, so this model picks plain ones (stated on each field):
they make the emulated chip start at 0 and reach 3 only when each motion is done.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.samples import CalibLevels

G = 9.80665


@dataclass(frozen=True)
class ChipCalibrationRules:
    """Thresholds of the model (assumptions; the datasheet gives none).

    Attributes
    ----------
    still_gyro_rad_s : float
        Angular rate below which the chip counts as still.
    gyro_still_s_per_level : float
        Seconds still for each gyro level (3 levels: 3x this).
    face_cos : float
        cos of the largest angle between the specific force and an axis for a face to count.
    face_still_s : float
        Seconds a face must rest still to count; accel level = faces // 2.
    mag_bins_per_level : int
        Distinct field directions (of 26 around the sphere) per mag level.
    """

    still_gyro_rad_s: float = 0.05
    gyro_still_s_per_level: float = 1.0
    face_cos: float = math.cos(math.radians(20.0))
    face_still_s: float = 1.0
    mag_bins_per_level: int = 4


def _direction_bin(v: np.ndarray) -> int | None:
    """One of 26 directions (faces, edges, corners of a cube) of ``v``; None for a zero vector."""
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        return None
    u = v / n
    s = [0 if abs(c) < 0.38 else (1 if c > 0 else 2) for c in u]  # |c| < sin 22.5 deg: "about 0"
    if s == [0, 0, 0]:
        return None
    return s[0] * 9 + s[1] * 3 + s[2]


class ChipCalibration:
    """CALIB_STAT of an emulated chip, updated from what it senses (imu-frame vectors)."""

    def __init__(self, rules: ChipCalibrationRules | None = None):
        self.rules = rules or ChipCalibrationRules()
        self.reset()

    def reset(self) -> None:
        """Power-on: the chip has forgotten everything."""
        self._t: float | None = None
        self._still_s = 0.0
        self._gyro = 0
        self._face: tuple[int, float] | None = None  # (axis bin, seconds resting on it)
        self.faces: set[int] = set()
        self.mag_bins: set[int] = set()

    def restored(self) -> None:
        """Offsets were written into the chip: gyro and accel known, the mag needs a little motion."""
        self._gyro = 3
        self.faces = set(range(6))
        self.mag_bins = set(range(2 * self.rules.mag_bins_per_level))

    def update(self, t_s: float, accel: np.ndarray, gyro: np.ndarray, mag: np.ndarray) -> CalibLevels:
        """One fusion step at chip time ``t_s`` (m/s^2, rad/s, uT); returns the levels now."""
        r = self.rules
        dt = 0.0 if self._t is None else min(max(t_s - self._t, 0.0), 0.5)
        self._t = t_s
        still = float(np.linalg.norm(gyro)) < r.still_gyro_rad_s
        self._still_s = self._still_s + dt if still else 0.0
        self._gyro = max(self._gyro, min(3, int(self._still_s / r.gyro_still_s_per_level)))
        face = self._face_of(np.asarray(accel, float))
        if face is None or not still:
            self._face = None
        elif self._face is None or self._face[0] != face:
            self._face = (face, 0.0)
        else:
            self._face = (face, self._face[1] + dt)
            if self._face[1] >= r.face_still_s:
                self.faces.add(face)
        b = _direction_bin(np.asarray(mag, float))
        if b is not None:
            self.mag_bins.add(b)
        return self.levels()

    def _face_of(self, a: np.ndarray) -> int | None:
        n = float(np.linalg.norm(a))
        if not 0.7 * G < n < 1.3 * G:
            return None
        u = a / n
        i = int(np.argmax(np.abs(u)))
        if abs(u[i]) < self.rules.face_cos:
            return None
        return 2 * i + (0 if u[i] > 0 else 1)

    def levels(self) -> CalibLevels:
        accel = min(3, len(self.faces) // 2)
        mag = min(3, len(self.mag_bins) // self.rules.mag_bins_per_level)
        return CalibLevels(sys=min(self._gyro, accel, mag), gyro=self._gyro, accel=accel, mag=mag)

    @property
    def complete(self) -> bool:
        lv = self.levels()
        return min(lv.gyro, lv.accel, lv.mag) >= 3
