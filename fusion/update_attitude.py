"""Optional attitude measurement from the BNO055's own fused orientation ``q_E_imu``.

The chip's roll and pitch (gravity direction) are good; its yaw is referenced to magnetic
north (frame E, not world) and is unreliable near steel. Two modes:

- ``roll_pitch``: the gravity direction ``R_E_imu^T e_z`` measures ``R_world_imu^T e_z``;
  yaw is ignored.
- ``full``: the whole rotation, through a yaw offset ``R_world_E = Rz(psi)`` that
  ``YawOffsetEstimator`` learns while tags are in view (circular low-pass of the yaw of
  ``R_world_imu R_E_imu^T``); no full update until it has converged.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from core.geometry import log_so3, quat_to_rotmat, skew
from fusion.ekf import chi2_gate, ekf_update
from fusion.state import DIM, TH_SL, NominalState, inject, reset_covariance
from fusion.update_tags import TagUpdate

log = logging.getLogger(__name__)

_EZ = np.array([0.0, 0.0, 1.0])


def _rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class YawOffsetEstimator:
    """Running circular mean of ``yaw(R_world_imu R_E_imu^T)`` with time constant ``tau_s``."""

    def __init__(self, tau_s: float = 5.0, min_samples: int = 50):
        self.tau_s = tau_s
        self.min_samples = min_samples
        self._c = 0.0
        self._s = 0.0
        self.n = 0
        self._t_ns: int | None = None

    def add(self, t_ns: int, R_world_imu: np.ndarray, q_E_imu_wxyz: np.ndarray) -> None:
        R_world_E = R_world_imu @ quat_to_rotmat(q_E_imu_wxyz).T
        psi = math.atan2(R_world_E[1, 0], R_world_E[0, 0])
        dt = 0.01 if self._t_ns is None else max((t_ns - self._t_ns) * 1e-9, 0.0)
        a = min(1.0, dt / self.tau_s) if self.n >= self.min_samples else 1.0 / (self.n + 1)
        self._c += a * (math.cos(psi) - self._c)
        self._s += a * (math.sin(psi) - self._s)
        self.n += 1
        self._t_ns = t_ns

    @property
    def ready(self) -> bool:
        return self.n >= self.min_samples and math.hypot(self._c, self._s) > 0.9

    @property
    def yaw_offset_rad(self) -> float:
        return math.atan2(self._s, self._c)


def attitude_update(
    x: NominalState,
    P: np.ndarray,
    q_E_imu_wxyz: np.ndarray,
    mode: str,
    sigma_rad: float,
    yaw_offset_rad: float | None = None,
    gate_probability: float = 0.9999,
) -> TagUpdate:
    """Update with the chip's orientation.

    Parameters
    ----------
    mode : "roll_pitch" or "full"
    sigma_rad : float
        1-sigma of the chip's attitude per axis, rad (inflate it: its errors are correlated in time).
    yaw_offset_rad : float or None
        ``psi`` of ``R_world_E = Rz(psi)``; required for "full".
    """
    R_wi = x.R_world_imu
    R_Ei = quat_to_rotmat(q_E_imu_wxyz)
    H = np.zeros((3, DIM))
    if mode == "roll_pitch":
        g_pred = R_wi.T @ _EZ
        r = R_Ei.T @ _EZ - g_pred
        H[:, TH_SL] = skew(g_pred)
        # Angle noise sigma maps to sigma on the unit vector's two tangent components; the radial
        # component is ~0 and kept well conditioned by the same sigma.
        dof = 2
    elif mode == "full":
        if yaw_offset_rad is None:
            return TagUpdate(False, "no_yaw_offset", x, P)
        R_meas = _rz(yaw_offset_rad) @ R_Ei
        r = log_so3(R_wi.T @ R_meas)
        H[:, TH_SL] = np.eye(3)
        dof = 3
    else:
        raise ValueError(f"attitude mode must be 'roll_pitch' or 'full', got {mode!r}")
    gate = chi2_gate(dof, gate_probability)
    try:
        res = ekf_update(np.zeros(DIM), P, H, r, np.eye(3) * sigma_rad**2)
    except np.linalg.LinAlgError:
        return TagUpdate(False, "numerical", x, P)
    if res.nis > gate:
        return TagUpdate(False, "gate", x, P, mahalanobis=res.mahalanobis, gate=float(np.sqrt(gate)), y=r)
    return TagUpdate(True, "ok", inject(x, res.x), reset_covariance(res.P, res.x[TH_SL]),
                     mahalanobis=res.mahalanobis, gate=float(np.sqrt(gate)), y=r, iterations=1)
