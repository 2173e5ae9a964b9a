"""EKF building blocks against independent oracles: filterpy, finite differences, exact kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from calibration_store.schema import CameraCalibration, Extrinsics
from core.geometry import Pose, exp_so3, log_so3, skew
from fusion.ekf import chi2_gate, ekf_update, spd_inverse
from fusion.noise import ImuNoise
from fusion.propagate import propagate
from fusion.state import DIM, TH_SL, NominalState, difference, inject, reset_covariance
from fusion.update_tags import predict_corners, tag_pose_update
from tests.fusion.ekf_truth_harness import G, Trajectory, wall_tagmap


def _random_spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def test_ekf_update_matches_filterpy():
    rng = np.random.default_rng(3)
    n, m = 15, 8
    P = _random_spd(rng, n) * 1e-3
    H = rng.normal(size=(m, n))
    R = _random_spd(rng, m) * 1e-2
    x = rng.normal(size=n)
    r = rng.normal(size=m)
    ours = ekf_update(x, P, H, r, R)
    kf = ExtendedKalmanFilter(n, m)
    kf.x = x.reshape(-1, 1).copy()
    kf.P = P.copy()
    # filterpy computes y = z - Hx(x): choose Hx so that y equals our residual.
    kf.update(r.reshape(-1, 1), lambda _x: H, lambda _x: np.zeros((m, 1)), R=R)
    assert np.allclose(ours.x, kf.x.ravel(), atol=1e-10)
    assert np.allclose(ours.P, kf.P, atol=1e-10)
    assert np.allclose(ours.S, kf.S, atol=1e-10)
    assert ours.mahalanobis == pytest.approx(float(np.sqrt(r @ np.linalg.solve(kf.S, r))), rel=1e-9)


def test_information_form_matches_filterpy():
    """Many measurements with a diagonal R (a frame's corners) take the information-form path."""
    rng = np.random.default_rng(4)
    n, m = 15, 48
    P = _random_spd(rng, n) * 1e-4
    P[9:, 9:] *= 1e-4  # bias-like tiny variances: badly scaled, as in the filter
    H = rng.normal(size=(m, n)) * 100.0
    R = np.diag(rng.uniform(0.2, 2.0, m))
    r = rng.normal(size=m)
    ours = ekf_update(np.zeros(n), P, H, r, R)
    kf = ExtendedKalmanFilter(n, m)
    kf.x = np.zeros((n, 1))
    kf.P = P.copy()
    kf.update(r.reshape(-1, 1), lambda _x: H, lambda _x: np.zeros((m, 1)), R=R)
    assert np.allclose(ours.x, kf.x.ravel(), rtol=1e-6, atol=1e-12)
    assert np.allclose(ours.P, kf.P, rtol=1e-6, atol=1e-14)
    assert np.allclose(ours.S, kf.S)
    assert ours.nis == pytest.approx(float(r @ np.linalg.solve(kf.S, r)), rel=1e-6)


def test_chi2_gate_values():
    assert chi2_gate(2, 0.95) == pytest.approx(5.991, abs=1e-3)
    assert chi2_gate(6, 0.9999) == pytest.approx(27.856, abs=1e-2)


def test_inject_difference_roundtrip():
    rng = np.random.default_rng(1)
    q = np.array([0.9, 0.1, -0.3, 0.3])
    x0 = NominalState(rng.normal(size=3), rng.normal(size=3), q / np.linalg.norm(q),
                      rng.normal(size=3) * 0.01,
                      rng.normal(size=3) * 0.1)
    dx = rng.normal(size=DIM) * 0.1
    x1 = inject(x0, dx)
    assert np.allclose(difference(x1, x0), dx, atol=1e-9)
    assert np.allclose(x1.R_world_imu, x0.R_world_imu @ exp_so3(dx[6:9]), atol=1e-12)


def test_noise_validates():
    with pytest.raises(ValueError, match="gyro_noise_density"):
        ImuNoise(gyro_noise_density=-1.0)
    assert ImuNoise().accel_noise_density == pytest.approx(150e-6 * G)


def test_propagation_follows_exact_kinematics():
    """Noise-free IMU readings of an analytic trajectory: 5 s of dead reckoning stays within 2 mm."""
    traj = Trajectory()
    x = NominalState(traj.pva(0.0)[0], traj.pva(0.0)[1], Pose(traj.R(0.0), np.zeros(3)).q_wxyz,
                     np.zeros(3), np.zeros(3))
    P = np.eye(DIM) * 1e-6
    dt = 0.01
    noise = ImuNoise()
    for k in range(500):
        t0, t1 = k * dt, (k + 1) * dt
        a = 0.5 * (traj.specific_force(t0) + traj.specific_force(t1))
        w = 0.5 * (traj.omega_imu(t0) + traj.omega_imu(t1))
        x, P = propagate(x, P, a, w, dt, noise)
    assert np.linalg.norm(x.p_world_imu - traj.pva(5.0)[0]) < 2e-3
    assert math.degrees(np.linalg.norm(log_so3(x.R_world_imu.T @ traj.R(5.0)))) < 0.05
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_propagation_jacobian_matches_finite_differences():
    """F from the covariance propagation equals d(error after)/d(error before), numerically."""
    rng = np.random.default_rng(2)
    x0 = NominalState(np.array([0.1, 0.2, 0.3]), np.array([0.3, -0.1, 0.2]), np.array([0.8, 0.2, -0.4, 0.4]) /
                      np.linalg.norm([0.8, 0.2, -0.4, 0.4]), np.array([0.01, -0.02, 0.005]),
                      np.array([0.05, 0.02, -0.03]),
                      np.array([[0.01, -0.004, 0.006], [0.003, -0.012, 0.002], [-0.005, 0.007, 0.009]]),
                      np.array([[-0.008, 0.005, 0.003], [0.004, 0.011, -0.006], [0.007, -0.002, -0.01]]))
    a, w, dt = np.array([0.5, -0.3, 9.9]), np.array([0.3, -0.5, 0.8]), 0.01
    tiny = ImuNoise(accel_noise_density=1e-30, gyro_noise_density=1e-30, accel_bias_random_walk=1e-30,
                    gyro_bias_random_walk=1e-30, gyro_scale_noise=0.0, accel_scale_noise=0.0,
                    accel_turn_walk=0.0, accel_gain_random_walk=0.0, gyro_gain_random_walk=0.0)
    # P = e_i e_i^T * eps^2 would need F; instead read F out of propagating P = I (noise ~ 0).
    _, F_FFt = propagate(x0, np.eye(DIM), a, w, dt, tiny)
    xn, _ = propagate(x0, np.zeros((DIM, DIM)), a, w, dt, tiny)
    eps = 1e-6
    F_num = np.zeros((DIM, DIM))
    for i in range(DIM):
        d = np.zeros(DIM)
        d[i] = eps
        xi, _ = propagate(inject(x0, d), np.zeros((DIM, DIM)), a, w, dt, tiny)
        F_num[:, i] = difference(xi, xn) / eps
    assert np.allclose(F_num @ F_num.T, F_FFt, atol=1e-5)
    del rng


def test_corner_jacobian_matches_finite_differences():
    camera, ext = CameraCalibration(), Extrinsics(T_imu_cam=Pose(Extrinsics().T_imu_cam.R, np.array(
        [0.05, -0.02, 0.03])))
    tagmap = wall_tagmap()
    traj = Trajectory()
    x = NominalState.from_pose(traj.T_world_imu(1.0))
    obj = np.concatenate([t.corners_world() for t in tagmap.tags[:4]])
    uv0, H, _ = predict_corners(x, ext.T_imu_cam, camera, obj)
    eps = 1e-6
    for i in range(9):
        d = np.zeros(DIM)
        d[i] = eps
        uv1, _, _ = predict_corners(inject(x, d), ext.T_imu_cam, camera, obj)
        tol = 1e-2 * max(1.0, np.abs(H[:, i]).max())
        assert np.allclose((uv1 - uv0).reshape(-1) / eps, H[:, i], atol=tol)


def test_pose_update_pulls_toward_measurement():
    ext = Extrinsics(T_imu_cam=Pose(Extrinsics().T_imu_cam.R, np.array([0.05, 0.0, 0.02])))
    x = NominalState.from_pose(Pose(np.eye(3), np.zeros(3)))
    P = np.eye(DIM) * 0.01
    T_true_imu = Pose(exp_so3(np.array([0.02, -0.01, 0.03])), np.array([0.05, -0.04, 0.02]))
    meas = T_true_imu @ ext.T_imu_cam
    res = tag_pose_update(x, P, meas, np.eye(6) * 1e-8, ext.T_imu_cam)
    assert res.accepted
    assert np.linalg.norm(res.x.p_world_imu - T_true_imu.t) < 2e-3
    assert np.linalg.norm(log_so3(res.x.R_world_imu.T @ T_true_imu.R)) < 2e-3


def test_benchmark_reports_microseconds():
    from fusion.benchmark import benchmark

    b = benchmark(n_prop=50, n_frames=10)
    assert set(b) == {"propagate_us", "frame_update_corners_4tags_us", "frame_update_pose_us",
                      "ekf_update_us", "filterpy_update_us"}
    assert all(v > 0 for v in b.values())


def test_scale_noise_grows_with_the_rate_and_the_acceleration():
    """The scale-factor terms add attitude noise in proportion to the rate and velocity noise in
    proportion to the acceleration beyond gravity; at rest they add nothing."""
    x0 = NominalState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    base = ImuNoise(gyro_scale_noise=0.0, accel_scale_noise=0.0, accel_turn_walk=0.0)
    scaled = ImuNoise(gyro_scale_noise=0.01, accel_scale_noise=0.01, accel_turn_walk=0.0)
    g = np.array([0.0, 0.0, base.gravity])
    still = [propagate(x0, np.zeros((DIM, DIM)), g, np.zeros(3), 0.01, n)[1] for n in (base, scaled)]
    assert np.allclose(still[0], still[1])
    turn = [propagate(x0, np.zeros((DIM, DIM)), g + [0.5, 0.0, 0.0], np.array([0.0, 0.0, 1.0]), 0.01, n)[1]
            for n in (base, scaled)]
    # the same variance on each of the three axes
    d_theta = np.trace(turn[1][6:9, 6:9] - turn[0][6:9, 6:9])
    d_v = np.trace(turn[1][3:6, 3:6] - turn[0][3:6, 3:6])
    assert d_theta == pytest.approx(3 * 0.01**2 * 1.0 * 0.01, rel=1e-6)
    assert d_v == pytest.approx(3 * 0.01**2 * 0.25 * 0.01, rel=1e-3)


def test_accel_bias_walks_as_the_imu_turns():
    """Scale and cross-axis errors on gravity are a bias that moves with the attitude: the accel
    bias walks by accel_turn_walk * g per sqrt(rad) turned, and not at all while the IMU holds still."""
    x0 = NominalState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    off = ImuNoise(accel_turn_walk=0.0)
    on = ImuNoise(accel_turn_walk=0.005)
    g = np.array([0.0, 0.0, on.gravity])
    still = [propagate(x0, np.zeros((DIM, DIM)), g, np.zeros(3), 0.01, n)[1] for n in (off, on)]
    assert np.allclose(still[0], still[1])
    turn = [propagate(x0, np.zeros((DIM, DIM)), g, np.array([0.0, 0.3, 0.4]), 0.01, n)[1] for n in (off, on)]
    d_ba = np.diag(turn[1][12:15, 12:15] - turn[0][12:15, 12:15])
    assert d_ba == pytest.approx(np.full(3, (0.005 * on.gravity) ** 2 * 0.5 * 0.01), rel=1e-9)


@pytest.mark.parametrize("rows", [8, 48])  # the direct and the information form
def test_update_holds_zero_variance_states(rows):
    """States with zero variance (switched-off gain states) take no correction and keep zero
    variance; the others get the update they would get without them."""
    rng = np.random.default_rng(7)
    A = rng.normal(size=(6, 6))
    P_sub = A @ A.T + np.eye(6)
    P = np.zeros((9, 9))
    P[:6, :6] = P_sub
    H = rng.normal(size=(rows, 9))
    r, R = rng.normal(size=rows), np.eye(rows) * 0.5
    full = ekf_update(np.zeros(9), P, H, r, R)
    sub = ekf_update(np.zeros(6), P_sub, H[:, :6], r, R)
    assert np.allclose(full.x[:6], sub.x) and np.all(full.x[6:] == 0.0)
    assert np.allclose(full.P[:6, :6], sub.P) and np.all(full.P[6:] == 0.0)
    assert full.nis == pytest.approx(sub.nis)


def test_spd_inverse_is_the_inverse_and_refuses_what_is_not_positive_definite():
    rng = np.random.default_rng(7)
    for m in (6, 8, 32, 48):
        A = _random_spd(rng, m)
        assert np.allclose(spd_inverse(A) @ A, np.eye(m), atol=1e-9)
    indefinite = np.diag([1.0, -1e-9, 2.0])
    with pytest.raises(np.linalg.LinAlgError):
        spd_inverse(indefinite)


def test_attitude_reset_touches_only_the_attitude_rows_and_columns():
    """``reset_covariance`` works on the attitude block alone: the numbers of the full G P G^T."""
    rng = np.random.default_rng(8)
    P = _random_spd(rng, DIM)
    dtheta = np.array([0.01, -0.02, 0.005])
    G_full = np.eye(DIM)
    G_full[TH_SL, TH_SL] = np.eye(3) - skew(0.5 * dtheta)
    out = reset_covariance(P, dtheta)
    assert np.allclose(out, G_full @ P @ G_full.T, rtol=1e-13, atol=1e-15)
    rest = np.r_[0:6, 9:DIM]
    assert np.array_equal(out[np.ix_(rest, rest)], P[np.ix_(rest, rest)])
    assert reset_covariance(P, np.zeros(3)) is P
