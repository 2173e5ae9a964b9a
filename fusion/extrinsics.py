"""Camera-IMU extrinsics from motion: the rotation of ``T_imu_cam`` and the camera-IMU time offset.

Both come from angular velocity, which a rigid mount shares: the gyro measures
``omega_imu = R_imu_cam omega_cam + bias``, and the camera's rate is seen through its
tag-based orientations. Each camera rate is the rotation between frames ``k - h`` and
``k + h`` divided by the interval; the gyro is averaged over the very same interval
(through its running integral), so both are filtered alike.

1. Time offset (``t_imu = t_cam + offset``): the lag that maximises the correlation of the
   two angular-speed norms (rotation-invariant), then refined to the lag that minimises the
   residual of the rotation fit (step 2) with a parabola; its uncertainty from that
   parabola's curvature and the residual (Gauss-Newton).
2. Rotation: the least-squares rotation between the paired rate vectors (Wahba's problem,
   ``scipy.spatial.transform.Rotation.align_vectors``, as Kalibr's orientation prior), with the
   gyro bias estimated alongside; uncertainty from the Gauss-Newton covariance of
   ``[rotation, bias]`` scaled by the residual.

References
----------
Furgale, Rehder, Siegwart, "Unified temporal and spatial calibration for multi-sensor
systems", IROS 2013 (Kalibr); Wahba 1965; Markley & Mortari 2000.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from calibration_store.schema import Extrinsics
from core.geometry import Pose, log_so3, skew

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExtrinsicsEstimate:
    """Result of ``estimate_extrinsics``.

    Attributes
    ----------
    R_imu_cam : numpy.ndarray (3, 3)
    rotation_sigma_rad : numpy.ndarray (3,)
        1-sigma of the rotation error (rotation vector, imu frame), rad.
    time_offset_s : float
        ``t_imu = t_cam + offset``, s.
    time_offset_sigma_s : float
    gyro_bias : numpy.ndarray (3,)
        Gyro bias seen over the run, rad/s.
    n_pairs : int
        Rate pairs used.
    residual_rms_radps : float
        RMS of ``omega_imu - bias - R omega_cam``, rad/s.
    correlation : float
        Peak correlation of the angular-speed norms (near 1: clean).
    excitation_radps : numpy.ndarray (3,)
        Singular values of the camera rates / sqrt(n): rotation about all three axes is
        needed for a well-determined rotation.
    """

    R_imu_cam: np.ndarray
    rotation_sigma_rad: np.ndarray
    time_offset_s: float
    time_offset_sigma_s: float
    gyro_bias: np.ndarray
    n_pairs: int
    residual_rms_radps: float
    correlation: float
    excitation_radps: np.ndarray

    def applied_to(self, extrinsics: Extrinsics) -> Extrinsics:
        """``extrinsics`` with this rotation and time offset (its translation kept)."""
        T = Pose(self.R_imu_cam.copy(), extrinsics.T_imu_cam.t.copy())
        return Extrinsics(T, float(self.time_offset_s))

    def to_dict(self) -> dict:
        return {
            "orientation_wxyz": Pose(self.R_imu_cam, np.zeros(3)).to_dict()["orientation_wxyz"],
            "R_imu_cam": [[float(v) for v in row] for row in self.R_imu_cam],
            "rotation_sigma_deg": [math.degrees(float(v)) for v in self.rotation_sigma_rad],
            "time_offset_s": float(self.time_offset_s),
            "time_offset_sigma_s": float(self.time_offset_sigma_s),
            "gyro_bias_radps": [float(v) for v in self.gyro_bias],
            "n_pairs": int(self.n_pairs),
            "residual_rms_radps": float(self.residual_rms_radps),
            "correlation": float(self.correlation),
            "excitation_radps": [float(v) for v in self.excitation_radps],
        }


class ExtrinsicsError(ValueError):
    """Not enough (or not enough varied) motion to estimate the extrinsics."""


def camera_rates(t_cam_ns: Sequence[int], R_world_cam: Sequence[np.ndarray | None], half_window: int = 3,
                 max_gap_factor: float = 1.6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera angular velocity from orientations ``half_window`` frames either side.

    Returns
    -------
    t0_ns, t1_ns : numpy.ndarray (M,)
        Interval ends (camera clock).
    omega_cam : numpy.ndarray (M, 3)
        ``log(R_0^T R_1) / (t1 - t0)``, camera frame, rad/s.
    """
    idx = [i for i, R in enumerate(R_world_cam) if R is not None]
    t = np.asarray(t_cam_ns, dtype=np.int64)
    if len(t) < 2:
        raise ExtrinsicsError("fewer than two camera orientations")
    period = float(np.median(np.diff(t)))
    t0s, t1s, w = [], [], []
    pos = {i: k for k, i in enumerate(idx)}
    for i in idx:
        j = i + 2 * half_window
        if j not in pos:
            continue
        dt = (t[j] - t[i]) * 1e-9
        if dt <= 0 or dt > max_gap_factor * 2 * half_window * period * 1e-9:
            continue
        t0s.append(t[i])
        t1s.append(t[j])
        w.append(log_so3(np.asarray(R_world_cam[i]).T @ np.asarray(R_world_cam[j])) / dt)
    if not w:
        raise ExtrinsicsError("no two camera orientations at the right spacing")
    return np.array(t0s), np.array(t1s), np.array(w)


