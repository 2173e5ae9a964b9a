"""Tracking-mode detection: the same tags and corners as a whole-frame search, and whole frames
whenever the prediction cannot be trusted."""

import numpy as np

from drivers.sources import Frame
from fusion.detect import DetectorOptions, TagDetector
from fusion.geometry import Pose
from fusion.tag_tracking import TrackingDetector, TrackingOptions


def _frames(sim_rig, seed, duration_s):
    rig = sim_rig("tank", seed=seed, duration_s=duration_s)
    return rig, [e for e in rig.events() if isinstance(e, Frame)]


def test_regions_match_full_frame(sim_rig):
    rig, frames = _frames(sim_rig, 2, 2.0)
    opts = DetectorOptions(quad_decimate=3.0)
    full = TagDetector(opts)
    track = TrackingDetector(opts, rig.tagmap, rig.calibration.camera, TrackingOptions(full_every=10**6))
    compared = 0
    for f in frames[::3]:
        a = {d.id: d for d in full.detect(f.gray)}
        b = {d.id: d for d in track.detect(f.gray, f.T_world_cam_true, 0.005)}
        assert set(b) == set(a)
        for k in a:
            assert np.abs(a[k].corners_px - b[k].corners_px).max() < 0.3
            compared += 1
    assert compared >= 20
    assert track.stats.regions > 0 and track.stats.full < len(frames[::3]) // 2


def test_whole_frame_when_the_prediction_cannot_be_trusted(sim_rig):
    rig, frames = _frames(sim_rig, 2, 0.5)
    f = frames[0]
    track = TrackingDetector(DetectorOptions(quad_decimate=3.0), rig.tagmap, rig.calibration.camera,
                             TrackingOptions(full_every=3))
    track.detect(f.gray, f.T_world_cam_true, 1.0)  # uncertain
    track.detect(f.gray, None, None)  # no prediction
    assert track.stats.full == 2
    looking_away = Pose(f.T_world_cam_true.R @ np.diag([1.0, -1.0, -1.0]), f.T_world_cam_true.t)
    track.detect(f.gray, looking_away, 0.001)  # no tag predicted in view: it may be anywhere
    assert track.stats.full == 3
    track.detect(f.gray, f.T_world_cam_true, 0.001)
    track.detect(f.gray, f.T_world_cam_true, 0.001)
    assert track.stats.full == 3 and track.stats.regions > 0
    track.detect(f.gray, f.T_world_cam_true, 0.001)  # full_every
    assert track.stats.full == 4


def test_a_missed_tag_makes_the_next_frame_whole(sim_rig):
    rig, frames = _frames(sim_rig, 2, 0.5)
    f = frames[0]
    track = TrackingDetector(DetectorOptions(quad_decimate=3.0), rig.tagmap, rig.calibration.camera,
                             TrackingOptions(full_every=10**6))
    n = len(track.detect(f.gray, f.T_world_cam_true, 0.001))
    assert n > 0 and track.stats.full == 0
    blank = np.full_like(f.gray, 128)  # every predicted tag missed
    assert track.detect(blank, f.T_world_cam_true, 0.001) == []
    assert track.stats.full == 0
    track.detect(f.gray, f.T_world_cam_true, 0.001)
    assert track.stats.full == 1
