"""Simulated trajectories: exact derivatives agree with finite differences, loops close, seeds repeat."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import log_so3, rpy_to_rotmat
from drivers.sim.scenarios import SCENARIOS, get_scenario
from drivers.sim.trajectory import R_BODY_CAM_DOWN, BodyTrajectory, SineSum, euler_body_rates

H = 1e-4  # s, finite-difference step


def _fd_rate(traj, t: float, h: float = H) -> np.ndarray:
    """Body rate from R(t-h)^T R(t+h) (central difference on SO(3))."""
    Ra, Rb = traj.state(t - h).R_world_cam, traj.state(t + h).R_world_cam
    return log_so3(Ra.T @ Rb) / (2 * h)


@pytest.mark.parametrize("name", SCENARIOS)
def test_derivatives_match_finite_differences(name):
    sc = get_scenario(name, seed=3)
    rng = np.random.default_rng(0)
    for t in rng.uniform(0.0, sc.duration_s, 25):
        s, a, b = sc.trajectory.state(t), sc.trajectory.state(t - H), sc.trajectory.state(t + H)
        np.testing.assert_allclose(s.v_world, (b.p_world_cam - a.p_world_cam) / (2 * H), atol=1e-6)
        np.testing.assert_allclose(s.a_world, (b.v_world - a.v_world) / (2 * H), atol=2e-5)
        np.testing.assert_allclose(s.omega_cam, _fd_rate(sc.trajectory, t), atol=1e-6)
        np.testing.assert_allclose(s.alpha_cam, (b.omega_cam - a.omega_cam) / (2 * H), atol=2e-5)
        R = s.R_world_cam
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_euler_rates_are_body_rates():
    # Against dR/dt = R [omega]x with a numeric dR/dt of Rz Ry Rx.
    rpy, d, dd = np.array([0.3, -0.2, 1.1]), np.array([0.5, -0.7, 0.9]), np.array([0.2, 0.1, -0.3])
    w, al = euler_body_rates(rpy, d, dd)
    h = 1e-6

    def R(s):
        return rpy_to_rotmat(*(rpy + d * s + 0.5 * dd * s * s))

    np.testing.assert_allclose(log_so3(R(-h).T @ R(h)) / (2 * h), w, atol=1e-8)
    w_b = euler_body_rates(rpy + d * h + 0.5 * dd * h * h, d + dd * h, dd)[0]
    w_a = euler_body_rates(rpy - d * h + 0.5 * dd * h * h, d - dd * h, dd)[0]
    np.testing.assert_allclose((w_b - w_a) / (2 * h), al, atol=1e-6)


def test_tank_is_c2_and_loops():
    sc = get_scenario("tank", seed=1)
    T = sc.loop_period_s
    assert T is not None and T >= 60.0 and sc.duration_s >= 60.0
    for t in (0.0, 7.3, 33.3):
        s0, s1 = sc.trajectory.state(t), sc.trajectory.state(t + T)
        np.testing.assert_allclose(s1.p_world_cam, s0.p_world_cam, atol=1e-9)
        np.testing.assert_allclose(s1.a_world, s0.a_world, atol=1e-9)
        np.testing.assert_allclose(s1.R_world_cam, s0.R_world_cam, atol=1e-9)
    # acceleration is continuous across the spline knots (every 0.5 s)
    knots = np.arange(1, 40) * (T / round(T / 0.5))
    eps = 1e-7
    jumps = [np.linalg.norm(sc.trajectory.state(k + eps).a_world - sc.trajectory.state(k - eps).a_world)
             for k in knots]
    assert max(jumps) < 1e-5


def test_tank_motion_is_a_survey():
    sc = get_scenario("tank", seed=0)
    ts = np.arange(0.0, sc.duration_s, 0.25)
    states = [sc.trajectory.state(t) for t in ts]
    z = np.array([s.p_world_cam[2] for s in states])
    speed = np.array([np.linalg.norm(s.v_world[:2]) for s in states])
    assert 1.0 <= z.min() and z.max() <= 2.0
    assert 0.25 <= np.median(speed) <= 0.35
    # looking down: optical axis within 15 deg of -z
    tilt = [np.degrees(np.arccos(-s.R_world_cam[2, 2])) for s in states]
    assert max(tilt) < 15.0


def test_seeds_repeat_and_differ():
    for name in SCENARIOS:
        a = get_scenario(name, 5).trajectory.state(12.345)
        b = get_scenario(name, 5).trajectory.state(12.345)
        c = get_scenario(name, 6).trajectory.state(12.345)
        np.testing.assert_array_equal(a.p_world_cam, b.p_world_cam)
        np.testing.assert_array_equal(a.R_world_cam, b.R_world_cam)
        assert not np.allclose(a.R_world_cam, c.R_world_cam, atol=1e-6)


def test_body_trajectory_camera_mount():
    # A level body at rest with the downward mount: optical axis (cam z) = world -z.
    still = SineSum(np.array([1.0, 2.0, 1.5]), np.zeros((1, 3)), np.array([0.1]), np.zeros((1, 3)))
    level = SineSum(np.zeros(3), np.zeros((1, 3)), np.array([0.1]), np.zeros((1, 3)))
    s = BodyTrajectory(still, level, R_BODY_CAM_DOWN).state(3.0)
    np.testing.assert_allclose(s.R_world_cam[:, 2], [0, 0, -1])
    np.testing.assert_allclose(s.v_world, 0)
    np.testing.assert_allclose(s.omega_cam, 0)


def test_unknown_scenario():
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("moon")