def _gyro_integral(t_imu_ns: np.ndarray, gyro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ts = (t_imu_ns - t_imu_ns[0]) * 1e-9
    cum = np.zeros_like(gyro)
    cum[1:] = np.cumsum(0.5 * (gyro[1:] + gyro[:-1]) * np.diff(ts)[:, None], axis=0)
    return ts, cum


def _mean_gyro(ts, cum, t_imu0_ns, a_ns: np.ndarray, b_ns: np.ndarray) -> np.ndarray:
    a = (a_ns - t_imu0_ns) * 1e-9
    b = (b_ns - t_imu0_ns) * 1e-9
    out = np.empty((len(a), 3))
    for k in range(3):
        out[:, k] = (np.interp(b, ts, cum[:, k]) - np.interp(a, ts, cum[:, k])) / (b - a)
    return out


def _best_lag(lags_s: np.ndarray, corr: np.ndarray) -> float:
    k = int(np.nanargmax(corr))
    if 0 < k < len(corr) - 1:
        y0, y1, y2 = corr[k - 1], corr[k], corr[k + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            return float(lags_s[k] + 0.5 * (y0 - y2) / den * (lags_s[1] - lags_s[0]))
    return float(lags_s[k])


def estimate_extrinsics(
    t_imu_ns: Sequence[int],
    gyro: np.ndarray,
    t_cam_ns: Sequence[int],
    R_world_cam: Sequence[np.ndarray | None],
    *,
    max_offset_s: float = 0.2,
    half_window: int = 3,
    lag_step_s: float = 0.001,
) -> ExtrinsicsEstimate:
    """Estimate ``R_imu_cam`` and the time offset from gyro samples and camera orientations.

    Parameters
    ----------
    t_imu_ns : (N,) IMU sample times, ns
    gyro : numpy.ndarray (N, 3)
        Angular rate, imu frame, rad/s.
    t_cam_ns : (M,) frame exposure times (camera clock), ns
    R_world_cam : (M,) camera orientations (3, 3) from tag poses, None where no pose
    max_offset_s : float
        Search range of the time offset, +- s.

    Raises
    ------
    ExtrinsicsError
        Too little data or motion.
    """
    t_imu = np.asarray(t_imu_ns, dtype=np.int64)
    gyro = np.asarray(gyro, float).reshape(-1, 3)
    if len(t_imu) < 100:
        raise ExtrinsicsError(f"need at least 100 IMU samples, got {len(t_imu)}")
    t0, t1, w_cam = camera_rates(t_cam_ns, R_world_cam, half_window)
    ts, cum = _gyro_integral(t_imu, gyro)
    lags = np.arange(-max_offset_s, max_offset_s + 0.5 * lag_step_s, lag_step_s)
    lag_ns = np.round(lags * 1e9).astype(np.int64)
    inside = (t0 + lag_ns[0] >= t_imu[0]) & (t1 + lag_ns[-1] <= t_imu[-1])
    t0, t1, w_cam = t0[inside], t1[inside], w_cam[inside]
    if len(t0) < 50:
        raise ExtrinsicsError(f"only {len(t0)} camera rate intervals overlap the IMU data (need 50)")
    n_cam = np.linalg.norm(w_cam, axis=1)
    if np.std(n_cam) < 1e-3:
        raise ExtrinsicsError("the camera hardly rotated: move it about all three axes")

    def corr_curve(sel):
        c = np.full(len(lags), np.nan)
        for k, d in enumerate(lag_ns):
            n_imu = np.linalg.norm(_mean_gyro(ts, cum, t_imu[0], t0[sel] + d, t1[sel] + d), axis=1)
            c[k] = np.corrcoef(n_cam[sel], n_imu)[0, 1]
        return c

    curve = corr_curve(np.ones(len(t0), bool))
    coarse = _best_lag(lags, curve)

    def align(d_ns: int):
        w_imu = _mean_gyro(ts, cum, t_imu[0], t0 + d_ns, t1 + d_ns)
        bias = np.zeros(3)
        rot = Rotation.identity()
        for _ in range(10):  # alternate Wahba's solution and the mean residual (the bias)
            rot, _ = Rotation.align_vectors(w_imu - bias, w_cam)
            new_bias = np.mean(w_imu - rot.apply(w_cam), axis=0)
            done = np.linalg.norm(new_bias - bias) < 1e-9
            bias = new_bias
            if done:
                break
        res = w_imu - bias - rot.apply(w_cam)
        return rot.as_matrix(), bias, res

    # Refine the offset on the vector residual (much sharper than the norms' correlation).
    fine = np.arange(-0.02, 0.02 + 1e-9, 0.001) + coarse
    sse = np.array([float(np.sum(align(int(round(d * 1e9)))[2] ** 2)) for d in fine])
    k = int(np.argmin(sse))
    offset, curv = float(fine[k]), float("nan")
    if 0 < k < len(fine) - 1:
        h = fine[1] - fine[0]
        den = sse[k - 1] - 2 * sse[k] + sse[k + 1]
        if den > 0:
            offset = float(fine[k] + 0.5 * (sse[k - 1] - sse[k + 1]) / den * h)
            curv = den / (2 * h * h)  # SSE(d) ~ SSE0 + curv (d - d0)^2
    R, bias, res = align(int(round(offset * 1e9)))
    pred = w_cam @ R.T
    n = len(res)
    sigma2 = float(np.sum(res**2) / max(3 * n - 7, 1))
    sigma_t = float(np.sqrt(sigma2 / curv)) if math.isfinite(curv) and curv > 0 else float("nan")
    JtJ = np.zeros((6, 6))
    for p in pred:
        J = np.hstack([-skew(p), np.eye(3)])  # d res / d [dphi (left, imu), dbias]
        JtJ += J.T @ J
    try:
        cov = sigma2 * np.linalg.inv(JtJ)
        sig_rot = np.sqrt(np.clip(np.diag(cov)[:3], 0, None))
    except np.linalg.LinAlgError:
        sig_rot = np.full(3, np.inf)
    exc = np.linalg.svd(w_cam - w_cam.mean(axis=0), compute_uv=False) / np.sqrt(n)
    if exc[-1] < 0.02:
        log.warning("rotation about one axis is weak (%.3f rad/s): the estimate is poorly determined",
                    exc[-1])
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    return ExtrinsicsEstimate(R, sig_rot, offset, sigma_t, bias, n, rms, float(np.nanmax(curve)), exc)
