"""What the camera wizard tells and shows the operator: whether the sample set is good enough and
what is still missing, in plain words (``assess``), and the board drawn over the frame
(``draw_view``)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from core.board import BoardSpec
from fusion.camera_board import BoardView
from fusion.view_quality import CoverageMap, lean_directions, progress

log = logging.getLogger(__name__)

TILT_WORDS = {(0, 1): "its top edge away from the camera", (0, -1): "its bottom edge away from the camera",
              (1, 1): "its left edge away from the camera", (1, -1): "its right edge away from the camera"}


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
