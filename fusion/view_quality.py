"""The quality of one calibration view and of a set of them (camera intrinsic calibration).

- ``sample_params``: the ROS camera_calibration X / Y / size / skew of one view, and
  ``is_novel`` / ``progress`` with ROS's ranges (0.7, 0.7, 0.4, 0.5) and L1 > 0.2 rule;
- ``tilt_direction`` / ``lean_directions``: which way a view leans;
- ``sharpness`` (variance of the Laplacian over the board), ``edge_width_px`` (a
  contrast- and scale-free blur measure built on it) and ``corner_motion``
  (mean corner displacement between frames) to reject blurred or moving boards;
- ``CoverageMap``: where in the image corners have been seen.

The board is found by ``fusion.camera_board``, the intrinsics solved by ``fusion.camera_solve``;
the wizard's guidance text and drawing are ``app.wizards.camera_guidance``.

References
----------
ROS image_pipeline ``camera_calibration/calibrator.py`` (the sample-parameter scheme,
re-implemented here from its description).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from core.board import BoardSpec
from fusion.camera_board import BoardView

log = logging.getLogger(__name__)

PARAM_NAMES = ("X", "Y", "size", "skew")


PARAM_RANGES = (0.7, 0.7, 0.4, 0.5)  # ROS camera_calibration


NOVELTY_L1 = 0.2  # a new sample must differ from every kept one by more than this (L1)


ROS_MAX_SAMPLES = 40  # ROS calls the set good enough at this many samples regardless


def _outside_corners(view: BoardView, board: BoardSpec) -> np.ndarray | None:
    """(4, 2) up-left, up-right, down-right, down-left corners of the largest grid rectangle seen."""
    if view.complete:
        c = view.corners
        return np.array([c[0], c[board.cols - 1], c[-1], c[-board.cols]])
    seen = {int(i): k for k, i in enumerate(view.ids)}
    best, best_area = None, 0
    for r0 in range(board.rows):
        for r1 in range(r0 + 1, board.rows):
            for c0 in range(board.cols):
                if r0 * board.cols + c0 not in seen:
                    continue
                for c1 in range(board.cols - 1, c0, -1):
                    area = (r1 - r0) * (c1 - c0)
                    if area <= best_area:
                        break
                    quad = [r0 * board.cols + c0, r0 * board.cols + c1,
                            r1 * board.cols + c1, r1 * board.cols + c0]
                    if all(q in seen for q in quad):
                        best, best_area = quad, area
                        break
    if best is None:
        return None
    return np.array([view.corners[seen[q]] for q in best])


def _quad_area(q: np.ndarray) -> float:
    x, y = q[:, 0], q[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _skew(q: np.ndarray) -> float:
    """ROS skew: 2 |pi/2 - angle at the up-right corner|, capped at 1."""
    a, b = q[0] - q[1], q[2] - q[1]
    cosang = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    ang = math.acos(max(-1.0, min(1.0, cosang)))
    return min(1.0, 2.0 * abs(math.pi / 2.0 - ang))


def sample_params(view: BoardView, board: BoardSpec, image_size: tuple[int, int]) -> np.ndarray | None:
    """The ROS camera_calibration parameters of one view.

    X and Y are the mean corner position normalised by the free range (the image shrunk
    by half the board's apparent size all round, so big boards are not penalised), size
    is sqrt(board area / image area), skew is twice the deviation from 90 degrees of the
    board's corner angle. All in [0, 1].

    Returns
    -------
    numpy.ndarray (4,) [X, Y, size, skew], or None if the view has no usable rectangle.
    """
    w, h = image_size
    quad = _outside_corners(view, board)
    if quad is None:
        return None
    area = _quad_area(quad)
    border = math.sqrt(area)
    mx, my = view.corners.mean(axis=0)
    px = min(1.0, max(0.0, (mx - border / 2) / max(w - border, 1.0)))
    py = min(1.0, max(0.0, (my - border / 2) / max(h - border, 1.0)))
    return np.array([px, py, math.sqrt(area / (w * h)), _skew(quad)])


def tilt_direction(view: BoardView, board: BoardSpec) -> np.ndarray | None:
    """Which way the board leans, from perspective foreshortening (no intrinsics needed).

    The edge of the board further from the camera looks shorter. Comparing the image's
    upper and lower edges of the board's outline (and its left and right ones) gives

    - ``[0]`` > 0 when the board's top leans away from the camera, < 0 when its bottom does;
    - ``[1]`` > 0 when its left side leans away, < 0 when its right side does;

    each ``(near - far) / (near + far)`` edge length, about 0.1 at 40 degrees for a board
    filling a third of a 640 px image. ROS's skew cannot tell these directions apart.

    Returns
    -------
    numpy.ndarray (2,) or None
    """
    quad = _outside_corners(view, board)
    if quad is None:
        return None
    edges = [(quad[i], quad[(i + 1) % 4]) for i in range(4)]

    def flatness(e) -> float:
        d = e[1] - e[0]
        return float(abs(d[0]) - abs(d[1]))

    pairs = [(edges[0], edges[2]), (edges[1], edges[3])]
    h_pair = max(pairs, key=lambda p: flatness(p[0]) + flatness(p[1]))
    v_pair = pairs[1] if h_pair is pairs[0] else pairs[0]
    top, bottom = sorted(h_pair, key=lambda e: float(e[0][1] + e[1][1]))
    left, right = sorted(v_pair, key=lambda e: float(e[0][0] + e[1][0]))

    def length(e) -> float:
        return float(np.linalg.norm(e[1] - e[0]))

    tx = (length(bottom) - length(top)) / max(length(bottom) + length(top), 1e-9)
    ty = (length(right) - length(left)) / max(length(right) + length(left), 1e-9)
    return np.array([tx, ty])


def lean_directions(tilt: np.ndarray | None, lean: float = 0.04) -> set[tuple[int, int]]:
    """The ways a view leans: ``(axis, sign)`` keys of ``TILT_WORDS`` whose magnitude passes ``lean``."""
    if tilt is None:
        return set()
    return {(axis, 1 if tilt[axis] > 0 else -1) for axis in (0, 1) if abs(tilt[axis]) >= lean}


def is_novel(params: np.ndarray, kept: Sequence[np.ndarray], threshold: float = NOVELTY_L1) -> bool:
    """ROS rule: keep a sample only if its L1 distance to every kept sample exceeds ``threshold``."""
    return all(float(np.abs(params - k).sum()) > threshold for k in kept)


def progress(kept: Sequence[np.ndarray]) -> list[dict]:
    """Per-parameter spread of the kept samples against ROS's ranges.

    Size and skew count from 0 (small or flat views are not rewarded), as ROS does.

    Returns
    -------
    list of {"name", "min", "max", "progress"} for X, Y, size, skew; progress in [0, 1].
    """
    if not kept:
        return [{"name": n, "min": 0.0, "max": 0.0, "progress": 0.0} for n in PARAM_NAMES]
    arr = np.array(kept)
    lo, hi = arr.min(axis=0), arr.max(axis=0)
    lo[2:] = 0.0
    out = []
    for i, name in enumerate(PARAM_NAMES):
        out.append({"name": name, "min": float(lo[i]), "max": float(hi[i]),
                    "progress": float(min(1.0, (hi[i] - lo[i]) / PARAM_RANGES[i]))})
    return out


# ---------------------------------------------------------------- frame quality


def board_roi(corners: np.ndarray, image_shape: tuple[int, ...], margin_px: int = 4) -> tuple[slice, slice]:
    """Row/column slices of the corners' bounding box, with a margin, clipped to the image."""
    h, w = image_shape[:2]
    x0, y0 = np.floor(corners.min(axis=0)).astype(int) - margin_px
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + margin_px
    return slice(max(0, y0), min(h, y1 + 1)), slice(max(0, x0), min(w, x1 + 1))


def sharpness(gray: np.ndarray, corners: np.ndarray) -> float:
    """Variance of the Laplacian over the board's bounding box (higher is sharper), grey levels^2."""
    rs, cs = board_roi(corners, gray.shape)
    roi = gray[rs, cs]
    if roi.size < 16:
        return 0.0
    return float(cv2.Laplacian(roi, cv2.CV_64F).var())


def edge_width_px(gray: np.ndarray, corners: np.ndarray) -> float:
    """Blur estimate over the board: RMS gradient / RMS Laplacian, px (about 0.9 sharp, 2+ blurred).

    Unlike the raw variance of the Laplacian it does not depend on the board's contrast or
    on how large its squares look, so one threshold serves close-ups and far views alike
    (for a Gaussian-blurred step edge it grows in proportion to the blur width).
    """
    rs, cs = board_roi(corners, gray.shape)
    roi = gray[rs, cs].astype(np.float32)
    if roi.size < 16:
        return float("inf")
    lap = cv2.Laplacian(roi, cv2.CV_32F)
    gx = cv2.Sobel(roi, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(roi, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    lap2 = float(np.mean(lap * lap))
    if lap2 <= 1e-9:
        return float("inf")
    return float(np.sqrt(np.mean(gx * gx + gy * gy) / lap2))


def corner_motion(view: BoardView, previous: BoardView | None) -> float | None:
    """Mean displacement (px) of the corners seen in both views; None if none in common."""
    if previous is None:
        return None
    common, ia, ib = np.intersect1d(view.ids, previous.ids, return_indices=True)
    if len(common) == 0:
        return None
    return float(np.linalg.norm(view.corners[ia] - previous.corners[ib], axis=1).mean())


# ---------------------------------------------------------------- coverage


@dataclass
class CoverageMap:
    """Counts of corners seen per image cell (kept samples only).

    Attributes
    ----------
    image_size : (W, H) px
    grid : (cols, rows) cells
    counts : numpy.ndarray (rows, cols) int
    """

    image_size: tuple[int, int]
    grid: tuple[int, int] = (8, 6)
    counts: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.counts is None:
            self.counts = np.zeros((self.grid[1], self.grid[0]), int)

    def _cells(self, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w, h = self.image_size
        gc, gr = self.grid
        ci = np.clip((corners[:, 0] / w * gc).astype(int), 0, gc - 1)
        ri = np.clip((corners[:, 1] / h * gr).astype(int), 0, gr - 1)
        return ri, ci

    def add(self, corners: np.ndarray) -> None:
        ri, ci = self._cells(corners)
        np.add.at(self.counts, (ri, ci), 1)

    def remove(self, corners: np.ndarray) -> None:
        ri, ci = self._cells(corners)
        np.subtract.at(self.counts, (ri, ci), 1)
        np.maximum(self.counts, 0, out=self.counts)

    def fraction_covered(self) -> float:
        return float((self.counts > 0).mean())

    def image_corners_covered(self) -> dict[str, bool]:
        """Whether each corner cell of the image (where distortion is strongest) has corners."""
        c = self.counts
        return {"top-left": bool(c[0, 0]), "top-right": bool(c[0, -1]),
                "bottom-left": bool(c[-1, 0]), "bottom-right": bool(c[-1, -1])}

    def to_dict(self) -> dict:
        return {"grid": list(self.grid), "counts": self.counts.tolist(),
                "fraction": self.fraction_covered(), "corners": self.image_corners_covered()}
