"""Camera-IMU rotation and time offset recovered from simulated gyro + camera orientations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration_store.schema import Extrinsics
from core.geometry import exp_so3, log_so3, rpy_to_rotmat
from fusion.extrinsics import ExtrinsicsError, camera_rates, estimate_extrinsics
from tests.fusion.ekf_truth_harness import Trajectory


def _series(R_imu_cam, offset_s, seed=0, duration_s=40.0, att_noise_deg=0.1):
    rng = np.random.default_rng(seed)
    traj = Trajectory(scale=3.0)
    t_imu = np.arange(0, duration_s, 0.01)
    bias = np.array([0.01, -0.005, 0.003])
    gyro = np.array([traj.omega_imu(t) for t in t_imu]) + bias + rng.normal(0, 0.002, (len(t_imu), 3))
    t_true = np.arange(0.5, duration_s - 0.5, 1 / 30)  # exposure instants, IMU clock
    R_wc = []
    for t in t_true:
        R = traj.R(t) @ R_imu_cam @ exp_so3(rng.normal(0, math.radians(att_noise_deg), 3))
        R_wc.append(R if rng.random() > 0.05 else None)  # 5% frames without a pose
    t_cam = t_true - offset_s  # t_imu = t_cam + offset
    return (np.round(t_imu * 1e9).astype(np.int64), gyro, np.round(t_cam * 1e9).astype(np.int64), R_wc, bias)


@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_a_mount_ten_degrees_from_the_default(seed):
    R_true = Extrinsics().T_imu_cam.R @ rpy_to_rotmat(math.radians(7), math.radians(-5), math.radians(5))
    assert 9.0 < math.degrees(np.linalg.norm(log_so3(Extrinsics().T_imu_cam.R.T @ R_true))) < 11.0
    t_imu, gyro, t_cam, R_wc, bias = _series(R_true, 0.023, seed)
    est = estimate_extrinsics(t_imu, gyro, t_cam, R_wc)
    err_deg = math.degrees(np.linalg.norm(log_so3(est.R_imu_cam.T @ R_true)))
    assert err_deg < 0.5
    assert abs(est.time_offset_s - 0.023) < 0.003
    assert np.all(est.rotation_sigma_rad < math.radians(0.5)) and est.time_offset_sigma_s < 0.005
    assert np.allclose(est.gyro_bias, bias, atol=2e-3)
    ext = est.applied_to(Extrinsics())
    assert ext.time_offset_s == pytest.approx(est.time_offset_s)
    assert set(est.to_dict()) >= {"orientation_wxyz", "rotation_sigma_deg", "time_offset_s",
                                  "time_offset_sigma_s"}


def test_negative_offset():
    R_true = rpy_to_rotmat(0.3, -0.2, 1.0)
    t_imu, gyro, t_cam, R_wc, _ = _series(R_true, -0.041, seed=3)
    est = estimate_extrinsics(t_imu, gyro, t_cam, R_wc)
    assert abs(est.time_offset_s + 0.041) < 0.003
    assert math.degrees(np.linalg.norm(log_so3(est.R_imu_cam.T @ R_true))) < 0.5


def test_no_rotation_is_refused():
    t_imu = np.arange(0, 2000) * 10_000_000
    gyro = np.zeros((2000, 3))
    t_cam = np.arange(0, 600) * 33_333_333
    with pytest.raises(ExtrinsicsError, match="hardly rotated"):
        estimate_extrinsics(t_imu, gyro, t_cam, [np.eye(3)] * 600)


def test_camera_rates_skip_gaps():
    t = np.arange(20) * 33_000_000
    R = [rpy_to_rotmat(0, 0, 0.01 * i) for i in range(20)]
    R[10] = None
    t0, t1, w = camera_rates(t, R, half_window=1)
    assert len(w) == 20 - 2 - 2  # pairs (i, i+2) touching frame 10 are dropped
    assert np.allclose(w[:, 2], 0.01 / 0.033, rtol=1e-6)
