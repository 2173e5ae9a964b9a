"""The simulated BNO055: specific force, rates and lever arm against hand-derived values; noise; E frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from calibration_store.schema import Extrinsics
from core.geometry import Pose, log_so3, quat_to_rotmat, rotation_angle, rpy_to_rotmat
from drivers.sim.imu_model import G, ImuModel, ImuNoiseParams
from drivers.sim.scenarios import get_scenario
from drivers.sim.trajectory import R_BODY_CAM_DOWN, BodyTrajectory, SineSum

T0 = 1_000_000_000
IDENTITY_MOUNT = Extrinsics(T_imu_cam=Pose.identity())


@dataclass(frozen=True)
class Poly:
    """x(t) = x0 + v0 t + a t^2 / 2 (per axis)."""

    x0: np.ndarray
    v0: np.ndarray
    a: np.ndarray

    def eval(self, t):
        return self.x0 + self.v0 * t + 0.5 * self.a * t * t, self.v0 + self.a * t, self.a.copy()


def _still(v=(0.0, 0.0, 0.0)) -> SineSum:
    return SineSum(np.asarray(v, float), np.zeros((1, 3)), np.array([1.0]), np.zeros((1, 3)))


def _ns(t: float) -> int:
    return T0 + int(round(t * 1e9))


def test_at_rest_measures_gravity_only():
    traj = BodyTrajectory(_still([0.5, 0.5, 1.0]), _still([0.1, -0.2, 0.7]), R_BODY_CAM_DOWN)
    imu = ImuModel(traj, Extrinsics(), noise=ImuNoiseParams.zero())
    R_world_cam = traj.state(0.0).R_world_cam
    R_world_imu = R_world_cam @ Extrinsics().T_imu_cam.R.T
    s = imu.sample(_ns(2.0))
    np.testing.assert_allclose(s.accel, R_world_imu.T @ [0, 0, G], atol=1e-12)
    assert np.linalg.norm(s.accel) == pytest.approx(G)
    np.testing.assert_allclose(s.gyro, 0.0, atol=1e-12)
    np.testing.assert_allclose(s.lin_accel, 0.0, atol=1e-12)


def test_level_imu_reads_plus_g_on_up_axis():
    # camera looking down and the default mount (imu x = cam z): imu x points down
    traj = BodyTrajectory(_still([0, 0, 1.5]), _still(), R_BODY_CAM_DOWN)
    s = ImuModel(traj, noise=ImuNoiseParams.zero()).sample(_ns(1.0))
    np.testing.assert_allclose(s.accel, [-G, 0, 0], atol=1e-12)


def test_constant_acceleration_in_the_imu_frame():
    a_world = np.array([0.3, -0.2, 0.5])
    traj = BodyTrajectory(Poly(np.zeros(3), np.array([0.1, 0, 0]), a_world), _still([0, 0, 0.4]),
                          R_BODY_CAM_DOWN)
    ext = Extrinsics(T_imu_cam=Pose(rpy_to_rotmat(0.2, -0.1, 0.3), np.array([0.05, 0.02, -0.03])))
    imu = ImuModel(traj, ext, noise=ImuNoiseParams.zero())
    R_world_imu = traj.state(0).R_world_cam @ ext.T_imu_cam.R.T
    for t in (0.0, 1.0, 3.7):  # no rotation: no lever-arm terms, same specific force throughout
        s = imu.sample(_ns(t))
        np.testing.assert_allclose(s.accel, R_world_imu.T @ (a_world - [0, 0, -G]), atol=1e-12)
        np.testing.assert_allclose(s.gyro, 0, atol=1e-12)


def test_spinning_with_a_lever_arm_gives_centripetal_acceleration():
    # Camera spins about world z at w rad/s, at a fixed place; the IMU sits r metres off the axis.
    w = 1.5
    yaw = Poly(np.zeros(3), np.array([0.0, 0.0, w]), np.zeros(3))
    traj = BodyTrajectory(_still([0, 0, 1.0]), yaw, np.eye(3))  # cam = body (z up): spin about cam z
    r = 0.2
    ext = Extrinsics(T_imu_cam=Pose(np.eye(3), np.array([-r, 0.0, 0.0])))  # imu origin at cam (+r, 0, 0)
    imu = ImuModel(traj, ext, noise=ImuNoiseParams.zero())
    for t in (0.0, 0.8, 2.1):
        s = imu.sample(_ns(t))
        tr = imu.truth(t)
        np.testing.assert_allclose(s.gyro, [0, 0, w], atol=1e-12)
        # centripetal -w^2 r towards the axis (imu -x), plus gravity's +g on imu z
        np.testing.assert_allclose(s.accel, [-w * w * r, 0.0, G], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(tr.v_world_imu), w * r, atol=1e-12)


def test_angular_acceleration_lever_arm_term():
    # yaw(t) = alpha t^2 / 2: tangential acceleration alpha x r at t = 0 (omega = 0 there)
    alpha = 0.8
    traj = BodyTrajectory(_still(), Poly(np.zeros(3), np.zeros(3), np.array([0, 0, alpha])), np.eye(3))
    r = np.array([0.3, 0.0, 0.0])
    imu = ImuModel(traj, Extrinsics(T_imu_cam=Pose(np.eye(3), -r)), noise=ImuNoiseParams.zero())
    s = imu.sample(_ns(0.0))
    np.testing.assert_allclose(s.accel, np.cross([0, 0, alpha], r) + [0, 0, G], atol=1e-12)


def test_specific_force_matches_numeric_differentiation_on_a_scenario():
    sc = get_scenario("extrinsics", seed=2)
    ext = Extrinsics(T_imu_cam=Pose(rpy_to_rotmat(0.1, 0.2, -0.3), np.array([0.04, -0.06, 0.02])))
    imu = ImuModel(sc.trajectory, ext, noise=ImuNoiseParams.zero())
    T_cam_imu = ext.T_imu_cam.inverse()
    h = 1e-4
    for t in (3.0, 11.0, 27.5):
        def p_imu(tt):
            return (sc.trajectory.state(tt).T_world_cam @ T_cam_imu).t

        a_fd = (p_imu(t + h) - 2 * p_imu(t) + p_imu(t - h)) / h**2
        R_world_imu = (sc.trajectory.state(t).T_world_cam @ T_cam_imu).R
        s = imu.sample(_ns(t))
        np.testing.assert_allclose(s.accel, R_world_imu.T @ (a_fd - [0, 0, -G]), atol=2e-4)
        Ra = (sc.trajectory.state(t - h).T_world_cam @ T_cam_imu).R
        Rb = (sc.trajectory.state(t + h).T_world_cam @ T_cam_imu).R
        np.testing.assert_allclose(s.gyro, log_so3(Ra.T @ Rb) / (2 * h), atol=1e-6)


def test_white_noise_has_the_datasheet_density():
    traj = BodyTrajectory(_still([0, 0, 1]), _still(), np.eye(3))
    noise = ImuNoiseParams(accel_bias_sigma=0.0, gyro_bias_sigma=0.0, accel_bias_walk=0.0,
                           gyro_bias_walk=0.0, quantize=False)
    imu = ImuModel(traj, IDENTITY_MOUNT, seed=4, noise=noise)
    n = 3000
    samples = [imu.sample(T0 + k * imu.period_ns) for k in range(n)]
    acc = np.array([s.accel for s in samples])
    gyr = np.array([s.gyro for s in samples])
    sig_a = 150e-6 * 9.80665 * np.sqrt(100.0)
    sig_g = np.deg2rad(0.014) * np.sqrt(100.0)
    np.testing.assert_allclose((acc - [0, 0, G]).std(axis=0), sig_a, rtol=0.07)
    np.testing.assert_allclose(gyr.std(axis=0), sig_g, rtol=0.07)
    np.testing.assert_allclose(acc.mean(axis=0), [0, 0, G], atol=4 * sig_a / np.sqrt(n))


def test_biases_constant_plus_slow_walk():
    traj = BodyTrajectory(_still([0, 0, 1]), _still(), np.eye(3))
    imu = ImuModel(traj, IDENTITY_MOUNT, seed=9)
    ba0, bg0 = imu.biases(0.0)
    ba1, bg1 = imu.biases(600.0)
    assert np.all(np.abs(ba0) < 0.2) and np.any(np.abs(ba0) > 1e-3)
    assert 0 < np.linalg.norm(bg1 - bg0) < 1e-2
    # continuous, and the same whatever the order of the queries
    later = ImuModel(traj, IDENTITY_MOUNT, seed=9)
    np.testing.assert_array_equal(later.biases(600.0)[1], bg1)
    np.testing.assert_allclose(imu.biases(10.0 + 1e-6)[0], imu.biases(10.0)[0], atol=1e-8)


def test_samples_are_a_pure_function_of_seed_and_time():
    sc = get_scenario("bench", seed=0)
    a, b = ImuModel(sc.trajectory, seed=1), ImuModel(sc.trajectory, seed=1)
    c = ImuModel(sc.trajectory, seed=2)
    ts = [T0 + k * 10_000_000 for k in (0, 500, 17, 3000)]
    ra = [a.sample(t).to_record() for t in ts]
    rb = [b.sample(t).to_record() for t in reversed(ts)][::-1]
    assert ra == rb
    assert ra != [c.sample(t).to_record() for t in ts]


def test_fused_quaternion_is_in_the_chips_earth_frame():
    sc = get_scenario("tank", seed=0)
    imu = ImuModel(sc.trajectory, seed=0)
    for t in (20.0, 31.0):
        s = imu.sample(_ns(t))
        R_world_imu = imu.truth(t).R_world_imu
        R_E_imu = quat_to_rotmat(s.quat_wxyz)
        R_world_E = rpy_to_rotmat(0, 0, np.deg2rad(37.0))
        assert rotation_angle(R_world_E @ R_E_imu @ R_world_imu.T) < np.deg2rad(1.0)
        # E is not world: the raw quaternion is off by the 37 deg yaw
        assert rotation_angle(R_E_imu @ R_world_imu.T) > np.deg2rad(30.0)
        np.testing.assert_allclose(s.gravity, R_E_imu.T @ [0, 0, G], atol=0.02)
        np.testing.assert_allclose(s.lin_accel, s.accel - s.gravity, atol=0.011)
        assert np.linalg.norm(s.mag) == pytest.approx(np.hypot(20.0, 44.0), abs=2.0)
        np.testing.assert_allclose(s.accel, imu.truth(t).specific_force_imu, atol=0.25)


def test_calibration_levels_rise_to_three_and_output_is_quantized():
    traj = BodyTrajectory(_still([0, 0, 1]), _still(), np.eye(3))
    imu = ImuModel(traj, IDENTITY_MOUNT, seed=0)
    levels = [imu.sample(_ns(t)).calib for t in np.arange(0.0, 6.0, 0.1)]
    assert levels[0].to_dict() == {"sys": 0, "gyro": 0, "accel": 0, "mag": 0}
    assert levels[-1].to_dict() == {"sys": 3, "gyro": 3, "accel": 3, "mag": 3}
    for f in ("sys", "gyro", "accel", "mag"):
        seq = [getattr(lv, f) for lv in levels]
        assert seq == sorted(seq)
    s = imu.sample(_ns(7.0))
    np.testing.assert_allclose(s.accel * 100, np.round(s.accel * 100), atol=1e-9)
    np.testing.assert_allclose(s.gyro / np.deg2rad(1 / 16), np.round(s.gyro / np.deg2rad(1 / 16)), atol=1e-9)
    assert s.temp_c == round(s.temp_c) and 15 < s.temp_c < 35


def test_bad_rate():
    traj = BodyTrajectory(_still(), _still(), np.eye(3))
    with pytest.raises(ValueError):
        ImuModel(traj, rate_hz=0)
