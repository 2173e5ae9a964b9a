"""Tracking-mode detection: the same tags and corners as a whole-frame search, and whole frames
whenever the prediction cannot be trusted."""

import numpy as np

from core.geometry import Pose
from core.samples import Frame
from fusion.detect import DetectorOptions, TagDetector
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
    track.detect(f.gray, f.T_world_cam_true, 1.0)  # uncertain position
    track.detect(f.gray, f.T_world_cam_true, 0.001, 0.1)  # uncertain attitude
    track.detect(f.gray, None, None)  # no prediction
    assert track.stats.full == 3
    track.stats.full = 2
    looking_away = Pose(f.T_world_cam_true.R @ np.diag([1.0, -1.0, -1.0]), f.T_world_cam_true.t)
    track.detect(f.gray, looking_away, 0.001)  # no tag predicted in view: it may be anywhere
    assert track.stats.full == 3
    track.detect(f.gray, f.T_world_cam_true, 0.001)
    track.detect(f.gray, f.T_world_cam_true, 0.001)
    assert track.stats.full == 3 and track.stats.regions > 0
    track.detect(f.gray, f.T_world_cam_true, 0.001)  # full_every
    assert track.stats.full == 4


def test_a_missed_tag_beside_found_ones_is_searched_again_not_the_whole_frame(sim_rig):
    rig, frames = _frames(sim_rig, 2, 0.5)
    f = frames[0]
    track = TrackingDetector(DetectorOptions(quad_decimate=3.0), rig.tagmap, rig.calibration.camera,
                             TrackingOptions(full_every=10**6))
    full = TagDetector(DetectorOptions(quad_decimate=3.0)).detect(f.gray)
    assert len(track.detect(f.gray, f.T_world_cam_true, 0.001)) == len(full) > 1
    assert track.stats.full == 0 and track.stats.enhanced == 0
    # one tag blanked out of the image: its region finds nothing, nor does the contrast-stretched
    # second look; the others confirm the prediction, so the frame is not searched whole
    d = full[0]
    x0, y0 = np.floor(d.corners_px.min(axis=0)).astype(int) - 2
    x1, y1 = np.ceil(d.corners_px.max(axis=0)).astype(int) + 3
    img = f.gray.copy()
    img[y0:y1, x0:x1] = 128
    got = track.detect(img, f.T_world_cam_true, 0.001)
    assert track.stats.full == 0 and track.stats.researched == 0
    assert track.stats.enhanced == 1 and track.stats.recovered == 0
    assert {g.id for g in got} == {x.id for x in full} - {d.id}
    # it comes back
    assert len(track.detect(f.gray, f.T_world_cam_true, 0.001)) == len(full)


def test_a_faint_tag_is_found_by_the_contrast_stretched_search(sim_rig):
    rig, frames = _frames(sim_rig, 2, 0.5)
    f = frames[0]
    track = TrackingDetector(DetectorOptions(quad_decimate=3.0), rig.tagmap, rig.calibration.camera,
                             TrackingOptions(full_every=10**6))
    full = TagDetector(DetectorOptions(quad_decimate=3.0)).detect(f.gray)
    d = full[0]
    x0, y0 = np.floor(d.corners_px.min(axis=0)).astype(int) - 6
    x1, y1 = np.ceil(d.corners_px.max(axis=0)).astype(int) + 7
    img = f.gray.copy()
    # the tag's patch squeezed to a few grey levels: the plain search misses it, the stretched finds it
    patch = img[y0:y1, x0:x1].astype(float)
    img[y0:y1, x0:x1] = (120 + (patch - patch.mean()) * 0.015).round().astype(np.uint8)
    plain = TagDetector(DetectorOptions(quad_decimate=1.0)).detect(img[y0:y1, x0:x1])
    assert d.id not in {p.id for p in plain}
    got = track.detect(img, f.T_world_cam_true, 0.001)
    assert d.id in {g.id for g in got} and track.stats.recovered == 1 and track.stats.full == 0


