"""Tracking-mode detection: search where the filter predicts the tags, the whole frame now and then.

Most of the AprilTag detector's time goes into segmenting the whole image into candidate
quads (at 640x480 on the simulated tank, 3.7 ms a frame at decimate 2, of which a flat grey
frame costs 0.4 ms). Once the filter knows the camera pose, every mapped tag's image position
is predicted to a few pixels, so the detector runs on small regions around the predictions
instead, with the same settings (a region is a crop, not a resample: its corners are the
whole frame's). The whole frame is searched whenever the prediction cannot be trusted: no
estimate yet, an uncertain one, no mapped tag predicted in view (an outage: a tag may come
back anywhere), and every ``full_every`` frames regardless, so a prediction that is wrong in a
way the covariance does not show is caught. A predicted tag missing from its region sends the
same frame to a whole-frame search, unless the last whole-frame search did not find it either
(a tag too oblique or too far to detect must not make every frame cost twice).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration, TagMap
from core.geometry import Pose
from fusion.detect import Detection, DetectorOptions, TagDetector


@dataclass(frozen=True)
class TrackingOptions:
    """When to trust the prediction, and how much room to leave around it.

    Attributes
    ----------
    enabled : bool
        False: every frame is searched whole (detection is then a function of the image alone).
    full_every : int
        A whole-frame search at least every this many frames.
    max_sigma_m : float
        The prediction is used only while the largest 1-sigma of the camera position is below
        this, m.
    max_sigma_rad : float
        ... and the largest 1-sigma of its attitude below this, rad (0.5 deg: 5 px at 530 px focal
        length, a third of the margin).
    margin_frac, margin_px : float, int
        A region extends the predicted tag's bounding box by ``margin_px + margin_frac * its
        larger side`` on every side: 15 px for a 45 px tag, where a tracked prediction is off by
        about a pixel, and the detector still sees the tag's white surround.
    max_area_frac : float
        Regions covering more than this fraction of the frame: search the whole frame instead.
    """

    enabled: bool = True
    full_every: int = 30
    max_sigma_m: float = 0.05
    max_sigma_rad: float = math.radians(0.5)
    margin_frac: float = 0.15
    margin_px: int = 8
    max_area_frac: float = 0.5

    def __post_init__(self) -> None:
        if self.full_every < 1:
            raise ValueError(f"TrackingOptions.full_every must be >= 1, got {self.full_every}")
        if not (self.max_sigma_m > 0 and self.max_sigma_rad > 0 and self.margin_frac >= 0
                and self.margin_px >= 0 and 0 < self.max_area_frac <= 1):
            raise ValueError("TrackingOptions: max_sigma_m, max_sigma_rad > 0, margins >= 0, "
                             "0 < max_area_frac <= 1")


@dataclass
class TrackingStats:
    frames: int = 0
    full: int = 0  # frames searched whole
    regions: int = 0  # regions searched
    researched: int = 0  # frames searched whole after their regions missed a predicted tag

    def to_dict(self) -> dict:
        return {"frames": self.frames, "full_frames": self.full, "regions": self.regions,
                "researched_frames": self.researched}


class TrackingDetector:
    """Detections of one frame, searched where the predicted camera pose says the tags are.

    Parameters
    ----------
    options : DetectorOptions
        Detector settings, the same for regions and whole frames.
    tagmap, camera : the map and the intrinsics the predictions are made with.
    tracking : TrackingOptions
    """

    def __init__(self, options: DetectorOptions, tagmap: TagMap, camera: CameraCalibration,
                 tracking: TrackingOptions | None = None):
        self.tracking = tracking or TrackingOptions()
        if self.tracking.margin_px <= options.min_border_px:
            raise ValueError(f"TrackingOptions.margin_px ({self.tracking.margin_px}) must exceed the "
                             f"detector's min_border_px ({options.min_border_px}): a tag that close to "
                             "its region's edge is dropped")
        self.detector = TagDetector(options)
        self.camera = camera
        self._ids = np.array([t.id for t in tagmap.tags], dtype=int)
        self._corners = (np.concatenate([t.corners_world() for t in tagmap.tags])
                         if tagmap.tags else np.zeros((0, 3)))
        self._since_full = 0
        self._unseen: set[int] = set()  # predicted in view, not found by the last whole-frame search
        self.stats = TrackingStats()

    def detect(self, gray: np.ndarray, T_world_cam: Pose | None = None, sigma_position_m: float | None = None,
               sigma_attitude_rad: float = 0.0) -> list[Detection]:
        """Tags in ``gray``, sorted by id.

        ``T_world_cam`` is the predicted camera pose at the frame's exposure, ``sigma_position_m``
        and ``sigma_attitude_rad`` the largest 1-sigma of its position and attitude (None: no
        prediction).
        """
        self.stats.frames += 1
        t = self.tracking
        predicted = None
        if t.enabled and T_world_cam is not None and sigma_position_m is not None and len(self._ids):
            predicted = self._predict(gray.shape, T_world_cam)
        reliable = (predicted is not None and sigma_position_m < t.max_sigma_m
                    and sigma_attitude_rad < t.max_sigma_rad)
        if reliable and predicted[0] and self._since_full + 1 < t.full_every:
            ids, boxes = predicted
            found = self._search_regions(gray, boxes)
            # A tag predicted in view and not found (unless the whole frame did not show it either):
            # search this frame whole rather than lose it.
            if not (set(ids) - self._unseen) <= found.keys():
                self.stats.researched += 1
            else:
                self._since_full += 1
                return [found[k] for k in sorted(found)]
        self.stats.full += 1
        self._since_full = 0
        dets = self.detector.detect(gray)
        # Only a reliable prediction says which tags the whole frame should have shown.
        self._unseen = set(predicted[0]) - {d.id for d in dets} if reliable else set()
        return dets

    def _search_regions(self, gray: np.ndarray, boxes) -> dict[int, Detection]:
        found: dict[int, Detection] = {}
        for x0, y0, x1, y1 in boxes:
            self.stats.regions += 1
            for det in self.detector.detect(gray[y0:y1, x0:x1], offset=(x0, y0)):
                if det.id not in found or det.decision_margin > found[det.id].decision_margin:
                    found[det.id] = det
        return found

    def _predict(self, shape, T_world_cam: Pose) -> tuple[list[int], list[tuple[int, int, int, int]]] | None:
        """(ids, boxes): one box (x0, y0, x1, y1) per mapped tag predicted wholly in view, or None
        when the regions would cost more than the whole frame. No id (nothing predicted in view:
        an outage, a tag may come back anywhere) also means a whole-frame search. Boxes may overlap
        (a tag found twice is kept once): merging them into their union was measured to search
        half the frame on the tank run."""
        h, w = shape[:2]
        t = self.tracking
        T_cam_world = T_world_cam.inverse()
        p_cam = T_cam_world.apply(self._corners).reshape(-1, 4, 3)
        in_front = np.all(p_cam[:, :, 2] > 0.05, axis=1)
        if not np.any(in_front):
            return [], []
        ids = self._ids[in_front]
        corners = self._corners.reshape(-1, 4, 3)[in_front].reshape(-1, 3)
        rvec = cv2.Rodrigues(T_cam_world.R)[0]
        uv, _ = cv2.projectPoints(corners, rvec, T_cam_world.t, self.camera.K, self.camera.dist)
        uv = uv.reshape(-1, 4, 2)
        lo, hi = uv.min(axis=1), uv.max(axis=1)  # (T, 2) bounding boxes
        b = self.detector.options.min_border_px
        # A tag cut by the frame's edge would be dropped by the detector: no region for it.
        inside = np.all(lo >= b, axis=1) & (hi[:, 0] <= w - 1 - b) & (hi[:, 1] <= h - 1 - b)
        if not np.any(inside):
            return [], []
        ids, lo, hi = ids[inside], lo[inside], hi[inside]
        m = (t.margin_px + t.margin_frac * np.max(hi - lo, axis=1))[:, None]
        x0y0 = np.maximum(np.floor(lo - m), 0).astype(int)
        x1y1 = np.minimum(np.ceil(hi + m) + 1, [w, h]).astype(int)
        if np.prod(x1y1 - x0y0, axis=1).sum() > t.max_area_frac * w * h:
            return None
        return ids.tolist(), [(x0, y0, x1, y1) for (x0, y0), (x1, y1) in zip(x0y0.tolist(), x1y1.tolist(),
                                                                             strict=True)]
