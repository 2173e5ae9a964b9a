"""The moved-tag watch: a bumped tag is named, noise and a poor pose (all tags off alike) are not."""

from __future__ import annotations

import numpy as np
import pytest

from calibration_store.schema import CameraCalibration, Tag, TagMap
from core.geometry import Pose, rpy_to_rotmat
from fusion.detect import Detection
from fusion.survey_problem import _project
from fusion.tag_residuals import TagResidualMonitor, TagResidualOptions, moved_tag_warning

CAM = CameraCalibration()
R_DOWN = rpy_to_rotmat(np.pi, 0.0, 0.0)  # camera looking down (z to -world z)


def _floor_map() -> TagMap:
    return TagMap(tags=tuple(Tag(i, 0.124, Pose(np.eye(3), np.array([x, y, 0.0])))
                             for i, (x, y) in enumerate([(-0.3, -0.2), (0.3, -0.2), (-0.3, 0.2),
                                                         (0.3, 0.2), (0.0, 0.0)])))


def _views(world: TagMap, n: int, seed: int = 0, pose_error: Pose | None = None):
    """(T_world_cam the filter believes, detections of ``world``) over ``n`` frames around 1.5 m up."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        T_true = Pose(R_DOWN @ rpy_to_rotmat(*rng.normal(0, 0.05, 3)),
                      np.array([*rng.normal(0, 0.1, 2), 1.5 + rng.normal(0, 0.05)]))
        dets = []
        for t in world.tags:
            uv = _project(CAM, T_true.inverse().apply(t.corners_world())) + rng.normal(0, 0.1, (4, 2))
            dets.append(Detection(t.id, uv, uv.mean(axis=0), 0, 80.0))
        yield (T_true if pose_error is None else T_true @ pose_error), dets


def test_a_bumped_tag_is_named_with_its_offset():
    mapped = _floor_map()
    world = TagMap(tags=tuple(Tag(t.id, t.size, Pose(t.T_world_tag.R, t.T_world_tag.t + [0.03, 0.0, 0.0]))
                              if t.id == 3 else t for t in mapped.tags))
    mon = TagResidualMonitor(mapped, CAM)
    for i, (T, dets) in enumerate(_views(world, 40)):
        mon.add_frame(T, dets)
        if i < TagResidualOptions().min_views - 2:
            assert mon.suspects() == []  # too few views to judge yet
    s = mon.suspects()
    assert [x["id"] for x in s] == [3]
    assert s[0]["offset_m"] == pytest.approx(0.03, rel=0.25)
    assert s[0]["others_px"] < 0.5 and s[0]["bias_px"] > 5
    assert mon.status()["suspect_moved"][0]["id"] == 3
    assert "tag 3 looks moved" in moved_tag_warning(s[0]) and "seapose survey" in moved_tag_warning(s[0])


def test_noise_and_a_poor_pose_name_no_tag():
    mapped = _floor_map()
    mon = TagResidualMonitor(mapped, CAM)
    for T, dets in _views(mapped, 60, seed=1):
        mon.add_frame(T, dets)
    assert mon.suspects() == []
    # the filter's pose off by 2 cm and 1 deg: every tag's residuals grow alike, none stands out
    off = Pose(rpy_to_rotmat(0.0, 0.017, 0.0), np.array([0.02, 0.0, 0.0]))
    mon = TagResidualMonitor(mapped, CAM)
    for T, dets in _views(mapped, 60, seed=2, pose_error=off):
        mon.add_frame(T, dets)
    assert mon.suspects() == []


def test_unmapped_tags_are_ignored_and_options_checked():
    mapped = _floor_map()
    mon = TagResidualMonitor(mapped, CAM)
    stranger = Detection(99, np.array([[1.0, 1], [2, 1], [2, 2], [1, 2]]), np.array([1.5, 1.5]), 0, 80.0)
    for T, dets in _views(mapped, 5):
        mon.add_frame(T, dets + [stranger])
    assert mon.status()["tags_watched"] == 5
    with pytest.raises(ValueError):
        TagResidualOptions(window=10, min_views=20)