def test_nothing_where_tags_were_predicted_sends_the_frame_whole(sim_rig):
    rig, frames = _frames(sim_rig, 2, 0.5)
    f = frames[0]
    track = TrackingDetector(DetectorOptions(quad_decimate=3.0), rig.tagmap, rig.calibration.camera,
                             TrackingOptions(full_every=10**6))
    track.detect(f.gray, f.T_world_cam_true, 0.001)
    flat = np.full_like(f.gray, 128)
    track.detect(flat, f.T_world_cam_true, 0.001)
    assert track.stats.full == 1 and track.stats.researched == 1
    # the whole frame did not show them either: the next frames stay on regions
    regions = track.stats.regions
    track.detect(flat, f.T_world_cam_true, 0.001)
    assert track.stats.full == 1 and track.stats.regions > regions


def test_an_unexpected_tag_does_not_hide_a_missing_one(sim_rig):
    """Regions that find as many tags as were predicted, but other ids (an unmapped tag, a
    neighbour): the predicted ones are still missing, so the frame is searched whole."""
    from fusion.detect import Detection

    rig, frames = _frames(sim_rig, 2, 0.5)
    f = frames[0]
    track = TrackingDetector(DetectorOptions(quad_decimate=3.0), rig.tagmap, rig.calibration.camera,
                             TrackingOptions(full_every=10**6))
    ids, boxes, _ = track._predict(f.gray.shape, f.T_world_cam_true, 0.001, 0.0)
    assert len(ids) >= 2
    calls = iter(range(100, 200))
    c = np.array([[10.0, 10.0], [20.0, 10.0], [20.0, 20.0], [10.0, 20.0]])

    class _OtherIds:
        options = track.detector.options

        def detect(self, gray, offset=(0, 0)):
            if gray.shape == f.gray.shape:
                return []  # the whole-frame search
            return [Detection(next(calls), c, c.mean(axis=0), 0, 100.0)]

    track.detector = track.region_detector = _OtherIds()
    track.rungs = [(side, _OtherIds()) for side, _ in track.rungs]
    track.detect(f.gray, f.T_world_cam_true, 0.001)
    assert track.stats.researched == 1 and track.stats.full == 1


def test_margin_must_clear_the_detector_border():
    import pytest

    from calibration_store.schema import CameraCalibration, TagMap

    with pytest.raises(ValueError, match="min_border_px"):
        TrackingDetector(DetectorOptions(min_border_px=4.0), TagMap(), CameraCalibration(),
                         TrackingOptions(margin_px=4))


