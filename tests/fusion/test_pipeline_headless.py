"""The shared pipeline over a simulated rig: tag pose within 2 cm; tracking finds what whole frames do."""

import numpy as np

from fusion.pipeline import PipelineOptions, run_headless
from fusion.tag_tracking import TrackingOptions


class _Frozen:
    """The same events twice (rendering is the slow part; render once)."""

    def __init__(self, rig):
        self.calibration, self.tagmap = rig.calibration, rig.tagmap
        self._events = list(rig.events())

    def events(self):
        return iter(self._events)


def test_tag_pose_within_2cm_and_fused_tracks(sim_rig):
    rig = _Frozen(sim_rig("tank", seed=4, duration_s=6.0))
    res = run_headless(rig)
    errs = [np.linalg.norm(f.tag_pose.T_world_cam.t - f.truth.t) for f in res.frames if f.tag_pose]
    assert len(errs) > 0.8 * len(res.frames)
    assert max(errs) < 0.02
    acc = res.summary["accuracy"]["whole_run"]
    assert acc["fused"]["position_rmse_m"] < 0.02
    assert acc["fused"]["orientation_rmse_deg"] < 0.5
    s = res.summary
    assert s["frames"] == len(res.frames) and s["imu_samples"] > 3 * s["frames"]


def test_tracking_mode_matches_whole_frames_and_repeats(sim_rig):
    rig = _Frozen(sim_rig("tank", seed=5, duration_s=4.0))
    tracked = run_headless(rig)
    whole = run_headless(rig, options=PipelineOptions(dead_reckoning=True,
                                                      tracking=TrackingOptions(enabled=False)))
    assert [f.t_ns for f in tracked.frames] == [f.t_ns for f in whole.frames]
    same = compared = 0
    for ft, fw in zip(tracked.frames, whole.frames, strict=True):
        a, b = {d.id: d for d in ft.detections}, {d.id: d for d in fw.detections}
        same += set(a) == set(b)
        for k in set(a) & set(b):
            assert np.abs(a[k].corners_px - b[k].corners_px).max() < 0.3
            compared += 1
    assert same >= 0.95 * len(tracked.frames) and compared > 100
    ta, wa = (r.summary["accuracy"]["whole_run"]["fused"]["position_rmse_m"] for r in (tracked, whole))
    assert ta < 1.2 * wa + 1e-3
    again = run_headless(rig)
    for f1, f2 in zip(tracked.frames, again.frames, strict=True):
        assert [d.id for d in f1.detections] == [d.id for d in f2.detections]
        if f1.fused_T_world_cam is None:
            assert f2.fused_T_world_cam is None
        else:
            assert np.array_equal(f1.fused_T_world_cam.t, f2.fused_T_world_cam.t)


def test_tum_output(sim_rig, tmp_path):
    rig = _Frozen(sim_rig("bench", seed=1, duration_s=2.0))
    out = tmp_path / "est.tum"
    res = run_headless(rig, out_tum=out)
    lines = out.read_text().splitlines()
    assert len(lines) == sum(1 for f in res.frames if f.fused_T_world_cam is not None) > 0
    t, x, y, z, qx, qy, qz, qw = map(float, lines[-1].split())
    assert abs(qx * qx + qy * qy + qz * qz + qw * qw - 1) < 1e-6


def test_a_tag_moved_against_the_map_is_named(sim_rig):
    from dataclasses import replace

    from core.geometry import Pose

    rig = _Frozen(sim_rig("tank", seed=4, duration_s=6.0))
    moved = replace(rig.tagmap, tags=tuple(
        replace(t, T_world_tag=Pose(t.T_world_tag.R, t.T_world_tag.t + np.array([0.04, 0.0, 0.0])))
        if t.id == 1 else t for t in rig.tagmap.tags))
    assert run_headless(rig).summary["tags"]["suspect_moved"] == []
    named = run_headless(rig, tagmap=moved).summary["tags"]["suspect_moved"]
    assert [s["id"] for s in named] == [1]
    assert 0.02 < named[0]["offset_m"] < 0.06
