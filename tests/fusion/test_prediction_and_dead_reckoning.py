"""The cheap look-ups beside the filter: its camera prediction for tracking, the IMU-only dead
reckoner, and per-tag gating with one bad tag among good ones."""

from __future__ import annotations

import numpy as np

from core.geometry import Pose
from fusion.dead_reckoning import DeadReckoner
from fusion.filter import FilterOptions, PoseFilter
from fusion.state import DIM, NominalState
from fusion.update_tags import CornerNoise, corner_observations, tag_corner_update
from tests.fusion.ekf_truth_harness import Sample, Scenario, make_events, run_filter

G = 9.80665


def test_dead_reckoner_integrates_and_interpolates():
    x0 = NominalState.from_pose(Pose.identity())
    a = np.array([0.2, 0.0, G])  # specific force: 0.2 m/s^2 along x, gravity held up
    w = np.zeros(3)
    off_ns = 5_000_000  # t_imu = t_cam + 5 ms
    dr = DeadReckoner(0, x0, a, w, G, Pose.identity(), time_offset_ns=off_ns)
    for k in range(1, 101):
        dr.add_imu(Sample(k * 10_000_000, a, w))
    p = dr.camera_pose_at(1_000_000_000 - off_ns).t  # IMU time 1.0 s
    assert abs(p[0] - 0.5 * 0.2 * 1.0**2) < 1e-9 and abs(p[1]) < 1e-12 and abs(p[2]) < 1e-9
    mid = dr.camera_pose_at(995_000_000 - off_ns).t  # between two samples: integrated, not held
    assert abs(mid[0] - 0.5 * 0.2 * 0.995**2) < 1e-9
    assert dr.camera_pose_at(-off_ns - 1) is None  # before the history
    assert dr.camera_pose_at(1_050_000_000 - off_ns) is not None  # held past the last sample
    assert dr.camera_pose_at(1_200_000_000 - off_ns) is None  # ... but not for long
    dr.add_imu(Sample(50, a, w))  # older than the last: ignored
    dr.add_imu(Sample(2_000_000_000, np.array([np.nan, 0, 0]), w))  # non-finite: ignored
    assert abs(dr.camera_pose_at(1_000_000_000 - off_ns).t[0] - 0.1) < 1e-9


def test_filter_prediction_for_tracking():
    sc = Scenario(duration_s=4.0, seed=2, latency_s=0.03)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext, FilterOptions(pixel_sigma_px=0.5))
    assert f.predict_camera(0) is None  # not initialised
    results = run_filter(f, events)
    t_ns, _, T_true = results[-1]
    T_pred, sig_p, sig_att = f.predict_camera(t_ns)
    assert np.linalg.norm(T_pred.t - T_true.t) < 0.01
    assert 0 < sig_p < 0.05 and 0 < sig_att < np.radians(0.5)
    last_imu = max(ev[1].t_ns for ev in events if ev[0] == "imu")
    assert f.predict_camera(last_imu + 50_000_000) is not None  # held for max_imu_gap_s
    assert f.predict_camera(last_imu + 500_000_000) is None
    f._needs_reinit = "test"
    assert f.predict_camera(t_ns) is None  # no prediction while a reinitialisation is due


def test_one_bad_tag_is_gated_alone():
    from fusion.benchmark import _bench_setup
    from fusion.update_tags import predict_corners

    camera, tagmap, ext, T_world_cam = _bench_setup()
    x = NominalState.from_pose(T_world_cam @ ext.T_imu_cam.inverse())
    P = np.eye(DIM) * 1e-6
    obj = np.concatenate([t.corners_world() for t in tagmap.tags])
    uv, _, _ = predict_corners(x, ext.T_imu_cam, camera, obj)
    uv = uv.reshape(-1, 4, 2)

    class _D:
        def __init__(self, i, c):
            self.id, self.corners_px = i, c

    dets = [_D(t.id, uv[i] + (20.0 if t.id == 2 else 0.0)) for i, t in enumerate(tagmap.tags)]
    res = tag_corner_update(x, P, corner_observations(dets, tagmap), camera, ext.T_imu_cam, CornerNoise(0.5))
    assert res.accepted and res.n_rejected_tags == 1
    assert res.n_tags == len(tagmap.tags) - 1 and res.n_corners == 4 * res.n_tags


def test_a_frame_ahead_of_the_imu_loses_no_sample():
    """IMU to 1.0 s, then a frame exposed at 1.045 s, then the IMU samples of 1.01-1.04 s: they go in
    before the frame's point, which is re-applied on them."""
    sc = Scenario(duration_s=3.0, seed=1)
    events, _, cam, tm, ext = make_events(sc)
    f = PoseFilter(cam, tm, ext)
    for ev in events:
        t = ev[1].t_ns if ev[0] == "imu" else ev[1]
        if t > 1.0e9:
            break
        f.add_imu(ev[1]) if ev[0] == "imu" else f.add_frame(ev[1], ev[2], ev[3])
    ahead = min((ev for ev in events if ev[0] == "frame" and ev[1] > 1.04e9), key=lambda ev: ev[1])
    up = f.add_frame(ahead[1], ahead[2], ahead[3])
    assert up.accepted and up.latency_s < 0
    n_imu = f.status()["counts"]["imu"]
    later = [ev[1] for ev in events if ev[0] == "imu" and 1.0e9 < ev[1].t_ns < 1.5e9]
    for s in later:
        f.add_imu(s)
    c = f.status()["counts"]
    assert c["imu_out_of_order"] == 0 and c["imu"] == n_imu + len(later)
    f.add_imu(later[2])  # a true repeat is still out of order
    assert f.status()["counts"]["imu_out_of_order"] == 1
    e = f.estimate_at(ahead[1])
    assert np.linalg.norm(e.T_world_cam.t - ahead[4].t) < 0.01
