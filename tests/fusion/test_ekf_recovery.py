"""Recovery: after a long IMU silence or a runaway state, the filter reinitialises at the next fix."""

from __future__ import annotations

import numpy as np

from fusion.filter import FilterOptions, PoseFilter
from tests.fusion.ekf_truth_harness import Scenario, make_events


def test_long_imu_gap_reinitialises_at_the_next_fix():
    sc = Scenario(duration_s=6.0, seed=5)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions())
    ups = []
    for ev in events:
        if ev[0] == "imu":
            if 3.0e9 <= ev[1].t_ns < 4.2e9:
                continue  # the UART went silent for 1.2 s
            f.add_imu(ev[1])
        else:
            _, t_ns, dets, tp, truth = ev
            if 3.0e9 <= t_ns < 4.2e9:
                continue
            ups.append((t_ns, f.add_frame(t_ns, dets, tp), truth))
    after = [(t, u, tr) for t, u, tr in ups if t >= 4.2e9]
    assert after[0][1].reinitialized or after[1][1].reinitialized
    st = f.status()
    assert st["reinit_count"] == 1 and "IMU gap" in st["reinit_reason"]
    t, u, truth = after[-1]
    assert np.linalg.norm(u.estimate.T_world_cam.t - truth.t) < 0.02


def test_a_starved_hosts_imu_gap_widens_the_covariance_and_keeps_the_filter():
    """A 0.6 s hole in the IMU stream (a loaded CPU): no reinitialisation; the position's
    covariance widens by what the rig may have done meanwhile, and the next fixes pull it back."""
    sc = Scenario(duration_s=6.0, seed=5)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions())
    sig_before = sig_after = None
    ups = []
    for ev in events:
        if ev[0] == "imu":
            if 3.0e9 <= ev[1].t_ns < 3.6e9:
                continue
            f.add_imu(ev[1])
            if ev[1].t_ns >= 3.6e9 and sig_after is None:
                sig_after = np.linalg.norm(f.estimate_at(ev[1].t_ns).sigma_position_m)
        else:
            _, t_ns, dets, tp, truth = ev
            if 3.0e9 <= t_ns < 3.6e9:
                continue
            if t_ns < 3.0e9:
                sig_before = np.linalg.norm(f.add_frame(t_ns, dets, tp).estimate.sigma_position_m)
                continue
            ups.append((t_ns, f.add_frame(t_ns, dets, tp), truth))
    assert f.status()["reinit_count"] == 0
    assert sig_after > 10 * sig_before and sig_after > 0.1  # 1 m/s^2 held for 0.6 s: 18 cm
    t, u, truth = ups[-1]
    assert np.linalg.norm(u.estimate.T_world_cam.t - truth.t) < 0.02


def _start_from_one_tag(offset_m: float, sigma_m: float):
    """A filter begun from one tag's pose ``offset_m`` off along x that claims ``sigma_m``, then
    the frames to come; returns (filter, the next frame with 2+ tags and its update, the truth)."""
    from dataclasses import replace

    from core.geometry import Pose

    sc = Scenario(duration_s=2.0, seed=4)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions())
    started = False
    for ev in events:
        if ev[0] == "imu":
            f.add_imu(ev[1])
            continue
        _, t_ns, dets, tp, truth = ev
        if tp is None:
            continue
        if not started:
            one = tp.tag_ids[0]
            off = Pose(tp.T_world_cam.R, tp.T_world_cam.t + np.array([offset_m, 0.0, 0.0]))
            lone = replace(tp, T_world_cam=off,
                           tag_ids=(one,), cov_cam=np.diag([1e-4] * 3 + [sigma_m**2] * 3), ambiguity=0.0,
                           residuals_px=None)
            up = f.add_frame(t_ns, [d for d in dets if d.id == one], lone)
            assert up.reason == "initialized"
            started = True
            continue
        if tp.n_tags >= 2:
            return f, f.add_frame(t_ns, dets, tp), truth
    raise AssertionError("no frame of two or more tags")


def test_a_state_begun_from_one_tag_far_off_starts_again_from_a_fix_of_more_tags():
    """An update linearised 60 cm from the truth cannot mend the state; the fix of more tags, which
    the state contradicts beyond both covariances, is taken as the start instead."""
    f, up, truth = _start_from_one_tag(0.6, 0.02)
    assert up.reinitialized and "contradicts the state begun from 1 tag" in f.status()["reinit_reason"]
    assert np.linalg.norm(up.estimate.T_world_cam.t - truth.t) < 0.02
    # a lone tag's pose that was right: the fix of more tags agrees, and is an update
    f, up, truth = _start_from_one_tag(0.0, 0.02)
    assert up.accepted and not up.reinitialized and f.status()["reinit_count"] == 0
    # ... and one whose covariance says it may be that far off: an update too
    f, up, truth = _start_from_one_tag(0.6, 0.5)
    assert not up.reinitialized and f.status()["reinit_count"] == 0
