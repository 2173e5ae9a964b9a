"""fusion.survey on synthetic corners (projected from the survey scenario's truth, with pixel noise):
accuracy against the truth, sigma against the error, refusals, gauges, bad input."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from calibration_store.schema import Tag, TagMap
from core.geometry import Pose, exp_so3
from drivers.sim.scenarios import SURVEY_REFERENCE_ID, get_scenario, survey_measured_tagmap
from fusion.survey import SurveyError, SurveyFrame, SurveyOptions, pose_errors, survey
from fusion.survey_problem import _project


@lru_cache(maxsize=8)
def _sweep(n: int) -> tuple[Pose, ...]:
    """``T_world_cam`` at ``n`` instants of the survey scenario's 60 s sweep."""
    traj = get_scenario("survey").trajectory
    return tuple(traj.state(t).T_world_cam for t in np.linspace(0.0, 60.0, n, endpoint=False))


def _frames(true_map: TagMap, *, n: int = 240, noise_px: float = 0.05, seed: int = 0,
            moved: dict[int, Pose] | None = None, up: bool = True) -> tuple[list[SurveyFrame], object]:
    """Corners of ``true_map`` seen along the survey sweep; tags in ``moved`` take that pose from the
    middle of the sweep on."""
    sc = get_scenario("survey")
    rng = np.random.default_rng(seed)
    cam = sc.camera
    w, h = cam.image_size
    frames = []
    for k, (t, T_wc) in enumerate(zip(np.linspace(0.0, 60.0, n, endpoint=False), _sweep(n), strict=True)):
        T_cw = T_wc.inverse()
        tags = {}
        for tag in true_map.tags:
            pose = tag.T_world_tag
            if moved and tag.id in moved and k >= n // 2:
                pose = moved[tag.id]
            p_cam = T_cw.apply(Tag(tag.id, tag.size, pose).corners_world())
            if np.any(p_cam[:, 2] < 0.1) or pose.R[:, 2] @ (T_wc.t - pose.t) <= 0:
                continue
            uv = _project(cam, p_cam)
            if np.any(uv < 5) or np.any(uv[:, 0] > w - 6) or np.any(uv[:, 1] > h - 6):
                continue
            tags[tag.id] = uv + rng.normal(0.0, noise_px, uv.shape)
        up_cam = None
        if up:
            up_cam = T_wc.R.T @ np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, 0.01, 3)
            up_cam /= np.linalg.norm(up_cam)
        frames.append(SurveyFrame(t_ns=int(t * 1e9), tags=tags, up_cam=up_cam))
    return frames, cam


@pytest.fixture(scope="module")
def scene():
    sc = get_scenario("survey")
    return sc.tagmap, sc.recorded_tagmap


def test_anchored_survey_recovers_the_true_map_and_covers_its_error(scene):
    true_map, measured = scene
    frames, cam = _frames(true_map)
    res = survey(frames, measured, cam, anchors=[SURVEY_REFERENCE_ID])
    rep = res.report
    assert rep["refused"] == []
    assert rep["reprojection_rms_px_after"] < 0.2 < 2.0 < rep["reprojection_rms_px_before"]
    by_id = res.tagmap.by_id()
    # the two tags missing from the hand-measured map are found, with the map's tag size
    for tid in (30, 31):
        assert tid in by_id and by_id[tid].size == pytest.approx(0.124)
    err = pose_errors(res.tagmap, true_map, res.covariance, [SURVEY_REFERENCE_ID])
    assert err["n"] == len(true_map.tags) - 1
    assert err["position_max_m"] < 0.005 and err["angle_max_deg"] < 0.3
    lo, hi = err["nees_mean_bounds_95"]
    assert err["nees_mean"] < hi  # the sigma covers the error (not over-confident)
    # every hand-measured tag that was off by more than 1 cm is reported as moved
    moved = {m["id"] for m in rep["moved"]}
    m_by = measured.by_id()
    off = {t.id for t in true_map.tags if t.id in m_by and t.id != SURVEY_REFERENCE_ID
           and np.linalg.norm(m_by[t.id].T_world_tag.t - t.T_world_tag.t) > 0.015}
    assert off <= moved
    # sigmas land in the map document, in metres and radians
    d = res.tagmap.to_dict()["tags"]
    surveyed = [t for t in d if t["id"] != SURVEY_REFERENCE_ID]
    assert all(0 < max(t["sigma_position_m"]) < 0.01 for t in surveyed)
    assert all(0 < max(t["sigma_orientation_rad"]) < 0.02 for t in surveyed)


