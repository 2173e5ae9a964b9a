"""IMU propagation of the error-state EKF: nominal kinematics and the error-state covariance.

This runs at 100 Hz and again for every sample re-propagated after a late frame (about four
per frame), so it is written for speed: the 3-vector and quaternion arithmetic on Python
floats (a numpy call on a 3-vector costs more than the arithmetic), the Jacobian filled into
a copied template, the noise added to the diagonal in one step. The maths is the same as the
plain formulation (Sola 2017), and ``tests/fusion/test_ekf_core.py`` checks the Jacobian
against finite differences.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache

import numpy as np

from core.geometry import exp_so3_rows, quat_to_rotmat_rows, skew
from fusion.noise import ImuNoise
from fusion.state import BA_SL, BG_SL, DIM, KA_SL, KG_SL, TH_SL, V_SL, NominalState

log = logging.getLogger(__name__)

_I3 = np.eye(3)
_F_TEMPLATE = np.eye(DIM)


def propagate(
    x: NominalState,
    P: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    dt: float,
    noise: ImuNoise,
) -> tuple[NominalState, np.ndarray]:
    """Advance state and covariance by ``dt`` with constant IMU readings.

    Parameters
    ----------
    x : NominalState
    P : numpy.ndarray (DIM, DIM)
    accel : numpy.ndarray (3,)
        Specific force over the interval, imu frame, m/s^2 (+g on the up axis at rest).
    gyro : numpy.ndarray (3,)
        Angular rate over the interval, imu frame, rad/s.
    dt : float
        Interval, s (> 0).
    noise : ImuNoise

    Returns
    -------
    (NominalState, numpy.ndarray (DIM, DIM))

    References
    ----------
    Sola, "Quaternion kinematics for the error-state Kalman filter" (2017): nominal state
    eq. 260, error-state Jacobian eq. 269-270 (right/local attitude error), noise
    impulses eq. 271 (``V_i = sigma_a^2 dt I`` from the densities).
    """
    x_new, kin = nominal_step(x, accel, gyro, dt, noise.gravity)
    return x_new, covariance_step(x, P, kin, dt, noise)


def nominal_step(x: NominalState, accel: np.ndarray, gyro: np.ndarray, dt: float,
                 gravity: float) -> tuple[NominalState, tuple]:
    """The nominal half of ``propagate``: the new state and the step's kinematics, which
    ``covariance_step`` takes to propagate the covariance later (``fusion.filter_history``
    propagates it only when it is read)."""
    x_new, *kin = _kinematics(x, accel, gyro, dt, gravity)
    return x_new, tuple(kin)


def covariance_step(x: NominalState, P: np.ndarray, kin: tuple, dt: float, noise: ImuNoise) -> np.ndarray:
    """The covariance half of ``propagate``: ``F P F^T + Q dt`` for the step from ``x`` whose
    kinematics ``nominal_step`` returned (the same numbers as ``propagate``'s, bit for bit)."""
    R_f, E_f, R_mid_f, a_f, w_f, u_f, f_world, s_f = kin
    R, E_half, R_mid = (np.array(m).reshape(3, 3) for m in (R_f, E_f, R_mid_f))
    a_imu, u = np.array(a_f), np.array(u_f)
    h = 0.5 * dt
    c = h * dt  # 0.5 dt^2 (and -0.5 dt^2 is exactly -c)
    IG = _I3 + x.gyro_gain  # w = (I + G) (gyro - bg): d w / d bg = -(I + G)
    s_g = np.array(s_f)  # d w / d vec(G) = kron(I, s_g^T): A @ that is (A[:, :, None] * s_g).reshape(3, 9)
    RA = R_mid @ skew(a_imu)
    RA_th = R @ skew(E_half @ a_imu)  # d(R_mid a)/d(dtheta) = -R_mid [a]x E_half^T = -R [E_half a]x
    RG = R_mid @ (_I3 + x.accel_gain)  # a = (I + K) (accel - b): d a / d b = -(I + K)
    RU = (R_mid[:, :, None] * u).reshape(3, 9)  # d(R_mid a) / d vec(K), K row-major (np.kron, 10x faster)
    # Rows p and v against the columns theta, bg, ba, K, G in one product each (the same numbers as
    # block by block): p: -c RA_th, 0, -c RG, c RU, 0; v: -dt RA_th, c RA IG, -dt RG, dt RU, -c RA S
    # with S = d w / d vec(G).
    M = np.concatenate((RA_th, RA @ IG, RG, RU, (RA[:, :, None] * s_g).reshape(3, 9)), axis=1)
    F = _F_TEMPLATE.copy()
    F[0:6, 6:DIM] = (M[None] * _row_coefficients(dt, c)).reshape(6, DIM - 6)
    F[0:3, 9:12] = 0.0  # position does not see the gyro bias within a step
    F[0:3, KG_SL] = 0.0  # nor the gyro's gain
    F[0, 3] = F[1, 4] = F[2, 5] = dt
    F[TH_SL, TH_SL] = (E_half @ E_half).T  # exp(w dt)^T
    wx, wy, wz = w_f
    # -(right Jacobian, first order) dt = ([w]x dt/2 - I) dt, element by element
    J = np.array(((-dt, (-wz * h) * dt, (wy * h) * dt),
                  ((wz * h) * dt, -dt, (-wx * h) * dt),
                  ((-wy * h) * dt, (wx * h) * dt, -dt)))
    F[TH_SL, BG_SL] = J @ IG
    F[TH_SL, KG_SL] = (J[:, :, None] * -s_g).reshape(3, 9)  # -J S
    P_new = F @ P @ F.T
    P_new = (P_new + P_new.T) * 0.5
    diag = P_new.ravel()[::DIM + 1]
    diag += _noise_diagonal(noise) * dt
    # Scale-factor and cross-axis errors: noise in proportion to the rate and to the acceleration
    # the IMU measures beyond gravity (an error the bias states cannot follow through a turn).
    w2 = wx * wx + wy * wy + wz * wz
    if noise.gyro_scale_noise > 0:
        diag[TH_SL] += (noise.gyro_scale_noise**2 * w2) * dt
    if noise.accel_scale_noise > 0:
        ax_, ay_, az_ = f_world
        az_ -= noise.gravity
        diag[V_SL] += (noise.accel_scale_noise**2 * (ax_ * ax_ + ay_ * ay_ + az_ * az_)) * dt
    if noise.accel_turn_walk > 0:
        # The same errors on gravity are a bias while the IMU holds its attitude, and a bias that
        # moves as it turns (M R^T g): a walk of accel_turn_walk * g per sqrt(radian) turned.
        diag[BA_SL] += (noise.accel_turn_walk * noise.gravity) ** 2 * math.sqrt(w2) * dt
    return P_new


def readings_at(prev, nxt, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Accelerometer and gyroscope readings at ``t_ns`` between two samples (objects with
    ``t_ns``, ``accel``, ``gyro``), linearly interpolated; ``nxt`` None holds ``prev``'s."""
    if nxt is None:
        return prev.accel, prev.gyro
    f = (t_ns - prev.t_ns) / (nxt.t_ns - prev.t_ns)
    return (1 - f) * prev.accel + f * nxt.accel, (1 - f) * prev.gyro + f * nxt.gyro


def propagate_nominal(x: NominalState, accel: np.ndarray, gyro: np.ndarray, dt: float,
                      gravity: float) -> NominalState:
    """The nominal state of ``propagate`` alone, for a dead reckoner that needs no covariance."""
    return _kinematics(x, accel, gyro, dt, gravity)[0]


def _kinematics(x: NominalState, accel, gyro, dt: float, gravity: float):
    """Nominal step (Sola 2017, eq. 260) -> (x_new, R, E_half, R_mid, a_imu, w_imu, u, f_world, s_g):
    the state, and the intermediates the Jacobian reuses as tuples of floats (matrices row-major;
    ``u`` and ``s_g``: the accelerometer's and the gyroscope's readings less their biases, before
    the gains; ``f_world``: ``R_mid a_imu``). All on Python
    floats: numpy's overhead on 3-vectors costs more than the arithmetic, and a step's
    covariance, which needs arrays, is computed for a fraction of the steps."""
    mx, my, mz = np.asarray(accel, float).tolist()
    bx, by, bz = x.accel_bias.tolist()
    ux, uy, uz = mx - bx, my - by, mz - bz
    k00, k01, k02, k10, k11, k12, k20, k21, k22 = x.accel_gain.ravel().tolist()
    a0 = ux + (k00 * ux + k01 * uy + k02 * uz)
    a1 = uy + (k10 * ux + k11 * uy + k12 * uz)
    a2 = uz + (k20 * ux + k21 * uy + k22 * uz)
    gx, gy, gz = np.asarray(gyro, float).tolist()
    cx, cy, cz = x.gyro_bias.tolist()
    sx, sy, sz = gx - cx, gy - cy, gz - cz
    g00, g01, g02, g10, g11, g12, g20, g21, g22 = x.gyro_gain.ravel().tolist()
    wx = sx + (g00 * sx + g01 * sy + g02 * sz)
    wy = sy + (g10 * sx + g11 * sy + g12 * sz)
    wz = sz + (g20 * sx + g21 * sy + g22 * sz)
    R = quat_to_rotmat_rows(x.q_world_imu_wxyz)  # R_world_imu's numbers, without the array
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    # Rotate the specific force with the mid-interval attitude: with R at the start, a 0.1 rad/s
    # turn tilts gravity by w dt / 2 and biases the acceleration by ~5 mm/s^2 at 100 Hz.
    h = 0.5 * dt
    E = exp_so3_rows(h * wx, h * wy, h * wz)
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = E
    m00 = r00 * e00 + r01 * e10 + r02 * e20
    m01 = r00 * e01 + r01 * e11 + r02 * e21
    m02 = r00 * e02 + r01 * e12 + r02 * e22
    m10 = r10 * e00 + r11 * e10 + r12 * e20
    m11 = r10 * e01 + r11 * e11 + r12 * e21
    m12 = r10 * e02 + r11 * e12 + r12 * e22
    m20 = r20 * e00 + r21 * e10 + r22 * e20
    m21 = r20 * e01 + r21 * e11 + r22 * e21
    m22 = r20 * e02 + r21 * e12 + r22 * e22
    ax = m00 * a0 + m01 * a1 + m02 * a2
    ay = m10 * a0 + m11 * a1 + m12 * a2
    az = m20 * a0 + m21 * a1 + m22 * a2
    f_world = (ax, ay, az)
    az -= gravity
    c = 0.5 * dt * dt
    px, py, pz = x.p_world_imu.tolist()
    vx, vy, vz = x.v_world.tolist()
    p = np.array([px + vx * dt + c * ax, py + vy * dt + c * ay, pz + vz * dt + c * az])
    v = np.array([vx + ax * dt, vy + ay * dt, vz + az * dt])
    R_mid = (m00, m01, m02, m10, m11, m12, m20, m21, m22)
    a_imu, w_imu, u, s_g = (a0, a1, a2), (wx, wy, wz), (ux, uy, uz), (sx, sy, sz)

    # q * exp(w dt): the half-angle quaternion of the whole step, normalised, w >= 0.
    rx, ry, rz = wx * dt, wy * dt, wz * dt
    th = math.sqrt(rx * rx + ry * ry + rz * rz)
    if not math.isfinite(th):
        dw = s = math.nan  # a broken state stays NaN (the filter reinitialises on it), as in numpy
    elif th < 1e-12:
        dw, s = 1.0, 0.5
    else:
        dw, s = math.cos(0.5 * th), math.sin(0.5 * th) / th
    dx, dy, dz = s * rx, s * ry, s * rz
    qw, qx, qy, qz = x.q_world_imu_wxyz.tolist()
    nw = qw * dw - qx * dx - qy * dy - qz * dz
    nx = qw * dx + qx * dw + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * dw + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * dw
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    n = -n if nw < 0 else n
    n = n if n != 0.0 else math.nan
    q = np.array([nw / n, nx / n, ny / n, nz / n])
    x_new = NominalState(p, v, q, x.gyro_bias, x.accel_bias, x.accel_gain, x.gyro_gain)
    return x_new, R, E, R_mid, a_imu, w_imu, u, f_world, s_g


@lru_cache(maxsize=64)  # most steps have the same dt (read-only arrays: shared between calls)
def _row_coefficients(dt: float, c: float) -> np.ndarray:
    """(2, 1, 27): the factors of ``covariance_step``'s p and v rows (bg's and G's p factors are set
    to zero apart: 0 * x would be -0.0 for a negative x)."""
    k = np.empty((2, 1, DIM - 6))
    k[0, 0] = [-c] * 3 + [0.0] * 3 + [-c] * 3 + [c] * 9 + [0.0] * 9
    k[1, 0] = [-dt] * 3 + [c] * 3 + [-dt] * 3 + [dt] * 9 + [-c] * 9
    k.flags.writeable = False
    return k


def _noise_diagonal(noise: ImuNoise) -> np.ndarray:
    """Diagonal (DIM,) of the continuous-time process noise: white noise on v and theta, random walks
    on the biases and the sensors' gains (the same for every step, so kept on the noise object)."""
    d = noise.__dict__.get("_diag")
    if d is None:
        d = np.zeros(DIM)
        d[V_SL] = noise.accel_noise_density**2
        d[TH_SL] = noise.gyro_noise_density**2
        d[BG_SL] = noise.gyro_bias_random_walk**2
        d[BA_SL] = noise.accel_bias_random_walk**2
        d[KA_SL] = noise.accel_gain_random_walk**2 if noise.accel_gain_prior > 0 else 0.0
        d[KG_SL] = noise.gyro_gain_random_walk**2 if noise.gyro_gain_prior > 0 else 0.0
        object.__setattr__(noise, "_diag", d)  # ImuNoise is frozen; this is a cache, not a field
    return d
