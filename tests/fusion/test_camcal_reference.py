"""Offline calibration on OpenCV's 9x6 sample images reproduces the published reference result."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.board import BoardSpec
from fusion.camera_board import detect_board
from fusion.camera_solve import CalibrationError, calibrate

# README of shared/data/opencv-chessboard-9x6
REF = {"rms": 0.196, "fx": 532.8, "fy": 532.9, "cx": 342.5, "cy": 233.9}
BOARD = BoardSpec("checkerboard", 9, 6, 1.0)


@pytest.fixture(scope="module")
def reference_views(shared_files):
    files = shared_files("opencv-chessboard-9x6", "left*.jpg", 13)
    views, names = [], []
    for f in files:
        view = detect_board(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), BOARD)
        assert view is not None and view.complete, f.name
        views.append(view)
        names.append(f.name)
    return views, names


def test_reference_intrinsics_within_half_a_pixel(reference_views):
    views, names = reference_views
    r = calibrate(views, BOARD, (640, 480), names=names)
    K = r.K
    assert abs(r.rms_px - REF["rms"]) < 0.05
    for got, key in ((K[0, 0], "fx"), (K[1, 1], "fy"), (K[0, 2], "cx"), (K[1, 2], "cy")):
        assert abs(got - REF[key]) < 0.5, (key, got)
    assert r.dist[0] == pytest.approx(-0.281, abs=0.01)
    assert len(r.per_view_rms_px) == 13
    # the per-view errors combine to the overall RMS (same number of corners per view)
    assert np.sqrt(np.mean(np.square(r.per_view_rms_px))) == pytest.approx(r.rms_px, rel=1e-3)
    assert all(0 < s < 2 for s in (r.std["fx"], r.std["fy"], r.std["cx"], r.std["cy"]))
    worst = r.worst(3)
    assert len(worst) == 3 and worst[0][1] >= worst[1][1] >= worst[2][1]
    assert worst[0][0] in names
    h = r.held_out
    assert h["n_test"] == 2 and h["n_train"] == 11
    assert 0 < h["test_rms_px"] < 0.5


def test_a_bad_view_shows_up_as_the_worst_and_an_outlier(reference_views):
    views, names = reference_views
    bad = views[3]
    rng = np.random.default_rng(3)
    noise = rng.normal(0, 2.0, bad.corners.shape).astype(np.float32)
    corrupted = type(bad)(bad.ids, bad.corners + noise, True)
    r = calibrate(views[:3] + [corrupted] + views[4:], BOARD, (640, 480), names=names)
    assert r.worst(1)[0][0] == names[3]
    assert 3 in r.outliers()


def test_too_few_views_are_refused(reference_views):
    views, _ = reference_views
    with pytest.raises(CalibrationError, match="at least 3"):
        calibrate(views[:2], BOARD, (640, 480))
