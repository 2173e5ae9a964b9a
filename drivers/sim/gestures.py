"""Hand motions of the IMU calibration, simulated: hold still, figure-eights, the six faces of a cube.

In simulation the operator cannot pick the rig up, so the IMU wizard page offers these
motions instead; ``Gesture.sample(t_ns)`` is what the BNO055 senses during one of them
(imu frame, the ``/imu`` record's fields), from a smooth rotation ``R_E_imu(t)`` in the
chip's earth frame E (z up): specific force ``R^T [0, 0, g]`` (the small accelerations of
a hand are left out), body rates from the rotation's derivative, the earth's field
``R^T m_E``. Each motion ends resting still, as a person puts the rig down.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from core.geometry import exp_so3, log_so3, rotmat_to_quat
from core.samples import CalibLevels, ImuSample

log = logging.getLogger(__name__)

G = 9.81
M_EARTH_UT = np.array([0.0, 22.0, -40.0])  # a mid-latitude field in E (north +y, dipping down), uT
GESTURES = ("still", "figure8", "faces")
FIGURE8_S = 24.0
FACE_HOLD_S = 3.0
FACE_TURN_S = 1.5
# R_E_imu with the named imu axis pointing up, in the order the rig is turned
FACE_R = {
    "+z": np.eye(3),
    "+x": exp_so3(np.array([0.0, -np.pi / 2, 0.0])),
    "-z": exp_so3(np.array([np.pi, 0.0, 0.0])),
    "-x": exp_so3(np.array([0.0, np.pi / 2, 0.0])),
    "+y": exp_so3(np.array([np.pi / 2, 0.0, 0.0])),
    "-y": exp_so3(np.array([-np.pi / 2, 0.0, 0.0])),
}


def _rot_figure8(t: float) -> np.ndarray:
    """Slow figure-eights while turning once about the vertical: the field is seen from all round."""
    w = 2 * math.pi / 6.0  # one eight every 6 s
    yaw = 2 * math.pi * t / FIGURE8_S
    return (exp_so3(np.array([0.0, 0.0, yaw])) @ exp_so3(np.array([1.1 * math.sin(w * t), 0.0, 0.0]))
            @ exp_so3(np.array([0.0, 0.8 * math.sin(2 * w * t), 0.0])))


def _rot_faces(t: float) -> np.ndarray:
    """Rest on each face for ``FACE_HOLD_S``, turning to the next over ``FACE_TURN_S``."""
    faces = list(FACE_R.values())
    period = FACE_HOLD_S + FACE_TURN_S
    i = int(t // period)
    if i >= len(faces) - 1:
        return faces[-1]
    tp = t - i * period
    if tp < FACE_HOLD_S:
        return faces[i]
    f = (tp - FACE_HOLD_S) / FACE_TURN_S
    f = 0.5 - 0.5 * math.cos(math.pi * f)  # ease in and out
    return faces[i] @ exp_so3(f * log_so3(faces[i].T @ faces[i + 1]))


def duration_s(name: str) -> float:
    """How long the motion lasts before the rig rests still (inf for "still")."""
    return {"still": math.inf, "figure8": FIGURE8_S,
            "faces": (len(FACE_R) - 1) * (FACE_HOLD_S + FACE_TURN_S) + FACE_HOLD_S}[name]


class Gesture:
    """One hand motion started at monotonic ``t0_ns``.

    Parameters
    ----------
    name : str
        One of ``GESTURES``.
    t0_ns : int
        When it started (the clock of ``sample``'s ``t_ns``).
    seed : int
        Seeds the sensor noise.
    """

    def __init__(self, name: str, t0_ns: int, seed: int = 0):
        if name not in GESTURES:
            raise ValueError(f"gesture must be one of {', '.join(GESTURES)}, got {name!r}")
        self.name = name
        self.t0_ns = int(t0_ns)
        self._rng = np.random.default_rng([seed, 0x6E57])

    def rotation(self, t_s: float) -> np.ndarray:
        """``R_E_imu`` at ``t_s`` seconds into the motion."""
        t = max(0.0, t_s)
        if self.name == "figure8":
            return _rot_figure8(min(t, FIGURE8_S))
        if self.name == "faces":
            return _rot_faces(t)
        return np.eye(3)

    def sample(self, t_ns: int) -> ImuSample:
        """What the chip senses at ``t_ns`` (levels left at 0: the chip model sets its own)."""
        t = (int(t_ns) - self.t0_ns) * 1e-9
        dt = 0.01
        R = self.rotation(t)
        R_next = self.rotation(t + dt)
        gyro = log_so3(R.T @ R_next) / dt + self._rng.normal(0.0, 0.002, 3)
        grav = R.T @ np.array([0.0, 0.0, G])
        accel = grav + self._rng.normal(0.0, 0.015, 3)
        mag = R.T @ M_EARTH_UT + self._rng.normal(0.0, 0.4, 3)
        return ImuSample(t_ns=int(t_ns), accel=accel, gyro=gyro, mag=mag, quat_wxyz=rotmat_to_quat(R),
                         gravity=grav, lin_accel=accel - grav, temp_c=24.0, calib=CalibLevels())
