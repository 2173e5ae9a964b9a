"""The camera-only estimator against a known motion: it follows, smooths, gates outliers, and its
covariance is honest (NEES near its dimension, growth while no tag is seen)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from core.geometry import Pose, exp_so3, log_so3
from fusion.tag_pose import TagPoseResult
from fusion.vision_only import VisionOnlyEstimator, VisionOnlyOptions

SIG_P, SIG_TH = 0.003, 0.002  # m, rad: the simulated tag poses' noise (1 sigma)
DT_NS = 33_333_333


def _truth(t: float) -> Pose:
    p = np.array([0.3 * t, 0.1 * math.sin(0.5 * t), 1.5])
    return Pose(exp_so3(np.array([0.0, 0.0, 0.2 * t])) @ exp_so3(np.array([math.pi, 0.0, 0.0])), p)


def _measure(T: Pose, rng, scale: float = 1.0) -> TagPoseResult:
    cov = np.diag([SIG_TH**2] * 3 + [SIG_P**2] * 3)
    noisy = Pose(T.R @ exp_so3(rng.normal(0, SIG_TH * scale, 3)), T.t + rng.normal(0, SIG_P * scale, 3))
    return TagPoseResult(noisy, (0, 1), 0.3, cov)


def _options(**kw) -> VisionOnlyOptions:
    return VisionOnlyOptions(pixel_sigma_px=1.0, tag_pose_sigma_px=1.0, **kw)


def test_follows_the_motion_smoother_than_the_tag_poses_with_honest_covariance():
    rng = np.random.default_rng(3)
    est = VisionOnlyEstimator(options=_options(accel_noise=0.3, angular_accel_noise=0.3))
    err_tag, err_est, nees = [], [], []
    for k in range(300):
        t = k * DT_NS * 1e-9
        T = _truth(t)
        m = _measure(T, rng)
        up = est.add_frame(k * DT_NS, m)
        assert up.accepted, up.reason
        e = up.estimate
        assert e.state == "vision_only" and e.seconds_since_tag == 0.0
        if k >= 30:
            err_tag.append(np.linalg.norm(m.T_world_cam.t - T.t))
            d = e.T_world_cam.t - T.t
            err_est.append(np.linalg.norm(d))
            nees.append(d @ np.linalg.solve(e.P[:3, :3], d))
            assert np.degrees(np.linalg.norm(log_so3(e.T_world_cam.R.T @ T.R))) < 0.5
    assert np.median(err_est) < 0.8 * np.median(err_tag)
    assert 1.0 < np.mean(nees) < 6.0  # 3 dof: near 3, neither over- nor under-confident by 2x


def test_covariance_grows_without_tags_and_tracks_again():
    """At constant velocity (``motion_tau_s`` inf) the 1-sigma grows as ``sqrt(q t^3 / 3)``."""
    rng = np.random.default_rng(4)
    est = VisionOnlyEstimator(options=_options(accel_noise=0.5, angular_accel_noise=0.5,
                                               motion_tau_s=math.inf))
    for k in range(60):
        est.add_frame(k * DT_NS, _measure(_truth(k * DT_NS * 1e-9), rng))
    sig = [est.estimate().sigma_position_m.max()]
    for k in range(60, 120):  # 2 s without tags
        up = est.add_frame(k * DT_NS, None)
        assert not up.accepted and up.reason == "no_tag_pose"
        sig.append(up.estimate.sigma_position_m.max())
    assert all(b > a for a, b in zip(sig, sig[1:], strict=False))
    assert est.estimate().state == "vision_only" and est.estimate().seconds_since_tag > 1.9
    # q t^3 / 3 for 2 s at 0.5 m/s^2/sqrt(Hz) alone is 0.58 m: the growth is there, honestly
    assert sig[-1] > math.sqrt(0.25 * 8 / 3) * 0.9
    up = est.add_frame(120 * DT_NS, _measure(_truth(120 * DT_NS * 1e-9), rng))
    assert up.accepted and up.estimate.state == "vision_only" and up.estimate.seconds_since_tag == 0.0
    for k in range(121, 300):  # 6 s more without tags: the 1-sigma passes lost_sigma_m, 2 m
        up = est.add_frame(k * DT_NS, None)
    assert up.estimate.state == "lost" and est.status()["state"] == "lost"
    up = est.add_frame(300 * DT_NS, _measure(_truth(300 * DT_NS * 1e-9), rng))
    assert up.reason == "reinitialized" and up.estimate.state == "vision_only"


def test_outliers_are_gated_and_a_persistent_jump_restarts_it():
    rng = np.random.default_rng(5)
    est = VisionOnlyEstimator(options=_options(divergence_frames=5))
    for k in range(30):
        est.add_frame(k * DT_NS, _measure(_truth(k * DT_NS * 1e-9), rng))
    assert est.estimate_at(29 * DT_NS).reset_count == 1  # started once
    far = _measure(_truth(30 * DT_NS * 1e-9), rng)
    far = TagPoseResult(Pose(far.T_world_cam.R, far.T_world_cam.t + [0.5, 0, 0]), (0, 1), 0.3, far.cov_cam)
    up = est.add_frame(30 * DT_NS, far)
    assert not up.accepted and up.reason == "gate" and up.mahalanobis > up.gate
    assert np.linalg.norm(up.estimate.T_world_cam.t - _truth(1.0).t) < 0.05  # not pulled
    for k in range(31, 40):  # the map moved: the estimator restarts on it
        m = _measure(_truth(k * DT_NS * 1e-9), rng)
        up = est.add_frame(k * DT_NS, TagPoseResult(Pose(m.T_world_cam.R, m.T_world_cam.t + [0.5, 0, 0]),
                                                    (0, 1), 0.3, m.cov_cam))
    assert est.status()["reinit_count"] == 1 and up.accepted
    # MAVLink's reset_counter
    assert up.estimate.reset_count == 2 and up.estimate.to_dict()["reset_count"] == 2


def test_starts_only_from_an_unambiguous_pose_and_refuses_old_frames():
    rng = np.random.default_rng(6)
    est = VisionOnlyEstimator(options=_options())
    assert est.estimate() is None and est.status()["state"] == "initializing"
    m = _measure(_truth(0.0), rng)
    single = TagPoseResult(m.T_world_cam, (3,), 0.3, m.cov_cam, ambiguity=0.9)
    assert est.add_frame(0, single).reason.startswith("not_initialized")
    assert est.add_frame(DT_NS, m).reason == "initialized"
    assert est.add_frame(0, m).reason == "too_old"
    with pytest.raises(ValueError, match="accel_noise"):
        VisionOnlyOptions(accel_noise=0.0)


def test_a_pose_with_a_large_residual_counts_for_less():
    rng = np.random.default_rng(7)
    est = VisionOnlyEstimator(options=_options(accel_noise=0.5, angular_accel_noise=0.5))
    for k in range(60):
        est.add_frame(k * DT_NS, _measure(_truth(k * DT_NS * 1e-9), rng))
    T = _truth(60 * DT_NS * 1e-9)
    off = Pose(T.R, T.t + np.array([20 * SIG_P, 0, 0]))  # 20 sigma off for its nominal covariance
    cov = np.diag([SIG_TH**2] * 3 + [SIG_P**2] * 3)
    sharp, blurred = copy.deepcopy(est), copy.deepcopy(est)
    up = sharp.add_frame(60 * DT_NS, TagPoseResult(off, (0, 1), 0.3, cov))
    assert up.reason == "gate", (up.mahalanobis, up.gate)
    # its corners miss by 6 px RMS: the residual says the noise is ~5x the nominal 1 px
    up = blurred.add_frame(60 * DT_NS, TagPoseResult(off, (0, 1), 6.0, cov))
    assert up.accepted


def test_without_tags_the_velocity_decays_and_the_covariance_grows_as_the_decaying_model_says():
    """With ``motion_tau_s``, an outage's estimate stops where the velocity would have taken it in
    about one time constant, instead of running on at the last velocity; its covariance grows as
    the integrated Ornstein-Uhlenbeck process does (checked against the exact discretisation of
    the continuous model, scipy's matrix exponential, Van Loan's method)."""
    from scipy.linalg import expm

    tau, q = 0.3, 0.5**2
    rng = np.random.default_rng(4)
    est = VisionOnlyEstimator(options=_options(accel_noise=0.5, angular_accel_noise=0.5, motion_tau_s=tau))
    for k in range(60):
        est.add_frame(k * DT_NS, _measure(_truth(k * DT_NS * 1e-9), rng))
    e0 = est.estimate()
    P0 = e0.P[[0, 3]][:, [0, 3]]  # x position and velocity
    up = est.add_frame(120 * DT_NS, None)  # 2 s without tags
    e = up.estimate
    # the mean: p + v tau (1 - exp(-t / tau)), the velocity v exp(-t / tau)
    t = (120 - 59) * DT_NS * 1e-9  # from the last frame with tags
    a = math.exp(-t / tau)
    assert e.T_world_cam.t[0] == pytest.approx(e0.T_world_cam.t[0] + e0.v_world[0] * tau * (1 - a), abs=1e-9)
    assert e.v_world[0] == pytest.approx(e0.v_world[0] * a, abs=1e-12)
    assert abs(e.T_world_cam.t[0] - e0.T_world_cam.t[0]) < 0.35 * tau  # the truth's 0.3 m/s, for tau
    # the covariance: F P F^T + Q of the continuous model d[p, v] = [v, -v / tau] dt + [0, sqrt(q)] dW
    A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
    M = np.zeros((4, 4))
    M[:2, :2], M[:2, 2:], M[2:, 2:] = -A, np.diag([0.0, q]), A.T
    E = expm(M * t)
    F = E[2:, 2:].T
    Q = F @ E[:2, 2:]
    assert e.P[[0, 3]][:, [0, 3]] == pytest.approx(F @ P0 @ F.T + Q, rel=1e-6, abs=1e-12)
    # a constant-velocity model runs on by v t (0.3 m/s for 2 s)
    cv = VisionOnlyEstimator(options=_options(accel_noise=0.5, angular_accel_noise=0.5,
                                              motion_tau_s=math.inf))
    rng = np.random.default_rng(4)
    for k in range(60):
        cv.add_frame(k * DT_NS, _measure(_truth(k * DT_NS * 1e-9), rng))
    assert cv.add_frame(120 * DT_NS, None).estimate.T_world_cam.t[0] - e0.T_world_cam.t[0] > 0.4
