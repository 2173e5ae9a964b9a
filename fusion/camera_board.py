"""Finding a calibration board in an image: checkerboard (``findChessboardCorners`` +
``cornerSubPix``) or ChArUco (``cv2.aruco.CharucoDetector``, partial views count)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from core.board import BoardSpec

log = logging.getLogger(__name__)

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)


def parse_board_size(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6) inner corners; ValueError otherwise."""
    try:
        c, r = text.lower().split("x")
        cols, rows = int(c), int(r)
    except ValueError:
        raise ValueError(f"board size must be COLSxROWS inner corners, e.g. 10x7, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise ValueError(f"board size needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


@dataclass(frozen=True)
class BoardView:
    """The board as seen in one image.

    Attributes
    ----------
    ids : numpy.ndarray (N,) int
        Indices into ``BoardSpec.object_points()``.
    corners : numpy.ndarray (N, 2) float32
        Image positions, px (OpenCV convention: pixel centres at integers).
    complete : bool
        All corners of the board were found.
    """

    ids: np.ndarray
    corners: np.ndarray
    complete: bool

    def __len__(self) -> int:
        return len(self.ids)


def _min_spacing(corners: np.ndarray, cols: int, rows: int) -> float:
    grid = corners.reshape(rows, cols, 2)
    dx = np.linalg.norm(np.diff(grid, axis=1), axis=2).min()
    dy = np.linalg.norm(np.diff(grid, axis=0), axis=2).min()
    return float(min(dx, dy))


def subpix_half_window(spacing_px: float) -> int:
    """``cornerSubPix`` half window (px) for corners ``spacing_px`` apart.

    A quarter of the spacing, clamped to 2..11: the window then spans half a square,
    so it never reaches a neighbouring corner. (A fixed 11 px, as in the OpenCV
    tutorial, pulls corners of small or slanted boards towards their neighbours.)
    """
    return int(np.clip(round(0.25 * spacing_px), 2, 11))


def detect_board(gray: np.ndarray, board: BoardSpec, *, fast: bool = False) -> BoardView | None:
    """Find the board's corners in one grey image.

    Parameters
    ----------
    gray : numpy.ndarray (H, W) uint8
    board : BoardSpec
    fast : bool
        Live use: checkerboards use ``CALIB_CB_FAST_CHECK`` so frames without a board
        return quickly.

    Returns
    -------
    BoardView or None
        None when no board (checkerboard: not all corners; ChArUco: fewer than 6 corners).
    """
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"detect_board needs an (H, W) uint8 image, got {gray.shape} {gray.dtype}")
    if board.kind == "checkerboard":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        if fast:
            flags |= cv2.CALIB_CB_FAST_CHECK
        ok, corners = cv2.findChessboardCorners(gray, (board.cols, board.rows), flags)
        if not ok or corners is None:
            return None
        win = subpix_half_window(_min_spacing(corners.reshape(-1, 2), board.cols, board.rows))
        corners = cv2.cornerSubPix(gray, corners, (win, win), (-1, -1), _SUBPIX_CRITERIA)
        return BoardView(np.arange(board.n_corners), corners.reshape(-1, 2).astype(np.float32), True)
    detector = cv2.aruco.CharucoDetector(board.charuco_board())
    ch_corners, ch_ids, _, _ = detector.detectBoard(gray)
    if ch_ids is None or len(ch_ids) < 6:
        return None
    ids = ch_ids.reshape(-1).astype(int)
    order = np.argsort(ids)
    return BoardView(ids[order], ch_corners.reshape(-1, 2)[order].astype(np.float32),
                     len(ids) == board.n_corners)


# ---------------------------------------------------------------- sample parameters (ROS scheme)
