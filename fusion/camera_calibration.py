"""Camera intrinsic calibration from checkerboard / ChArUco views: detection, sample quality, solve.

The pieces a calibration wizard and the offline ``seapose calibrate camera`` share:

- ``BoardSpec`` + ``detect_board``: checkerboard (``findChessboardCorners`` + ``cornerSubPix``)
  or ChArUco (``cv2.aruco.CharucoDetector``, partial views count);
- ``sample_params``: the ROS camera_calibration X / Y / size / skew of one view, and
  ``is_novel`` / ``progress`` with ROS's ranges (0.7, 0.7, 0.4, 0.5) and L1 > 0.2 rule;
- ``sharpness`` (variance of the Laplacian over the board), ``edge_width_px`` (a
  contrast- and scale-free blur measure built on it) and ``corner_motion``
  (mean corner displacement between frames) to reject blurred or moving boards;
- ``CoverageMap``: where in the image corners have been seen, and ``guidance``:
  what is still missing, in plain words;
- ``calibrate``: ``calibrateCameraExtended`` with per-parameter standard deviations,
  per-view errors, the worst views and a held-out check.

References
----------
Zhang, "A flexible new technique for camera calibration", PAMI 2000.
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

log = logging.getLogger(__name__)

PARAM_NAMES = ("X", "Y", "size", "skew")
PARAM_RANGES = (0.7, 0.7, 0.4, 0.5)  # ROS camera_calibration
NOVELTY_L1 = 0.2  # a new sample must differ from every kept one by more than this (L1)
ROS_MAX_SAMPLES = 40  # ROS calls the set good enough at this many samples regardless
STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)


class CalibrationError(ValueError):
    """Calibration cannot run or failed (too few views, degenerate geometry)."""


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


TILT_WORDS = {(0, 1): "its top edge away from the camera", (0, -1): "its bottom edge away from the camera",
              (1, 1): "its left edge away from the camera", (1, -1): "its right edge away from the camera"}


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


def _region_name(row: int, col: int, rows: int, cols: int) -> str:
    v = "top" if row < rows / 3 else ("bottom" if row >= 2 * rows / 3 else "middle")
    hz = "left" if col < cols / 3 else ("right" if col >= 2 * cols / 3 else "centre")
    if v == "middle" and hz == "centre":
        return "centre"
    if v == "middle":
        return f"{hz} edge"
    if hz == "centre":
        return f"{v} edge"
    return f"{v}-{hz} corner"


@dataclass(frozen=True)
class CoverageGoal:
    """What 'good enough' means (stricter than ROS, which looks at the X/Y/size/skew spread only)."""

    min_samples: int = 12
    min_cell_fraction: float = 0.6  # of coverage-map cells with corners
    need_image_corners: bool = True  # all four image corner cells
    min_tilted: int = 3  # samples with skew >= tilted_skew (about 45 deg out of plane)
    tilted_skew: float = 0.25
    tilt_lean: float = 0.04  # tilt_direction magnitude that counts as leaning one way (~15+ degrees)
    min_close: int = 2  # samples with size >= close_size
    close_size: float = 0.5  # the inner-corner area covers a quarter of the image (the board ~40%)


def assess(kept: Sequence[np.ndarray], coverage: CoverageMap, goal: CoverageGoal = CoverageGoal(),
           tilts: Sequence[np.ndarray | None] | None = None) -> tuple[bool, list[str]]:
    """Is the sample set good enough, and what is still missing (plain words, most useful first)?

    Parameters
    ----------
    kept : (X, Y, size, skew) of each kept sample
    coverage : CoverageMap of the kept samples
    goal : CoverageGoal
    tilts : ``tilt_direction`` of each kept sample, optional: when given, a tilted view
        leaning each of the four ways (top, bottom, left, right edge away) is asked for.

    Returns
    -------
    (good_enough, guidance) : (bool, list of str)
    """
    tips: list[str] = []
    prog = {p["name"]: p for p in progress(kept)}
    corners = coverage.image_corners_covered()
    missing_corners = [k for k, v in corners.items() if not v]
    if not kept:
        return False, ["Hold the board in front of the camera, still, so all of it is visible."]
    if goal.need_image_corners and missing_corners:
        tips.append(f"Move the board to the {missing_corners[0]} corner of the image "
                    "(the image corners matter most for distortion).")
    arr = np.array(kept)
    n_tilted = int((arr[:, 3] >= goal.tilted_skew).sum())
    n_close = int((arr[:, 2] >= goal.close_size).sum())
    if n_tilted < goal.min_tilted:
        tips.append(f"Tilt the board more (about 45 degrees, left/right and up/down): "
                    f"{n_tilted} of {goal.min_tilted} tilted views so far.")
    elif tilts is not None:
        seen = set().union(*[lean_directions(t, goal.tilt_lean) for t in tilts]) if tilts else set()
        missing = [k for k in TILT_WORDS if k not in seen]
        if missing:
            tips.append(f"Tilt the board about 45 degrees with {TILT_WORDS[missing[0]]}.")
    if n_close < goal.min_close:
        tips.append(f"Bring the board closer so it covers about half of the image: {n_close} of "
                    f"{goal.min_close} close-ups so far.")
    if prog["X"]["progress"] < 1.0:
        side = "left" if prog["X"]["min"] > 0.15 else "right"
        tips.append(f"Move the board further to the {side} of the image.")
    if prog["Y"]["progress"] < 1.0:
        side = "top" if prog["Y"]["min"] > 0.15 else "bottom"
        tips.append(f"Move the board further to the {side} of the image.")
    if prog["size"]["progress"] < 1.0 and n_close >= goal.min_close:
        tips.append("Also show the board from further away and closer: vary the distance.")
    if coverage.fraction_covered() < goal.min_cell_fraction:
        rows, cols = coverage.counts.shape
        empty = np.argwhere(coverage.counts == 0)
        if len(empty):
            centre = np.array([(rows - 1) / 2, (cols - 1) / 2])
            r, c = empty[np.argmax(np.abs(empty - centre).sum(axis=1))]
            tips.append(f"No corners seen yet near the {_region_name(r, c, rows, cols)}: "
                        "cover that part of the image.")
    if len(kept) < goal.min_samples:
        tips.append(f"Keep going: {len(kept)} of at least {goal.min_samples} views.")
    good = not tips
    if good:
        tips.append("Coverage is good enough: press Calibrate (more varied views still help).")
    return good, tips


# ---------------------------------------------------------------- solving

@dataclass(frozen=True)
class CalibrationResult:
    """The outcome of ``calibrate``.

    Attributes
    ----------
    K : numpy.ndarray (3, 3)
    dist : numpy.ndarray (5,) k1, k2, p1, p2, k3
    rms_px : float
        Overall RMS reprojection error, px.
    std : dict[str, float]
        One-sigma standard deviations of fx, fy, cx, cy (px) and k1..k3, p1, p2.
    per_view_rms_px : list[float]
        RMS reprojection error of each view used, px (same order as the input views).
    image_size : (W, H)
    n_views : int
    held_out : dict or None
        ``{"n_train", "n_test", "train_rms_px", "test_rms_px", "test_views"}``: calibrated
        on the train views; test views' poses solved with those intrinsics, error measured.
    names : list[str]
        A label for each view (file name or sample number).
    """

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    std: dict
    per_view_rms_px: list
    image_size: tuple[int, int]
    n_views: int
    names: list
    held_out: dict | None = None

    def worst(self, n: int = 3) -> list[tuple[str, float]]:
        """The ``n`` views with the largest RMS error, worst first."""
        order = np.argsort(self.per_view_rms_px)[::-1][:n]
        return [(self.names[i], float(self.per_view_rms_px[i])) for i in order]

    def outliers(self, factor: float = 2.0) -> list[int]:
        """Indices of views whose error exceeds ``factor`` x the median view error."""
        e = np.asarray(self.per_view_rms_px)
        med = float(np.median(e))
        return [int(i) for i in np.nonzero(e > factor * max(med, 1e-9))[0]]

    def to_dict(self) -> dict:
        return {
            "K": self.K.tolist(), "dist": [float(v) for v in self.dist], "rms_px": self.rms_px,
            "std": self.std, "image_size": list(self.image_size), "n_views": self.n_views,
            "views": [{"name": n, "rms_px": float(e)} for n, e in zip(self.names, self.per_view_rms_px,
                                                                      strict=True)],
            "worst": [{"name": n, "rms_px": e} for n, e in self.worst()],
            "outliers": self.outliers(), "held_out": self.held_out,
        }


def _solve(obj: list[np.ndarray], img: list[np.ndarray], image_size: tuple[int, int], flags: int):
    if len(obj) < 3:
        raise CalibrationError(f"need at least 3 board views, got {len(obj)}")
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    try:
        return cv2.calibrateCameraExtended(obj, img, tuple(int(v) for v in image_size), None, None,
                                           flags=flags, criteria=criteria)
    except cv2.error as e:
        raise CalibrationError(f"OpenCV calibration failed: {e.err or e}") from None


def _view_arrays(views: Sequence[BoardView], board: BoardSpec) -> tuple[list, list]:
    objp = board.object_points()
    obj = [objp[v.ids].reshape(-1, 1, 3) for v in views]
    img = [v.corners.reshape(-1, 1, 2).astype(np.float32) for v in views]
    return obj, img


def reprojection_rms(view: BoardView, board: BoardSpec, K: np.ndarray, dist: np.ndarray) -> float:
    """RMS error (px) of one view whose pose is solved with fixed intrinsics ``K``, ``dist``."""
    objp = board.object_points()[view.ids].astype(np.float64)
    img = view.corners.astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(objp, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return float("inf")
    rvec, tvec = cv2.solvePnPRefineLM(objp, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(objp, rvec, tvec, K, dist)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))


def calibrate(views: Sequence[BoardView], board: BoardSpec, image_size: tuple[int, int], *,
              names: Sequence[str] | None = None, flags: int = 0, held_out_every: int = 5
              ) -> CalibrationResult:
    """Solve intrinsics (plumb_bob, 5 coefficients) from board views.

    Parameters
    ----------
    views : sequence of BoardView
    board : BoardSpec
    image_size : (W, H) px
    names : labels of the views (default "0", "1", ...)
    flags : OpenCV ``CALIB_*`` flags (0: all of fx, fy, cx, cy, k1, k2, p1, p2, k3 free)
    held_out_every : int
        Held-out check: every n-th view (deterministic) is left out of a second solve and
        its error measured with that solve's intrinsics (0 disables; needs >= 8 views).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationError
        Fewer than 3 views, or OpenCV failed.
    """
    views = list(views)
    names = [str(i) for i in range(len(views))] if names is None else [str(n) for n in names]
    obj, img = _view_arrays(views, board)
    rms, K, dist, _, _, std_intr, _, per_view = _solve(obj, img, image_size, flags)
    dist = dist.reshape(-1)[:5]
    std_v = std_intr.reshape(-1)
    std = {n: float(std_v[i]) for i, n in enumerate(STD_NAMES)}
    held = None
    if held_out_every and len(views) >= 8:
        test_idx = list(range(held_out_every - 1, len(views), held_out_every))
        train_idx = [i for i in range(len(views)) if i not in test_idx]
        try:
            t_rms, t_K, t_dist, *_ = _solve([obj[i] for i in train_idx], [img[i] for i in train_idx],
                                            image_size, flags)
            errs = [reprojection_rms(views[i], board, t_K, t_dist.reshape(-1)[:5]) for i in test_idx]
            n_pts = np.array([len(views[i]) for i in test_idx])
            test_rms = float(np.sqrt(np.sum(np.square(errs) * n_pts) / n_pts.sum()))
            held = {"n_train": len(train_idx), "n_test": len(test_idx), "train_rms_px": float(t_rms),
                    "test_rms_px": test_rms,
                    "test_views": [{"name": names[i], "rms_px": float(e)}
                                   for i, e in zip(test_idx, errs, strict=True)]}
        except CalibrationError as e:
            log.warning("held-out check skipped: %s", e)
    result = CalibrationResult(K=K, dist=dist, rms_px=float(rms), std=std,
                               per_view_rms_px=[float(v) for v in per_view.reshape(-1)],
                               image_size=(int(image_size[0]), int(image_size[1])), n_views=len(views),
                               names=names, held_out=held)
    log.info("calibrated %d views: rms %.3f px, fx %.2f fy %.2f cx %.2f cy %.2f", len(views), rms,
             K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    return result


def draw_view(image: np.ndarray, view: BoardView | None, board: BoardSpec, ok_colour: bool = True
              ) -> np.ndarray:
    """A BGR copy of ``image`` with the detected corners drawn (green if accepted, orange if not)."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    if view is None:
        return out
    if view.complete and board.kind == "checkerboard" and ok_colour:
        cv2.drawChessboardCorners(out, (board.cols, board.rows), view.corners.reshape(-1, 1, 2), True)
        return out
    colour = (0, 200, 0) if ok_colour else (0, 140, 255)
    for x, y in view.corners:
        cv2.circle(out, (int(round(x)), int(round(y))), 3, colour, 1, cv2.LINE_AA)
    return out
