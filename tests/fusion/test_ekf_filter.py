"""PoseFilter end to end on the analytic truth harness: accuracy, latency, outages, gating, reinit, modes."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from core.geometry import Pose, rotation_angle
from fusion.filter import FilterOptions, PoseFilter
from fusion.tag_pose import TagPoseResult
from tests.fusion.ekf_truth_harness import Sample, Scenario, make_events, run_filter


def _errors(results, t_from_s: float = 0.0, mask=None):
    pos, att, nees = [], [], []
    for t_ns, up, T in results:
        e = up.estimate
        if e is None or t_ns < t_from_s * 1e9 or (mask is not None and not mask(t_ns)):
            continue
        d = e.T_world_cam.t - T.t
        pos.append(float(np.linalg.norm(d)))
        att.append(math.degrees(rotation_angle(e.T_world_cam.R.T @ T.R)))
        nees.append(float(d @ np.linalg.solve(e.P[:3, :3], d)))  # t_imu_cam = 0 here
    pos = np.array(pos)
    return float(np.sqrt(np.mean(pos**2))), float(pos.max()), float(np.sqrt(np.mean(np.square(att)))), \
        float(np.mean(nees))


@pytest.fixture(scope="module")
def outage_run():
    sc = Scenario(duration_s=16.0, outages=((7.0, 11.0),), seed=1, latency_s=0.035)
    events, traj, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5))
    return sc, f, run_filter(f, events), (cam, tm, ext, events)


def test_tracks_through_latency_and_outage(outage_run):
    sc, f, res, _ = outage_run
    rmse, mx, att, nees = _errors(res, 1.0)
    # (1.2 cm before the filter covered a datasheet BNO055: on this ideal IMU its wider bias walk
    # learns the biases less tightly)
    assert rmse < 0.02 and mx < 0.08 and att < 0.15
    assert 0.5 < nees < 6.0
    in_out = _errors(res, mask=lambda t: 7e9 <= t < 11e9)
    assert in_out[1] < 0.08  # 4 s without tags
    est = f.estimate()
    assert np.allclose(est.gyro_bias, sc.gyro_bias, atol=5e-4)
    # Bias and gain separate only over many attitudes: what must be right is the specific force
    # the filter makes of a reading at the attitude it holds, (I + K) (reading - bias).
    g_imu = est.T_world_imu.R.T @ np.array([0.0, 0.0, 9.80665])
    f_est = (np.eye(3) + est.accel_gain) @ (g_imu + np.asarray(sc.accel_bias) - est.accel_bias)
    assert np.allclose(f_est, g_imu, atol=0.01)
    st = f.status()
    assert st["state"] == "tracking" and st["reinit_count"] == 0
    assert st["counts"]["frames_too_old"] == 0
    json.dumps(st)
    json.dumps(est.to_dict())
    json.dumps(res[-1][1].to_dict())


def test_coasting_state_during_outage(outage_run):
    _, _, res, _ = outage_run
    states = {up.estimate.state for t, up, _ in res if up.estimate is not None and 8e9 < t < 10.9e9}
    assert states == {"coasting"}
    assert all(not up.accepted for t, up, _ in res if 7.1e9 < t < 11e9)


def test_latency_is_compensated():
    """The same data with frames applied 35 ms late is as good as with no latency."""
    base = Scenario(duration_s=8.0, seed=4, latency_s=0.0)
    late = replace(base, latency_s=0.035)
    out = []
    for sc in (base, late):
        events, _, cam, tm, ext = make_events(sc)
        res = run_filter(PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5)), events)
        out.append(_errors(res, 1.0))
    assert out[1][0] < 1.1 * out[0][0] + 1e-4
    assert out[1][2] < 1.1 * out[0][2] + 0.005


def test_pose_measurement_mode_tracks():
    sc = Scenario(duration_s=8.0, seed=2)
    events, _, cam, tm, ext = make_events(sc)
    res = run_filter(PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5, tag_measurement="pose")),
                     events)
    rmse, mx, att, _ = _errors(res, 1.0)
    assert rmse < 0.015 and att < 0.2


def test_ambiguous_single_tag_does_not_initialise():
    sc = Scenario(duration_s=1.0, seed=0)
    _, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext)
    for k in range(20):
        f.add_imu(Sample(k * 10_000_000, np.array([0.0, 0.0, 9.80665]), np.zeros(3)))
    tp = TagPoseResult(Pose.identity(), (3,), 0.3, np.eye(6) * 1e-6, ambiguity=0.9)
    up = f.add_frame(150_000_000, [], tp)
    assert not up.accepted and "ambiguous" in up.reason
    assert f.estimate() is None and f.status()["state"] == "initializing"


def test_divergence_reinitialises_and_says_so():
    """After 4 s the filter's tag map is moved 0.6 m: the gate rejects the tags, then it reinitialises."""
    sc = Scenario(duration_s=8.0, seed=3)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5))
    shift = np.array([0.6, 0.0, 0.0])
    moved = replace(tm, tags=tuple(replace(t, T_world_tag=Pose(t.T_world_tag.R, t.T_world_tag.t + shift))
                                   for t in tm.tags))
    late = []
    for ev in events:
        if ev[0] == "imu":
            f.add_imu(ev[1])
            continue
        _, t_ns, dets, tp, _ = ev
        if t_ns >= 4e9:
            f.tagmap = moved
            if tp is not None:
                tp = replace(tp, T_world_cam=Pose(tp.T_world_cam.R, tp.T_world_cam.t + [0.6, 0, 0]))
            late.append(f.add_frame(t_ns, dets, tp))
        else:
            f.add_frame(t_ns, dets, tp)
    reasons = [u.reason for u in late]
    assert reasons[:5].count("all_tags_gated") + reasons[:5].count("gate") == 5
    first = next(i for i, u in enumerate(late) if u.reinitialized)
    assert first == FilterOptions().divergence_frames - 1
    assert all(u.accepted for u in late[first + 1:] if u.n_corners)
    st = f.status()
    assert st["reinit_count"] == 1 and "failed the gate" in st["reinit_reason"]
    last = next(ev for ev in reversed(events) if ev[0] == "frame")
    assert late[-1].t_ns == last[1] and late[-1].estimate is not None
    assert np.linalg.norm(late[-1].estimate.T_world_cam.t - (last[4].t + [0.6, 0, 0])) < 0.05


