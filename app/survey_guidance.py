"""Live guidance while a survey records: an output counting each tag's views (frames shared with
another tag, on the stride the solver will keep) and the spread of its viewing directions.

The thresholds are the solver's: a tag needs ``SurveyOptions.min_views`` adjusted frames shared
with another tag (fewer are refused as "too few views"). ``fusion.survey`` does not refuse on the
spread of viewing angles, but a tag seen from one direction only has a depth and tilt the
adjustment barely constrains; ``MIN_SPREAD_DEG`` is the guidance's own bar for it.
"""

from __future__ import annotations

import logging
import threading

import cv2
import numpy as np

from fusion.survey import SurveyOptions
from fusion.survey_report import max_pairwise_angle_deg

log = logging.getLogger(__name__)

# Guidance only (the solver refuses on views, not on spread): 15 deg between the most different
# viewing directions of a tag is a sweep that crosses in front of it, not a pass by one side.
MIN_SPREAD_DEG = 15.0
_MAX_DIRECTIONS = 300  # per tag, for the spread (the pairwise maximum on at most this many)


def _directions_in_tag(corners_px: np.ndarray, size: float, camera) -> np.ndarray | None:
    """Unit vector from the tag to the camera, tag frame, from one view (IPPE square PnP)."""
    h = size / 2.0
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, np.asarray(corners_px, float), camera.K, camera.dist,
                                                flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if n == 0:
        return None
    best = int(np.argmin(np.asarray(errs).ravel()))
    R_cam_tag = cv2.Rodrigues(rvecs[best])[0]
    p_tag_cam = -R_cam_tag.T @ tvecs[best].ravel()  # the camera's centre in the tag frame
    norm = float(np.linalg.norm(p_tag_cam))
    return None if norm <= 0 else p_tag_cam / norm


class SurveyGuidance:
    """An output (``app.outputs.base`` protocol) counting each tag's views while a survey records.

    A view, as the solver counts it, is a frame where the tag is seen with another tag.
    ``read_frames`` keeps every ``ceil(frames / max_frames)``-th frame of the recording, so the
    views the solver will have are estimated on that stride (``views_expected``).
    """

    name = "survey_guidance"

    def __init__(self, options: SurveyOptions | None = None):
        self.options = options or SurveyOptions()
        self._lock = threading.Lock()
        self._camera = None
        self._sizes: dict[int, float] = {}
        self._default_size = 0.1
        self._mapped: set[int] = set()
        self._frames = 0
        self._view_frames: dict[int, list[int]] = {}  # tag -> indexes of frames shared with another tag
        self._directions: dict[int, list[np.ndarray]] = {}
        self._seen: dict[int, int] = {}

    # -- the output protocol (pipeline thread) -------------------------------------------------
    def start(self, context) -> None:
        with self._lock:
            self._camera = context.calibration.camera
            self._sizes = {t.id: t.size for t in context.tagmap.tags}
            self._mapped = set(self._sizes)
            if self._sizes:
                self._default_size = float(np.median(list(self._sizes.values())))

    def on_imu(self, sample) -> None:
        pass

    def on_frame(self, frame, result) -> None:
        dets = list(result.detections)
        with self._lock:
            k = self._frames
            self._frames += 1
            camera = self._camera
        if camera is None:
            return
        ids = {d.id for d in dets}
        shared = len(ids) >= self.options.min_tags_per_frame
        dirs = {}
        for d in dets if shared else ():
            size = self._sizes.get(d.id, self._default_size)
            dirs[d.id] = _directions_in_tag(d.corners_px, size, camera)
        with self._lock:
            for tid in ids:
                self._seen[tid] = self._seen.get(tid, 0) + 1
                if shared:
                    self._view_frames.setdefault(tid, []).append(k)
                    if dirs.get(tid) is not None:
                        self._directions.setdefault(tid, []).append(dirs[tid])

    def health(self) -> dict:
        with self._lock:
            return {"state": "running", "frames": self._frames, "tags": len(self._seen)}

    def close(self) -> None:
        pass

    # -- readers (any thread) ---------------------------------------------------------------------
    def snapshot(self) -> dict:
        """Per tag: frames seen, views (frames shared with another tag), the views the solver will
        keep, the viewing-angle spread (deg) and whether it has enough; with the thresholds."""
        opt = self.options
        with self._lock:
            n = self._frames
            seen = dict(self._seen)
            views = {t: list(v) for t, v in self._view_frames.items()}
            dirs = {t: list(v) for t, v in self._directions.items()}
            mapped = set(self._mapped)
        stride = max(1, -(-n // opt.max_frames))
        tags = []
        for tid in sorted(seen):
            v = views.get(tid, [])
            expected = sum(1 for k in v if k % stride == 0)
            spread = max_pairwise_angle_deg(np.array(dirs.get(tid, [])).reshape(-1, 3))
            tags.append({"id": tid, "mapped": tid in mapped, "frames_seen": seen[tid], "views": len(v),
                         "views_expected": expected, "spread_deg": round(spread, 1),
                         "enough_views": expected >= opt.min_views,
                         "enough_spread": spread >= MIN_SPREAD_DEG,
                         "enough": expected >= opt.min_views and spread >= MIN_SPREAD_DEG})
        return {"frames": n, "stride": stride, "tags": tags,
                "thresholds": {"min_views": opt.min_views, "min_tags_per_frame": opt.min_tags_per_frame,
                               "max_frames": opt.max_frames, "min_spread_deg": MIN_SPREAD_DEG,
                               "views_from": "fusion.survey refuses a tag with fewer adjusted frames "
                                             "shared with another tag",
                               "spread_from": "guidance only: fusion.survey reports the spread but "
                                              "does not refuse on it"}}
