"""Map misfit: a tag map off by centimetres, as the tag poses show it, and the map error it implies.

A tape-measured map places each tag a few centimetres and degrees off. Each tag's corners then
fit a camera pose of their own, and no one pose fits all the tags of a frame: the multi-tag
pose's reprojection RMS, a fraction of a pixel on a good map (the detector's noise), is several
pixels (about 7 px on the simulated ``survey`` map, tags off by up to 5 cm and 3 deg, seen from
1.5-2 m). A filter that takes such a map as exact is confidently wrong: on that map it was 94 cm
RMSE with a position NEES of 650.

``MapMisfit`` keeps the fixes of at least ``min_tags`` tags over the last ``window_s`` seconds.
When they leave, in the median, more than ``min_noise_ratio`` times the residual the pixel noise
explains (``sigma_px^2 (8 n - 6)`` for ``n`` tags: 8 numbers a tag, less the pose's 6), it gives the
1-sigma of tag position the misfit implies for the tags that carry none of their own. A ratio, not
a fixed pixel figure: a fix of four tags clustered in the view leaves about 1 px on a map whose tags
are 2 cm off (the pose absorbs most of it), which a fixed 1.5 px floor let pass while the fix was
13 cm off. A least-squares pose absorbs the part of
the tags' errors that a camera move explains; what it leaves, for tags each off by ``sigma`` in
every axis, is ``sigma^2 |(I - H) G|^2`` (``G``: the corners' Jacobian in the tags' positions,
``H``: the fit's hat matrix), so each fix's residual sum of squares over that gain estimates
``sigma^2``; the window's fixes are pooled (sums of both).

The filter adds that sigma to those tags' measurement noise (``fusion.update_tags``'s map sigma)
and holds its position covariance at no less than what the same map error does to a fix of the
tags it used (``floor_fix``): the same tags' map errors do not average out over frames. The error
a fix takes from the map is mostly its attitude's, times the range; the EKF knows its tilt beside
the tags (gravity), so its floor is that of a fix with the filter's tilt sigma as a prior (its
heading comes from the same tags: no credit), while the camera-only estimator takes the whole fix's.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import Counter
from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np
from scipy.special import chdtri

from calibration_store.schema import CameraCalibration, TagMap
from core.geometry import skew
from fusion.tag_geometry import tag_geometry
from fusion.tag_pose import left_jacobian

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
    min_noise_ratio : float
        A window whose fixes leave, in the median, more than this many times the residual sum of
        squares the pixel noise explains is a map that does not fit itself. At the configured
        0.5 px and 4 tags, 2 is a reprojection RMS of 0.93 px. Median RMS of fixes of 3+ tags
        measured on the simulated scenarios (every 10th frame): tank 0.03 px, ``tank_murky``
        0.07, ``turbid`` and ``turbid_wall`` 0.43 (90 % below 0.6): ratios of 0.5 and less; the
        ``survey`` map 3.9 px (10 % below 1.8).
    confidence : float
        The map sigma taken is this upper confidence bound of the estimate: a window sees a few
        tags, each fixed in its error, so the estimate has ``3 x tags - 6`` degrees of freedom
        however many frames show them (at 5 tags, 9: the bound at 0.9 is 1.47 x the estimate).
    """

    window_s: float = 10.0
    min_tags: int = 3
    min_fixes: int = 15
    min_noise_ratio: float = 2.0
    confidence: float = 0.9

    def __post_init__(self) -> None:
        if not (self.window_s > 0 and self.min_tags >= 2 and self.min_fixes >= 1 and self.min_noise_ratio > 0
                and 0.5 <= self.confidence < 1):
            raise ValueError("MapMisfitOptions: window_s > 0, min_tags >= 2, min_fixes >= 1, "
                             "min_noise_ratio > 0, 0.5 <= confidence < 1")


