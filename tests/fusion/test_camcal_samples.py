"""Sample parameters (ROS scheme), novelty, progress, blur / motion gates, coverage and guidance."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.wizards.camera_guidance import CoverageGoal, assess
from calibration_store.schema import CameraCalibration
from core.board import BoardSpec
from drivers.sim_board import SimBoardCamera, operator_script, pose_looking_at
from fusion.camera_board import BoardView, detect_board, parse_board_size
from fusion.view_quality import (
    CoverageMap,
    corner_motion,
    edge_width_px,
    is_novel,
    lean_directions,
    progress,
    sample_params,
    sharpness,
    tilt_direction,
)

SIZE = (640, 480)
BOARD = BoardSpec("checkerboard", 4, 3, 0.03)


def _grid_view(x0: float, y0: float, step: float, board: BoardSpec = BOARD, shear: float = 0.0) -> BoardView:
    """A fronto-parallel synthetic view: corner (i, j) at (x0 + i*step + j*shear, y0 + j*step)."""
    i, j = np.meshgrid(np.arange(board.cols), np.arange(board.rows))
    pts = np.stack([x0 + i * step + j * shear, y0 + j * step], axis=-1).reshape(-1, 2).astype(np.float32)
    return BoardView(np.arange(board.n_corners), pts, True)


def test_params_follow_the_ros_definitions():
    v = _grid_view(100, 50, 40)  # spans 120 x 80 px
    x, y, size, skew = sample_params(v, BOARD, SIZE)
    border = math.sqrt(120 * 80)
    assert x == pytest.approx((160 - border / 2) / (640 - border))  # mean x = 160
    assert y == pytest.approx((90 - border / 2) / (480 - border))  # mean y = 90
    assert size == pytest.approx(math.sqrt(120 * 80 / (640 * 480)))
    assert skew == pytest.approx(0.0, abs=1e-9)
    # a sheared board: the corner angle at the up-right corner departs from 90 degrees
    s = sample_params(_grid_view(100, 50, 40, shear=20), BOARD, SIZE)[3]
    ang = math.acos(np.dot([-120, 0], [40, 80]) / (120 * math.hypot(40, 80)))
    assert s == pytest.approx(min(1.0, 2 * abs(math.pi / 2 - ang)))


def test_novelty_is_an_l1_distance_over_0_2():
    a = np.array([0.5, 0.5, 0.3, 0.1])
    assert is_novel(a, [])
    assert not is_novel(a + [0.04, 0.04, 0.04, 0.04], [a])  # L1 = 0.16
    assert is_novel(a + [0.1, 0.05, 0.05, 0.05], [a])  # L1 = 0.25
    assert not is_novel(a, [a + [0.3, 0, 0, 0], a + [0.01, 0, 0, 0]])


def test_progress_uses_ros_ranges_and_does_not_reward_small_or_flat_views():
    kept = [np.array([0.1, 0.2, 0.2, 0.1]), np.array([0.5, 0.9, 0.3, 0.3])]
    p = {d["name"]: d for d in progress(kept)}
    assert p["X"]["progress"] == pytest.approx(0.4 / 0.7)
    assert p["Y"]["progress"] == pytest.approx(1.0)  # 0.7 spread, capped
    assert p["size"]["min"] == 0.0 and p["size"]["progress"] == pytest.approx(0.3 / 0.4)
    assert p["skew"]["progress"] == pytest.approx(0.3 / 0.5)
    assert all(d["progress"] == 0 for d in progress([]))


def test_partial_charuco_view_uses_its_largest_rectangle():
    board = BoardSpec("charuco", 5, 4, 0.03)
    full = _grid_view(100, 100, 30, board)
    keep = [k for k in range(board.n_corners) if k % board.cols < 3]  # the left 3 columns only
    part = BoardView(full.ids[keep], full.corners[keep], False)
    x, y, size, skew = sample_params(part, board, SIZE)
    assert size == pytest.approx(math.sqrt(60 * 90 / (640 * 480)))  # 2 x 3 squares of 30 px
    assert skew == pytest.approx(0, abs=1e-9)


def test_blur_and_motion_measures():
    cam = SimBoardCamera(BoardSpec(), realtime=False, noise_std=0.0)
    step = cam.script[0]
    img = cam.render(step.T_cam_obj)
    v = detect_board(img, cam.board)
    assert v is not None
    blurred = cv2.GaussianBlur(img, (0, 0), 2.5)
    assert edge_width_px(img, v.corners) < 1.4 < 2.0 < edge_width_px(blurred, v.corners)
    assert sharpness(img, v.corners) > 4 * sharpness(blurred, v.corners)
    moved = BoardView(v.ids, v.corners + np.float32([3.0, 4.0]), True)
    assert corner_motion(moved, v) == pytest.approx(5.0, abs=1e-4)
    assert corner_motion(v, None) is None


def test_coverage_map_and_guidance_name_what_is_missing():
    cov = CoverageMap(SIZE, (8, 6))
    v = _grid_view(280, 200, 20)  # the centre only
    cov.add(v.corners)
    assert cov.counts.sum() == BOARD.n_corners
    assert not any(cov.image_corners_covered().values())
    good, tips = assess([sample_params(v, BOARD, SIZE)], cov, CoverageGoal())
    assert not good
    text = " ".join(tips)
    assert "top-left corner" in text and "Tilt" in text and "closer" in text
    cov.remove(v.corners)
    assert cov.counts.sum() == 0


def test_the_scripted_operator_session_reaches_good_enough():
    cam_cal = CameraCalibration()
    board = BoardSpec()
    cam = SimBoardCamera(board, cam_cal, realtime=False, seed=4, noise_std=1.0)
    cov = CoverageMap(SIZE)
    kept = []
    for step in operator_script(board, cam_cal, seed=4):
        v = detect_board(cam.render(step.T_cam_obj), board, fast=True)
        if v is None:
            continue
        p = sample_params(v, board, SIZE)
        if is_novel(p, kept):
            kept.append(p)
            cov.add(v.corners)
    good, tips = assess(kept, cov)
    assert good, tips
    assert "good enough" in tips[0]


def test_board_spec_parsing_and_refusals():
    assert parse_board_size("9x6") == (9, 6)
    for bad in ("9", "ax6", "1x6"):
        with pytest.raises(ValueError):
            parse_board_size(bad)
    assert BoardSpec.from_dict({"kind": "charuco", "cols": 5, "rows": 4, "square_m": 0.03}).kind == "charuco"
    for bad in ({"cols": "10"}, {"square_m": -1}, {"kind": "circles"}, {"colour": 1},
                {"kind": "charuco", "dictionary": "DICT_NOPE"}, "10x7"):
        with pytest.raises(ValueError):
            BoardSpec.from_dict(bad)
    pts = BoardSpec(cols=4, rows=3, square_m=0.5).object_points()
    assert pts.tolist()[:5] == [[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [1.5, 0, 0], [0, 0.5, 0]]
    for cols, rows in ((2, 5), (5, 2), (65, 5)):
        with pytest.raises(ValueError, match="inner corners"):
            BoardSpec(cols=cols, rows=rows)


def test_pose_looking_at_puts_the_board_centre_on_the_pixel():
    cam = CameraCalibration()
    board = BoardSpec()
    T = pose_looking_at(board, cam, 200.0, 150.0, 0.6, 20, -10, 5)
    c = np.array([(board.cols - 1) * board.square_m / 2, (board.rows - 1) * board.square_m / 2, 0])
    p = T.apply(c[None])[0]
    uv = cam.K @ (p / p[2])
    assert uv[:2] == pytest.approx([200.0, 150.0]) and p[2] == pytest.approx(0.6)


def test_tilt_direction_tells_which_edge_leans_away_and_guidance_asks_for_the_missing_one():
    cam_cal = CameraCalibration()
    board = BoardSpec()
    cam = SimBoardCamera(board, cam_cal, realtime=False, seed=0, noise_std=0.0)
    c = cam_cal.image_size
    # tilt_x > 0 turns the board about its x axis so that its bottom rows go away from the camera;
    # tilt_y > 0 turns it about its y axis so that its left columns go away
    views = {}
    for name, tx, ty in (("top", -40, 0), ("bottom", 40, 0), ("left", 0, 40), ("right", 0, -40)):
        T = pose_looking_at(board, cam_cal, c[0] / 2, c[1] / 2, 0.75, tx, ty)
        views[name] = detect_board(cam.render(T), board)
    t = {k: tilt_direction(v, board) for k, v in views.items()}
    assert t["top"][0] > 0.04 > -0.04 > t["bottom"][0]
    assert t["left"][1] > 0.04 > -0.04 > t["right"][1]
    assert lean_directions(t["top"]) == {(0, 1)} and lean_directions(t["right"]) == {(1, -1)}
    # skew alone does not tell top-away from bottom-away (the ROS rule calls them the same view)
    p_top, p_bottom = (sample_params(views[k], board, c) for k in ("top", "bottom"))
    assert not is_novel(p_bottom, [p_top])
    cov = CoverageMap(c)
    for v in views.values():
        cov.add(v.corners)
    goal = CoverageGoal(min_samples=1, min_close=0, need_image_corners=False, min_cell_fraction=0,
                        min_tilted=1)
    kept = [sample_params(views[k], board, c) for k in ("top", "bottom", "left")]
    _, tips = assess(kept, cov, goal, [t["top"], t["bottom"], t["left"]])
    assert any("right edge away" in tip for tip in tips)
