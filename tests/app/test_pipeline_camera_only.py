"""Camera-only runs through the shared pipeline: the vision-only estimator against the simulator's
truth, an IMU that starts late and dies, and a tag16h5 run."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.pipeline import run_headless


class _Frozen:
    """Events rendered once."""

    def __init__(self, rig):
        self.calibration, self.tagmap = rig.calibration, rig.tagmap
        self._events = list(rig.events())

    def events(self):
        return iter(self._events)


def _jitter(ps: np.ndarray) -> float:
    """RMS second difference of a track, m: what a smoother track has less of."""
    return float(np.sqrt(np.mean(np.sum(np.diff(ps, 2, axis=0) ** 2, axis=1))))


@pytest.mark.slow  # > 10 s on a loaded 2-core host; make test runs it
def test_camera_only_run_is_vision_only_within_1_5x_tags_and_smoother(sim_rig):
    rig = _Frozen(sim_rig("tank", seed=2, duration_s=8.0, fps=15.0, imu=False))
    res = run_headless(rig)
    s = res.summary
    assert s["imu"] == "none" and s["imu_samples"] == 0 and s["estimator"] == "vision_only"
    assert s["vision_only_frames"] == s["frames"]
    assert s["frames_with_estimate"] >= 0.95 * s["frames"]
    assert s["mode_changes"][0]["why"] == "no IMU samples"
    both = [f for f in res.frames if f.tag_pose is not None and f.fused_T_world_cam is not None]
    assert len(both) >= 0.9 * len(res.frames)
    assert {f.fused_state for f in both} == {"vision_only"}
    tag_err = np.array([np.linalg.norm(f.tag_pose.T_world_cam.t - f.truth.t) for f in both])
    est_err = np.array([np.linalg.norm(f.fused_T_world_cam.t - f.truth.t) for f in both])
    for q in (50, 90):
        assert np.percentile(est_err, q) <= 1.5 * np.percentile(tag_err, q)
    est_track = np.array([f.fused_T_world_cam.t for f in both])
    tag_track = np.array([f.tag_pose.T_world_cam.t for f in both])
    truth_track = np.array([f.truth.t for f in both])
    # smoother: less frame-to-frame jitter about the (smooth) true path than the raw tag poses
    assert _jitter(est_track - truth_track) < 0.8 * _jitter(tag_track - truth_track)


def test_imu_that_starts_late_and_dies_switches_the_estimator(sim_rig):
    rig = _Frozen(sim_rig("bench", seed=1, duration_s=7.0, fps=15.0, imu_from_s=2.0, imu_until_s=4.5))
    res = run_headless(rig)
    s = res.summary
    modes = [(c["mode"], c["why"].split(" for")[0]) for c in s["mode_changes"]]
    assert modes == [("vision_only", "no IMU samples"), ("ekf", "IMU samples arrive"),
                     ("vision_only", "IMU silent")]
    assert s["imu"] == "partial" and 0 < s["vision_only_frames"] < s["frames"]
    t0 = res.frames[0].t_ns
    by_mode = {(f.t_ns - t0) * 1e-9: f.mode for f in res.frames}
    assert all(m == "vision_only" for t, m in by_mode.items() if t < 1.9 or t > 5.1)
    assert all(m == "ekf" for t, m in by_mode.items() if 2.1 < t < 4.5)
    with_pose = [f for f in res.frames if f.fused_T_world_cam is not None]
    assert len(with_pose) >= 0.95 * len(res.frames)
    errs = [np.linalg.norm(f.fused_T_world_cam.t - f.truth.t) for f in with_pose]
    assert max(errs) < 0.03  # no jump at either switch


def test_tag16h5_run_fuses(sim_rig):
    rig = _Frozen(sim_rig("extrinsics", seed=0, duration_s=4.0, fps=15.0, family="tag16h5"))
    res = run_headless(rig)
    assert rig.tagmap.family == "tag16h5"
    assert res.summary["imu"] == "bno055" and res.summary["frames_with_pose"] >= 0.95 * res.summary["frames"]
    assert res.summary["accuracy"]["whole_run"]["fused"]["position_rmse_m"] < 0.01