class MapMisfit:
    """The sliding window of fixes (see the module docstring); ``pixel_sigma_px``: the corners'
    1-sigma the fixes' residuals are judged against."""

    def __init__(self, tagmap: TagMap, camera: CameraCalibration, options: MapMisfitOptions | None = None,
                 pixel_sigma_px: float = 0.5):
        if not pixel_sigma_px > 0:
            raise ValueError(f"MapMisfit: pixel_sigma_px must be > 0, got {pixel_sigma_px}")
        self.options = options or MapMisfitOptions()
        self.pixel_sigma_px = float(pixel_sigma_px)
        geometry = tag_geometry(tagmap)
        self._corners = {i: c for i, (c, _) in geometry.items()}
        self._K, self._dist = camera.K, camera.dist
        self._t: list[int] = []
        self._rms: list[float] = []
        self._rss: list[float] = []  # each fix's residual sum of squares, px^2 (0: a fix that fits)
        self._gain: list[float] = []  # ... and what a 1 m map error would leave, px^2 / m^2
        self._ids: list[tuple[int, ...]] = []  # ... and the tags it judged the map by
        self._seen: Counter[int] = Counter()  # those tags over the window (fixes with a gain)
        self._ratio: list[float] = []  # ... and its RSS over what the pixel noise explains
        # Both kept sorted too: a median at every fix is then an index, not a sort (np.median of
        # the window's few hundred values at every frame cost more than the rest of the watch).
        self._rms_sorted: list[float] = []
        self._ratio_sorted: list[float] = []
        self.sigma_m = 0.0  # the map's implied position 1-sigma (0: the map fits)
        self.median_px: float | None = None
        self.median_ratio: float | None = None  # the window's RSS over the noise's, median

    def add(self, t_ns: int, tag_pose, noise_scale: float = 1.0) -> None:
        """One frame's multi-tag pose (``TagPoseResult`` or None), at ``t_ns``; ``noise_scale``:
        the pixel noise as the innovations show it, over ``pixel_sigma_px`` (``fusion.consistency``)."""
        o = self.options
        if tag_pose is None or tag_pose.n_tags < o.min_tags:
            return
        n_mapped = sum(1 for i in tag_pose.tag_ids if i in self._corners)
        if n_mapped < o.min_tags:
            return
        rms = float(tag_pose.reproj_rms_px)
        if not math.isfinite(rms):
            return  # no number to judge the map by (and the sorted window needs ordered values)
        rss = rms**2 * 4 * n_mapped  # the RMS is over corners
        ratio = self._noise_ratio(rss, n_mapped, noise_scale)
        gain = 0.0
        if ratio > 0.25 * o.min_noise_ratio:  # a fix that fits (most, on a good map): not worth the cost
            sens = self._sensitivity(tag_pose.T_world_cam, self.corners(tag_pose.tag_ids))
            if sens is None:
                return
            gain = sens[0]
            ids = tuple(i for i in tag_pose.tag_ids if i in self._corners)
            loo = self._without_worst(tag_pose, sens[3], gain)
            if loo is not None:
                rss, gain, worst = loo
                rms = math.sqrt(rss / (4 * (n_mapped - 1)))
                ratio = self._noise_ratio(rss, n_mapped - 1, noise_scale)
                ids = ids[:worst] + ids[worst + 1:]
        else:
            rss, ids = 0.0, ()
        k = bisect.bisect_right(self._t, t_ns)
        self._t.insert(k, int(t_ns))
        self._rms.insert(k, rms)
        self._rss.insert(k, rss)
        self._gain.insert(k, gain)
        self._ids.insert(k, ids)
        self._ratio.insert(k, ratio)
        self._seen.update(ids)
        bisect.insort(self._rms_sorted, rms)
        bisect.insort(self._ratio_sorted, ratio)
        cut = bisect.bisect_left(self._t, self._t[-1] - int(o.window_s * 1e9))
        if cut:
            for v in self._rms[:cut]:
                del self._rms_sorted[bisect.bisect_left(self._rms_sorted, v)]
            for v in self._ratio[:cut]:
                del self._ratio_sorted[bisect.bisect_left(self._ratio_sorted, v)]
            for gone in self._ids[:cut]:
                self._seen.subtract(gone)
            self._seen = +self._seen  # drop the zero counts
            del self._t[:cut], self._rms[:cut], self._rss[:cut], self._gain[:cut], self._ids[:cut]
            del self._ratio[:cut]
        if len(self._t) < o.min_fixes:
            return
        self.median_px = _median(self._rms_sorted)
        self.median_ratio = _median(self._ratio_sorted)
        # pooled over the window's fixes (sum of residuals over sum of gains): the same few tags
        # seen for seconds may happen to fit each other, and a median would take their word
        sigma = 0.0
        if self.median_ratio > o.min_noise_ratio and sum(self._gain) > 0:
            sigma = math.sqrt(sum(self._rss) / sum(self._gain) * _upper_factor(len(self._seen), o.confidence))
        if (sigma > 0) != (self.sigma_m > 0):
            if sigma > 0:
                log.warning("the tag map does not fit itself: multi-tag poses miss their corners by "
                            "%.1f px (median of %d): tags taken as %.1f cm off; survey the tag field "
                            "(seapose survey)", self.median_px, len(self._t), 100 * sigma)
            else:
                log.info("the tag map fits again (%.1f px)", self.median_px)
        self.sigma_m = sigma

    def _noise_ratio(self, rss: float, n_tags: int, noise_scale: float) -> float:
        """A fix's residual sum of squares over what the pixel noise leaves ``n_tags`` tags' corners
        (8 numbers a tag, less the pose's 6)."""
        return rss / ((self.pixel_sigma_px * noise_scale) ** 2 * max(8 * n_tags - 6, 1))

    def _without_worst(self, tag_pose, JG: tuple, gain: float) -> tuple[float, float, int] | None:
        """(residual sum of squares, gain, the tag's index) of the fix refitted without its worst
        tag, when that tag alone carries the misfit: the others then fit each other (their map
        error per unit gain under a quarter of the whole fix's). One Gauss-Newton step from the
        joint solution."""
        r = tag_pose.residuals_px
        J, G = JG
        n = len(tag_pose.tag_ids)
        if r is None or n < 3 or r.shape[0] != 4 * n:
            return None
        r = r.reshape(-1)  # u, v per corner, as J's rows
        per_tag = (r * r).reshape(n, 8).sum(axis=1)
        w = int(np.argmax(per_tag))
        keep = np.ones(8 * n, bool)
        keep[8 * w:8 * w + 8] = False
        Jo, ro = J[keep], r[keep]
        Go = np.delete(G[keep], np.s_[3 * w:3 * w + 3], axis=1)
        try:
            ro = ro - Jo @ np.linalg.solve(Jo.T @ Jo, Jo.T @ ro)
            g = float(np.sum((Go - Jo @ np.linalg.solve(Jo.T @ Jo, Jo.T @ Go)) ** 2))
        except np.linalg.LinAlgError:
            return None
        rss = float(ro @ ro)
        if not g > 0 or rss / g > 0.25 * float(per_tag.sum()) / gain:
            return None
        return rss, g, w

    def corners(self, tag_ids) -> np.ndarray:
        """The world corners (4 n, 3) of the mapped ones of ``tag_ids``."""
        got = [self._corners[i] for i in tag_ids if i in self._corners]
        return np.concatenate(got) if got else np.zeros((0, 3))

    def _sensitivity(self, T_world_cam, obj: np.ndarray, tilt_sigma_rad: float | None = None
                     ) -> tuple | None:
        """How tag-position errors show in a fix of the tags whose corners are ``obj`` (4 n, 3)
        from ``T_world_cam``, per tag
        off by 1 m of isotropic error, linearised there: (the residual sum of squares, px^2, they
        leave after the pose fit; the covariance (3, 3) of the fix's camera position they cause,
        with the tilt (roll and pitch about the world's x and y axes) known to ``tilt_sigma_rad``
        beside the tags (None: not); the Jacobians (J, G)). A least-squares pose
        absorbs the part of the map error a camera move explains, leaving ``(I - H) G`` of it,
        with ``G`` the corners' Jacobian in the tags' positions and ``H`` the fit's hat matrix."""
        n = len(obj) // 4
        if n < 2:
            return None
        T_cw = T_world_cam.inverse()
        rvec = cv2.Rodrigues(T_cw.R)[0]
        Jl = left_jacobian(rvec.ravel())
        _, J = cv2.projectPoints(obj, rvec, T_cw.t, self._K, self._dist)
        J = J[:, :6]  # d(uv) / d(rvec, tvec) of T_cam_world
        # A tag moved by dX moves its corners as dp_cam = R_cw dX: d(uv)/dX = d(uv)/dtvec R_cw.
        G = np.zeros((8 * n, 3 * n))
        Jt = J[:, 3:6] @ T_cw.R
        for k in range(n):
            G[8 * k:8 * k + 8, 3 * k:3 * k + 3] = Jt[8 * k:8 * k + 8]
        JtJ = J.T @ J
        try:
            B = np.linalg.solve(JtJ, J.T @ G)  # (6, 3n): the fix's move per tag move
            if tilt_sigma_rad is None:
                B_t = B
            else:
                # Gravity holds the tilt beside the tags; the heading has only the tags (the same
                # map), so it gets no such credit. The prior in the fit's px^2 units (the corners'
                # map error, sigma * f / range, squared), on the rotation of the camera frame that
                # the left Jacobian maps dr to: the world's x and y axes seen from the camera.
                w = (self.sigma_m * float(self._K[0, 0]) / max(float(np.median(
                    np.linalg.norm(obj @ T_cw.R.T + T_cw.t, axis=1))), 0.1)) ** 2 + 1e-12
                tilt = T_cw.R[:, :2]
                Lam = np.zeros((6, 6))
                Lam[:3, :3] = (w / max(tilt_sigma_rad, 1e-6) ** 2) * (Jl.T @ (tilt @ tilt.T) @ Jl)
                B_t = np.linalg.solve(JtJ + Lam, J.T @ G)
        except np.linalg.LinAlgError:
            return None
        left = G - J @ B
        gain = float(np.sum(left**2))
        if not gain > 0:
            return None
        # p_world_cam = -R_cw^T t moves by -R_wc ([t]x Jl dr + dt), Jl the left Jacobian at rvec
        # (``fusion.tag_pose._fit``): rvec is the camera's whole rotation, not a small one
        R_wc = T_cw.R.T
        tx_Jl = skew(T_cw.t) @ Jl
        dp = -R_wc @ (B[3:] + tx_Jl @ B[:3])
        dp_t = -R_wc @ (B_t[3:] + tx_Jl @ B_t[:3])
        return gain, dp @ dp.T, dp_t @ dp_t.T, (J, G)

    def fix_map_cov(self, tag_pose, noise_scale: float = 1.0) -> np.ndarray | None:
        """The camera-position covariance (3, 3) the map error gives this one fix, or None when
        its tags fit each other as the pixel noise allows (or it has fewer than ``min_tags``).

        For a filter started from the fix, before the window has a verdict: the fix's own residual
        over its gain reads the map error (its upper ``confidence`` bound, from ``3 n - 6`` degrees
        of freedom), or the window's sigma when larger, through the fix's whole geometry. Four
        tags clustered in the view, 1.1 px RMS, put a fix 13 cm off with a pixel-noise 1-sigma of
        1 cm: nothing else in the first half second says so."""
        o = self.options
        if tag_pose is None:
            return None
        ids = [i for i in tag_pose.tag_ids if i in self._corners]
        n = len(ids)
        rms = float(tag_pose.reproj_rms_px)
        if n < o.min_tags or not math.isfinite(rms):
            return None
        rss = rms**2 * 4 * n
        if self._noise_ratio(rss, n, noise_scale) <= o.min_noise_ratio:
            return None
        sens = self._sensitivity(tag_pose.T_world_cam, self.corners(ids))
        if sens is None:
            return None
        sigma2 = max(rss / sens[0] * _upper_factor(n, o.confidence), self.sigma_m**2)
        return sigma2 * sens[1]

    def widen(self, obs):
        """``obs`` (``CornerObservations``) with the implied sigma on tags without a map sigma."""
        if self.sigma_m <= 0 or obs.n == 0:
            return obs
        n_t = obs.n // 4
        ms = np.zeros((n_t, 6)) if obs.map_sigma is None else np.array(obs.map_sigma, float)
        bare = ~np.any(ms != 0, axis=1)
        ms[bare, :3] = self.sigma_m
        return replace(obs, map_sigma=ms)

    def floor_fix(self, P: np.ndarray, sl: slice, T_world_cam, obj: np.ndarray,
                  tilt_sigma_rad: float | None = None) -> np.ndarray:
        """``P`` with the variances of ``sl`` (the position) at least what the map error causes in
        a fix of the tags whose world corners are ``obj`` (4 n, 3) from ``T_world_cam``
        (``_sensitivity``: the fix's geometry, lever arms and all; ``tilt_sigma_rad``: the roll
        and pitch known that well beside the tags), or sigma^2 for a single tag (which moves with
        its tag)."""
        if self.sigma_m <= 0 or len(obj) < 4:
            return P
        sens = self._sensitivity(T_world_cam, obj, tilt_sigma_rad) if len(obj) >= 8 else None
        if sens is None:
            return _floor_diag(P, sl, np.full(3, self.sigma_m**2))
        return _floor_diag(P, sl, self.sigma_m**2 * np.diag(sens[2]))

    def status(self) -> dict:
        m, r = self.median_px, self.median_ratio
        return {"fixes": len(self._t), "median_reproj_px": None if m is None else round(m, 2),
                "median_noise_ratio": None if r is None else round(r, 2),
                "map_sigma_m": round(self.sigma_m, 4)}


def _floor_diag(P: np.ndarray, sl: slice, lo: np.ndarray) -> np.ndarray:
    """``P`` with the variances of ``sl`` at least ``lo`` (a floor on the world axes: tried as a
    floor in every direction, the least raise holding the whole matrix, it left the survey runs
    more overconfident, NEES 3.2 -> 4.9 and 6.0 -> 8.9)."""
    idx = np.arange(sl.start, sl.stop)
    d = P[idx, idx]
    if np.all(d >= lo):
        return P
    P = P.copy()
    P[idx, idx] = np.maximum(d, lo)
    return P


@lru_cache(maxsize=256)
def _upper_factor(n_tags: int, confidence: float) -> float:
    """sigma^2's factor to its upper ``confidence`` bound from ``n_tags`` distinct tags: the pooled
    estimate has ``3 n - 6`` degrees of freedom (each tag's three offsets, less the pose's six)."""
    dof = max(3 * n_tags - 6, 1)
    return dof / float(chdtri(dof, confidence))  # chi2.ppf(1 - confidence), without scipy.stats' import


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
