"""Solving the camera intrinsics from board views: ``calibrateCameraExtended`` with per-parameter
standard deviations, per-view errors, the worst views and a held-out check.

References
----------
Zhang, "A flexible new technique for camera calibration", PAMI 2000.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from core.board import BoardSpec
from fusion.camera_board import BoardView

log = logging.getLogger(__name__)

STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


class CalibrationError(ValueError):
    """Calibration cannot run or failed (too few views, degenerate geometry)."""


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
