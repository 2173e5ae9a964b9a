"""Region decimation by predicted tag size: large tags decimated with corners still at the truth,
a tag the decimated search misses searched at full resolution at once and for a while after."""

import cv2
import numpy as np

from core.samples import Frame
from fusion.pipeline import PipelineOptions
from fusion.tag_tracking import TrackingDetector, TrackingOptions


def _frames(sim_rig, seed, duration_s):
    rig = sim_rig("tank", seed=seed, duration_s=duration_s)
    return rig, [e for e in rig.events() if isinstance(e, Frame)]


def _truth_corners(rig, f, tag_id):
    T = f.T_world_cam_true.inverse()
    uv, _ = cv2.projectPoints(rig.tagmap.by_id()[tag_id].corners_world(), cv2.Rodrigues(T.R)[0], T.t,
                              rig.calibration.camera.K, rig.calibration.camera.dist)
    return uv.reshape(4, 2)


def _errors(rig, frames, track):
    """Per-frame detections and the corner errors against the simulator's truth, px."""
    found, errs = [], []
    for f in frames:
        dets = track.detect(f.gray, f.T_world_cam_true, 0.002, 0.001)
        found.append({d.id for d in dets})
        errs += [np.hypot(*(d.corners_px - _truth_corners(rig, f, d.id)).T) for d in dets]
    return found, np.concatenate(errs)


def test_large_tags_are_searched_decimated_with_corners_at_the_truth(sim_rig):
    rig, frames = _frames(sim_rig, 2, 2.0)
    frames = frames[::4]
    opts = PipelineOptions().detector
    cam = rig.calibration.camera
    decimated = TrackingDetector(opts, rig.tagmap, cam, TrackingOptions(full_every=10**6))
    full_res = TrackingDetector(opts, rig.tagmap, cam,
                                TrackingOptions(full_every=10**6, decimate_ladder=()))
    found_d, err_d = _errors(rig, frames, decimated)
    found_f, err_f = _errors(rig, frames, full_res)
    assert found_d == found_f and len(err_d) >= 4 * 20
    # every tag of the tank run is large: all its regions were searched decimated, none again
    assert decimated.stats.decimated == decimated.stats.regions > 0 and decimated.stats.retried == 0
    assert full_res.stats.decimated == 0
    # measured: 0.064 px RMS, 0.17 px at most (full resolution 0.059 / 0.16); a decimated quad
    # without the full-resolution edge refinement is off by a good part of a pixel
    assert np.sqrt(np.mean(err_d**2)) < 0.15 and err_d.max() < 0.5
    assert np.sqrt(np.mean(err_f**2)) < 0.15


def test_small_tags_stay_at_full_resolution(sim_rig):
    rig, frames = _frames(sim_rig, 2, 0.5)
    opts = PipelineOptions().detector
    cam = rig.calibration.camera
    small = TrackingDetector(opts, rig.tagmap, cam,
                             TrackingOptions(full_every=10**6, decimate_ladder=((1e6, 2.0),)))
    full_res = TrackingDetector(opts, rig.tagmap, cam,
                                TrackingOptions(full_every=10**6, decimate_ladder=()))
    for f in frames[::5]:
        a = small.detect(f.gray, f.T_world_cam_true, 0.002)
        b = full_res.detect(f.gray, f.T_world_cam_true, 0.002)
        assert [d.id for d in a] == [d.id for d in b]
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x.corners_px, y.corners_px)
    assert small.stats.decimated == 0 and small.stats.regions > 0