def test_a_region_budget_searches_a_few_tags_a_frame_and_each_in_turn(sim_rig):
    rig, frames = _frames(sim_rig, 3, 3.0)
    opts = DetectorOptions(quad_decimate=3.0)
    everything = TrackingDetector(opts, rig.tagmap, rig.calibration.camera, TrackingOptions(full_every=10**6))
    budget = TrackingDetector(opts, rig.tagmap, rig.calibration.camera,
                              TrackingOptions(full_every=10**6, max_regions=2))
    views = [{d.id for d in everything.detect(f.gray, f.T_world_cam_true, 0.001)} for f in frames[::5]]
    k0 = 5 * next(k for k, v in enumerate(views) if len(v) >= 4)  # more tags in view than the budget
    in_view = views[k0 // 5]
    seen: dict[int, int] = {}
    for k, f in enumerate(frames[k0:k0 + 4]):
        regions = budget.stats.regions
        found = budget.detect(f.gray, f.T_world_cam_true, 0.001)
        assert budget.stats.regions - regions == 2 and len(found) == 2
        for d in found:
            seen[d.id] = k
    # the tags searched longest ago go first: within a few frames every tag in view was measured
    assert in_view <= set(seen), (in_view, seen)
    assert budget.stats.budgeted > 0
    # the same corners as without the budget, where both searched
    f = frames[k0 + 4]
    a = {d.id: d for d in everything.detect(f.gray, f.T_world_cam_true, 0.001)}
    for d in budget.detect(f.gray, f.T_world_cam_true, 0.001):
        assert np.abs(a[d.id].corners_px - d.corners_px).max() < 1e-9


def test_a_tag_the_whole_frame_missed_is_demoted_by_the_budget_not_starved(sim_rig):
    rig, frames = _frames(sim_rig, 3, 3.0)
    opts = DetectorOptions(quad_decimate=3.0)
    everything = TrackingDetector(opts, rig.tagmap, rig.calibration.camera, TrackingOptions(full_every=10**6))
    views = [{d.id for d in everything.detect(f.gray, f.T_world_cam_true, 0.001)} for f in frames[::5]]
    k0 = 5 * next(k for k, v in enumerate(views) if len(v) >= 4)
    budget = TrackingDetector(opts, rig.tagmap, rig.calibration.camera,
                              TrackingOptions(full_every=4, max_regions=2))
    missed = min(views[k0 // 5])
    budget._unseen = {missed}  # as if the last whole-frame search had not shown it  # noqa: SLF001
    searched = []
    for f in frames[k0:k0 + 12]:
        budget.stats.frames += 1  # what detect() counts
        ids = budget._budget(*budget._predict(f.gray.shape, f.T_world_cam_true, 0.001, 0.0))[0]  # noqa: SLF001
        searched.append(missed in ids)
    # the others first, then it: within full_every frames and a round of the others
    assert any(searched[:8]) and not searched[0]


def _boxes_plain_numpy(track: TrackingDetector, shape, T_world_cam: Pose, sigma_p: float, sigma_a: float):
    """The regions in the plain numpy formulation (np.all, np.roll, np.linalg.norm, np.prod): the
    oracle of ``_predict``, which computes the same numbers with fewer calls."""
    import cv2

    h, w = shape[:2]
    t, cam = track.tracking, track.camera
    T_cam_world = T_world_cam.inverse()
    p_cam = T_cam_world.apply(track._corners).reshape(-1, 4, 3)
    in_front = np.all(p_cam[:, :, 2] > 0.05, axis=1)
    if not np.any(in_front):
        return [], [], []
    ids, depth = track._ids[in_front], p_cam[in_front, :, 2].min(axis=1)
    corners = track._corners.reshape(-1, 4, 3)[in_front].reshape(-1, 3)
    uv, _ = cv2.projectPoints(corners, cv2.Rodrigues(T_cam_world.R)[0], T_cam_world.t, cam.K, cam.dist)
    uv = uv.reshape(-1, 4, 2)
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    b = track.detector.options.min_border_px
    inside = np.all(lo >= b, axis=1) & (hi[:, 0] <= w - 1 - b) & (hi[:, 1] <= h - 1 - b)
    if not np.any(inside):
        return [], [], []
    ids, lo, hi, depth, uv = ids[inside], lo[inside], hi[inside], depth[inside], uv[inside]
    sides = np.linalg.norm(uv - np.roll(uv, -1, axis=1), axis=2).min(axis=1)
    sigma_px = float(max(cam.K[0, 0], cam.K[1, 1])) * (sigma_a + sigma_p / depth)
    m = (t.margin_px + t.margin_frac * np.max(hi - lo, axis=1) + t.sigma_margin * sigma_px)[:, None]
    x0y0 = np.maximum(np.floor(lo - m), 0).astype(int)
    x1y1 = np.minimum(np.ceil(hi + m) + 1, [w, h]).astype(int)
    if np.prod(x1y1 - x0y0, axis=1).sum() > t.max_area_frac * w * h:
        return None
    boxes = [tuple(a + b) for a, b in zip(x0y0.tolist(), x1y1.tolist(), strict=True)]
    return ids.tolist(), boxes, sides.tolist()


def test_predicted_regions_are_the_plain_formulations_numbers(sim_rig):
    """Every frame of a short run, with the true pose, a pose pushed sideways (tags at the frame's
    edge) and a large sigma (regions too large: None): the same ids, boxes and sides, exactly."""
    rig, frames = _frames(sim_rig, 4, 1.5)
    track = TrackingDetector(DetectorOptions(), rig.tagmap, rig.calibration.camera)
    shape = frames[0].gray.shape
    seen_none = seen_some = 0
    for f in frames:
        T = f.T_world_cam_true
        shifted = Pose(T.R, T.t + T.R @ np.array([0.4, 0.1, 0.0]))
        for pose, sp, sa in ((T, 0.002, 0.001), (shifted, 0.01, 0.0), (T, 0.5, 0.05)):
            got = track._predict(shape, pose, sp, sa)
            assert got == _boxes_plain_numpy(track, shape, pose, sp, sa)
            seen_none += got is None
            seen_some += bool(got and got[0])
    assert seen_none and seen_some
