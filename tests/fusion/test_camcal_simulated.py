"""The board simulator agrees with projection, and calibration from it recovers the true camera."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from calibration_store.schema import CameraCalibration
from core.board import BoardSpec
from drivers.sim_board import SimBoardCamera
from fusion.camera_board import detect_board
from fusion.camera_solve import calibrate

CAM = CameraCalibration()  # thesis K with a wide-angle distortion


def _project(board, T, camera):
    rvec, _ = cv2.Rodrigues(T.R)
    px, _ = cv2.projectPoints(board.object_points().astype(float), rvec, T.t, camera.K, camera.dist)
    return px.reshape(-1, 2)


# At 640x480 the thesis-sized board's 5x5 markers are too small to read once the whole board is in
# view, so the ChArUco tests use a coarser board with 4x4 markers.
CHARUCO = BoardSpec("charuco", 7, 5, 0.035, dictionary="DICT_4X4_50")


@pytest.mark.parametrize("kind, renderer", [("checkerboard", "auto"), ("charuco", "auto"),
                                            ("checkerboard", "builtin"), ("charuco", "builtin")])
def test_detected_corners_match_the_projected_truth(kind, renderer):
    board = BoardSpec(kind, 10, 7, 0.025) if kind == "checkerboard" else CHARUCO
    cam = SimBoardCamera(board, CAM, realtime=False, seed=2, renderer=renderer)
    errors = []
    for step in cam.script[:12]:
        v = detect_board(cam.render(step.T_cam_obj), board)
        if v is None:
            continue
        truth = _project(board, step.T_cam_obj, CAM)[v.ids]
        e = np.linalg.norm(v.corners - truth, axis=1)
        if kind == "checkerboard":  # findChessboardCorners may number a 10x7 board from either end
            e = min(e, np.linalg.norm(v.corners - truth[::-1], axis=1), key=np.mean)
        errors.append(float(np.mean(e)))
    assert len(errors) >= 8
    assert np.median(errors) < (0.15 if kind == "checkerboard" else 0.4), errors


def test_frames_carry_truth_and_sequence_and_end_with_the_script():
    full = SimBoardCamera(BoardSpec(), CAM, realtime=False, seed=0)
    script = [replace(step, hold=2, move=1) for step in full.script[:3]]
    cam = SimBoardCamera(BoardSpec(), CAM, realtime=False, seed=0, script=script)
    n = cam.n_frames
    assert n == 3 * 2 + 2 * 1
    first = cam.read()
    assert first.seq == 0 and first.image.shape == (480, 640) and first.T_world_cam_true is not None
    # T_world_cam_true is the camera in the board frame: the inverse of the script's T_cam_obj
    T_cam_obj = cam._poses[0]
    assert np.allclose((first.T_world_cam_true @ T_cam_obj).matrix(), np.eye(4), atol=1e-9)
    for _ in range(n - 1):
        assert cam.read() is not None
    assert cam.read() is None and cam.status()["state"] == "ended"


def test_charuco_calibration_from_partial_views_recovers_k():
    board = CHARUCO
    cam = SimBoardCamera(board, CAM, realtime=False, seed=5)
    views = []
    for step in cam.script:
        v = detect_board(cam.render(step.T_cam_obj), board)
        if v is not None and len(v) >= 12:
            # hide a third of the corners: a partial view still counts
            keep = np.arange(len(v)) % 3 != 0
            views.append(type(v)(v.ids[keep], v.corners[keep], False))
    r = calibrate(views, board, CAM.image_size)
    for (i, j) in ((0, 0), (1, 1), (0, 2), (1, 2)):
        assert abs(r.K[i, j] - CAM.K[i, j]) / CAM.K[i, j] < 0.01, r.K
