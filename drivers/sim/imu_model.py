"""A BNO055-like IMU riding on a simulated camera: samples that agree exactly with the trajectory.

The IMU body is rigidly mounted: ``T_world_imu = T_world_cam @ T_imu_cam^-1``. Its
specific force includes the lever-arm terms, its rates are the camera's rotated into
the imu frame, and the rest of a BNO055 sample (magnetometer, fused quaternion in the
chip's own earth frame E, gravity, linear acceleration, temperature, calibration
levels) is derived from the same truth, with noise, biases and the chip's output
resolution.

``ImuModel.sample(t_ns)`` is a pure function of ``(seed, t_ns)``: white noise is keyed
by the sample slot ``(t_ns - t0_ns) // period``, and the bias random walk is a seeded
piecewise-linear path on a 1 s grid, so any caller (the rig, the BNO055 emulator) gets
the same numbers in any order.

References
----------
Specific force of a point on a rigid body: ``a_P = a_O + R (alpha x r + omega x (omega x r))``,
``f = R_world_imu^T (a_P - g)``; e.g. Groves 2013, "Principles of GNSS, inertial and
multisensor integrated navigation systems", eq. 2.124 and 4.17.
Bosch BNO055 datasheet (BST-BNO055-DS000), sec. 1.2 (noise), 3.6.4 (output units), 3.10 (calibration).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import numpy as np

from calibration_store.schema import Extrinsics
from core.geometry import exp_so3, rotmat_to_quat, rpy_to_rotmat
from core.samples import CalibLevels, ImuSample
from core.units import GRAVITY_M_S2
from drivers.sim.trajectory import Trajectory

log = logging.getLogger(__name__)

G = GRAVITY_M_S2  # m/s^2, gravity magnitude of the simulated world (world z up), the filter's too
G_WORLD = np.array([0.0, 0.0, -G])
_WALK_STEP_S = 1.0  # grid of the bias random walk
_WALK_BLOCK = 1024  # grid points per seeded block


@dataclass(frozen=True)
class ImuNoiseParams:
    """Noise, bias and output-resolution parameters of the simulated BNO055.

    Attributes
    ----------
    accel_noise_density : float
        m/s^2/sqrt(Hz); datasheet 150 ug/sqrt(Hz). Per-sample sigma = density * sqrt(rate).
    gyro_noise_density : float
        rad/s/sqrt(Hz); datasheet 0.014 deg/s/sqrt(Hz).
    accel_bias_sigma : float
        m/s^2, 1-sigma of each axis's constant bias (left after the chip's calibration).
    gyro_bias_sigma : float
        rad/s, 1-sigma of each axis's constant bias.
    accel_bias_walk : float
        m/s^2/sqrt(s), bias random walk.
    gyro_bias_walk : float
        rad/s/sqrt(s), bias random walk.
    mag_noise_sigma : float
        uT per sample and axis.
    quat_noise_sigma : float
        rad per axis, jitter of the fused orientation.
    heading_error0_deg : float
        Initial heading error of the fused orientation (decays while the mag calibrates), deg.
    heading_tau_s : float
        Its decay time constant, s.
    quantize : bool
        Round outputs to the chip's LSBs (accel 0.01 m/s^2, gyro 1/16 deg/s, mag 1/16 uT,
        quaternion 2^-14, temperature 1 deg C).
    accel_scale_sigma, gyro_scale_sigma : float
        1-sigma of each axis's scale-factor error (fraction): the reading is ``(I + M) truth``.
    cross_axis_sigma : float
        1-sigma of each off-diagonal term of ``M`` (cross-axis sensitivity and the triads'
        misalignment with the imu frame), accel and gyro alike.

    The defaults are the errors the EKF models (white noise, constant bias, bias random walk);
    ``datasheet()`` adds what a real BNO055 also has and the EKF does not model.
    """

    accel_noise_density: float = 150e-6 * GRAVITY_M_S2
    gyro_noise_density: float = float(np.deg2rad(0.014))
    accel_bias_sigma: float = 0.04
    gyro_bias_sigma: float = float(np.deg2rad(0.1))
    accel_bias_walk: float = 2e-4
    gyro_bias_walk: float = 2e-5
    mag_noise_sigma: float = 0.4
    quat_noise_sigma: float = 0.002
    heading_error0_deg: float = 8.0
    heading_tau_s: float = 2.0
    quantize: bool = True
    accel_scale_sigma: float = 0.0
    gyro_scale_sigma: float = 0.0
    cross_axis_sigma: float = 0.0

    @staticmethod
    def zero() -> ImuNoiseParams:
        """No noise, no biases, no quantization: the exact kinematics (for tests)."""
        return ImuNoiseParams(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, False)

    @staticmethod
    def datasheet() -> ImuNoiseParams:
        """A BNO055 as its datasheet (BST-BNO055-DS000 sec. 1.2) allows, not as the EKF models it:
        noise densities 1.5x typical (units vary), biases left by an incomplete calibration
        (0.08 m/s^2 is the datasheet's +-80 mg zero-g offset over two; 0.3 deg/s of +-1 deg/s),
        bias drift 5x the EKF's random walk (the +-1 mg/K and +-0.015 deg/s/K temperature drifts
        over a warming housing), 1 % scale-factor errors and 1 % cross-axis terms (the
        datasheet's sensitivity tolerance and cross-axis sensitivity are of that order)."""
        return ImuNoiseParams(
            accel_noise_density=1.5 * 150e-6 * 9.80665, gyro_noise_density=float(np.deg2rad(1.5 * 0.014)),
            accel_bias_sigma=0.08, gyro_bias_sigma=float(np.deg2rad(0.3)), accel_bias_walk=1e-3,
            gyro_bias_walk=1e-4, accel_scale_sigma=0.01, gyro_scale_sigma=0.01, cross_axis_sigma=0.01)


@dataclass(frozen=True)
class ImuTruth:
    """Exact kinematics of the IMU body at one time.

    Attributes
    ----------
    R_world_imu : numpy.ndarray (3, 3)
    p_world_imu, v_world_imu, a_world_imu : numpy.ndarray (3,)
        m, m/s, m/s^2 (acceleration without gravity).
    omega_imu : numpy.ndarray (3,)
        rad/s, imu frame.
    specific_force_imu : numpy.ndarray (3,)
        ``R_world_imu^T (a_world_imu - g_world)``, m/s^2.
    """

    R_world_imu: np.ndarray
    p_world_imu: np.ndarray
    v_world_imu: np.ndarray
    a_world_imu: np.ndarray
    omega_imu: np.ndarray
    specific_force_imu: np.ndarray


@dataclass(frozen=True)
class CalibSchedule:
    """Times (s from the start) at which each CALIB_STAT field reaches 1, 2 and 3."""

    gyro: tuple[float, float, float] = (0.4, 0.8, 1.2)
    accel: tuple[float, float, float] = (1.0, 2.0, 3.0)
    mag: tuple[float, float, float] = (1.5, 2.5, 3.5)
    sys: tuple[float, float, float] = (2.0, 3.0, 4.0)

    def levels(self, t: float) -> CalibLevels:
        def lv(ts):
            return int(sum(t >= x for x in ts))

        return CalibLevels(lv(self.sys), lv(self.gyro), lv(self.accel), lv(self.mag))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross costs ~10x more on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _quantize(v: np.ndarray, lsb: float) -> np.ndarray:
    return np.round(np.asarray(v) / lsb) * lsb


class ImuModel:
    """Simulated BNO055 on a camera trajectory.

    Parameters
    ----------
    trajectory : Trajectory
        The camera's exact motion; its time 0 is ``t0_ns``.
    extrinsics : Extrinsics
        ``T_imu_cam`` of the mount (its ``time_offset_s`` concerns the camera, not this model).
    seed : int
    rate_hz : float
        Output data rate, Hz (slots for the white noise).
    t0_ns : int
        Monotonic time of trajectory time 0, ns.
    noise : ImuNoiseParams
    earth_yaw_offset_deg : float
        The chip's earth frame E is world turned by this yaw: ``R_world_E = Rz(offset)``.
    mag_field_E_uT : numpy.ndarray (3,)
        Earth field in E (x east, y magnetic north, z up), uT.
    calib : CalibSchedule
    """

    def __init__(
        self,
        trajectory: Trajectory,
        extrinsics: Extrinsics | None = None,
        *,
        seed: int = 0,
        rate_hz: float = 100.0,
        t0_ns: int = 1_000_000_000,
        noise: ImuNoiseParams | None = None,
        earth_yaw_offset_deg: float = 37.0,
        mag_field_E_uT: np.ndarray | None = None,
        calib: CalibSchedule | None = None,
    ):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.trajectory = trajectory
        self.extrinsics = extrinsics or Extrinsics()
        self.seed = int(seed)
        self.rate_hz = float(rate_hz)
        self.period_ns = int(round(1e9 / rate_hz))
        self.t0_ns = int(t0_ns)
        self.noise = noise or ImuNoiseParams()
        self.R_world_E = rpy_to_rotmat(0.0, 0.0, np.deg2rad(earth_yaw_offset_deg))
        self.mag_field_E_uT = (np.array([0.0, 20.0, -44.0]) if mag_field_E_uT is None
                               else np.asarray(mag_field_E_uT, float))
        self.calib = calib or CalibSchedule()
        T_imu_cam = self.extrinsics.T_imu_cam
        self.R_imu_cam = T_imu_cam.R
        self.p_cam_imu = T_imu_cam.inverse().t  # IMU origin in the camera frame, m
        rng = np.random.default_rng([self.seed, 0x1B05])
        n = self.noise
        self.accel_bias0 = rng.normal(0.0, n.accel_bias_sigma, 3) if n.accel_bias_sigma > 0 else np.zeros(3)
        self.gyro_bias0 = rng.normal(0.0, n.gyro_bias_sigma, 3) if n.gyro_bias_sigma > 0 else np.zeros(3)
        self.heading_error0 = np.deg2rad(n.heading_error0_deg) * rng.choice([-1.0, 1.0])
        # Scale and cross-axis errors (drawn after the others, so a seed's biases stay the same).
        self.M_accel = self._sensitivity(rng, n.accel_scale_sigma, n.cross_axis_sigma)
        self.M_gyro = self._sensitivity(rng, n.gyro_scale_sigma, n.cross_axis_sigma)
        self.temp0_c = 22.0 + rng.uniform(0.0, 3.0)
        self._walk_blocks: list[np.ndarray] = []  # each (_WALK_BLOCK + 1, 6): accel xyz, gyro xyz
        self._walk_lock = threading.Lock()
        log.debug("ImuModel seed=%d accel bias %s m/s^2, gyro bias %s rad/s", self.seed,
                  np.round(self.accel_bias0, 4), np.round(self.gyro_bias0, 5))

    @staticmethod
    def _sensitivity(rng: np.random.Generator, scale_sigma: float, cross_sigma: float) -> np.ndarray | None:
        """``I + M`` of one triad, or None when it is exact."""
        if scale_sigma <= 0 and cross_sigma <= 0:
            return None
        M = rng.normal(0.0, cross_sigma, (3, 3)) if cross_sigma > 0 else np.zeros((3, 3))
        M[np.diag_indices(3)] = rng.normal(0.0, scale_sigma, 3) if scale_sigma > 0 else 0.0
        return np.eye(3) + M

    # -- truth ---------------------------------------------------------------------------------

    def truth(self, t: float) -> ImuTruth:
        """Exact kinematics at trajectory time ``t`` (s)."""
        st = self.trajectory.state(t)
        R_wc = st.R_world_cam
        p = self.p_cam_imu
        w, al = st.omega_cam, st.alpha_cam
        R_world_imu = R_wc @ self.R_imu_cam.T
        p_world_imu = st.p_world_cam + R_wc @ p
        v_world_imu = st.v_world + R_wc @ _cross(w, p)
        a_world_imu = st.a_world + R_wc @ (_cross(al, p) + _cross(w, _cross(w, p)))
        return ImuTruth(
            R_world_imu=R_world_imu,
            p_world_imu=p_world_imu,
            v_world_imu=v_world_imu,
            a_world_imu=a_world_imu,
            omega_imu=self.R_imu_cam @ w,
            specific_force_imu=R_world_imu.T @ (a_world_imu - G_WORLD),
        )

    # -- biases --------------------------------------------------------------------------------

    def _walk_block(self, b: int) -> np.ndarray:
        with self._walk_lock:
            while len(self._walk_blocks) <= b:
                k = len(self._walk_blocks)
                start = self._walk_blocks[-1][-1] if self._walk_blocks else np.zeros(6)
                rng = np.random.default_rng([self.seed, 0xB1A5, k])
                sig = np.array([self.noise.accel_bias_walk] * 3 + [self.noise.gyro_bias_walk] * 3)
                steps = rng.standard_normal((_WALK_BLOCK, 6)) * sig * np.sqrt(_WALK_STEP_S)
                self._walk_blocks.append(np.vstack([start, start + np.cumsum(steps, axis=0)]))
            return self._walk_blocks[b]

    def biases(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(accel bias m/s^2, gyro bias rad/s) at trajectory time ``t``: constant + random walk."""
        x = max(0.0, t) / _WALK_STEP_S
        i = int(np.floor(x))
        b, j = divmod(i, _WALK_BLOCK)
        blk = self._walk_block(b)
        f = x - i
        walk = (1.0 - f) * blk[j] + f * blk[j + 1]
        return self.accel_bias0 + walk[:3], self.gyro_bias0 + walk[3:]

    # -- samples -------------------------------------------------------------------------------

    def R_E_imu_fused(self, t: float, R_world_imu: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """The chip's fused orientation: truth in E, a decaying heading error and jitter."""
        R_E_imu = self.R_world_E.T @ R_world_imu
        n = self.noise
        if n.heading_error0_deg > 0:
            err = self.heading_error0 * np.exp(-max(t, 0.0) / n.heading_tau_s)
            R_E_imu = rpy_to_rotmat(0.0, 0.0, err) @ R_E_imu
        if rng is not None and n.quat_noise_sigma > 0:
            R_E_imu = R_E_imu @ exp_so3(rng.standard_normal(3) * n.quat_noise_sigma)
        return R_E_imu

    def sample(self, t_ns: int) -> ImuSample:
        """The BNO055 sample at monotonic time ``t_ns`` (deterministic for the seed)."""
        t_ns = int(t_ns)
        t = (t_ns - self.t0_ns) * 1e-9
        slot = (t_ns - self.t0_ns) // self.period_ns
        rng = np.random.default_rng([self.seed, 0x5A3, int(slot) % (1 << 62)])
        n = self.noise
        tr = self.truth(t)
        ba, bg = self.biases(t)
        sq = np.sqrt(self.rate_hz)
        e = rng.standard_normal((3, 3))  # accel, gyro, mag white noise
        f_true, w_true = tr.specific_force_imu, tr.omega_imu
        if self.M_accel is not None:
            f_true = self.M_accel @ f_true
        if self.M_gyro is not None:
            w_true = self.M_gyro @ w_true
        accel = f_true + ba + e[0] * n.accel_noise_density * sq
        gyro = w_true + bg + e[1] * n.gyro_noise_density * sq
        m_world = self.R_world_E @ self.mag_field_E_uT
        mag = tr.R_world_imu.T @ m_world + e[2] * n.mag_noise_sigma
        R_E_imu = self.R_E_imu_fused(t, tr.R_world_imu, rng)
        q = rotmat_to_quat(R_E_imu)
        temp = self.temp0_c + 2.0 * (1.0 - np.exp(-max(t, 0.0) / 600.0))
        if n.quantize:
            accel = _quantize(accel, 0.01)
            gyro = _quantize(gyro, np.deg2rad(1.0 / 16.0))
            mag = _quantize(mag, 1.0 / 16.0)
            q = _quantize(q, 2.0**-14)
            temp = float(round(temp))
        gravity = R_E_imu.T @ np.array([0.0, 0.0, G])
        if n.quantize:
            gravity = _quantize(gravity, 0.01)
        lin = accel - gravity
        if n.quantize:
            lin = _quantize(lin, 0.01)
        return ImuSample(
            t_ns=t_ns, accel=accel, gyro=gyro, mag=mag, quat_wxyz=q, gravity=gravity,
            lin_accel=lin, temp_c=float(temp), calib=self.calib.levels(t),
        )


__all__ = ["ImuModel", "ImuNoiseParams", "ImuTruth", "CalibSchedule", "G", "G_WORLD"]
