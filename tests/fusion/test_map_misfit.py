"""The map-misfit watch: a tag map off by centimetres is seen in the multi-tag poses, and the filter
widens its tags' noise and holds its covariance so that it is not confidently wrong."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose, exp_so3
from fusion.filter import FilterOptions, PoseFilter
from fusion.map_misfit import MapMisfit, MapMisfitOptions, _upper_factor, map_misfit_warning
from fusion.state import P_SL
from fusion.tag_pose import TagPoseResult, estimate_camera_pose
from fusion.update_tags import corner_observations
from tests.fusion.ekf_truth_harness import Scenario, make_events, wall_tagmap


def _fix(rms: float, ids=(1, 2, 3), at=(0.0, 0.0, -2.0)) -> TagPoseResult:
    return TagPoseResult(T_world_cam=Pose(np.eye(3), np.array(at)), tag_ids=tuple(ids), reproj_rms_px=rms,
                         cov_cam=np.eye(6) * 1e-6, ambiguity=0.0)


def _map() -> TagMap:
    return TagMap(tags=tuple(Tag(i, 0.1, Pose(np.eye(3), np.array([0.2 * i, 0.0, 0.0])))
                             for i in range(1, 5)))


def _grid_map() -> TagMap:
    """Six 10 cm tags on a 3 x 2 grid in the z = 0 plane."""
    return TagMap(tags=tuple(Tag(1 + i, 0.1, Pose(np.eye(3), np.array([0.3 * (i % 3), 0.3 * (i // 3), 0.0])))
                             for i in range(6)))


def _shifted(tm: TagMap, sigma_m: float, seed: int) -> TagMap:
    """``tm`` with every tag moved by ``sigma_m`` (1-sigma) in each axis."""
    rng = np.random.default_rng(seed)
    return TagMap(tags=tuple(replace(t, T_world_tag=Pose(t.T_world_tag.R, t.T_world_tag.t
                                                         + rng.normal(0.0, sigma_m, 3)))
                             for t in tm.tags))


def _fixes(true_map: TagMap, used_map: TagMap, cam: CameraCalibration, n: int, seed: int):
    """Tag poses against ``used_map`` from exact corners of ``true_map`` seen from 1.2-1.8 m."""
    import cv2

    from fusion.detect import Detection

    rng = np.random.default_rng(seed)
    for _ in range(n):
        c = np.array([0.3, 0.15, 0.0]) + np.array([*rng.uniform(-0.3, 0.3, 2), -rng.uniform(1.2, 1.8)])
        R = exp_so3(rng.normal(0.0, 0.1, 3))  # looking along +z, at the tags
        T_cw = Pose(R, c).inverse()
        dets = []
        for t in true_map.tags:
            uv = cv2.projectPoints(t.corners_world(), cv2.Rodrigues(T_cw.R)[0], T_cw.t, cam.K, cam.dist)[0]
            uv = uv.reshape(4, 2)
            dets.append(Detection(t.id, uv, uv.mean(axis=0), 0, 50.0))
        yield estimate_camera_pose(dets, used_map, cam, outlier_px=1e9)


def test_misfit_reads_the_map_error_the_fixes_leave_and_ignores_a_map_that_fits():
    cam = CameraCalibration()
    true_map = _grid_map()
    good = MapMisfit(true_map, cam, MapMisfitOptions(min_fixes=5))
    for k, fix in enumerate(_fixes(true_map, true_map, cam, 30, 1)):
        good.add(k * 10**8, fix)
    assert good.sigma_m == 0.0 and good.median_px < 0.01
    for sigma, seed in ((0.01, 2), (0.02, 3), (0.04, 4)):
        wrong = _shifted(true_map, sigma, seed)
        actual = float(np.sqrt(np.mean([np.square(a.T_world_tag.t - b.T_world_tag.t)
                                        for a, b in zip(wrong.tags, true_map.tags, strict=True)])))
        m = MapMisfit(wrong, cam, MapMisfitOptions(min_fixes=5, min_noise_ratio=0.5))
        for k, fix in enumerate(_fixes(true_map, wrong, cam, 60, seed)):
            m.add(k * 10**8, fix)
        # the residual a fit leaves, over its gain, reads the tags' own error (not the misfit alone,
        # which the pose absorbs part of): within 40 % of the draw's
        # the sigma taken is the estimate's upper 90 % bound from the 6 tags' 12 degrees of freedom
        estimate = m.sigma_m / math.sqrt(_upper_factor(6, 0.9))
        assert 0.6 * actual < estimate < 1.4 * actual, (sigma, actual, estimate)
        assert m.sigma_m > actual, (sigma, actual, m.sigma_m)
    # two-tag fixes say little and are left out
    m = MapMisfit(wrong, cam, MapMisfitOptions(min_fixes=5, min_noise_ratio=0.5))
    two = TagMap(tags=wrong.tags[:2])
    for k, fix in enumerate(_fixes(TagMap(tags=true_map.tags[:2]), two, cam, 20, 5)):
        m.add(k * 10**8, fix)
    assert m.status()["fixes"] == 0 and m.sigma_m == 0.0


def test_one_moved_tag_is_not_a_map_off_everywhere():
    """A single tag moved since the map was made carries the whole misfit: refitted without it the
    others fit each other, so the map is not widened (``fusion.tag_residuals`` names that tag)."""
    cam = CameraCalibration()
    true_map = _grid_map()
    shift = np.array([0.04, 0.0, 0.0])
    moved = TagMap(tags=tuple(replace(t, T_world_tag=Pose(t.T_world_tag.R, t.T_world_tag.t + shift))
                              if t.id == 3 else t for t in true_map.tags))
    m = MapMisfit(moved, cam, MapMisfitOptions(min_fixes=5))
    for k, fix in enumerate(_fixes(true_map, moved, cam, 30, 6)):
        assert fix.reproj_rms_px > 1.5  # the joint fit does miss its corners by pixels
        m.add(k * 10**8, fix)
    assert m.sigma_m == 0.0 and m.median_ratio < 0.5 * MapMisfitOptions().min_noise_ratio


@pytest.mark.parametrize("turn", [0.05, 3.1])
def test_the_fix_covariance_a_map_error_causes_matches_refitted_fixes_however_the_world_is_turned(turn):
    """``_sensitivity``'s camera-position covariance against the scatter of fixes solved again on
    maps drawn with that error, in a world turned by ``turn`` rad (the camera's rotation vector is
    then large: the floor must not depend on which way the world's axes point)."""
    import cv2

    cam = CameraCalibration()
    Q = exp_so3(turn * np.array([0.6, -0.48, 0.64]))
    base = _grid_map()
    true_map = TagMap(tags=tuple(replace(t, T_world_tag=Pose(Q @ t.T_world_tag.R, Q @ t.T_world_tag.t))
                                 for t in base.tags))
    T_world_cam = Pose(Q @ exp_so3(np.array([0.05, -0.04, 0.02])), Q @ np.array([0.35, 0.1, -1.5]))
    T_cw = T_world_cam.inverse()
    rvec = cv2.Rodrigues(T_cw.R)[0]
    m = MapMisfit(true_map, cam)
    obj = m.corners([t.id for t in true_map.tags])
    img = cv2.projectPoints(obj, rvec, T_cw.t, cam.K, cam.dist)[0].reshape(-1, 2)
    sigma = 0.005
    rng = np.random.default_rng(11)
    got = []
    for _ in range(300):
        shifted = np.concatenate([c + rng.normal(0.0, sigma, 3) for c in obj.reshape(-1, 4, 3)])
        _, r, t = cv2.solvePnP(shifted, img, cam.K, cam.dist, rvec.copy(), T_cw.t.copy(),
                               useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        got.append(-cv2.Rodrigues(r)[0].T @ t.ravel())
    scatter = np.cov(np.array(got).T)
    predicted = sigma**2 * m._sensitivity(T_world_cam, obj)[1]
    # the largest axes agree within 25 % (300 draws: the sample variance's own spread is ~8 %)
    w_s, w_p = np.linalg.eigvalsh(scatter), np.linalg.eigvalsh(predicted)
    assert np.allclose(w_p[1:], w_s[1:], rtol=0.25), (w_p, w_s)


def test_the_misfit_warning_names_the_misfit_and_the_survey():
    st = {"fixes": 30, "median_reproj_px": 4.0, "map_sigma_m": 0.02}
    json.dumps(st)
    line = map_misfit_warning(st)
    assert "4.0 px" in line and "2.0 cm" in line and "seapose survey" in line


def test_widen_fills_only_tags_without_their_own_sigma_and_floor_only_raises():
    tm = _map()
    own = replace(tm.tags[1], sigma_position_m=(0.01, 0.01, 0.01))
    tm = TagMap(tags=(tm.tags[0], own) + tm.tags[2:])
    m = MapMisfit(tm, CameraCalibration())
    m.sigma_m = 0.02

    class D:
        def __init__(self, i):
            self.id, self.corners_px = i, np.zeros((4, 2))

    obs = m.widen(corner_observations([D(1), D(2), D(3)], tm))
    assert obs.map_sigma[:, :3].tolist() == [[0.02] * 3, [0.01] * 3, [0.02] * 3]
    assert not np.any(obs.map_sigma[:, 3:])
    P = np.eye(24) * 1e-6
    P[P_SL.start, P_SL.start] = 1.0
    one_tag = tm.tags[0].corners_world()  # a single tag moves the fix with it: sigma^2
    Q = m.floor_fix(P, P_SL, Pose(np.eye(3), np.array([0.2, 0.0, -2.0])), one_tag)
    assert Q[P_SL.start, P_SL.start] == 1.0  # already above sigma^2: untouched
    assert np.allclose(np.diag(Q)[P_SL][1:], 0.02**2) and np.allclose(np.diag(Q)[9:], 1e-6)
    m.sigma_m = 0.0
    assert m.floor_fix(P, P_SL, Pose(np.eye(3), np.array([0.2, 0.0, -2.0])), one_tag) is P
    assert m.widen(obs) is obs


def _off_map(tm: TagMap, seed: int) -> TagMap:
    """``tm`` as a tape measure leaves it: each tag 2-4 cm and 1-2 deg off."""
    rng = np.random.default_rng(seed)
    tags = []
    for t in tm.tags:
        d = rng.normal(size=3)
        d *= rng.uniform(0.02, 0.04) / np.linalg.norm(d)
        a = rng.normal(size=3)
        a *= np.radians(rng.uniform(1.0, 2.0)) / np.linalg.norm(a)
        tags.append(replace(t, T_world_tag=Pose(t.T_world_tag.R @ exp_so3(a), t.T_world_tag.t + d)))
    return TagMap(family=tm.family, tags=tuple(tags))


def test_a_filter_on_a_map_off_by_centimetres_is_far_less_confidently_wrong():
    sc = Scenario(duration_s=8.0, seed=3)
    true_map = wall_tagmap()
    events, _, cam, _, ext = make_events(sc, tagmap=true_map)
    wrong = _off_map(true_map, 7)
    # the tags are found where they are; the filter and its tag poses use the map it was given
    events = [ev if ev[0] == "imu" else
              (ev[0], ev[1], ev[2], estimate_camera_pose(ev[2], wrong, cam, sigma_px=sc.pixel_sigma) if ev[2]
               else None, ev[4]) for ev in events]
    runs = {}
    exact = MapMisfitOptions(min_noise_ratio=1e9)
    for name, misfit in (("watched", MapMisfitOptions()), ("taken as exact", exact)):
        f = PoseFilter(cam, wrong, ext, FilterOptions(pixel_sigma_px=0.5, map_misfit=misfit))
        err, nees = [], []
        for ev in events:
            if ev[0] == "imu":
                f.add_imu(ev[1])
                continue
            e = f.add_frame(ev[1], ev[2], ev[3]).estimate
            if e is None or ev[1] < 3e9:
                continue
            d = e.T_world_cam.t - ev[4].t
            err.append(float(np.linalg.norm(d)))
            nees.append(float(d @ np.linalg.solve(e.P[P_SL, P_SL], d)))
        runs[name] = (float(np.sqrt(np.mean(np.square(err)))), float(np.mean(nees)), f.status())
    (rmse_w, nees_w, st_w), (rmse_x, _, st_x) = runs["watched"], runs["taken as exact"]
    assert st_w["map_misfit"]["map_sigma_m"] > 0 and st_x["map_misfit"]["map_sigma_m"] == 0.0
    # measured: 1.7 cm, NEES 1.5, no reinitialisation, against 10.7 cm and a reinitialisation
    # every second (each from a widened fix, which is all that keeps that NEES near 3)
    assert rmse_w < 0.5 * rmse_x and 0.3 < nees_w < 6.0, runs
    assert st_w["reinit_count"] < st_x["reinit_count"], runs


def test_the_camera_only_estimator_holds_the_misfit_floor_too():
    from fusion.vision_only import P_SL as VP_SL
    from fusion.vision_only import VisionOnlyEstimator

    m = MapMisfit(_map(), CameraCalibration(), MapMisfitOptions(min_fixes=5, window_s=0.3))
    est = VisionOnlyEstimator(misfit=m)
    for k in range(20):  # a map that fits
        est.add_frame(k * 33_000_000, _fix(0.2, at=(0.001 * k, 0.0, -2.0)))
    free = float(np.max(np.diag(est._P)[VP_SL]))
    assert m.sigma_m == 0.0
    for k in range(20, 60):  # ... and one that does not: 4 px misfits
        est.add_frame(k * 33_000_000, _fix(4.0, at=(0.001 * k, 0.0, -2.0)))
    assert m.sigma_m > 0.005
    assert free < m.sigma_m**2 / 3 <= float(np.min(np.diag(est._P)[VP_SL])) + 1e-12


def test_the_window_median_and_pooled_sigma_are_those_of_the_window():
    """The watch keeps its RMS window sorted for the median at every fix: the numbers are np.median's
    of the fixes in the window (odd and even counts, out-of-order times, fixes leaving the window),
    and sigma is the window's residuals over its gains, pooled."""
    cam = CameraCalibration()
    opts = MapMisfitOptions(min_fixes=1, window_s=0.5, min_noise_ratio=0.1)
    m = MapMisfit(_map(), cam, opts)
    rng = np.random.default_rng(4)
    kept: list[tuple[int, float, float, float]] = []
    for k in range(300):
        t = k * 10**7 + int(rng.integers(-3, 3)) * 10**7  # some out of order
        rms = float(rng.choice([0.02, 0.5, 1.0, rng.uniform(0, 3)]))  # ties too, and fits below the cut
        fix = _fix(rms, at=(float(rng.uniform(-0.2, 0.2)), 0.0, float(rng.uniform(-3, -1))))
        m.add(t, fix)
        rss = gain = 0.0
        ratio = rms**2 * 4 * 3 / (0.5**2 * (8 * 3 - 6))  # over what 0.5 px noise leaves 3 tags
        if ratio > 0.25 * opts.min_noise_ratio:
            rss, gain = rms**2 * 4 * 3, m._sensitivity(fix.T_world_cam, m.corners(fix.tag_ids))[0]
        kept.append((t, rms, rss, gain, ratio))
        latest = max(x[0] for x in kept)
        kept = [x for x in kept if x[0] >= latest - 5 * 10**8]
        assert m.median_px == float(np.median([x[1] for x in kept]))
        med = float(np.median([x[4] for x in kept]))
        assert m.median_ratio == pytest.approx(med, rel=1e-12)
        pooled = 0.0
        if med > 0.1 and any(x[3] for x in kept):  # the window's fixes judge tags 1, 2, 3
            pooled = math.sqrt(sum(x[2] for x in kept) / sum(x[3] for x in kept) * _upper_factor(3, 0.9))
        assert m.sigma_m == pytest.approx(pooled, rel=1e-9, abs=0.0)
    m.add(10**10, _fix(float("nan")))  # no number: ignored, not a broken window
    assert m.status()["fixes"] == len(kept)



def _cluster_fixes(sigma_m: float, n: int, seed: int):
    """(fix, true camera position, map) of four 15 cm tags 50 cm apart, seen from 1-1.4 m, each
    on its own map draw with tags ``sigma_m`` off (1-sigma, each axis), exact corners. (Closer
    clusters put fixes tens of cm off from 1 cm map errors, where the linearised covariance
    reads the error 2-4 x low: the fix's rotation is then degrees off.)"""
    import cv2

    from fusion.detect import Detection

    cam = CameraCalibration()
    at = [np.array([0.5 * (i % 2), 0.5 * (i // 2), 0.0]) for i in range(4)]
    true_map = TagMap(tags=tuple(Tag(1 + i, 0.15, Pose(np.eye(3), a)) for i, a in enumerate(at)))
    rng = np.random.default_rng(seed)
    for k in range(n):
        wrong = _shifted(true_map, sigma_m, seed * 1000 + k)
        c = np.array([0.25, 0.25, 0.0]) + np.array([*rng.uniform(-0.1, 0.1, 2), -rng.uniform(1.0, 1.4)])
        T_cw = Pose(exp_so3(rng.normal(0.0, 0.05, 3)), c).inverse()
        dets = []
        for t in true_map.tags:
            uv = cv2.projectPoints(t.corners_world(), cv2.Rodrigues(T_cw.R)[0], T_cw.t, cam.K, cam.dist)[0]
            uv = uv.reshape(4, 2)
            dets.append(Detection(t.id, uv, uv.mean(axis=0), 0, 50.0))
        yield estimate_camera_pose(dets, wrong, cam, outlier_px=1e9), c, wrong


def test_a_single_fix_on_tags_that_miss_each_other_carries_the_map_error_it_implies():
    """A filter started from one fix has no window yet: ``fix_map_cov`` reads the map error from
    that fix's own residual, through its geometry. Four tags in the view absorb most of their
    map error into the pose; the pixel noise's covariance alone is then far too small."""
    cam = CameraCalibration()
    nees_map, nees_px = [], []
    for fix, c, wrong in _cluster_fixes(0.01, 150, 3):
        C = MapMisfit(wrong, cam).fix_map_cov(fix)
        d = fix.T_world_cam.t - c
        C_px = fix.cov_cam[3:, 3:] * 0.5**2
        nees_px.append(float(d @ np.linalg.solve(C_px, d)))
        if C is not None:
            nees_map.append(float(d @ np.linalg.solve(C + C_px, d)))
    # measured: NEES mean 1.6, none beyond 3 sigma (14.16), every fix but one read as off; the
    # pixel noise alone: median NEES in the thousands
    assert len(nees_map) >= 140
    assert 0.5 < np.mean(nees_map) < 6.0 and np.mean(np.array(nees_map) > 14.16) <= 0.05
    assert np.median(nees_px) > 100
    # a fix whose tags fit each other as the pixel noise allows has no map error to carry
    true_map = TagMap(tags=tuple(t for t in _grid_map().tags))
    fix = next(_fixes(true_map, true_map, cam, 1, 2))
    assert MapMisfit(true_map, cam).fix_map_cov(fix) is None


def test_the_watch_judges_the_misfit_against_the_pixel_noise():
    """Fixes of four tags missing their corners by 1.1 px leave three times what 0.5 px noise
    explains: a map off (the 1.5 px floor of old let such a map pass as exact while a fix of it
    was 13 cm off); the same fixes where the innovations show 1 px noise are the noise."""
    ids = (1, 2, 3, 4)
    m = MapMisfit(_map(), CameraCalibration(), MapMisfitOptions(min_fixes=5))
    noisy = MapMisfit(_map(), CameraCalibration(), MapMisfitOptions(min_fixes=5))
    for k in range(20):
        fix = _fix(1.1, ids=ids, at=(0.3 + 0.01 * k, 0.05, -1.5))
        m.add(k * 10**8, fix)
        noisy.add(k * 10**8, fix, noise_scale=2.0)
    assert m.median_ratio == pytest.approx(1.1**2 * 16 / (0.5**2 * 26))
    assert m.sigma_m > 0.0
    assert noisy.sigma_m == 0.0 and noisy.median_ratio < 1.0
    with pytest.raises(ValueError):
        MapMisfit(_map(), CameraCalibration(), pixel_sigma_px=0.0)


def test_a_filter_started_on_a_map_that_misses_itself_starts_wide():
    """The first fix alone says the map is off: the filter's position covariance starts at least
    what that fix's map error implies, where a map taken as exact starts at the pixel noise's."""
    from tests.fusion.ekf_truth_harness import make_events as _events

    cam = CameraCalibration()
    # one whose misfit (1-3 px) the initialisation takes as it is, unwidened, when the map is exact
    fix, _, wrong = next(f for f in _cluster_fixes(0.01, 50, 5) if 1.0 < f[0].reproj_rms_px < 3.0)
    _, _, _, _, ext = _events(Scenario(duration_s=0.5, seed=1), tagmap=_grid_map())
    got = {}
    for name, misfit in (("watched", MapMisfitOptions()), ("exact", MapMisfitOptions(min_noise_ratio=1e9))):
        f = PoseFilter(cam, wrong, ext, FilterOptions(pixel_sigma_px=0.5, map_misfit=misfit))
        up = f.add_frame(10**9, [], fix)
        assert up.accepted and up.reason == "initialized"
        got[name] = up.estimate.P[P_SL, P_SL]
    C_map = MapMisfit(wrong, cam).fix_map_cov(fix)
    assert np.all(np.diag(got["watched"]) >= np.diag(C_map))
    assert np.trace(got["watched"]) > 5 * np.trace(got["exact"])