def test_bad_imu_samples_are_counted_not_fatal():
    sc = Scenario(duration_s=2.0, seed=0)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext)
    run_filter(f, events)
    n = f.status()["counts"]["imu"]
    f.add_imu(Sample(0, np.array([np.nan, 0, 0]), np.zeros(3)))  # NaN
    f.add_imu(Sample(1_000_000, np.array([0.0, 0, 9.8]), np.zeros(3)))  # out of order
    c = f.status()["counts"]
    assert c["imu"] == n and c["imu_out_of_order"] == 2
    dets = next(ev for ev in reversed(events) if ev[0] == "frame")[2]
    assert dets
    too_old = c["frames_too_old"]
    up = f.add_frame(0, dets, None)  # older than the history kept
    assert not up.accepted and up.reason == "too_old"
    assert f.status()["counts"]["frames_too_old"] == too_old + 1


def test_imu_only_mode_and_roll_pitch_attitude():
    """With tag updates off, the BNO055's roll/pitch keeps the tilt; yaw still drifts."""
    sc = Scenario(duration_s=10.0, seed=5, with_quat=True, gyro_bias=(0.01, -0.01, 0.008))
    events, traj, cam, tm, ext = make_events(sc)
    tilt = {}
    for src in ("off", "roll_pitch"):
        f = PoseFilter(cam, tm, ext, FilterOptions(tag_updates=False, attitude_source=src))
        res = run_filter(f, events)
        est = f.estimate()
        assert est.state in ("coasting", "lost")  # sigma grows past lost_sigma_m without tags
        R_true = traj.R(est.t_ns * 1e-9)
        z_err = math.degrees(math.acos(np.clip((est.T_world_imu.R @ R_true.T)[2, 2], -1, 1)))
        tilt[src] = z_err
        assert all(u.reason == "tag_updates_off" for _, u, _ in res[5:])
    assert tilt["roll_pitch"] < 0.5 * tilt["off"], tilt


