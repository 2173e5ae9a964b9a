"""Tracking-mode detection: search where the filter predicts the tags, the whole frame now and then.

Most of the AprilTag detector's time goes into segmenting the whole image into candidate
quads (at 640x480 on the simulated tank, 3.7 ms a frame at decimate 2, of which a flat grey
frame costs 0.4 ms). Once the filter knows the camera pose, every mapped tag's image position
is predicted to a few pixels, so the detector runs on small regions around the predictions
instead (a region is a crop, not a resample: its corners are the whole frame's), at full
resolution: a region is small, and a far tag of 25-30 px that decimation loses is found there.
A predicted tag missing from its region is searched for again in a contrast-stretched copy
of the region (turbid water leaves a tag a few tens of grey levels of contrast). The whole
frame is searched whenever the prediction cannot be trusted: no
estimate yet, an uncertain one, no mapped tag predicted in view (an outage: a tag may come
back anywhere), and every ``full_every`` frames regardless, so a prediction that is wrong in a
way the covariance does not show is caught. A predicted tag missing from its region sends the
same frame to a whole-frame search, unless the last whole-frame search did not find it either
(a tag too oblique or too far to detect must not make every frame cost twice).

A region's cost is its tag's, not its pixels' (the segmentation of the tag's own cells: 1-2 ms
a region at full resolution on the development host, 0.15 ms on a flat crop), so a region whose
tag is predicted large is searched decimated, with the library's edge refinement on the
full-resolution image, on a ladder by size (``decimate_ladder``): on the 40 s tank recording,
around the true pose, decimate 2 halves a region's cost and leaves the corners 0.064 px RMS
from the truth (0.059 at full resolution), and decimate 3 on tags of 40 px and more costs 0.7
of decimate 2 with the same corners (0.074 px; README, "Fitting the Pi 4"). Murky water is
different: a faint tag that full resolution finds is often lost decimated (on ``turbid`` a
40-47 px tag was found in 26 % of its regions at decimate 3, 92 % at 2). So a region whose tag a
rung misses is searched again on the next, finer rung in the same frame, down to full
resolution, and that tag starts on the finer rung for ``full_res_hold_frames`` frames:
detection finds what full resolution finds, at the decimated cost where the water allows it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from calibration_store.schema import CameraCalibration, TagMap
from core.geometry import Pose
from fusion.detect import Detection, DetectorOptions, TagDetector
from fusion.tag_geometry import NEXT_CORNER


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
        ... and the largest 1-sigma of its attitude below this, rad.
    margin_frac, margin_px : float, int
        A region extends the predicted tag's bounding box by ``margin_px + margin_frac * its
        larger side`` on every side (15 px for a 45 px tag: the detector must see the tag's white
        surround), plus ``sigma_margin`` times the prediction's 1-sigma in pixels,
        ``f (sigma_attitude + sigma_position / depth)``, so that a prediction made while coasting
        still finds its tag.
    sigma_margin : float
        How many sigmas of the prediction a region covers.
    max_area_frac : float
        Regions covering more than this fraction of the frame: search the whole frame instead.
    region_decimate : float
        ``quad_decimate`` of the region searches (1.0: full resolution).
    decimate_ladder : tuple of (float, float)
        ``(min_side_px, quad_decimate)`` rungs, coarsest first: a tag predicted at least
        ``min_side_px`` on its shortest side is searched at that ``quad_decimate`` first, and on
        each finer rung in turn (then ``region_decimate``) while it is missed. Rungs no coarser
        than ``region_decimate`` are ignored; () searches every region at ``region_decimate``.
    full_res_hold_frames : int
        A tag a rung missed starts on the next finer rung for this many frames.
    enhance : bool
        Search a predicted tag's region again, contrast-stretched (CLAHE), when it is missing.
    max_regions : int
        Search at most this many regions a frame (0: every predicted tag), the tags searched
        longest ago first, then the largest: where more tags are in view, each is measured every
        other frame or so, and a frame costs what a few tags do (a region is 0.5-1 ms, README
        "Fitting the Pi 4"). Tags the last whole-frame search did not find wait ``full_every``
        frames longer (demoted, never starved: the regions find tags a whole frame misses).
    """

    enabled: bool = True
    full_every: int = 30
    max_sigma_m: float = 0.25
    max_sigma_rad: float = math.radians(3.0)
    margin_frac: float = 0.15
    margin_px: int = 8
    sigma_margin: float = 3.0
    max_area_frac: float = 0.5
    region_decimate: float = 1.0
    decimate_ladder: tuple[tuple[float, float], ...] = ((40.0, 3.0), (32.0, 2.0))
    full_res_hold_frames: int = 30
    enhance: bool = True
    max_regions: int = 0

    def __post_init__(self) -> None:
        if self.full_every < 1:
            raise ValueError(f"TrackingOptions.full_every must be >= 1, got {self.full_every}")
        if not (self.max_sigma_m > 0 and self.max_sigma_rad > 0 and self.margin_frac >= 0
                and self.sigma_margin >= 0 and self.margin_px >= 0 and 0 < self.max_area_frac <= 1
                and self.region_decimate >= 1 and self.full_res_hold_frames >= 0 and self.max_regions >= 0):
            raise ValueError("TrackingOptions: max_sigma_m, max_sigma_rad > 0, margins >= 0, "
                             "0 < max_area_frac <= 1, region_decimate >= 1, full_res_hold_frames >= 0, "
                             "max_regions >= 0")
        rungs = list(self.decimate_ladder)
        if any(not (side > 0 and d >= 1) for side, d in rungs) or any(
                not (a[0] > b[0] and a[1] > b[1]) for a, b in zip(rungs, rungs[1:], strict=False)):
            raise ValueError("TrackingOptions.decimate_ladder: (min_side_px > 0, quad_decimate >= 1) "
                             f"rungs, both strictly decreasing; got {self.decimate_ladder}")