def test_a_tag_missed_decimated_is_searched_at_full_resolution_now_and_for_a_while(sim_rig):
    rig, frames = _frames(sim_rig, 2, 0.5)
    f = frames[0]
    hold = 3
    track = TrackingDetector(PipelineOptions().detector, rig.tagmap, rig.calibration.camera,
                             TrackingOptions(full_every=10**6, full_res_hold_frames=hold,
                                             decimate_ladder=((32.0, 2.0),)))
    reference = {d.id: d for d in track.detect(f.gray, f.T_world_cam_true, 0.002)}
    assert len(reference) >= 2 and track.stats.retried == 0
    faint = min(reference)
    (min_side, real), = track.rungs

    class _LosesOneTag:
        """The decimated search, blind to one tag (as murky water makes a faint tag)."""

        options = real.options

        def detect(self, gray, offset=(0, 0)):
            return [d for d in real.detect(gray, offset) if d.id != faint]

    track.rungs = [(min_side, _LosesOneTag())]
    n_regions = len(reference)
    before = track.stats.decimated
    got = {d.id: d for d in track.detect(f.gray, f.T_world_cam_true, 0.002)}
    # found all the same, at full resolution, in the same frame (no whole-frame search)
    assert set(got) == set(reference) and track.stats.retried == 1 and track.stats.full == 0
    assert np.abs(got[faint].corners_px - _truth_corners(rig, f, faint)).max() < 0.5
    assert track.stats.decimated - before == n_regions
    # the next frames search that tag at full resolution straight away, the others decimated
    for _ in range(hold):
        before = track.stats.decimated
        assert {d.id for d in track.detect(f.gray, f.T_world_cam_true, 0.002)} == set(reference)
        assert track.stats.decimated - before == n_regions - 1 and track.stats.retried == 1
    # then it is tried decimated again (and, still missed there, found at full resolution)
    track.detect(f.gray, f.T_world_cam_true, 0.002)
    assert track.stats.retried == 2


def test_a_tag_missed_on_the_coarsest_rung_is_found_on_the_next(sim_rig):
    rig, frames = _frames(sim_rig, 2, 0.5)
    f = frames[0]
    hold = 2
    ladder = ((1.0, 3.0), (0.5, 2.0))  # every tag starts at decimate 3
    track = TrackingDetector(PipelineOptions().detector, rig.tagmap, rig.calibration.camera,
                             TrackingOptions(full_every=10**6, full_res_hold_frames=hold,
                                             decimate_ladder=ladder))
    reference = {d.id: d for d in track.detect(f.gray, f.T_world_cam_true, 0.002)}
    faint = min(reference)
    (s3, d3), (s2, d2) = track.rungs
    assert (d3.options.quad_decimate, d2.options.quad_decimate) == (3.0, 2.0)
    calls = []

    class _Spy:
        def __init__(self, real, blind):
            self.real, self.blind, self.options = real, blind, real.options

        def detect(self, gray, offset=(0, 0)):
            calls.append(self.options.quad_decimate)
            return [d for d in self.real.detect(gray, offset) if d.id not in self.blind]

    track.rungs = [(s3, _Spy(d3, {faint})), (s2, _Spy(d2, set()))]
    track.region_detector = _Spy(track.region_detector, set())
    retried = track.stats.retried
    got = {d.id: d for d in track.detect(f.gray, f.T_world_cam_true, 0.002)}
    # found on the second rung in the same frame: one search at decimate 2, none at full resolution
    assert set(got) == set(reference) and track.stats.retried == retried + 1
    assert sorted(calls) == [2.0] + [3.0] * len(reference)
    assert np.abs(got[faint].corners_px - _truth_corners(rig, f, faint)).max() < 0.5
    # held on the second rung for ``hold`` frames: no search of it at decimate 3 meanwhile
    for _ in range(hold):
        calls.clear()
        track.detect(f.gray, f.T_world_cam_true, 0.002)
        assert sorted(calls) == [2.0] + [3.0] * (len(reference) - 1)


def test_decimation_options_validate():
    import pytest

    for bad in ({"decimate_ladder": ((32.0, 0.5),)}, {"decimate_ladder": ((0.0, 2.0),)},
                {"decimate_ladder": ((32.0, 2.0), (40.0, 3.0))},
                {"decimate_ladder": ((40.0, 2.0), (32.0, 2.0))},
                {"full_res_hold_frames": -1}):
        with pytest.raises(ValueError):
            TrackingOptions(**bad)
