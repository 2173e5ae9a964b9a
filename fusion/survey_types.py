"""The survey's plain data: its input frames, its options, its result and its error
(``fusion.survey`` runs it; see there for the model)."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from calibration_store.schema import TagMap
from fusion.update_tags import CornerNoise

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]  # (stage, done, total)


class SurveyError(ValueError):
    """The survey cannot run on this input (no anchor seen, no mapped tag, unknown anchor...)."""


@dataclass(frozen=True)
class SurveyFrame:
    """One camera frame's tag corners.

    Attributes
    ----------
    t_ns : int
        Exposure time, ns.
    tags : dict[int, numpy.ndarray (4, 2)]
        Tag id -> TL, TR, BR, BL corners, px (OpenCV convention).
    up_cam : numpy.ndarray (3,) or None
        Unit vector "up" (against gravity) in the camera frame, from the IMU; None without one.
    """

    t_ns: int
    tags: dict[int, np.ndarray]
    up_cam: np.ndarray | None = None


@dataclass(frozen=True)
class SurveyOptions:
    """Settings of the survey (units in the names)."""

    # Frames in the adjustment (evenly spread over those with 2+ tags): on the survey scenario 450
    # gave the same tag errors as 900 (0.64 mm, 0.10 deg RMS) at a quarter of the solve time.
    max_frames: int = 450
    min_tags_per_frame: int = 2  # a frame with one tag says nothing of the map
    min_views: int = 6  # a tag seen in fewer selected frames is refused
    corner_noise: CornerNoise = field(default_factory=CornerNoise)
    huber_sigmas: float = 3.0  # the robust loss turns linear past this many sigmas
    gravity_sigma_rad: float = math.radians(1.0)  # one frame's up vector (BNO055 fused gravity)
    prior_sigma_position_m: float = 0.03  # the map's own accuracy, used only without anchors
    prior_sigma_orientation_rad: float = math.radians(2.0)
    inconsistent_rms_sigmas: float = 3.0  # refused past this many times the median tag's residual RMS
    # What the pixel statistics cannot see (the camera model's and the print's errors, corner biases
    # shared by nearby views), added in quadrature to each tag's 1-sigma. On the survey scenario
    # the formal sigma alone was 5-10 times smaller than the true error (NEES ~175 against 6).
    sigma_floor_position_m: float = 0.0003
    sigma_floor_orientation_rad: float = math.radians(0.05)
    moved_position_m: float = 0.01  # a tag further than this from its mapped pose has moved ...
    moved_orientation_rad: float = math.radians(1.0)  # ... or turned by more than this
    max_iterations: int = 30  # of Levenberg-Marquardt, per pass
    rel_tolerance: float = 1e-7  # stop when an iteration lowers the cost by less than this fraction

    def __post_init__(self) -> None:
        if self.max_frames < 2 or self.min_views < 2 or self.min_tags_per_frame < 2:
            raise ValueError("max_frames, min_views and min_tags_per_frame must be >= 2")
        for name in ("huber_sigmas", "gravity_sigma_rad", "prior_sigma_position_m",
                     "prior_sigma_orientation_rad", "inconsistent_rms_sigmas"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")


@dataclass
class SurveyResult:
    """What a survey produced.

    Attributes
    ----------
    tagmap : TagMap
        The surveyed map (with per-tag sigmas), plus mapped tags it could not survey, unchanged.
    report : dict
        JSON-ready: per-tag observations, viewing-angle spread, residuals, moves, refusals.
    covariance : dict[int, numpy.ndarray (6, 6)]
        Per surveyed tag, the covariance of [rotation about world x, y, z (rad), position (m)].
    """

    tagmap: TagMap
    report: dict
    covariance: dict[int, np.ndarray]
