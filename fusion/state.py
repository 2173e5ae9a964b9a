"""The error-state EKF's nominal state, its 33-dim error-state layout and the injection/reset steps."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from core.geometry import Pose, exp_so3, log_so3, quat_mul, quat_normalize, quat_to_rotmat, skew

log = logging.getLogger(__name__)

# Error-state layout (Sola 2017, eq. 256): [dp, dv, dtheta, dbg, dba, dK, dG], all in world except
# dtheta (right/local perturbation of R_world_imu, imu frame, rad) and dK and dG, the
# accelerometer's and the gyroscope's sensitivity corrections (row-major 3 x 3, imu frame,
# dimensionless).
P_SL = slice(0, 3)  # position error, world, m
V_SL = slice(3, 6)  # velocity error, world, m/s
TH_SL = slice(6, 9)  # attitude error, imu frame, rad
BG_SL = slice(9, 12)  # gyro bias error, rad/s
BA_SL = slice(12, 15)  # accel bias error, m/s^2
KA_SL = slice(15, 24)  # accel sensitivity error, row-major 3 x 3
KG_SL = slice(24, 33)  # gyro sensitivity error, row-major 3 x 3
DIM = 33


@dataclass(frozen=True)
class NominalState:
    """The nominal (large-signal) state of the IMU in the world.

    Attributes
    ----------
    p_world_imu : numpy.ndarray (3,)
        IMU position in world, m.
    v_world : numpy.ndarray (3,)
        IMU velocity in world, m/s.
    q_world_imu_wxyz : numpy.ndarray (4,)
        IMU orientation, unit quaternion ``q_world_imu``.
    gyro_bias : numpy.ndarray (3,)
        Gyroscope bias, imu frame, rad/s (``gyro_measured = omega + gyro_bias``).
    accel_bias : numpy.ndarray (3,)
        Accelerometer bias, imu frame, m/s^2.
    accel_gain : numpy.ndarray (3, 3)
        Accelerometer sensitivity correction ``K``, imu frame: the specific force is
        ``f = (I + K) (accel_measured - accel_bias)``. A BNO055's scale-factor and cross-axis
        errors (datasheet: of the order of 1 %) turn gravity into a bias that changes with every
        turn, which the bias states alone cannot follow.
    gyro_gain : numpy.ndarray (3, 3)
        Gyroscope sensitivity correction ``G``, imu frame: the angular rate is
        ``omega = (I + G) (gyro_measured - gyro_bias)``. Its 1 % errors tilt the attitude by 1 %
        of every turn, which tilts gravity into the acceleration of an outage (measured on a
        datasheet BNO055's turbid wall run: with the gyroscope's errors removed from the
        simulator, a 3.7 s outage's RMSE went from 0.41 to 0.26 of a held tag pose's).
    """

    p_world_imu: np.ndarray
    v_world: np.ndarray
    q_world_imu_wxyz: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    accel_gain: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    gyro_gain: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    @property
    def R_world_imu(self) -> np.ndarray:
        # Read several times a step (propagation, prediction, updates): computed once per state
        # (kept beside the frozen fields; functools.cached_property would take a lock at every
        # first read), read-only so that no caller can change the state through it.
        R = self.__dict__.get("_R")
        if R is None:
            R = quat_to_rotmat(self.q_world_imu_wxyz)
            R.flags.writeable = False
            self.__dict__["_R"] = R
        return R

    @property
    def T_world_imu(self) -> Pose:
        return Pose(self.R_world_imu, self.p_world_imu.copy())

    def is_finite(self) -> bool:
        # A sum is finite only if every term is (checked for every frame: one reduction, not five).
        return math.isfinite(self.p_world_imu.sum() + self.v_world.sum() + self.q_world_imu_wxyz.sum()
                             + self.gyro_bias.sum() + self.accel_bias.sum() + self.accel_gain.sum()
                             + self.gyro_gain.sum())

    @staticmethod
    def from_pose(T_world_imu: Pose, v_world=None, gyro_bias=None, accel_bias=None,
                  accel_gain=None, gyro_gain=None) -> NominalState:
        z = np.zeros(3)
        return NominalState(
            np.asarray(T_world_imu.t, float).copy(),
            z.copy() if v_world is None else np.asarray(v_world, float).copy(),
            T_world_imu.q_wxyz,
            z.copy() if gyro_bias is None else np.asarray(gyro_bias, float).copy(),
            z.copy() if accel_bias is None else np.asarray(accel_bias, float).copy(),
            np.zeros((3, 3)) if accel_gain is None else np.asarray(accel_gain, float).reshape(3, 3).copy(),
            np.zeros((3, 3)) if gyro_gain is None else np.asarray(gyro_gain, float).reshape(3, 3).copy(),
        )


def inject(x: NominalState, dx: np.ndarray) -> NominalState:
    """Add an error-state correction ``dx`` (DIM,) to the nominal state (Sola 2017, eq. 282)."""
    th = dx[TH_SL]
    theta = math.sqrt(th.dot(th))  # np.linalg.norm's number
    if theta > 1e-6:
        dq = [float(np.cos(0.5 * theta)), *(np.sin(0.5 * theta) / theta * th).tolist()]
    else:
        dq = [1.0, *(0.5 * th).tolist()]
    return NominalState(
        x.p_world_imu + dx[P_SL],
        x.v_world + dx[V_SL],
        # on Python floats: the same products as on numpy scalars, without their overhead
        quat_normalize(quat_mul(x.q_world_imu_wxyz.tolist(), dq)),
        x.gyro_bias + dx[BG_SL],
        x.accel_bias + dx[BA_SL],
        x.accel_gain + dx[KA_SL].reshape(3, 3),
        x.gyro_gain + dx[KG_SL].reshape(3, 3),
    )


def difference(x: NominalState, x0: NominalState) -> np.ndarray:
    """The error state (DIM,) that takes ``x0`` to ``x`` (``inject(x0, difference(x, x0)) == x``)."""
    dx = np.empty(DIM)
    dx[P_SL] = x.p_world_imu - x0.p_world_imu
    dx[V_SL] = x.v_world - x0.v_world
    dx[TH_SL] = log_so3(x0.R_world_imu.T @ x.R_world_imu)
    dx[BG_SL] = x.gyro_bias - x0.gyro_bias
    dx[BA_SL] = x.accel_bias - x0.accel_bias
    dx[KA_SL] = (x.accel_gain - x0.accel_gain).ravel()
    dx[KG_SL] = (x.gyro_gain - x0.gyro_gain).ravel()
    return dx


def reset_covariance(P: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """Covariance after injecting an attitude correction: ``G P G^T`` (Sola 2017, eq. 287).

    ``G`` is identity except ``G_theta = I - [dtheta / 2]x``; a no-op for small corrections.
    """
    if float(np.linalg.norm(dtheta)) < 1e-9:
        return P
    # G differs from the identity in its attitude block only: G P G^T changes the attitude rows and
    # columns alone (the numbers of the full product: the identity rows add exact zeros).
    G_th = np.eye(3) - skew(0.5 * np.asarray(dtheta))
    GP = P.copy()
    GP[TH_SL] = G_th @ P[TH_SL]
    out = GP.copy()
    out[:, TH_SL] = GP[:, TH_SL] @ G_th.T
    return out


__all__ = ["P_SL", "V_SL", "TH_SL", "BG_SL", "BA_SL", "KA_SL", "KG_SL", "DIM", "NominalState", "inject",
           "difference", "reset_covariance", "exp_so3"]


def estimate_document(est) -> dict:
    """The keys every estimator's ``to_dict`` shares (``/api/v1/pose``, SI units, 1-sigma figures):
    time, state, seconds since the last tag, reset count, ``T_world_cam``, ``T_world_imu``,
    velocity and the position / attitude / velocity sigmas; each estimator adds its own."""

    def f(v):
        return [float(a) for a in v]

    since = est.seconds_since_tag
    return {
        "t_ns": int(est.t_ns),
        "state": est.state,
        "seconds_since_tag": None if since is None else round(float(since), 3),
        "reset_count": int(est.reset_count),
        "T_world_cam": est.T_world_cam.to_dict(),
        "T_world_imu": est.T_world_imu.to_dict(),
        "velocity_world_mps": f(est.v_world),
        "sigma": {"position_m": f(est.sigma_position_m), "attitude_rad": f(est.sigma_attitude_rad),
                  "velocity_mps": f(est.sigma_velocity_mps)},
    }
