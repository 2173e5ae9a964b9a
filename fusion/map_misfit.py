"""Map misfit: a tag map off by centimetres, as the tag poses show it, and the map error it implies.

A tape-measured map places each tag a few centimetres and degrees off. Each tag's corners then
fit a camera pose of their own, and no one pose fits all the tags of a frame: the multi-tag
pose's reprojection RMS, a fraction of a pixel on a good map (the detector's noise), is several
pixels (about 7 px on the simulated ``survey`` map, tags off by up to 5 cm and 3 deg, seen from
1.5-2 m). A filter that takes such a map as exact is confidently wrong: on that map it was 94 cm
RMSE with a position NEES of 650.

``MapMisfit`` keeps the reprojection RMS and the median tag range of the fixes of at least
``min_tags`` tags over the last ``window_s`` seconds. When their median RMS exceeds ``min_px``,
it gives the 1-sigma of tag position the misfit implies for the tags that carry none of their
own: twice the misfit at the fixes' median range, ``2 * rms * range / f`` (the pose fit absorbs
part of the tags' errors, and a map error moves a tag's four corners together). The filter adds
it to those tags' measurement noise (``fusion.update_tags``'s map sigma) and holds its position
covariance at no less than that sigma squared over the tags used: the same tags' map errors do
not average out over frames.
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from calibration_store.schema import CameraCalibration, TagMap
from fusion.tag_geometry import tag_geometry

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapMisfitOptions:
    """Attributes
    ----------
    window_s : float
        Fixes kept this long, s.
    min_tags : int
        Fixes of fewer tags say little about the map (a single tag fits any pose).
    min_fixes : int
        Fewer fixes in the window: no verdict.
    min_px : float
        A median reprojection RMS above this, px, is a map that does not fit itself. Medians of
        fixes of 3+ tags measured on the simulated scenarios (every 10th frame): tank 0.03 px,
        ``tank_murky`` 0.07, ``turbid`` and ``turbid_wall`` 0.43 (90 % below 0.6); the ``survey``
        map 3.9 px (10 % below 1.8).
    """

    window_s: float = 10.0
    min_tags: int = 3
    min_fixes: int = 15
    min_px: float = 1.5

    def __post_init__(self) -> None:
        if not (self.window_s > 0 and self.min_tags >= 2 and self.min_fixes >= 1 and self.min_px > 0):
            raise ValueError("MapMisfitOptions: window_s > 0, min_tags >= 2, min_fixes >= 1, min_px > 0")


class MapMisfit:
    """The sliding window of fixes (see the module docstring)."""

    def __init__(self, tagmap: TagMap, camera: CameraCalibration, options: MapMisfitOptions | None = None):
        self.options = options or MapMisfitOptions()
        self._centres = {i: c.mean(axis=0) for i, (c, _) in tag_geometry(tagmap).items()}
        self._f = 0.5 * (float(camera.K[0, 0]) + float(camera.K[1, 1]))
        self._t: list[int] = []
        self._rms: list[float] = []
        self._range: list[float] = []
        # The same values kept sorted: a median at every fix is then an index, not a sort (np.median
        # of the window's few hundred values at every frame cost more than the rest of the watch).
        self._rms_sorted: list[float] = []
        self._range_sorted: list[float] = []
        self.sigma_m = 0.0  # the map's implied position 1-sigma (0: the map fits)
        self.median_px: float | None = None

    def add(self, t_ns: int, tag_pose) -> None:
        """One frame's multi-tag pose (``TagPoseResult`` or None), at ``t_ns``."""
        o = self.options
        if tag_pose is None or tag_pose.n_tags < o.min_tags:
            return
        p = tag_pose.T_world_cam.t
        ranges = [float(np.linalg.norm(self._centres[i] - p)) for i in tag_pose.tag_ids if i in self._centres]
        if not ranges:
            return
        if not math.isfinite(tag_pose.reproj_rms_px):
            return  # no number to judge the map by (and the sorted windows need ordered values)
        k = bisect.bisect_right(self._t, t_ns)
        rms, rng = float(tag_pose.reproj_rms_px), _median(sorted(ranges))
        self._t.insert(k, int(t_ns))
        self._rms.insert(k, rms)
        self._range.insert(k, rng)
        bisect.insort(self._rms_sorted, rms)
        bisect.insort(self._range_sorted, rng)
        cut = bisect.bisect_left(self._t, self._t[-1] - int(o.window_s * 1e9))
        if cut:
            for v in self._rms[:cut]:
                del self._rms_sorted[bisect.bisect_left(self._rms_sorted, v)]
            for v in self._range[:cut]:
                del self._range_sorted[bisect.bisect_left(self._range_sorted, v)]
            del self._t[:cut], self._rms[:cut], self._range[:cut]
        if len(self._t) < o.min_fixes:
            return
        m = _median(self._rms_sorted)
        self.median_px = m
        sigma = 2.0 * m * _median(self._range_sorted) / self._f if m > o.min_px else 0.0
        if (sigma > 0) != (self.sigma_m > 0):
            if sigma > 0:
                log.warning("the tag map does not fit itself: multi-tag poses miss their corners by "
                            "%.1f px (median of %d): tags taken as %.1f cm off; survey the tag field "
                            "(seapose survey)", m, len(self._t), 100 * sigma)
            else:
                log.info("the tag map fits again (%.1f px)", m)
        self.sigma_m = sigma

    def widen(self, obs):
        """``obs`` (``CornerObservations``) with the implied sigma on tags without a map sigma."""
        if self.sigma_m <= 0 or obs.n == 0:
            return obs
        n_t = obs.n // 4
        ms = np.zeros((n_t, 6)) if obs.map_sigma is None else np.array(obs.map_sigma, float)
        bare = ~np.any(ms != 0, axis=1)
        ms[bare, :3] = self.sigma_m
        return replace(obs, map_sigma=ms)

    def floor(self, P: np.ndarray, sl: slice, n_tags: int) -> np.ndarray:
        """``P`` with the variances of ``sl`` (the position) at least sigma^2 / ``n_tags``."""
        if self.sigma_m <= 0 or n_tags < 1:
            return P
        lo = self.sigma_m**2 / n_tags
        idx = np.arange(sl.start, sl.stop)
        d = P[idx, idx]
        if np.all(d >= lo):
            return P
        P = P.copy()
        P[idx, idx] = np.maximum(d, lo)
        return P

    def status(self) -> dict:
        m = self.median_px
        return {"fixes": len(self._t), "median_reproj_px": None if m is None else round(m, 2),
                "map_sigma_m": round(self.sigma_m, 4)}


def _median(s: list[float]) -> float:
    """The median of the sorted, non-empty ``s``: ``np.median``'s number (the mean of the middle
    two for an even count), without its array and sort."""
    n = len(s)
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


def map_misfit_warning(status: dict) -> str:
    """The operator's line for a map that does not fit itself (``MapMisfit.status()``)."""
    return (f"the tag map does not fit itself: multi-tag poses miss their corners by "
            f"{status['median_reproj_px']:.1f} px, so tags are taken as about "
            f"{100 * status['map_sigma_m']:.1f} cm off; survey the tag field (seapose survey) to remap it")