def test_full_attitude_learns_the_yaw_offset():
    sc = Scenario(duration_s=10.0, seed=6, with_quat=True)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions(attitude_source="full", pixel_sigma_px=0.5))
    res = run_filter(f, events)
    assert f.status()["yaw_offset_rad"] == pytest.approx(-0.7, abs=0.01)
    assert f.status()["counts"]["attitude_updates"] > 50
    assert _errors(res, 1.0)[2] < 0.2


def test_options_validate():
    with pytest.raises(ValueError, match="attitude_source"):
        FilterOptions(attitude_source="compass")
    with pytest.raises(ValueError, match="gate_probability"):
        FilterOptions(gate_probability=1.5)


def test_coasting_counts_seconds_since_the_last_tag_and_then_says_lost(outage_run):
    _, _, res, _ = outage_run
    coast = [(t, up.estimate) for t, up, _ in res if up.estimate is not None and 7.6e9 < t < 10.9e9]
    assert {e.state for _, e in coast} == {"coasting"}
    for t, e in coast:  # the outage began at 7.0 s: the last accepted tag is just before it
        assert e.seconds_since_tag == pytest.approx((t - 7.0e9) * 1e-9, abs=0.1)
    after = [up.estimate for t, up, _ in res if up.estimate is not None and t > 11.5e9]
    assert after[-1].state == "tracking" and after[-1].seconds_since_tag < 0.1
    assert after[-1].reset_count == 1  # initialised once, never reinitialised
    # with no tags after the fix the covariance grows until the state is "lost"
    sc = Scenario(duration_s=40.0, seed=2)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions(tag_updates=False, lost_sigma_m=0.5))
    run_filter(f, events)
    st = f.status()
    assert st["state"] == "lost" and st["seconds_since_tag"] > 30


def test_a_single_tag_that_disagrees_with_the_prediction_does_not_reinitialise():
    """After a long IMU gap a reinitialisation is due; a lone tag pose 0.8 m off the prediction
    (the wrong IPPE solution, say) is refused however clear its ambiguity ratio, and the state
    waits for one that agrees."""
    sc = Scenario(duration_s=4.0, seed=4)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5))
    run_filter(f, events)
    f._needs_reinit = "test"
    last = next(ev for ev in reversed(events) if ev[0] == "frame")
    _, t_ns, dets, tp, _ = last
    one = TagPoseResult(T_world_cam=Pose(tp.T_world_cam.R, tp.T_world_cam.t + [0.8, 0.0, 0.0]),
                        tag_ids=tp.tag_ids[:1], reproj_rms_px=0.3, cov_cam=tp.cov_cam, ambiguity=0.01)
    assert not f._good_fix(one, f._hist[-1])
    assert f._good_fix(replace(one, T_world_cam=tp.T_world_cam), f._hist[-1])
    assert not f._good_fix(replace(one, T_world_cam=tp.T_world_cam), None)  # diverged: no lone tag
    assert f._good_fix(replace(one, tag_ids=(1, 2)), None)