def test_without_anchor_the_map_prior_is_the_gauge(scene):
    true_map, measured = scene
    frames, cam = _frames(true_map, n=120, seed=1, up=False)
    res = survey(frames, measured, cam)
    assert res.report["anchors"] == [] and "soft prior" in res.report["gauge"]
    assert res.report["imu_gravity_frames"] == 0
    err = pose_errors(res.tagmap, true_map)  # after the best rigid fit
    assert err["position_rms_m"] < 0.003
    # the gauge stays near the hand-measured map's world: no tag far from where the map has it
    m_by = measured.by_id()
    for t in res.tagmap.tags:
        if t.id in m_by:
            assert np.linalg.norm(t.T_world_tag.t - m_by[t.id].T_world_tag.t) < 0.08


def test_a_tag_moved_during_the_recording_is_refused_and_kept_as_mapped(scene):
    true_map, measured = scene
    victim = 6
    T = true_map.by_id()[victim].T_world_tag
    bumped = Pose(T.R @ exp_so3([0.0, 0.0, 0.3]), T.t + np.array([0.10, 0.0, 0.0]))
    frames, cam = _frames(true_map, n=120, seed=2, moved={victim: bumped})
    res = survey(frames, measured, cam, anchors=[SURVEY_REFERENCE_ID])
    refused = {r["id"]: r["reason"] for r in res.report["refused"]}
    assert victim in refused and "inconsistent" in refused[victim]
    out = res.tagmap.by_id()[victim]
    assert out.sigma_position_m is None  # the mapped pose, as it was: the survey says nothing of it
    assert np.allclose(out.T_world_tag.t, measured.by_id()[victim].T_world_tag.t)
    others = pose_errors(res.tagmap, true_map, None, [SURVEY_REFERENCE_ID])
    rest = [r for r in others["tags"] if r["id"] != victim]
    assert max(r["position_error_m"] for r in rest) < 0.005


def test_too_few_views_and_unconnected_tags_are_refused(scene):
    true_map, measured = scene
    frames, cam = _frames(true_map, n=60, seed=3)
    # a tag seen in three frames only, and one seen alone (never with a tag tied to the map)
    with5 = [f for f in frames if SURVEY_REFERENCE_ID in f.tags and len(f.tags) >= 3]
    for f in with5[:3]:  # a copy of tag 5's corners, shifted: a tag that fits, seen three times
        f.tags[40] = f.tags[SURVEY_REFERENCE_ID] + 40.0
    frames.append(SurveyFrame(t_ns=10**12, tags={41: np.array([[300.0, 200], [340, 200], [340, 240],
                                                                [300, 240]])}))
    res = survey(frames, measured, cam, anchors=[SURVEY_REFERENCE_ID], options=SurveyOptions(min_views=6))
    refused = {r["id"]: r["reason"] for r in res.report["refused"]}
    assert "too few views" in refused[40]
    assert "never seen together" in refused[41]
    assert 40 not in res.tagmap.by_id() and 41 not in res.tagmap.by_id()


def test_bad_anchors_are_refused_with_a_clear_error(scene):
    true_map, measured = scene
    frames, cam = _frames(true_map, n=30, seed=4)
    with pytest.raises(SurveyError, match="anchor tag 99 is not in the recording's tag map"):
        survey(frames, measured, cam, anchors=[99])
    unseen = TagMap(tags=measured.tags + (Tag(77, 0.124, Pose.identity()),))
    with pytest.raises(SurveyError, match="anchor tag 77 is never seen"):
        survey(frames, unseen, cam, anchors=[77])
    with pytest.raises(SurveyError, match="no tag of the recording's tag map is seen"):
        survey(frames, TagMap(tags=(Tag(77, 0.124, Pose.identity()),)), cam)


def test_measured_map_is_off_as_a_tape_measure_leaves_it(scene):
    true_map, measured = scene
    assert survey_measured_tagmap(true_map).to_dict() == measured.to_dict()
    t_by = true_map.by_id()
    for t in measured.tags:
        d = np.linalg.norm(t.T_world_tag.t - t_by[t.id].T_world_tag.t)
        a = np.degrees(np.arccos(np.clip((np.trace(t.T_world_tag.R.T @ t_by[t.id].T_world_tag.R) - 1) / 2,
                                         -1, 1)))
        assert d <= 0.05 + 1e-9 and a <= 3.0 + 1e-6
        assert (d == 0) == (t.id == SURVEY_REFERENCE_ID)
