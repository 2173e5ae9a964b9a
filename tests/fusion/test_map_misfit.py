"""The map-misfit watch: a tag map off by centimetres is seen in the multi-tag poses, and the filter
widens its tags' noise and holds its covariance so that it is not confidently wrong."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose, exp_so3
from fusion.filter import FilterOptions, PoseFilter
from fusion.map_misfit import MapMisfit, MapMisfitOptions, map_misfit_warning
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


def test_misfit_needs_enough_inconsistent_multi_tag_fixes():
    cam = CameraCalibration()
    m = MapMisfit(_map(), cam, MapMisfitOptions(min_fixes=5, window_s=1.0))
    for k in range(10):
        m.add(k * 10**8, _fix(0.4))  # a map that fits: the detector's noise
        m.add(k * 10**8 + 1, _fix(9.0, ids=(1, 2)))  # two tags say little: ignored
        m.add(k * 10**8 + 2, None)
    assert m.sigma_m == 0.0 and m.median_px == pytest.approx(0.4)
    for k in range(10, 30):
        m.add(k * 10**8, _fix(4.0))
    # the old fixes left the 1 s window; twice the misfit at the fixes' median range, over f
    r = float(np.median([np.linalg.norm(t.corners_world().mean(axis=0) - [0, 0, -2.0])
                         for t in _map().tags[:3]]))
    f = 0.5 * (cam.K[0, 0] + cam.K[1, 1])
    assert m.sigma_m == pytest.approx(2 * 4.0 * r / f)
    st = m.status()
    json.dumps(st)
    assert st["median_reproj_px"] == 4.0 and st["map_sigma_m"] > 0
    line = map_misfit_warning(st)
    assert "4.0 px" in line and "seapose survey" in line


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
    Q = m.floor(P, P_SL, 4)
    assert Q[P_SL.start, P_SL.start] == 1.0  # already above sigma^2 / n: untouched
    assert np.allclose(np.diag(Q)[P_SL][1:], 0.02**2 / 4) and np.allclose(np.diag(Q)[9:], 1e-6)
    m.sigma_m = 0.0
    assert m.floor(P, P_SL, 4) is P and m.widen(obs) is obs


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
    for name, misfit in (("watched", MapMisfitOptions()), ("taken as exact", MapMisfitOptions(min_px=1e9))):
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


def test_the_window_medians_are_numpy_medians_of_the_window():
    """The watch keeps its windows sorted for the median at every fix: the numbers are np.median's
    of the fixes in the window (odd and even counts, out-of-order times, fixes leaving the window)."""
    cam = CameraCalibration()
    m = MapMisfit(_map(), cam, MapMisfitOptions(min_fixes=1, window_s=0.5, min_px=0.1))
    rng = np.random.default_rng(4)
    kept: list[tuple[int, float, float]] = []
    for k in range(300):
        t = k * 10**7 + int(rng.integers(-3, 3)) * 10**7  # some out of order
        rms = float(rng.choice([0.2, 0.5, 1.0, rng.uniform(0, 3)]))  # ties too
        at = (float(rng.uniform(-1, 1)), 0.0, float(rng.uniform(-3, -1)))
        m.add(t, _fix(rms, at=at))
        centres = [np.array([0.2 * i, 0.0, 0.0]) for i in (1, 2, 3)]
        kept.append((t, rms, float(np.median([np.linalg.norm(c - np.array(at)) for c in centres]))))
        latest = max(x[0] for x in kept)
        kept = [x for x in kept if x[0] >= latest - 5 * 10**8]
        med = float(np.median([x[1] for x in kept]))
        assert m.median_px == med
        expect = 2.0 * med * float(np.median([x[2] for x in kept])) / m._f if med > 0.1 else 0.0
        assert m.sigma_m == expect
    m.add(10**10, _fix(float("nan")))  # no number: ignored, not a broken window
    assert m.status()["fixes"] == len(kept)