def test_a_fix_whose_tags_fit_no_one_pose_initialises_widened():
    """A map off by centimetres: every tag fits, no one pose fits them all. Such a fix of several
    tags (re)initialises the filter with its covariance widened by its misfit; a worse misfit,
    or too few tags, is refused as before."""
    sc = Scenario(duration_s=2.0, seed=4)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5))
    run_filter(f, events)
    _, t_ns, dets, tp, _ = next(ev for ev in reversed(events) if ev[0] == "frame")
    three = replace(tp, tag_ids=(1, 2, 3), reproj_rms_px=1.0)
    assert f._fix_widening(three) == 1.0
    assert f._fix_widening(replace(three, reproj_rms_px=7.0)) == pytest.approx(14.0)  # 2 x 7 px / 1 px
    assert f._fix_widening(replace(three, reproj_rms_px=13.0)) is None
    assert f._fix_widening(replace(three, tag_ids=(1, 2), reproj_rms_px=7.0)) is None
    assert f._good_fix(replace(three, reproj_rms_px=7.0), None)
    assert not f._good_fix(replace(three, tag_ids=(1, 2), reproj_rms_px=7.0), None)
    P1 = f._initial_covariance(f._hist[-1].x, three)
    P7 = f._initial_covariance(f._hist[-1].x, three, f._fix_widening(replace(three, reproj_rms_px=7.0)))
    # the fix's own part of the position covariance grows 14^2 times (a 5 mm floor is added to both)
    from fusion.state import P_SL

    fix = np.trace(P1[P_SL, P_SL]) - 3 * 0.005**2
    assert np.trace(P7[P_SL, P_SL]) - 3 * 0.005**2 == pytest.approx(196 * fix, rel=0.05)
    g = PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5))
    up = g._initialize(g._offset_ns + t_ns, replace(three, reproj_rms_px=7.0), t_ns, 0.0, reinit=False)
    assert up.accepted and up.reason == "initialized"
    up = PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5))._initialize(
        t_ns, replace(three, reproj_rms_px=13.0), t_ns, 0.0, reinit=False)
    assert not up.accepted and "reprojection 13.0 px" in up.reason


def _check_gain_states(sensor: str, M: tuple, seed: int) -> None:
    """A 24 s run with the ``sensor``'s (``accel`` or ``gyro``) sensitivity errors ``M`` and a 4 s
    outage, once with that sensor's gain states alone and once with none: with them the outage's
    worst error is under 0.7x, the whole run consistent and the states moved toward ``-M``."""
    other = "gyro" if sensor == "accel" else "accel"
    sc = Scenario(duration_s=24.0, outages=((18.0, 22.0),), seed=seed, motion_scale=1.5,
                  **{f"{sensor}_gain_error": M})
    events, _, cam, tm, ext = make_events(sc)
    on = FilterOptions(pixel_sigma_px=0.5)
    on = replace(on, noise=replace(on.noise, **{f"{other}_gain_prior": 0.0}))  # these states alone
    off = replace(on, noise=replace(on.noise, **{f"{sensor}_gain_prior": 0.0}))
    runs = {}
    for name, opts in (("gains", on), ("no gains", off)):
        f = PoseFilter(cam, tm, ext, opts)
        res = run_filter(f, events)
        runs[name] = (_errors(res, mask=lambda t: 18e9 <= t < 22e9), _errors(res, 1.0), f.estimate())
    (out_on, whole_on, est), (out_off, _, est_off) = runs["gains"], runs["no gains"]
    gain, gain_off = getattr(est, f"{sensor}_gain"), getattr(est_off, f"{sensor}_gain")
    assert np.all(gain_off == 0.0)  # a zero prior leaves the states inert
    assert out_on[1] < 0.7 * out_off[1], (out_on, out_off)
    assert 0.3 < whole_on[3] < 6.0  # position NEES
    assert np.abs(gain + np.array(M)).max() < np.abs(np.array(M)).max()  # moved toward -M


def test_accelerometer_gain_states_follow_scale_and_cross_axis_errors():
    """A BNO055's ~1 % scale-factor and cross-axis errors act on gravity as a bias that moves with
    every turn. With the gain states the filter learns them while tags are in view and coasts
    through an outage with a smaller error than without them, and stays consistent."""
    _check_gain_states("accel", ((0.015, -0.01, 0.008), (0.006, -0.012, 0.01), (-0.009, 0.011, 0.014)), 4)


def test_gyroscope_gain_states_follow_scale_and_cross_axis_errors():
    """The gyroscope's ~1 % scale-factor and cross-axis errors tilt the attitude by a fraction of
    every turn, and a tilt turns gravity into acceleration while coasting. With its gain states the
    filter learns them while tags are in view and coasts through an outage with a smaller error than
    without them, and stays consistent."""
    _check_gain_states("gyro", ((0.012, -0.01, 0.008), (0.009, -0.014, 0.01), (-0.011, 0.006, 0.013)), 5)