@dataclass
class TrackingStats:
    frames: int = 0
    full: int = 0  # frames searched whole
    regions: int = 0  # regions searched
    researched: int = 0  # frames searched whole after their regions missed a predicted tag
    enhanced: int = 0  # regions searched again contrast-stretched
    recovered: int = 0  # tags found by that second search
    decimated: int = 0  # regions searched first on a rung of the decimation ladder
    retried: int = 0  # searches again on a finer rung (their tag missed)
    budgeted: int = 0  # predicted tags left for a later frame by max_regions

    def to_dict(self) -> dict:
        return {"frames": self.frames, "full_frames": self.full, "regions": self.regions,
                "researched_frames": self.researched, "enhanced_regions": self.enhanced,
                "recovered_tags": self.recovered, "decimated_regions": self.decimated,
                "retried_regions": self.retried, "budgeted_tags": self.budgeted}


class TrackingDetector:
    """Detections of one frame, searched where the predicted camera pose says the tags are.

    Parameters
    ----------
    options : DetectorOptions
        Detector settings; regions are searched with ``tracking.region_decimate`` instead of
        ``options.quad_decimate``.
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
        same = options.quad_decimate == self.tracking.region_decimate
        self.region_detector = (self.detector if same else
                                TagDetector(replace(options, quad_decimate=self.tracking.region_decimate)))
        t = self.tracking
        # (min side, detector) per rung coarser than the regions' own decimation, coarsest first
        self.rungs: list[tuple[float, TagDetector]] = [
            (side, self.detector if options.quad_decimate == d else
             TagDetector(replace(options, quad_decimate=d)))
            for side, d in t.decimate_ladder if d > t.region_decimate]
        self._held: dict[int, tuple[int, int]] = {}  # tag id -> (first rung to try, until frame count)
        self._clahe = cv2.createCLAHE(clipLimit=4.0, tileGridSize=(2, 2))
        self.camera = camera
        self._ids = np.array([t.id for t in tagmap.tags], dtype=int)
        self._corners = (np.concatenate([t.corners_world() for t in tagmap.tags])
                         if tagmap.tags else np.zeros((0, 3)))
        self._since_full = 0
        self._unseen: set[int] = set()  # predicted in view, not found by the last whole-frame search
        self._searched: dict[int, int] = {}  # tag id -> the frame count its region was last searched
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
            predicted = self._predict(gray.shape, T_world_cam, sigma_position_m, sigma_attitude_rad)
        reliable = (predicted is not None and sigma_position_m < t.max_sigma_m
                    and sigma_attitude_rad < t.max_sigma_rad)
        if reliable and predicted[0] and self._since_full + 1 < t.full_every:
            ids, boxes, sides = self._budget(*predicted)
            found = self._search_regions(gray, ids, boxes, sides)
            # Nothing found where tags were predicted (unless the whole frame did not show them
            # either): the prediction may be off, search this frame whole rather than lose it. A
            # tag missing beside found ones is too faint or too far; the found ones confirm the
            # prediction, and a whole-frame search would not find the missing one either.
            if not found.keys() & set(ids) and set(ids) - self._unseen:
                self.stats.researched += 1
            else:
                self._since_full += 1
                return [found[k] for k in sorted(found)]
        self.stats.full += 1
        self._since_full = 0
        dets = self.detector.detect(gray)
        if t.max_regions:
            for d in dets:  # measured now: the budget's next regions go to the others first
                self._searched[d.id] = self.stats.frames
        # Only a reliable prediction says which tags the whole frame should have shown.
        self._unseen = set(predicted[0]) - {d.id for d in dets} if reliable else set()
        return dets

    def _budget(self, ids: list[int], boxes: list, sides: list[float]) -> tuple[list, list, list]:
        """The ``max_regions`` predicted tags to search this frame (all of them without a budget)."""
        n = self.tracking.max_regions
        if n:
            for i in ids:
                self._searched.setdefault(i, -1)
        if not n or len(ids) <= n:
            for i in ids:
                self._searched[i] = self.stats.frames
            return ids, boxes, sides
        # A tag the last whole frame did not show waits as if searched full_every frames later: it
        # may be one only the full-resolution regions find (far, faint), so it is demoted, never
        # starved.
        late = self.tracking.full_every

        def key(k: int) -> tuple[int, float]:
            return self._searched[ids[k]] + (late if ids[k] in self._unseen else 0), -sides[k]

        order = sorted(range(len(ids)), key=key)[:n]
        order.sort()  # keep the prediction's order (by map position)
        for k in order:
            self._searched[ids[k]] = self.stats.frames
        self.stats.budgeted += len(ids) - n
        return [ids[k] for k in order], [boxes[k] for k in order], [sides[k] for k in order]

    def _search_regions(self, gray: np.ndarray, ids: list[int], boxes, sides: list[float]
                        ) -> dict[int, Detection]:
        found: dict[int, Detection] = {}
        n = self.stats.frames
        rungs = self.rungs
        for tag_id, (x0, y0, x1, y1), side in zip(ids, boxes, sides, strict=True):
            self.stats.regions += 1
            crop = gray[y0:y1, x0:x1]
            first = next((i for i, (min_side, _) in enumerate(rungs) if side >= min_side), len(rungs))
            held = self._held.get(tag_id)
            if held is not None and held[1] >= n:
                first = max(first, held[0])
            if first < len(rungs):
                self.stats.decimated += 1
            for i in range(first, len(rungs)):
                dets = rungs[i][1].detect(crop, offset=(x0, y0))
                if any(d.id == tag_id for d in dets):
                    _keep_best(found, dets)
                    break
                # missed on this rung (faint, blurred): the finer one now, and first for a while
                self.stats.retried += 1
                self._held[tag_id] = (i + 1, n + self.tracking.full_res_hold_frames)
            else:
                _keep_best(found, self.region_detector.detect(crop, offset=(x0, y0)))
        if self.tracking.enhance:
            for tag_id, (x0, y0, x1, y1) in zip(ids, boxes, strict=True):
                if tag_id in found:
                    continue
                self.stats.enhanced += 1
                crop = self._clahe.apply(np.ascontiguousarray(gray[y0:y1, x0:x1]))
                dets = [d for d in self.region_detector.detect(crop, offset=(x0, y0)) if d.id == tag_id]
                self.stats.recovered += len(dets)
                _keep_best(found, dets)
        return found

    def _predict(self, shape, T_world_cam: Pose, sigma_position_m: float, sigma_attitude_rad: float
                 ) -> tuple[list[int], list[tuple[int, int, int, int]], list[float]] | None:
        """(ids, boxes, sides): one box (x0, y0, x1, y1) and the shortest predicted side, px, per
        mapped tag predicted wholly in view, or None when the regions would cost more than the
        whole frame. No id (nothing predicted in view:
        an outage, a tag may come back anywhere) also means a whole-frame search. Boxes may overlap
        (a tag found twice is kept once): merging them into their union was measured to search
        half the frame on the tank run."""
        h, w = shape[:2]
        t = self.tracking
        # The same numbers as the plain numpy formulation (np.all, np.roll, np.linalg.norm, np.prod),
        # with fewer calls: this runs every frame, and numpy's per-call overhead was most of its cost.
        T_cam_world = T_world_cam.inverse()
        p_cam = T_cam_world.apply(self._corners).reshape(-1, 4, 3)
        depth = p_cam[:, :, 2].min(axis=1)  # every corner in front <=> the nearest one is
        in_front = depth > 0.05
        if not in_front.any():
            return [], [], []
        ids = self._ids[in_front]
        depth = depth[in_front]
        corners = self._corners.reshape(-1, 4, 3)[in_front].reshape(-1, 3)
        rvec = cv2.Rodrigues(T_cam_world.R)[0]
        uv, _ = cv2.projectPoints(corners, rvec, T_cam_world.t, self.camera.K, self.camera.dist)
        uv = uv.reshape(-1, 4, 2)
        lo, hi = uv.min(axis=1), uv.max(axis=1)  # (T, 2) bounding boxes
        b = self.detector.options.min_border_px
        # A tag cut by the frame's edge would be dropped by the detector: no region for it.
        inside = (lo.min(axis=1) >= b) & (hi[:, 0] <= w - 1 - b) & (hi[:, 1] <= h - 1 - b)
        if not inside.any():
            return [], [], []
        ids, lo, hi, depth, uv = ids[inside], lo[inside], hi[inside], depth[inside], uv[inside]
        edge = uv - uv[:, NEXT_CORNER]
        sides = np.sqrt((edge * edge).sum(axis=2)).min(axis=1)
        f = float(max(self.camera.K[0, 0], self.camera.K[1, 1]))
        sigma_px = f * (sigma_attitude_rad + sigma_position_m / depth)
        m = (t.margin_px + t.margin_frac * (hi - lo).max(axis=1) + t.sigma_margin * sigma_px)[:, None]
        x0y0 = np.maximum(np.floor(lo - m), 0).astype(int)
        x1y1 = np.minimum(np.ceil(hi + m) + 1, [w, h]).astype(int)
        size = x1y1 - x0y0
        if (size[:, 0] * size[:, 1]).sum() > t.max_area_frac * w * h:
            return None
        return ids.tolist(), [(x0, y0, x1, y1) for (x0, y0), (x1, y1) in zip(x0y0.tolist(), x1y1.tolist(),
                                                                             strict=True)], sides.tolist()


def _keep_best(found: dict[int, Detection], dets: list[Detection]) -> None:
    """Add ``dets`` to ``found`` (by id), keeping the higher decision margin of a tag found twice."""
    for det in dets:
        if det.id not in found or det.decision_margin > found[det.id].decision_margin:
            found[det.id] = det
